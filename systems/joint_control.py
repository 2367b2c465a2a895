"""Joint-space velocity control of the Panda arm by inverse dynamics, with gravity compensation.

The law, for the 7 arm joints (a joint impedance with zero stiffness that tracks a
joint-space skill's velocity field q̇_des = f(q)):

    τ = M(q) K_v (q̇_des − q̇) + C(q, q̇) q̇ − τ_g(q)

* ``M(q)`` is the plant's mass matrix (``CalcMassMatrix``; it includes the drives'
  reflected rotor inertia), ``C(q, q̇) q̇`` the bias term (``CalcBiasTerm``) and τ_g the
  generalized gravity forces (``CalcGravityGeneralizedForces``), so the arm's closed loop
  is q̈ = K_v (q̇_des − q̇): each joint's velocity error decays with time constant 1/K_v.
* The two fingers are held at their nominal opening by a joint PD plus gravity
  compensation (as in ``CartesianImpedanceController``), which replaces their rows of the law.

Where the law needs more than an actuator's effort limit, the arm's accelerations are scaled
down together, τ = α M K_v (q̇_des − q̇) + C q̇ − τ_g with the largest α ≤ 1 within the
limits (``TorqueCommandSystem._within_effort``): the loop is q̈ = α K_v (q̇_des − q̇), so no
joint is driven past its desired velocity by another joint's clipped torque (clipping one
actuator alone breaks M's decoupling: a step to 80 % of the velocity limits overshot them
by 2.9 % that way, ``tests/test_joint_space.py``). This is never silent: the ``saturated``
output is 1.0 on every evaluation where α < 1 or some actuator was clipped. NaN or inf on
any input, or a desired velocity beyond twice the joints' velocity limits, raises
``RuntimeError`` naming the port, or with ``on_fault="stop"`` sends the safe stop and sets
``fault`` (``ncds_drake.systems.fault``); above the limits but within twice them, q̇_des is
scaled down uniformly to them and ``limited`` says so; bad gains or construction
arguments raise ``NCDSError``.
"""

from dataclasses import dataclass

import numpy as np

from ncds_drake.errors import NCDSError
from ncds_drake.systems.stations.panda import ARM_JOINTS, FINGER_JOINTS
from ncds_drake.systems.torque_command import JOINT_SPEED_SHARE, TorqueCommandSystem, index_of


@dataclass(frozen=True)
class JointVelocityGains:
    """Gains of :class:`JointVelocityController`.

    ``velocity_gain`` is K_v [1/s], one value for all 7 joints or one per joint.
    """

    velocity_gain: float | tuple[float, ...] = 40.0
    finger_stiffness: float = 100.0  # N/m
    finger_damping: float = 5.0      # N·s/m

    def __post_init__(self):
        k = np.asarray(self.velocity_gain, dtype=float).reshape(-1)
        if k.size == 1:
            k = np.repeat(k, len(ARM_JOINTS))
        if k.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise NCDSError(f"JointVelocityGains.velocity_gain must be one or {len(ARM_JOINTS)} finite "
                             f"values > 0 [1/s], got {self.velocity_gain!r}")
        object.__setattr__(self, "velocity_gain", tuple(float(v) for v in k))
        for name in ("finger_stiffness", "finger_damping"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise NCDSError(f"JointVelocityGains.{name} must be finite and >= 0, got {value!r}")

    @property
    def K_v(self) -> np.ndarray:
        """The diagonal of K_v (7,)."""
        return np.asarray(self.velocity_gain)


class JointVelocityController(TorqueCommandSystem):
    """Inverse-dynamics joint velocity tracking for the Panda (see the module docstring).

    .. pydrake_system::

        name: JointVelocityController
        input_ports:
        - plant_state
        - desired_velocity
        output_ports:
        - torque
        - saturated
        - fault
        - limited

    ``plant_state`` is the plant's [q; v]; ``desired_velocity`` (7) the arm's q̇_des in
    rad/s (the skill's output). ``torque`` goes to ``plant.get_actuation_input_port()``
    (``plant.num_actuated_dofs()``: arm and fingers), clipped to the effort limits;
    ``saturated`` is [1.0] if any actuator was clipped, else [0.0]; ``limited`` is [1.0] when
    q̇_des was above ``JOINT_SPEED_SHARE`` of the joints' velocity limits and was scaled down
    uniformly to it (the path kept); ``fault`` is [1.0] when an input was bad (NaN or inf, a q̇_des beyond twice
    those limits) and ``on_fault="stop"`` sent the safe stop (``ncds_drake.systems.fault``). The
    outputs depend on the inputs only (no algebraic loop with a discrete plant). ``plant``
    must be finalized; the controller keeps its own plant context.
    """

    def __init__(self, plant, gains: JointVelocityGains = JointVelocityGains(), q_fingers=None, on_fault: str = "raise"):
        super().__init__()
        if not plant.is_finalized():
            raise NCDSError("JointVelocityController needs a finalized plant")
        if not isinstance(gains, JointVelocityGains):
            raise NCDSError(f"gains must be a JointVelocityGains, got {type(gains).__name__}")
        missing = [name for name in ARM_JOINTS if not plant.HasJointNamed(name)]
        if missing:
            raise NCDSError(f"the plant has no Panda arm joints {missing}")
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._gains = gains
        arm = [plant.GetJointByName(name) for name in ARM_JOINTS]
        fingers = [plant.GetJointByName(name) for name in FINGER_JOINTS if plant.HasJointNamed(name)]
        self._arm_v = index_of([joint.velocity_start() for joint in arm])
        self._finger_q = index_of([joint.position_start() for joint in fingers])
        self._finger_v = index_of([joint.velocity_start() for joint in fingers])
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()
        q_fingers = np.zeros(len(fingers)) if q_fingers is None else np.asarray(q_fingers, dtype=float).ravel()
        if q_fingers.shape != (len(fingers),) or not np.all(np.isfinite(q_fingers)):
            raise NCDSError(f"q_fingers must hold {len(fingers)} finite values [m], got {q_fingers}")
        self._q_fingers = q_fingers
        self._K_v = gains.K_v
        nx = plant.num_positions() + plant.num_velocities()
        self._state_port = self.DeclareVectorInputPort("plant_state", nx)
        self._velocity_port = self.DeclareVectorInputPort("desired_velocity", len(ARM_JOINTS))
        self._declare_command(plant, self._state_port, self._velocity_port, [], "inverse-dynamics command", on_fault,
                              plant.GetVelocityUpperLimits()[self._arm_v], JOINT_SPEED_SHARE)

    @property
    def gains(self) -> JointVelocityGains:
        return self._gains

    def _tau(self, context, x: np.ndarray, v_des: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        plant, ctx, gains = self._plant, self._plant_context, self._gains
        plant.SetPositionsAndVelocities(ctx, x)
        q, v = x[:self._nq], x[self._nq:]

        vdot_des = np.zeros(self._nv)
        vdot_des[self._arm_v] = self._K_v * (v_des - v[self._arm_v])
        tau_g = -plant.CalcGravityGeneralizedForces(ctx)
        h = plant.CalcBiasTerm(ctx) + tau_g
        tau = np.dot(plant.CalcMassMatrix(ctx), vdot_des) + h
        tau[self._arm_v], at_effort = self._within_effort(tau[self._arm_v] - h[self._arm_v], h[self._arm_v])
        tau[self._finger_v] = self.finger_torque(q, v, tau_g, self._finger_q, self._finger_v, self._q_fingers,
                                                 gains.finger_stiffness, gains.finger_damping)
        return tau, False, at_effort
