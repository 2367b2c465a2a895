"""Teleoperating the TCP to record demonstrations: from a target pose to the impedance
controller's command, and the recording's state machine.

The target pose comes from Drake's ``MeshcatPoseSliders`` (interactive) or from
``ScriptedPose`` (a function of time, for headless runs and tests); either way
``TeleopTarget`` turns it into the controller's ``desired_pose`` and ``desired_velocity``.
A start/stop count — a Meshcat button's clicks (``ButtonClicks``) or a schedule's
(``ScheduledClicks``) — drives ``DemoRecorder``, whose ``sample`` output, logged at its
rate, is cut into demonstrations by ``DemoRecorder.split``.

Coordinates are a space's: ``PlanarFrame`` (table metres, height and hand orientation
held) or ``pose.PoseMap`` (the 6-D pose state x = [p_WE − c_W; Log(R_WE R_homeᵀ)]).
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.systems.table_map import TableMap


@dataclass(frozen=True)
class PlanarFrame:
    """A planar space's TCP poses, with ``PoseMap``'s methods: x = the TCP's table-plane
    coordinates (``TableMap.to_skill``); height and hand orientation ``R_WE`` are held."""

    table_map: TableMap
    R_WE: RotationMatrix

    def to_state(self, X_WE: RigidTransform) -> np.ndarray:
        return self.table_map.to_skill(X_WE.translation())

    def to_transform(self, x) -> RigidTransform:
        return RigidTransform(self.R_WE, self.table_map.to_world(np.asarray(x, dtype=np.float64)))

    def spatial_velocity(self, x, x_dot) -> np.ndarray:
        """V_WE = [0; v_W]: in the table plane, the hand not turning."""
        return np.concatenate([np.zeros(3), self.table_map.velocity_to_world(x_dot)])


def frame_dim(frame) -> int:
    """The state dimension of a space's frame: 2 (planar) or 6 (pose)."""
    return 2 if isinstance(frame, PlanarFrame) else 6


class ScriptedPose(LeafSystem):
    """A scripted target: ``target(t)`` in the space's coordinates (``frame``) as the pose
    ``MeshcatPoseSliders`` would give, so a script drives the same diagram as a user.

    .. pydrake_system::

        name: ScriptedPose
        output_ports:
        - pose
    """

    def __init__(self, target, frame):
        super().__init__()
        self._target, self._frame, self._dim = target, frame, frame_dim(frame)
        self.check(0.0)
        self.DeclareAbstractOutputPort("pose", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
                                       prerequisites_of_calc={self.time_ticket()})

    def check(self, t: float) -> np.ndarray:
        """target(t) as D finite numbers, or an NCDSError saying what came back."""
        x = np.asarray(self._target(t), dtype=np.float64)
        if x.shape != (self._dim,) or not np.all(np.isfinite(x)):
            raise NCDSError(f"the scripted target must return {self._dim} finite numbers (the space's coordinates); "
                            f"target({t:g}) returned {np.array2string(x, precision=4)}")
        return x

    def _calc_pose(self, context, output):
        output.set_value(self._frame.to_transform(self.check(context.get_time())))


class TeleopTarget(LeafSystem):
    """The TCP target for the impedance controller, from a target pose.

    .. pydrake_system::

        name: TeleopTarget
        input_ports:
        - pose
        output_ports:
        - desired_pose
        - desired_velocity

    Every 1/``rate`` s the target x_k moves to the ``pose`` (X_WE, abstract) in the frame's
    coordinates, by at most ``max_speed`` (m/s) in position and ``max_turn`` (rad/s) in
    rotation — a click far along a slider becomes a motion, not a jump — and its velocity
    is the backward difference ẋ_k = (x_k − x_{k−1}) · rate. ``desired_pose`` is
    x_k + ẋ_k (t − t_k) (a first-order hold: it does not lag a target moving at constant
    speed) and ``desired_velocity`` its spatial velocity V_WE = [ω; v] in W, the
    impedance law's feed-forward. The outputs depend on the state only, so the source and
    the controller form no algebraic loop.
    """

    def __init__(self, frame, rate: float, max_speed: float = 0.5, max_turn: float = 1.5):
        super().__init__()
        self.frame, self.rate, D = frame, float(rate), frame_dim(frame)
        self._D = D
        # the coordinates' groups, each with its largest step per period
        self._groups = [(slice(0, D), max_speed / rate)] if D == 2 else \
            [(slice(0, 3), max_speed / rate), (slice(3, 6), max_turn / rate)]
        self._pose = self.DeclareAbstractInputPort("pose", AbstractValue.Make(RigidTransform()))
        self._state = self.DeclareDiscreteState(2 * D + 1)          # [x_k, ẋ_k, t_k]
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._sample)
        deps = {self.xd_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort("desired_pose", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("desired_velocity", 6, self._calc_velocity, prerequisites_of_calc=deps)

    def _read(self, context) -> np.ndarray:
        x = self.frame.to_state(self._pose.Eval(context))
        if not np.all(np.isfinite(x)):
            raise NCDSError(f"TeleopTarget: the target pose holds NaN or inf at t={context.get_time():g}")
        return x

    def _start(self, context, state):
        state.set_value(self._state, np.concatenate([self._read(context), np.zeros(self._D), [context.get_time()]]))

    def _sample(self, context, state):
        old = context.get_discrete_state(self._state).get_value()[:self._D]
        step = self._read(context) - old
        for group, largest in self._groups:
            length = np.linalg.norm(step[group])
            if length > largest:
                step[group] *= largest / length
        state.set_value(self._state, np.concatenate([old + step, step * self.rate, [context.get_time()]]))

    def _held(self, context) -> tuple[np.ndarray, np.ndarray]:
        s = context.get_discrete_state(self._state).get_value()
        x, x_dot = s[:self._D], s[self._D:2 * self._D]
        return x + x_dot * (context.get_time() - s[-1]), x_dot

    def _calc_pose(self, context, output):
        output.set_value(self.frame.to_transform(self._held(context)[0]))

    def _calc_velocity(self, context, output: BasicVector):
        output.SetFromVector(self.frame.spatial_velocity(*self._held(context)))


class ButtonClicks(LeafSystem):
    """A Meshcat button (clicked in the browser or by its key) as a port: ``clicks`` (1) is
    the number of clicks since the button was added.

    .. pydrake_system::

        name: ButtonClicks
        output_ports:
        - clicks
    """

    def __init__(self, meshcat, name: str, keycode: str = ""):
        super().__init__()
        self._meshcat, self.name = meshcat, name
        meshcat.AddButton(name, keycode)
        # the browser changes the count, so it is read again at every time
        self.DeclareVectorOutputPort("clicks", 1, self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self._meshcat.GetButtonClicks(self.name)))


class ScheduledClicks(LeafSystem):
    """A schedule of demonstrations [(start, stop), …] (s) as clicks: ``clicks`` counts the
    starts and stops at or before t.

    .. pydrake_system::

        name: ScheduledClicks
        output_ports:
        - clicks
    """

    def __init__(self, schedule):
        super().__init__()
        self.toggles = check_schedule(schedule)
        self.DeclareVectorOutputPort("clicks", 1, self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output: BasicVector):
        output.SetAtIndex(0, float(np.searchsorted(self.toggles, context.get_time(), side="right")))


def check_schedule(schedule) -> np.ndarray:
    """The start and stop times of [(start, stop), …] in order, or an NCDSError: each demo
    needs 0 ≤ start < stop, and one ends before (or when) the next starts."""
    try:
        pairs = np.asarray(schedule, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        raise NCDSError(f"a schedule is a list of (start, stop) times in seconds, got {schedule!r}") from None
    toggles = pairs.ravel()
    if not len(pairs):
        raise NCDSError("a schedule needs at least one demonstration (start, stop)")
    if not np.all(np.isfinite(toggles)) or np.any(toggles < 0) or np.any(pairs[:, 1] <= pairs[:, 0]) \
            or np.any(np.diff(toggles) < 0):
        raise NCDSError(f"a schedule's demos need finite times 0 <= start < stop, each ending before the next "
                        f"starts; got {pairs.tolist()}")
    return toggles


class DemoRecorder(LeafSystem):
    """The recording's state machine: each click starts a demonstration or ends the one
    being recorded, looked at every 1/``rate`` s.

    .. pydrake_system::

        name: DemoRecorder
        input_ports:
        - clicks
        - state
        output_ports:
        - sample

    ``clicks`` (1) is a click count (``ButtonClicks``, ``ScheduledClicks``), ``state`` (D)
    the measured skill state. The discrete state is [recording (0/1), demo index (−1
    before the first), clicks seen]; ``sample`` (2 + D) = [recording, demo, x]. Log it at
    the same rate (``LogVectorOutput``) and ``split`` the log into demonstrations.
    """

    def __init__(self, dim: int, rate: float):
        super().__init__()
        self.dim, self.rate = int(dim), float(rate)
        self._clicks = self.DeclareVectorInputPort("clicks", 1)
        self._x = self.DeclareVectorInputPort("state", self.dim)
        self._state = self.DeclareDiscreteState(np.array([0.0, -1.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareVectorOutputPort("sample", 2 + self.dim, self._calc_sample,
                                     prerequisites_of_calc={self.xd_ticket(), self._x.ticket()})

    def status(self, context) -> tuple[bool, int]:
        """(recording?, index of the current or last demo; −1 before the first)."""
        recording, demo, _seen = self.GetMyContextFromRoot(context).get_discrete_state(self._state).get_value()
        return bool(recording), int(demo)

    def _update(self, context, state):
        recording, demo, seen = context.get_discrete_state(self._state).get_value()
        clicks = self._clicks.Eval(context)[0]
        for _ in range(int(clicks - seen)):      # clicks in one period are taken in order
            recording = 1.0 - recording
            demo += recording
        state.set_value(self._state, np.array([recording, demo, max(clicks, seen)]))

    def _calc_sample(self, context, output: BasicVector):
        s = context.get_discrete_state(self._state).get_value()
        output.SetFromVector(np.concatenate([s[:2], self._x.Eval(context)]))

    @staticmethod
    def split(times: np.ndarray, samples: np.ndarray) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """The logged ``sample`` rows (N, 2 + D) at ``times`` (N,) as demonstrations
        [(demo index, start time, t (T,) from 0, x (T, D))] in the order they were
        recorded. A demo holds the samples after its start click up to its stop click."""
        times, samples = np.asarray(times), np.asarray(samples)
        on = samples[:, 0] > 0.5
        demos = []
        for k in np.unique(samples[on, 1]).astype(int):
            rows = on & (samples[:, 1] == k)
            demos.append((int(k), float(times[rows][0]), times[rows] - times[rows][0], samples[rows, 2:]))
        return demos
