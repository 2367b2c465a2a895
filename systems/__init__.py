"""The Drake layer of ncds-drake (imported as ``ncds_drake.systems``).

This is the only package that imports pydrake. Its systems take a
:class:`ncds_drake.skill.Skill`, never raw networks:

- ``VelocityFieldSystem`` (field_system.py): the skill's field, zero-order hold at 200 Hz;
- ``LatentSkillSystem`` (latent_system.py): a latent skill, encode → latent field → decoded
  velocity, with the latent state and the distance to the decoder's manifold as outputs;
- ``ModulationSystem`` (modulation_system.py): Huber et al.'s obstacle modulation;
- ``EndEffectorState`` / ``EndEffectorCommand`` (end_effector.py): measured TCP → skill
  state, skill velocity → desired TCP velocity and pose, through a ``TableMap``;
- ``CartesianImpedanceController`` (controller.py), ``PushSource`` (perturbation.py);
- ``build_station`` (station.py) from a ``Scenario`` (scenario.py, YAML in
  models/scenarios), ``run`` (simulate.py), Meshcat drawing and replay (visualization.py);
- the ``full_pose`` scenario (pose.py: pose state Log map, spatial velocity command) and the
  ``joint_space`` scenario (joint_control.py: inverse-dynamics velocity control;
  joint_station.py), and the IK-made Panda V demonstrations (demonstrations.py).
"""
