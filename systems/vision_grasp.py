"""The ``vision_grasp`` scenario: the Panda reaches the soft object wherever it lies, judged
only from a camera image (paper Sec. vision-based grasp-and-drop).

The chain: RgbdSensorDiscrete (RenderEngineVtk, 64×64, ``camera_rate``) → ``color_image`` →
the grasp skill's ``ConditionalSkillSystem`` ``condition`` port (frozen backbone, trained
head, conditional NCDS in the pose state x = [p_WE − c_W; r]) and the same for the drop
skill → ``PhaseSwitch`` → PoseCommand → CartesianImpedanceController → plant. The robot
starts at one of the grasp demos' start postures (IK), perturbed; the object sits at one of
the three table positions with its pose, colour and the light varied as in the training
snapshots. The skill never sees the object's position, only the image.

Grasp, then drop: once the TCP is within ``switch_tolerance`` of the grasp equilibrium (and
slower than 2 cm/s), ``PhaseSwitch`` latches to the drop skill, conditioned on the first
image (``hold="first"``). The object is visual only and stays on the table: the scenario
measures where the hand goes, not a physical grasp.
"""

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from pydrake.systems.sensors import ImageRgba8U

from ncds_drake.conditional_skill import ConditionalSkill
from ncds_drake.errors import NCDSError
from ncds_drake.systems.conditional_system import ConditionalSkillSystem
from ncds_drake.systems.panda import add_panda, add_table
from ncds_drake.systems.pose import PoseMap, _add_pose_visualization, wire_pose_loop
from ncds_drake.systems.run_loop import advance, publish_replay
from ncds_drake.systems.station import solve_start
from ncds_drake.systems.vision_scene import (OBJECT_CENTRE_Z, OBJECT_POSITIONS_W, OBJECT_SIZE, SceneVariation, add_camera,
                                             add_soft_object, sample_variation)

GRASP_REACHED = OBJECT_SIZE[1]   # "reached": the TCP within the toy's smaller semi-axis (3 cm) of its centre, horizontally
SPEED_SETTLED = 0.02      # PhaseSwitch: slower than this [m/s] …
SWITCH_TOLERANCE = 0.01   # … and within this of the grasp equilibrium [m]
START_JITTER = 0.02       # randomised runs: the start position is perturbed by up to this [m]


class PhaseSwitch(LeafSystem):
    """Grasp velocity until the grasp is reached, then the drop velocity (latched).

    .. pydrake_system::

        name: PhaseSwitch
        input_ports:
        - state
        - grasp_velocity
        - grasp_equilibrium
        - drop_velocity
        output_ports:
        - velocity
        - phase

    ``phase`` is 0 while grasping, 1 once dropping. The switch is checked every ``period``.
    """

    def __init__(self, dim: int, period: float, tolerance: float = SWITCH_TOLERANCE, speed: float = SPEED_SETTLED):
        super().__init__()
        self.tolerance, self.speed = float(tolerance), float(speed)
        self._x = self.DeclareVectorInputPort("state", dim)
        self._vg = self.DeclareVectorInputPort("grasp_velocity", dim)
        self._xg = self.DeclareVectorInputPort("grasp_equilibrium", dim)
        self._vd = self.DeclareVectorInputPort("drop_velocity", dim)
        self._phase = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("velocity", dim, self._calc_velocity,
                                     prerequisites_of_calc={self._vg.ticket(), self._vd.ticket(),
                                                            self.discrete_state_ticket(self._phase)})
        self.DeclareStateOutputPort("phase", self._phase)

    def _update(self, context, discrete_state):
        if context.get_discrete_state(self._phase).GetAtIndex(0) > 0:
            return
        x, v = self._x.Eval(context), self._vg.Eval(context)
        near = np.linalg.norm(x[:3] - self._xg.Eval(context)[:3]) < self.tolerance
        if near and np.linalg.norm(v[:3]) < self.speed:
            discrete_state.get_mutable_vector(self._phase).SetAtIndex(0, 1.0)

    def _calc_velocity(self, context, output: BasicVector):
        dropping = context.get_discrete_state(self._phase).GetAtIndex(0) > 0
        output.SetFromVector((self._vd if dropping else self._vg).Eval(context))


class ImageSwap(LeafSystem):
    """The camera image until ``time``, then a fixed ``image`` (a photo of the object moved):
    a condition changed mid-run (the paper's stated limitation), for a skill that reads
    every frame (``hold="live"``).

    .. pydrake_system::

        name: ImageSwap
        input_ports:
        - camera_image
        output_ports:
        - image
    """

    def __init__(self, time: float, image: np.ndarray):
        super().__init__()
        H, W, _ = image.shape
        self.time = float(time)
        self._swapped = ImageRgba8U(W, H)
        self._swapped.mutable_data[:, :, :3] = image
        self._swapped.mutable_data[:, :, 3] = 255
        self._in = self.DeclareAbstractInputPort("camera_image", AbstractValue.Make(ImageRgba8U(W, H)))
        self.DeclareAbstractOutputPort("image", lambda: AbstractValue.Make(ImageRgba8U(W, H)), self._calc)

    def _calc(self, context, output):
        output.set_value(self._swapped if context.get_time() >= self.time else self._in.Eval(context))


@dataclass
class VisionStation:
    """A built vision_grasp station and what ``run_vision_grasp`` needs."""

    diagram: object
    plant: object
    scene_graph: object
    grasp: ConditionalSkill
    drop: ConditionalSkill | None
    variation: SceneVariation
    q0: np.ndarray
    x_start: np.ndarray
    duration: float
    rates: dict
    loggers: dict = field(default_factory=dict)
    meshcat: object = None
    swap: tuple | None = None           # (time, SceneVariation of the moved object)


def check_vision_skill(skill, name: str) -> None:
    if not isinstance(skill, ConditionalSkill) or skill.condition_config.kind != "image":
        raise NCDSError(f"vision_grasp needs an image-conditioned skill for {name} "
                        f"(train one on 'vision-grasp:{name}'); got {type(skill).__name__}")
    if skill.dim != 6 or skill.tasks[0].units != "m, rad":
        raise NCDSError(f"the {name} skill must be a 6-D pose skill in 'm, rad', got D={skill.dim}")


def build_vision_grasp(grasp: ConditionalSkill, drop: ConditionalSkill | None = None, position: int = 0,
                       seed: int = 0, duration: float = 8.0, field_rate: float = 30.0, camera_rate: float = 30.0,
                       hold: str = "first", start_demo: int | None = None, meshcat=None,
                       variation: SceneVariation | None = None, swap: tuple | None = None) -> VisionStation:
    """The Diagram for one randomised run: the object at ``position`` (0–2) with a variation
    sampled from ``seed`` (or ``variation``), the start posture of a random grasp demo (or
    ``start_demo``) perturbed by up to ``START_JITTER``. ``swap=(t, position_b)``: from time
    t the skills see a photo of the object at ``position_b`` instead (``ImageSwap``)."""
    check_vision_skill(grasp, "grasp")
    if drop is not None:
        check_vision_skill(drop, "drop")
    if not 0 <= int(position) < len(OBJECT_POSITIONS_W):
        raise NCDSError(f"position must be 0..{len(OBJECT_POSITIONS_W) - 1}, got {position}")
    for name, rate in (("field_rate", field_rate), ("camera_rate", camera_rate)):
        if not (np.isfinite(rate) and rate > 0):
            raise NCDSError(f"{name} must be a positive number of Hz, got {rate}")
    rng = np.random.default_rng(seed)
    variation = variation or sample_variation(rng, int(position))
    demos = grasp.tasks[0].positions
    i = int(rng.integers(len(demos))) if start_demo is None else int(start_demo)
    if not 0 <= i < len(demos):
        raise NCDSError(f"start_demo must be in 0..{len(demos) - 1}, got {start_demo}")
    x_start = np.array(demos[i][0], dtype=np.float64)
    x_start[:3] += rng.uniform(-START_JITTER, START_JITTER, 3)

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    add_soft_object(plant, variation)
    plant.Finalize()
    pose_map = PoseMap()
    q0 = solve_start(plant, pose_map.to_transform(x_start))
    camera = add_camera(builder, scene_graph, variation)   # renders when the skills read it (field_rate)
    image = camera.color_image_output_port()
    if swap is not None:
        t_swap, position_b = float(swap[0]), int(swap[1])
        if not 0 <= position_b < len(OBJECT_POSITIONS_W) or not t_swap > 0:
            raise NCDSError(f"swap must be (time > 0, position 0..{len(OBJECT_POSITIONS_W) - 1}), got {swap}")
        from ncds_drake.systems.vision_scene import render_snapshot
        moved = sample_variation(rng, position_b)
        swapper = builder.AddNamedSystem("image_swap", ImageSwap(t_swap, render_snapshot(moved, q0)))
        builder.Connect(image, swapper.get_input_port())
        image, swap = swapper.get_output_port(), (t_swap, moved)

    grasp_sys = builder.AddNamedSystem("grasp_skill", ConditionalSkillSystem(grasp, field_rate, hold))
    builder.Connect(image, grasp_sys.GetInputPort("condition"))
    if drop is not None:
        drop_sys = builder.AddNamedSystem("drop_skill", ConditionalSkillSystem(drop, field_rate, "first"))
        builder.Connect(image, drop_sys.GetInputPort("condition"))
        switch = builder.AddNamedSystem("phase_switch", PhaseSwitch(6, 1.0 / field_rate))
        builder.Connect(grasp_sys.GetOutputPort("velocity"), switch.GetInputPort("grasp_velocity"))
        builder.Connect(grasp_sys.GetOutputPort("equilibrium"), switch.GetInputPort("grasp_equilibrium"))
        builder.Connect(drop_sys.GetOutputPort("velocity"), switch.GetInputPort("drop_velocity"))
        field_system, also = switch, [grasp_sys.GetInputPort("state"), drop_sys.GetInputPort("state")]
    else:
        field_system, also = grasp_sys, []
    loggers = wire_pose_loop(builder, plant, field_system, grasp.tasks[position].target, pose_map, q0,
                             also_state=also)
    loggers["task_probabilities"] = LogVectorOutput(grasp_sys.GetOutputPort("task_probabilities"), builder, 0.01)
    loggers["equilibrium"] = LogVectorOutput(grasp_sys.GetOutputPort("equilibrium"), builder, 0.01)
    if drop is not None:
        loggers["phase"] = LogVectorOutput(switch.GetOutputPort("phase"), builder, 0.01)
    if meshcat is not None:
        # every task's grasp demos, and the grasp point of the position the toy is really at
        shown = SimpleNamespace(dataset=grasp.dataset, target=grasp.tasks[int(position)].target)
        _add_pose_visualization(builder, scene_graph, meshcat, shown, pose_map)
    diagram = builder.Build()
    return VisionStation(diagram, plant, scene_graph, grasp, drop, variation, q0, x_start, float(duration),
                         {"field": float(field_rate), "camera": float(camera_rate), "hold": hold}, loggers, meshcat,
                         swap)


def run_vision_grasp(station: VisionStation, duration: float | None = None, html=None) -> dict:
    """Simulate one run and judge it: where the grasp phase ended (the switch to the drop, or
    the end of the run) against where the object really was, horizontally; which object
    that is nearest to; what the image encoder predicted; the real-time factor."""
    duration = float(station.duration if duration is None else duration)
    context, wall = advance(station, duration)
    log_p = station.loggers["position"].FindLog(context)
    times, positions = log_p.sample_times(), log_p.data().T
    probs = station.loggers["task_probabilities"].FindLog(context).data().T
    v = station.variation if station.swap is None else station.swap[1]   # judged against where it is last
    objects = np.c_[OBJECT_POSITIONS_W, np.full(len(OBJECT_POSITIONS_W), OBJECT_CENTRE_Z)]
    objects[v.label, :2] = v.object_xy
    if station.drop is not None:
        phase = station.loggers["phase"].FindLog(context).data().ravel()
        switched = np.flatnonzero(phase > 0)
        i_grasp = int(switched[0]) if len(switched) else len(times) - 1
    else:
        phase, i_grasp = None, len(times) - 1
    end = positions[i_grasp]                       # where the grasp phase ended
    d_xy = np.linalg.norm(objects[:, :2] - end[:2], axis=1)
    best = int(np.argmin(d_xy))
    result = {
        "scenario": "vision_grasp", "position": int(v.label), "object_xy": v.object_xy.tolist(),
        "duration": duration, "wall_seconds": wall, "real_time_factor": duration / wall,
        "field_rate_hz": station.rates["field"], "camera_rate_hz": station.rates["camera"],
        "hold": station.rates["hold"],
        "swap": None if station.swap is None else {"time": station.swap[0], "to_position": int(v.label)},
        "predicted_at_start": int(np.argmax(probs[0])), "predicted_final": int(np.argmax(probs[-1])),
        "probability_true_min": float(probs[:, v.label].min()),
        "grasp_error_mm": 1e3 * float(d_xy[v.label]), "grasp_height_m": float(end[2]), "went_to": best,
        "reached_right_object": bool(best == v.label and d_xy[v.label] < GRASP_REACHED),
        "grasp_seconds": float(times[i_grasp]) if phase is not None and phase.max() > 0 else None,
        "times": times.tolist(), "tcp_path": positions.tolist(),
    }
    if phase is not None and phase.max() > 0:
        drop_W = PoseMap().to_world_positions(station.drop.tasks[v.label].target)
        result["drop_final_error_mm"] = 1e3 * float(np.linalg.norm(positions[-1] - drop_W))
    result.update(publish_replay(station.meshcat, times, positions, html))
    return result


def simulate_vision_grasp(grasp: ConditionalSkill, drop: ConditionalSkill | None = None, meshcat: bool = False,
                          html=None, **options) -> dict:
    """Build and run one ``vision_grasp`` run (``options``: those of :func:`build_vision_grasp`);
    Meshcat is started when asked for or when a replay ``html`` file is wanted."""
    from pydrake.geometry import Meshcat
    viewer = Meshcat() if (meshcat or html) else None
    result = run_vision_grasp(build_vision_grasp(grasp, drop, meshcat=viewer, **options), html=html)
    if viewer is not None:
        result["meshcat_url"] = viewer.web_url()
    return result
