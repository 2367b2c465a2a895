"""The safe stop: what a guarding system does with an input it cannot use.

An input is bad when it holds NaN or inf, or a value beyond the bound its port documents:
a controller's desired velocity beyond ``FAULT_FACTOR`` times the arm's limits, a motion the
arm cannot follow at all (a skill far off its data can ask for tens of m/s). A desired
velocity above the limits but within that bound is not a fault: the controller scales it
down uniformly to the limits (the path kept, the speed reduced) and says so on its
``limited`` output. The guarding systems — every skill system, ``ModulationSystem``,
``PhaseSwitch``, ``RiemannianModulationSystem`` and the two torque controllers — check
every input they read and act on ``on_fault``:

* ``"raise"`` (the default): ``RuntimeError`` naming the system, the time, the port and the
  value, which ends a simulation there.
* ``"stop"``: the system sends its safe value instead and its ``fault`` output reads 1.0.
  A skill, a modulation or a phase switch sends a zero velocity; a controller brakes the
  arm to rest: τ = α M(q)(−K_stop q̇) + C(q, q̇) q̇ − τ_g(q) with the largest α ≤ 1 within
  the effort limits (``STOP_RATE``), so the closed loop is pure joint damping,
  q̈ = −α K_stop q̇, each joint slowing monotonically, whatever the others do (the torques
  τ_g − D_stop q̇ that drake-franka-driver sends without a command, ``STOP_DAMPING``, let
  a fast arm coast and a weak joint be driven past its limit by the others; the LCM
  driver stand-in keeps them as the driver's own), or zero torque when the plant state
  itself is bad. The skill systems latch the fault in their discrete state until the
  Context is reset; the others compute their outputs from their inputs and flag every
  evaluation with a bad input, while the latched skill upstream keeps the command at zero.

The systems between the guards (``EndEffectorState``, ``PoseCommand``, ``TcpPose``, …) pass
values on: a bad value reaching them is stopped by the next guard, so no NaN and no torque
beyond the effort limits reaches the plant in either mode.
"""

import logging
import math

import numpy as np

from ncds_drake.errors import NCDSError

FAULT_MODES = ("raise", "stop")
FAULT_FACTOR = 2.0      # a desired velocity beyond this many times the arm's limits is a fault

#: Joint damping of the safe stop [N·m·s/rad], the arm's 7 joints: the damping
#: drake-franka-driver applies when it has no command.
STOP_DAMPING = np.array([37.5, 50.0, 37.5, 25.0, 5.0, 3.75, 2.5])

#: The controllers' safe stop brakes the arm at this rate [1/s], q̈ = −α K_stop q̇ (time
#: constant 50 ms at α = 1; α ≤ 1 keeps the torques within the effort limits).
STOP_RATE = 20.0

log = logging.getLogger(__name__)


def checked_mode(on_fault: str) -> str:
    if on_fault not in FAULT_MODES:
        raise NCDSError(f"on_fault must be one of {', '.join(FAULT_MODES)}, got {on_fault!r}")
    return on_fault


def not_finite(value) -> bool:
    # A finite sum is the cheap test (one reduction); only a sum that is not finite (a NaN,
    # an inf, or an overflow of large finite values) needs the entrywise check.
    value = np.asarray(value, dtype=float)
    return not math.isfinite(value.sum()) and not np.isfinite(value).all()


def port_problem(port, value, bound=None) -> str | None:
    """Why ``value`` (an array) on ``port`` cannot be used (NaN or inf, beyond ±``bound``), or None."""
    if bound is None:
        if math.isfinite(value.sum()) or np.isfinite(value).all():
            return None
    elif (np.abs(value) <= bound).all():        # one pass: NaN compares False
        return None
    if not_finite(value):
        return f"input port '{port.get_name()}' holds NaN or inf: {np.array2string(np.asarray(value), precision=4)}"
    return (f"input port '{port.get_name()}' is beyond its bound ±{np.array2string(np.asarray(bound), precision=4)}: "
            f"{np.array2string(np.asarray(value), precision=4)}")


def fault_error(system, context, problem: str) -> RuntimeError:
    return RuntimeError(f"{type(system).__name__} at t={context.get_time():.3f} s: {problem}")


def report_stop(system, context, problem: str) -> None:
    """One warning when a system latches its fault (a stateless one would repeat it)."""
    log.warning("%s stopped at t=%.3f s (on_fault=stop): %s", type(system).__name__, context.get_time(), problem)
