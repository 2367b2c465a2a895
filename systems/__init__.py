"""The Drake layer of ncds-drake (imported as ``ncds_drake.systems``).

This is the only package that imports pydrake. Its systems take a
:class:`ncds_drake.skill.Skill`, never raw networks:

- ``VelocityFieldSystem`` (field_system.py): the skill's field, zero-order hold at 200 Hz;
- ``ModulationSystem`` (modulation_system.py): Huber et al.'s obstacle modulation;
- ``EndEffectorState`` / ``EndEffectorCommand`` (end_effector.py): measured TCP → skill
  state, skill velocity → desired TCP velocity and pose, through a ``TableMap``;
- ``CartesianImpedanceController`` (controller.py), ``PushSource`` (perturbation.py);
- ``build_station`` (station.py) from a ``Scenario`` (scenario.py, YAML in
  models/scenarios), ``run`` (simulate.py), Meshcat drawing and replay (visualization.py).
"""
