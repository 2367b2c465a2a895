"""The station as the robustness campaign disturbs it: noisy joint measurements, obstacles
that move towards the hand, one actuator weakened.

``disturbed_station(station)`` wraps ``station.diagram`` in a Diagram with the same port
names, so ``chain.add_skill_chain`` wires onto it unchanged, but what the chain measures is
noisy (``JointMeasurementNoise`` on [q; v], and the TCP pose computed from the noisy q):

- ``plant_state``, ``tcp_pose``, ``tcp_position``: measured (noisy);
- ``true_plant_state``, ``true_tcp_position``: the plant's own, for judging the run;
- ``actuation`` in, ``camera_image`` passed through;
- ``obstacles`` (3·K world centres): with ``moving_obstacles``, from ``PursuingObstacles``
  pursuing the true hand, started at the station's obstacles (a safety region's spheres or
  the planar cylinders at the drawing height); else the station's own, if any.

``scale_effort_limit`` changes an actuator's effort limit on the finalized plant; a
controller built afterwards (``add_skill_chain``) clips to the new limit.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from ncds_drake.errors import NCDSError
from ncds_drake.systems.joint_noise import PANDA_SIGMA_Q, PANDA_SIGMA_V, JointMeasurementNoise
from ncds_drake.systems.moving_obstacle import PursuingObstacles
from ncds_drake.systems.stations.station import Station
from ncds_drake.systems.tcp import TcpPose


@dataclass
class Disturbed:
    """The wrapped station (``station.diagram`` is the wrapper) and its disturbance systems."""

    station: Station
    noise: JointMeasurementNoise
    obstacles: PursuingObstacles | None = None


def obstacle_centres_W(station: Station) -> np.ndarray:
    """(K, 3) world centres of the station's obstacles: spheres, or cylinders at the TCP's height."""
    if station.spheres is not None:
        return np.array(station.spheres.centres, dtype=float)
    z = station.skill_map.to_world(np.zeros(2))[2] if station.cylinders else 0.0
    return np.array([[xy[0], xy[1], z] for xy, *_ in station.cylinders], dtype=float).reshape(-1, 3)


def disturbed_station(station: Station, sigma_q=PANDA_SIGMA_Q, sigma_v=PANDA_SIGMA_V,
                      moving_obstacles: bool = False, obstacle_period: float = 0.005) -> Disturbed:
    """Wrap ``station`` (module docstring); the moving obstacles step every ``obstacle_period`` s."""
    plant, inner_diagram = station.plant, station.diagram
    builder = DiagramBuilder()
    inner = builder.AddSystem(inner_diagram)
    noise = builder.AddNamedSystem("joint_noise", JointMeasurementNoise(
        plant.num_positions(), plant.num_velocities(), sigma_q, sigma_v, station.scenario.time_step))
    tcp = builder.AddNamedSystem("measured_tcp", TcpPose(plant))
    builder.Connect(inner.GetOutputPort("plant_state"), noise.get_input_port())
    builder.Connect(noise.get_output_port(), tcp.get_input_port())
    builder.ExportOutput(noise.get_output_port(), "plant_state")
    builder.ExportOutput(tcp.GetOutputPort("tcp_pose"), "tcp_pose")
    builder.ExportOutput(tcp.GetOutputPort("tcp_position"), "tcp_position")
    builder.ExportOutput(inner.GetOutputPort("plant_state"), "true_plant_state")
    builder.ExportOutput(inner.GetOutputPort("tcp_position"), "true_tcp_position")
    builder.ExportInput(inner.GetInputPort("actuation"), "actuation")
    if inner.HasOutputPort("camera_image"):
        builder.ExportOutput(inner.GetOutputPort("camera_image"), "camera_image")
    pursuing = None
    if moving_obstacles:
        centres = obstacle_centres_W(station)
        if not len(centres):
            raise NCDSError(f"scenario {station.scenario.name!r} has no obstacles to move")
        pursuing = builder.AddNamedSystem("moving_obstacles", PursuingObstacles(
            centres, obstacle_period, planar=station.spheres is None))
        builder.Connect(inner.GetOutputPort("tcp_position"), pursuing.get_input_port())
        builder.ExportOutput(pursuing.GetOutputPort("centres"), "obstacles")
        builder.ExportOutput(pursuing.GetOutputPort("velocities"), "obstacle_velocities")
    elif inner.HasOutputPort("obstacles"):
        builder.ExportOutput(inner.GetOutputPort("obstacles"), "obstacles")
    diagram = builder.Build()
    diagram.set_name("disturbed_station")
    return Disturbed(dataclasses.replace(station, diagram=diagram), noise, pursuing)


def scale_effort_limit(plant, actuator: int, factor: float) -> float:
    """Multiply actuator ``actuator``'s (0-based, in the plant's actuator order) effort limit by
    ``factor``; returns the new limit [N·m]. Build the controllers afterwards."""
    indices = plant.GetJointActuatorIndices()
    if not 0 <= actuator < len(indices):
        raise NCDSError(f"actuator must be in 0..{len(indices) - 1}, got {actuator}")
    if not (np.isfinite(factor) and factor > 0):
        raise NCDSError(f"the effort limit factor must be a positive number, got {factor}")
    joint_actuator = plant.get_joint_actuator(indices[actuator])
    joint_actuator.set_effort_limit(factor * joint_actuator.effort_limit())
    return joint_actuator.effort_limit()
