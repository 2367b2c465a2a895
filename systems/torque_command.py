"""What the Panda's torque controllers share: the finger PD, effort-limit clipping that is
never silent (a ``saturated`` output), and the safe stop on a bad input (``fault``)."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from ncds_drake.systems.fault import FAULT_FACTOR, STOP_RATE, checked_mode, fault_error, not_finite, port_problem


def index_of(indices) -> slice | np.ndarray:
    """Contiguous indices as a slice (indexing gives a view, no copy), others as they are."""
    indices = np.asarray(indices, dtype=int)
    if len(indices) and np.array_equal(indices, np.arange(indices[0], indices[0] + len(indices))):
        return slice(int(indices[0]), int(indices[0]) + len(indices))
    return indices


def selected_rows(B: np.ndarray) -> np.ndarray | None:
    """The rows i_k of a 0/1 selection matrix (column k is e_{i_k}), so Bᵀτ = τ[i]; None if
    B is not one."""
    rows = np.argmax(B, axis=0)
    selection = np.zeros_like(B)
    selection[rows, np.arange(B.shape[1])] = 1.0
    return rows if np.array_equal(B, selection) else None

#: A desired joint velocity above this share of a joint's velocity limit is scaled down to it:
#: the rest is headroom for tracking, noise and pushes (Franka stops beyond the limit itself).
JOINT_SPEED_SHARE = 0.8


class TorqueCommandSystem(LeafSystem):
    """Base of the controllers: a subclass computes (τ (all generalized forces), whether it
    scaled the desired velocity down further, whether it scaled its law down to the effort
    limits) in ``_tau(context, x, v_des)`` from the plant state x and the desired velocity
    (already within ``velocity_limit``) and calls ``_declare_command`` once its input ports
    exist. The clipped actuation goes to ``torque``; ``saturated`` is 1.0 whenever some
    actuator was clipped or the law was scaled down to its effort limit; ``limited`` is 1.0
    whenever the desired velocity was above the arm's limits (for joint velocities
    ``JOINT_SPEED_SHARE`` of them) and was scaled down uniformly to them; ``fault`` is 1.0
    when an input was bad (NaN, inf, a desired velocity beyond ``FAULT_FACTOR`` × the limits)
    and ``on_fault="stop"`` sent the safe stop instead (``ncds_drake.systems.fault``: the
    arm braked to rest, q̈ = −α K_stop q̇ by inverse dynamics within the effort limits, zero
    torque when the plant state is bad; with ``"raise"`` a bad input raises ``RuntimeError``).

    The subclass sets ``_plant``, ``_plant_context``, ``_nq``, ``_nv``, ``_arm_v``,
    ``_finger_v`` and ``_gains`` (with ``finger_damping``) before ``_declare_command``.
    """

    def _declare_command(self, plant, state_port, velocity_port, ports: list, description: str, on_fault: str,
                         velocity_limit: np.ndarray, share: float = 1.0) -> None:
        """``velocity_limit``: the desired velocity's limits; above ``share`` of them it is scaled
        down to that share, beyond ``FAULT_FACTOR`` × them it is a fault."""
        self.on_fault = checked_mode(on_fault)
        self._B = plant.MakeActuationMatrix()  # nv × nu selection matrix
        rows = selected_rows(self._B)
        self._actuated = index_of(rows) if rows is not None else None
        self._effort_limit = np.array([plant.get_joint_actuator(index).effort_limit()
                                       for index in plant.GetJointActuatorIndices()])
        self._lower_limit = -self._effort_limit
        self._arm_effort = (self._B @ self._effort_limit)[self._arm_v]   # per arm joint
        self._state_port_checked, self._velocity_port_checked = state_port, velocity_port
        self.velocity_limit = np.asarray(velocity_limit, dtype=float)
        self._scaled_limit = share * self.velocity_limit
        ports = [state_port, velocity_port, *ports]
        self._checked_ports = [(port, FAULT_FACTOR * self.velocity_limit if port is velocity_port else None)
                               for port in ports]
        nu = plant.num_actuated_dofs()
        inputs = {self.input_port_ticket(port.get_index()) for port in ports}
        self._command = self.DeclareCacheEntry(
            f"{description} (clipped torque, saturated, limited and fault flags)",
            ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(nu), False, False, False)),
                          calc=self._CalcCommand),
            prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("torque", nu, self._CalcTorque, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("saturated", 1, self._CalcSaturated, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("fault", 1, self._CalcFault, prerequisites_of_calc=inputs)
        self.DeclareVectorOutputPort("limited", 1, self._CalcLimited, prerequisites_of_calc=inputs)

    @staticmethod
    def finger_torque(q, v, tau_g, finger_q, finger_v, q_nominal, stiffness: float, damping: float):
        """PD holding the fingers at their nominal opening, plus their gravity compensation."""
        return stiffness * (q_nominal - q[finger_q]) - damping * v[finger_v] + tau_g[finger_v]

    def _input_problem(self, context) -> str | None:
        for port, bound in self._checked_ports:
            value = port.Eval(context)
            if isinstance(value, RigidTransform):
                value = value.GetAsMatrix4()
            problem = port_problem(port, value, bound)
            if problem is not None:
                return problem
        return None

    def _within_effort(self, tau_a: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, bool]:
        """The arm's inverse-dynamics torque α τ_a + h (τ_a = M q̈_des, h = C q̇ − τ_g) with the
        largest α ∈ [0, 1] that keeps every arm actuator within its effort limit: the closed
        loop is q̈ = α q̈_des, every joint's acceleration scaled by the same share, so a joint
        another joint's clipped torque would drive past its desired velocity is not (clipping
        one actuator breaks M's decoupling). With h itself beyond a limit, α = 0 and the
        clipping after this says so. Returns (torque, α < 1)."""
        room = np.where(tau_a > 0, self._arm_effort - h, -self._arm_effort - h)
        if np.any(room * np.sign(tau_a) < 0):
            alpha = 0.0
        else:
            moving = tau_a != 0
            alpha = min(1.0, float((room[moving] / tau_a[moving]).min())) if moving.any() else 1.0
        return alpha * tau_a + h, alpha < 1.0

    def _stop_tau(self, x: np.ndarray) -> np.ndarray:
        """The safe stop: the arm braked to rest by inverse dynamics, q̈ = −α K_stop q̇ within the
        effort limits (``STOP_RATE``; pure damping in the closed loop, no target), the fingers
        damped, gravity compensated; zero torque for a bad state."""
        tau = np.zeros(self._nv)
        if not_finite(x):
            return tau
        plant, ctx = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(ctx, x)
        tau_g = -plant.CalcGravityGeneralizedForces(ctx)
        v = x[self._nq:]
        vdot = np.zeros(self._nv)
        vdot[self._arm_v] = -STOP_RATE * v[self._arm_v]
        h = plant.CalcBiasTerm(ctx) + tau_g
        tau[self._arm_v], _ = self._within_effort(np.dot(plant.CalcMassMatrix(ctx), vdot)[self._arm_v], h[self._arm_v])
        tau[self._finger_v] = tau_g[self._finger_v] - self._gains.finger_damping * v[self._finger_v]
        return tau

    def _checked_tau(self, context, x: np.ndarray) -> tuple[np.ndarray, bool, bool] | None:
        """(τ, limited, at the effort limit) from a law that checks the inputs and applies
        ``velocity_limit`` itself (one native call), or None: then they are checked here first
        and ``_tau`` computes τ. None here; the Cartesian controller's native law overrides it."""
        return None

    def _CalcCommand(self, context, value):
        x = self._state_port_checked.Eval(context)
        problem, checked = None, self._checked_tau(context, x)
        if checked is None:
            problem = self._input_problem(context)
            if problem is not None and self.on_fault == "raise":
                raise fault_error(self, context, problem)
        limited = at_effort = False
        if checked is not None:
            tau, limited, at_effort = checked
        elif problem is None:
            v_des = self._velocity_port_checked.Eval(context)
            ratio = float((np.abs(v_des) / self._scaled_limit).max())
            limited = ratio > 1.0
            tau, scaled, at_effort = self._tau(context, x, v_des / ratio if limited else v_des)
            limited = limited or scaled
        else:
            tau = self._stop_tau(x)
        u = tau[self._actuated] if self._actuated is not None else self._B.T @ tau
        u_clipped = u.clip(self._lower_limit, self._effort_limit)
        value.set_value((u_clipped, at_effort or bool((u_clipped != u).any()), limited, problem is not None))

    def _CalcTorque(self, context, output: BasicVector):
        output.SetFromVector(self._command.Eval(context)[0])

    def _CalcSaturated(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._command.Eval(context)[1] else 0.0)

    def _CalcLimited(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._command.Eval(context)[2] else 0.0)

    def _CalcFault(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._command.Eval(context)[3] else 0.0)
