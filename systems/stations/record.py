"""Recording demonstrations by teleoperating the simulated Panda's TCP (``ncds-drake record``).

``build_recorder(scenario, meshcat, target, schedule)`` builds the recording Diagram on the
scenario's station without a skill (``build_station(scenario, None)``: the TCP starts at
the space's centre)::

    pose source → TeleopTarget → CartesianImpedanceController (stiff) → station
    station.tcp_pose → EndEffectorState | PoseState → DemoRecorder ← clicks

The pose source is Drake's ``MeshcatPoseSliders`` (planar: x and y, the height and the
hand held; pose: all six) or a ``ScriptedPose`` of ``target(t)``; the clicks are a Meshcat
button "Start/stop demo" (key Space) or a schedule's. ``DemoRecorder.sample`` is logged at
``rate`` (100 Hz), from the measured TCP.

What is recorded is the skill state of the space, in the units its skills are trained
in: planar, table metres about ``space.centre`` (x, y; units "m"), which ``simulate``
replays where they were recorded (``Planar.fit``); pose, x = [p_WE − c_W; Log(R_WE R_homeᵀ)]
(units "m, rad", the rotation vector in columns 3–5). Joint spaces are not offered.

``record_scripted`` runs a script headless; ``record_interactive`` serves Meshcat, paced to
real time, until "Finish" (Enter) or Ctrl-C, and writes the demonstration file
(``ncds_drake.data.demo_files``). The output path is checked before anything runs, and
nothing is written when no demonstration was recorded.
"""

import time
from dataclasses import dataclass, field
from math import comb
from pathlib import Path

import numpy as np
from pydrake.geometry import Rgba
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from pydrake.visualization import MeshcatPoseSliders

from ncds_drake.data.demo_files import write_demonstrations
from ncds_drake.errors import NCDSError
from ncds_drake.files import check_output_file
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.end_effector import EndEffectorState
from ncds_drake.systems.pose import POSE_UNITS, PoseState
from ncds_drake.systems.stations.panda import TCP_FRAME
from ncds_drake.systems.stations.scenario import Joint, Planar, load_scenario
from ncds_drake.systems.stations.station import (
    R_DRAWING,
    Station,
    build_station,
    cylinders_on_table,
    safety_spheres,
    table_map_for,
)
from ncds_drake.systems.teleop import (
    ButtonClicks,
    DemoRecorder,
    PlanarFrame,
    ScheduledClicks,
    ScriptedPose,
    TeleopTarget,
    check_schedule,
)

RECORD_RATE = 100.0        # Hz: the recording's samples, and the target's
START_STOP, START_STOP_KEY = "Start/stop demo", "Space"
FINISH, FINISH_KEY = "Finish", "Enter"
POLL = 0.05                # s simulated between looks at the Finish button
# Stiff on all six axes, so the TCP is where the user puts the target; the feed-forward
# velocity keeps a moving target's lag small (the law has no inertial feed-forward).
TELEOP_GAINS = ImpedanceGains(translational_stiffness=(3000.0, 3000.0, 3000.0),
                              rotational_stiffness=(300.0, 300.0, 300.0))
SLIDER_REACH, SLIDER_TURN = 0.2, 1.0     # the sliders' range about the start: m, rad
SLIDER_STEP = np.array([0.01, 0.01, 0.01, 0.002, 0.002, 0.002])   # rad, m
LOWEST_TCP = 0.03          # m above the table: the position sliders' floor
CAMERA_OFFSET = np.array([0.6, -0.8, 0.45])   # m: Meshcat looks at the start from the front right, above


@dataclass
class Recording:
    """Recorded demonstrations: ``positions[k]`` (T_k, D) in the space's coordinates,
    ``times[k]`` (T_k,) from 0 s, recorded from ``start_times[k]`` of the simulation."""

    positions: list
    times: list
    start_times: list
    columns: list
    units: str
    rotation_columns: tuple
    simulated_seconds: float
    wall_seconds: float
    too_short: int = 0          # demonstrations of fewer than 2 samples, left out
    path: Path | None = None    # where it was written

    @property
    def real_time_factor(self) -> float:
        return self.simulated_seconds / self.wall_seconds if self.wall_seconds > 0 else float("inf")

    def write(self, path) -> Path:
        """The demonstration file (``write_demonstrations``, atomic); refused when empty."""
        if not self.positions:
            short = f" ({self.too_short} too short: under 2 samples)" if self.too_short else ""
            raise NCDSError(f"{path}: no demonstration was recorded{short}; press '{START_STOP}' ({START_STOP_KEY}) "
                            "to start one and again to stop it; nothing written")
        self.path = write_demonstrations(path, self.positions, self.times, columns=self.columns, units=self.units,
                                         rotation_columns=self.rotation_columns)
        return self.path


@dataclass
class Recorder:
    """A built recording Diagram (module docstring) and what a session reads from it."""

    diagram: object
    station: Station
    frame: object                  # PlanarFrame or PoseMap: the recorded coordinates
    recorder: DemoRecorder
    logger: object                 # the VectorLogSink of recorder's sample
    rate: float
    meshcat: object = None
    systems: dict = field(default_factory=dict)

    @property
    def planar(self) -> bool:
        return isinstance(self.frame, PlanarFrame)

    @property
    def columns(self) -> list:
        return ["x", "y"] if self.planar else ["x", "y", "z", "rx", "ry", "rz"]

    @property
    def units(self) -> str:
        return "m" if self.planar else POSE_UNITS

    @property
    def rotation_columns(self) -> tuple:
        return () if self.planar else (3,)


def check_out_path(out) -> Path:
    """The file a recording goes to, checked before anything runs (``files.check_output_file``):
    a path ending in .npz, not a folder, in a folder this process can create files in."""
    return check_output_file(out, "demos.npz", suffix=".npz", what="a recording")


def check_recordable(scenario, rate: float):
    """The scenario (loaded), if a recording at ``rate`` Hz can run in it: a planar or pose
    space, its obstacles in world coordinates (none placed on a skill's demo), a positive rate."""
    scenario = load_scenario(scenario)
    sp = scenario.space
    if isinstance(sp, Joint):
        raise NCDSError(f"scenario {scenario.name!r} has a joint space; recording by teleoperation moves the TCP, "
                        "so it is offered for planar and pose scenarios (draw_lasa, full_pose, ...), not joints")
    if isinstance(sp, Planar):
        cylinders_on_table(scenario, None, table_map_for(sp, None))
    elif sp.obstacles:
        safety_spheres(scenario, None, sp.centre)
    if not (np.isfinite(rate) and rate > 0):
        raise NCDSError(f"the recording rate must be a positive number of Hz, got {rate}")
    return scenario


def slider_limits(X_start, planar: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, visible) of the pose sliders [roll, pitch, yaw, x, y, z] about the start."""
    start = np.concatenate([RollPitchYaw(X_start.rotation()).vector(), X_start.translation()])
    reach = np.array([SLIDER_TURN] * 3 + [SLIDER_REACH] * 3)
    lower, upper = start - reach, start + reach
    lower[5] = max(lower[5], LOWEST_TCP)
    visible = np.array([not planar] * 3 + [True, True, not planar])
    return lower, upper, visible


def build_recorder(scenario, meshcat=None, target=None, schedule=None, rate: float = RECORD_RATE) -> Recorder:
    """The recording Diagram (module docstring). ``target(t)``: a scripted target in the
    space's coordinates instead of the sliders; ``schedule`` [(start, stop), …] s instead
    of the button. With neither, ``meshcat`` serves the sliders and the buttons."""
    scenario = check_recordable(scenario, rate)
    if meshcat is None and (target is None or schedule is None):
        raise NCDSError("a recording without Meshcat needs a scripted target(t) and a schedule of demos")
    builder = DiagramBuilder()
    station = build_station(scenario, None, meshcat)
    st = builder.AddSystem(station.diagram)
    planar = isinstance(scenario.space, Planar)
    frame = PlanarFrame(station.skill_map, R_DRAWING) if planar else station.skill_map
    systems = {}
    add = lambda name, system: systems.setdefault(name, builder.AddNamedSystem(name, system))  # noqa: E731
    if target is None:
        X_start = frame.to_transform(station.x_start)
        lower, upper, visible = slider_limits(X_start, planar)
        source = add("sliders", MeshcatPoseSliders(meshcat, initial_pose=X_start, lower_limit=lower,
                                                   upper_limit=upper, step=SLIDER_STEP, visible=visible))
    else:
        source = add("scripted_target", ScriptedPose(target, frame))
    teleop = add("teleop_target", TeleopTarget(frame, rate))
    ctrl = add("controller", CartesianImpedanceController(station.plant, TCP_FRAME, TELEOP_GAINS,
                                                          q_nominal=station.q0))
    builder.Connect(source.get_output_port(), teleop.GetInputPort("pose"))
    builder.Connect(teleop.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
    builder.Connect(teleop.GetOutputPort("desired_velocity"), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(st.GetOutputPort("plant_state"), ctrl.GetInputPort("plant_state"))
    builder.Connect(ctrl.GetOutputPort("torque"), st.GetInputPort("actuation"))

    state = add("skill_state", EndEffectorState(station.skill_map) if planar else PoseState(station.skill_map))
    builder.Connect(st.GetOutputPort("tcp_pose"), state.get_input_port())
    clicks = add("clicks", ButtonClicks(meshcat, START_STOP, START_STOP_KEY) if schedule is None
                 else ScheduledClicks(schedule))
    recorder = add("recorder", DemoRecorder(len(station.x_start), rate))
    builder.Connect(clicks.get_output_port(), recorder.GetInputPort("clicks"))
    builder.Connect(state.GetOutputPort("state"), recorder.GetInputPort("state"))
    logger = LogVectorOutput(recorder.GetOutputPort("sample"), builder, 1.0 / rate)
    if meshcat is not None:
        p_start = frame.to_transform(station.x_start).translation()
        meshcat.SetCameraPose(p_start + CAMERA_OFFSET, p_start)
        if schedule is None:
            meshcat.AddButton(FINISH, FINISH_KEY)
    return Recorder(builder.Build(), station, frame, recorder, logger, float(rate), meshcat, systems)


class RecordingSession:
    """A Simulator over a Recorder's Diagram from the station's start, advanced in pieces
    (``realtime_rate`` 1: paced to real time, for a user; 0: as fast as it goes). With
    ``say``, each ``advance`` tells when a demonstration starts or ends and draws the ended
    ones in Meshcat."""

    def __init__(self, recorder: Recorder, realtime_rate: float = 0.0, say=None):
        self.recorder, self.say = recorder, say
        self.simulator = Simulator(recorder.diagram)
        self.context = self.simulator.get_mutable_context()
        plant = recorder.station.plant
        plant.SetPositions(plant.GetMyMutableContextFromRoot(self.context), recorder.station.q0)
        self.simulator.set_target_realtime_rate(realtime_rate)
        self.wall_seconds = 0.0
        self.simulator.Initialize()
        self._status, self._told = self.status(), 0

    @property
    def time(self) -> float:
        return self.context.get_time()

    def advance(self, seconds: float) -> None:
        start = time.perf_counter()
        try:
            self.simulator.AdvanceTo(self.time + seconds)
        except RuntimeError as exc:
            raise NCDSError(f"the recording stopped at t={self.time:.3f} s: {exc}") from None
        finally:
            self.wall_seconds += time.perf_counter() - start
        if self.say is not None and self.status() != self._status:
            self.tell()

    def status(self) -> tuple[bool, int]:
        """(recording?, index of the current or last demonstration, −1 before the first)."""
        return self.recorder.recorder.status(self.context)

    def demos(self) -> list:
        """The demonstrations logged so far (``DemoRecorder.split``)."""
        log = self.recorder.logger.FindLog(self.context)
        return DemoRecorder.split(log.sample_times(), log.data().T)

    def recording(self) -> Recording:
        """What was recorded so far (a demonstration still being recorded ends at its last
        sample); demonstrations of fewer than 2 samples are left out and counted."""
        demos = self.demos()
        kept = [d for d in demos if len(d[2]) >= 2]
        r = self.recorder
        return Recording([x for *_, x in kept], [t for *_, t, _ in kept], [d[1] for d in kept], r.columns, r.units,
                         r.rotation_columns, self.time, self.wall_seconds, too_short=len(demos) - len(kept))

    def tell(self) -> None:
        """Say what changed since the last ``advance``: demonstrations ended (drawn in
        Meshcat), one started."""
        (was, last), (recording, demo) = self._status, self.status()
        self._status = (recording, demo)
        ended = [d for d in self.demos() if not (recording and d[0] == demo)]
        for k, _start, t, x in ended[self._told:]:
            if len(t) < 2:
                self.say(f"demo {k + 1}: under 2 samples, left out")
                continue
            self.say(f"demo {k + 1}: {t[-1]:.1f} s, {len(t)} samples")
            if self.recorder.meshcat is not None:
                draw_recorded(self.recorder, k, x)
        self._told = len(ended)
        if recording and (not was or demo != last):
            self.say(f"recording demo {demo + 1}... ('{START_STOP}' ({START_STOP_KEY}) ends it)")


def record_scripted(scenario, target, schedule, out=None, rate: float = RECORD_RATE,
                    duration: float | None = None) -> Recording:
    """Record demonstrations headless, with the interactive recorder's Diagram.

    Arguments:
        scenario: A planar or pose ``Scenario``, a bundled name or a YAML file.
        target: ``target(t)`` → the TCP target in the space's coordinates: planar, (x, y)
            table metres about ``space.centre``; pose, the 6-D pose state [p − c_W; r].
        schedule: [(start, stop), …] s: each pair is one demonstration.
        out: Also write the demonstration file here (checked before the run).
        rate: Samples per second.
        duration: Simulated seconds (default: until the last stop is recorded).

    Returns:
        The ``Recording`` (with ``path`` set when written).
    """
    path = check_out_path(out) if out is not None else None
    toggles = check_schedule(schedule)
    recorder = build_recorder(scenario, target=target, schedule=schedule, rate=rate)
    session = RecordingSession(recorder)
    session.advance(toggles[-1] + 2.0 / rate if duration is None else duration)
    recording = session.recording()
    if path is not None:
        recording.write(path)
    return recording


def scripted_strokes(strokes, home, travel: float = 1.5, hold: float = 0.5, stroke: float = 3.0):
    """A script of demonstrations: (target(t), schedule) for ``record_scripted``.

    From ``home`` (the station's start, e.g. zeros) the target travels in ``travel`` s to
    each stroke's first point (unless it is there), holds ``hold`` s, follows the stroke — the Bézier curve of
    its points (K, D), K ≥ 2, in ``stroke`` s with minimum-jerk timing — and holds at its
    end. Each demonstration runs from the middle of the first hold to the middle of the
    last, so it starts and ends at rest.
    """
    pieces, schedule, t, here = [], [], 0.0, np.asarray(home, dtype=np.float64)
    for k, points in enumerate(strokes):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or len(points) < 2 or points.shape[1] != here.shape[0]:
            raise NCDSError(f"stroke {k} must be K >= 2 points of {here.shape[0]} coordinates, got shape {points.shape}")
        if not np.array_equal(here, points[0]):
            pieces.append((t, travel, np.stack([here, points[0]])))
            t += travel
        pieces.append((t, hold, points[:1]))
        t += hold
        pieces += [(t, stroke, points), (t + stroke, hold, points[-1:])]
        schedule.append((t - hold / 2, t + stroke + hold / 2))
        t, here = t + stroke + hold, points[-1]
    starts = np.array([p[0] for p in pieces])

    def target(time: float) -> np.ndarray:
        t0, length, points = pieces[max(int(np.searchsorted(starts, time, side="right")) - 1, 0)]
        return bezier(points, min_jerk(np.clip((time - t0) / length, 0.0, 1.0)))
    return target, schedule


def min_jerk(s: float) -> float:
    """The minimum-jerk time scaling 10s³ − 15s⁴ + 6s⁵ (at rest at both ends)."""
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)


def bezier(points: np.ndarray, s: float) -> np.ndarray:
    """The Bézier curve of ``points`` (K, D) at s ∈ [0, 1] (one point: that point)."""
    n = len(points) - 1
    weights = np.array([comb(n, i) * s ** i * (1.0 - s) ** (n - i) for i in range(n + 1)])
    return weights @ points


def draw_recorded(recorder: Recorder, k: int, x: np.ndarray) -> None:
    """A recorded demonstration's TCP path in Meshcat (blue)."""
    p_W = np.stack([recorder.frame.to_transform(xi).translation() for xi in x])
    recorder.meshcat.SetLine(f"/ncds/recorded/{k}", np.ascontiguousarray(p_W.T), 2.0, Rgba(0.1, 0.35, 0.9, 1))


def run_interactive(session: RecordingSession, out, say=print) -> Recording:
    """Advance ``session`` until "Finish" is pressed (or Ctrl-C), then write ``out``; a
    demonstration still being recorded is kept up to its last sample."""
    meshcat = session.recorder.meshcat
    try:
        while meshcat.GetButtonClicks(FINISH) == 0:
            session.advance(POLL)
    except KeyboardInterrupt:
        say("interrupted: keeping what was recorded")
    if session.status()[0]:
        say(f"demo {session.status()[1] + 1} was still being recorded: kept up to t={session.time:.2f} s")
    recording = session.recording()
    recording.write(out)
    n = len(recording.positions)
    say(f"wrote {n} demonstration{'s' * (n != 1)} ({', '.join(recording.columns)} in {recording.units}; "
        f"{sum(len(t) for t in recording.times)} samples at {session.recorder.rate:g} Hz) to {recording.path}")
    return recording


def record_interactive(scenario, out, meshcat=None, rate: float = RECORD_RATE, realtime_rate: float = 1.0,
                       say=print) -> Recording:
    """Teleoperate the TCP in Meshcat and record (module docstring): the out path and the
    scenario are checked first, then the session runs until "Finish" (Enter) or Ctrl-C."""
    from pydrake.geometry import Meshcat
    path = check_out_path(out)
    scenario = check_recordable(scenario, rate)
    meshcat = meshcat if meshcat is not None else Meshcat()
    recorder = build_recorder(scenario, meshcat, rate=rate)
    session = RecordingSession(recorder, realtime_rate, say)
    axes = "x and y (keys J/L, K/I)" if recorder.planar else "the pose (x J/L, y K/I, z U/O; roll Q/E, pitch S/W, " \
                                                             "yaw A/D)"
    say(f"Meshcat: {meshcat.web_url()}")
    say(f"move the TCP with the sliders: {axes}; '{START_STOP}' ({START_STOP_KEY}) starts a demo and ends it; "
        f"'{FINISH}' ({FINISH_KEY}) writes {path} and exits; Ctrl-C keeps what was recorded")
    return run_interactive(session, path, say)
