"""The Drake layer of ncds-drake (imported as ``ncds_drake.systems``): the only package that
imports pydrake. Its systems take a skill (``ncds_drake.skills.SkillBase``), never raw
networks.

- ``skill_system(skill, rate)``: the LeafSystem of any skill kind, ``state`` → ``velocity``
  (``VelocityFieldSystem``, ``LatentSkillSystem``, ``ConditionalSkillSystem``,
  ``ModulatedSkillSystem``); ``RiemannianModulationSystem`` and ``ModulationSystem`` for
  obstacle modulation on their own;
- between robot and skill: ``TcpPose``, ``EndEffectorState`` / ``EndEffectorCommand``
  (planar, through a ``TableMap``), ``PoseState`` / ``PoseCommand`` (6-D pose, ``PoseMap``),
  ``JointState``; ``CartesianImpedanceController``, ``JointVelocityController``;
  ``PushSource``, ``PhaseSwitch``, ``ImageSwap``;
- stations (``ncds_drake.systems.stations``): ``Scenario`` / ``load_scenario`` (YAML in
  models/scenarios), ``build_station``, ``add_skill_chain``, ``simulate``;
- recording demonstrations by teleoperation: ``record_scripted``, ``record_interactive``
  (``ncds-drake record``), and their systems ``TeleopTarget``, ``ScriptedPose``,
  ``DemoRecorder``, ``ButtonClicks``, ``ScheduledClicks``;
- a real Panda over LCM (``hardware: lcm``): ``build_lcm_station`` (an ``LcmStation``),
  and ``build_sim_driver``, the stand-in driver (``ncds-drake sim-driver``).
"""

from ncds_drake.systems.conditional_system import ConditionalSkillSystem
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.end_effector import EndEffectorCommand, EndEffectorState
from ncds_drake.systems.field_system import VelocityFieldSystem
from ncds_drake.systems.image_swap import ImageSwap
from ncds_drake.systems.joint import JointState
from ncds_drake.systems.joint_control import JointVelocityController, JointVelocityGains
from ncds_drake.systems.latent_system import LatentSkillSystem
from ncds_drake.systems.modulation_system import ModulationSystem
from ncds_drake.systems.perturbation import PushSource
from ncds_drake.systems.phase_switch import PhaseSwitch
from ncds_drake.systems.pose import PoseCommand, PoseMap, PoseState
from ncds_drake.systems.safety_system import ModulatedSkillSystem, RiemannianModulationSystem
from ncds_drake.systems.skill_base import SkillSystem
from ncds_drake.systems.skill_system import skill_system
from ncds_drake.systems.stations.chain import add_skill_chain
from ncds_drake.systems.stations.lcm_station import LcmStation, build_lcm_station
from ncds_drake.systems.stations.record import record_interactive, record_scripted
from ncds_drake.systems.stations.scenario import Scenario, load_scenario, scenario_names
from ncds_drake.systems.stations.sim_driver import build_sim_driver
from ncds_drake.systems.stations.simulate import simulate
from ncds_drake.systems.stations.station import Station, build_station
from ncds_drake.systems.table_map import TableMap
from ncds_drake.systems.tcp import TcpPose
from ncds_drake.systems.teleop import ButtonClicks, DemoRecorder, ScheduledClicks, ScriptedPose, TeleopTarget

__all__ = ["CartesianImpedanceController", "ConditionalSkillSystem", "EndEffectorCommand", "EndEffectorState",
           "ImageSwap", "ImpedanceGains", "JointState", "JointVelocityController", "JointVelocityGains",
           "LatentSkillSystem", "ModulatedSkillSystem", "ModulationSystem", "PhaseSwitch", "PoseCommand", "PoseMap",
           "PoseState", "PushSource", "RiemannianModulationSystem", "Scenario", "SkillSystem", "Station", "TableMap",
           "TcpPose", "VelocityFieldSystem", "add_skill_chain", "build_station", "load_scenario", "scenario_names",
           "simulate", "skill_system"]
__all__ += ["ButtonClicks", "DemoRecorder", "ScheduledClicks", "ScriptedPose", "TeleopTarget", "record_interactive",
            "record_scripted"]
__all__ += ["LcmStation", "build_lcm_station", "build_sim_driver"]
