"""Cartesian impedance control of the Panda's tool centre point, with gravity compensation.

The law, with E the controlled frame (``panda_tcp`` by default) and everything in W:

    τ = J_WEᵀ (K e + D (V_WE_des − V_WE)) + τ_g(q) + (I − J_WEᵀ J̄ᵀ) τ₀

* ``J_WE`` (6 × 7, arm columns) maps q̇ to the spatial velocity V_WE = [ω; v] of E in W,
  expressed in W (Drake's order: rotation first).
* ``e = [log(R_des R_WEᵀ); p_des − p_WE]``: the rotation error as a rotation vector in W,
  then the position error.
* ``K = diag(rotational, translational stiffness)``. An axis with stiffness 0 has no
  spring, so on that axis the controller tracks ``desired_velocity`` alone: a learned
  velocity field can drive the in-plane motion while height and orientation are held.
* ``D`` is critical damping (scaled by ``damping_ratio``) with respect to the task-space
  inertia Λ = (J M⁻¹ Jᵀ)⁻¹, computed exactly rather than from the diagonal approximation:
  with K_d the design stiffness, K̃ = Λ^{-1/2} K_d Λ^{-1/2} and D = 2ζ Λ^{1/2} K̃^{1/2} Λ^{1/2}
  (matrix square roots via ``eigh``). In the coordinates y = Λ^{1/2} x every mode of the
  linearised, frozen-Λ closed loop is then damped by ζ, and D is symmetric positive
  definite. K_d equals K except on zero-stiffness axes, where the ``damping_reference``
  stiffnesses are used instead, so velocity tracking there has the time constant of a
  critically damped spring of that stiffness.
* ``J̄ = M⁻¹ Jᵀ Λ`` is the dynamically consistent pseudo-inverse, so the posture torque
  ``τ₀ = K_n (q_nominal − q) − D_n q̇`` does not disturb the task-space motion.
* ``τ_g = −CalcGravityGeneralizedForces``. The fingers are held at their nominal opening by
  a joint PD plus gravity compensation.

Torques are clipped to the actuators' effort limits. Clipping is never silent: the
``saturated`` output is 1.0 on every evaluation where some actuator was clipped (log it
with a VectorLogSink to count saturated steps). NaN or inf on any input raises
``RuntimeError`` naming the port.

The mass matrix used for Λ and J̄ is the arm block of the plant's (it includes the
reflected rotor inertia of the drives and treats the PD-held fingers as locked).
"""

from dataclasses import dataclass, fields

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable

from ncds_drake.systems.stations.panda import ARM_JOINTS, FINGER_JOINTS, HOME_Q, TCP_FRAME
from ncds_drake.systems.torque_command import TorqueCommandSystem


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains of :class:`CartesianImpedanceController`; per-axis values are along W's axes."""

    translational_stiffness: tuple[float, float, float] = (300.0, 300.0, 300.0)  # N/m
    rotational_stiffness: tuple[float, float, float] = (20.0, 20.0, 20.0)  # N·m/rad
    damping_ratio: float = 1.0  # 1 = critical, w.r.t. the task-space inertia Λ
    # Stiffness the damping is designed for on axes whose stiffness is 0 (velocity
    # tracking only there): N/m and N·m/rad.
    damping_reference_translational: float = 300.0
    damping_reference_rotational: float = 20.0
    null_stiffness: float = 10.0  # N·m/rad, posture in the task's null space
    null_damping: float = 3.0  # N·m·s/rad
    finger_stiffness: float = 100.0  # N/m
    finger_damping: float = 5.0  # N·s/m

    def __post_init__(self):
        for name in ("translational_stiffness", "rotational_stiffness"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,):
                raise ValueError(f"ImpedanceGains.{name} must have 3 entries (x, y, z), got {value.shape}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        for field in fields(self):
            value = np.asarray(getattr(self, field.name), dtype=float)
            if not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ValueError(f"ImpedanceGains.{field.name} must be finite and >= 0, got {getattr(self, field.name)}")
        if self.damping_reference_translational <= 0 or self.damping_reference_rotational <= 0:
            raise ValueError("ImpedanceGains.damping_reference_* must be > 0")

    @property
    def task_stiffness(self) -> np.ndarray:
        """The 6 diagonal entries of K, ordered like a spatial vector: [rotational; translational]."""
        return np.concatenate([self.rotational_stiffness, self.translational_stiffness])

    @property
    def damping_design_stiffness(self) -> np.ndarray:
        """K_d: K with zero entries replaced by the damping reference stiffness."""
        reference = np.repeat([self.damping_reference_rotational, self.damping_reference_translational], 3)
        stiffness = self.task_stiffness
        return np.where(stiffness > 0, stiffness, reference)


def _symmetric_sqrt(A: np.ndarray) -> np.ndarray:
    eigenvalues, Q = np.linalg.eigh(0.5 * (A + A.T))
    return (Q * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ Q.T


class CartesianImpedanceController(TorqueCommandSystem):
    """Cartesian impedance controller for the Panda arm (see the module docstring).

    Input ports:
      * ``plant_state``: the plant's [q; v] (nq + nv).
      * ``desired_pose``: abstract ``RigidTransform`` X_WE_des.
      * ``desired_velocity``: 6-vector V_WE_des = [ω; v] in W.

    Output ports:
      * ``torque``: actuation for ``plant.get_actuation_input_port()``
        (``plant.num_actuated_dofs()``), clipped to the effort limits.
      * ``saturated``: [1.0] if any actuator was clipped on this evaluation, else [0.0].

    Both outputs depend on the input ports only, so the controller adds no algebraic loop.
    ``plant`` must be finalized; the controller keeps its own plant context.
    """

    def __init__(self, plant, frame_name: str = TCP_FRAME, gains: ImpedanceGains = ImpedanceGains(),
                 q_nominal=HOME_Q):
        super().__init__()
        if not plant.is_finalized():
            raise ValueError("CartesianImpedanceController needs a finalized plant")
        if not isinstance(gains, ImpedanceGains):
            raise TypeError(f"gains must be an ImpedanceGains, got {type(gains).__name__}")
        if not plant.HasFrameNamed(frame_name):
            raise ValueError(f"the plant has no frame named {frame_name!r}")
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = plant.GetFrameByName(frame_name)
        self._gains = gains
        instance = self._frame_E.model_instance()

        arm = [plant.GetJointByName(name, instance) for name in ARM_JOINTS]
        self._arm_q = np.array([joint.position_start() for joint in arm])
        self._arm_v = np.array([joint.velocity_start() for joint in arm])
        fingers = [plant.GetJointByName(name, instance) for name in FINGER_JOINTS
                   if plant.HasJointNamed(name, instance)]
        self._finger_q = np.array([joint.position_start() for joint in fingers], dtype=int)
        self._finger_v = np.array([joint.velocity_start() for joint in fingers], dtype=int)

        q_nominal = np.asarray(q_nominal, dtype=float).ravel()
        if q_nominal.size not in (len(arm), len(arm) + len(fingers)) or not np.all(np.isfinite(q_nominal)):
            raise ValueError(f"q_nominal must hold {len(arm)} arm (optionally + {len(fingers)} finger) "
                             f"finite values, got {q_nominal.size}")
        self._q_nominal_arm = q_nominal[:len(arm)].copy()
        self._q_nominal_fingers = (q_nominal[len(arm):].copy() if q_nominal.size > len(arm)
                                   else np.zeros(len(fingers)))

        self._K = np.diag(gains.task_stiffness)
        self._K_damping = np.diag(gains.damping_design_stiffness)
        nx = plant.num_positions() + plant.num_velocities()
        self._state_port = self.DeclareVectorInputPort("plant_state", nx)
        self._pose_port = self.DeclareAbstractInputPort("desired_pose", AbstractValue.Make(RigidTransform()))
        self._velocity_port = self.DeclareVectorInputPort("desired_velocity", 6)
        self._declare_command(plant, [self._state_port, self._pose_port, self._velocity_port], "impedance command")

    @property
    def gains(self) -> ImpedanceGains:
        return self._gains

    def _tau(self, context) -> np.ndarray:
        plant, ctx, gains = self._plant, self._plant_context, self._gains
        x = self._finite_input(self._state_port, self._state_port.Eval(context))
        X_WE_des = self._pose_port.Eval(context)
        self._finite_input(self._pose_port, X_WE_des.GetAsMatrix4())
        V_WE_des = self._finite_input(self._velocity_port, self._velocity_port.Eval(context))

        plant.SetPositionsAndVelocities(ctx, x)
        q, v = x[:plant.num_positions()], x[plant.num_positions():]
        world = plant.world_frame()
        X_WE = plant.CalcRelativeTransform(ctx, world, self._frame_E)
        J_WE = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kV, self._frame_E, np.zeros(3), world, world)[:, self._arm_v]
        M = plant.CalcMassMatrix(ctx)[np.ix_(self._arm_v, self._arm_v)]
        tau_g = -plant.CalcGravityGeneralizedForces(ctx)

        R_err = X_WE_des.rotation().multiply(X_WE.rotation().inverse())
        angle_axis = R_err.ToAngleAxis()
        e = np.concatenate([angle_axis.angle() * angle_axis.axis(),
                            X_WE_des.translation() - X_WE.translation()])
        v_arm = v[self._arm_v]
        V_WE = J_WE @ v_arm

        # Λ⁻¹ = J M⁻¹ Jᵀ; its eigen-decomposition gives Λ, Λ^{1/2} and Λ^{-1/2} at once. The
        # floor keeps Λ bounded near singularities (the effort limits then cap the torque).
        Minv_JT = np.linalg.solve(M, J_WE.T)
        eigenvalues, Q = np.linalg.eigh(0.5 * (J_WE @ Minv_JT + (J_WE @ Minv_JT).T))
        eigenvalues = np.maximum(eigenvalues, 1e-9 * max(eigenvalues.max(), 1e-12))
        Lambda = (Q / eigenvalues) @ Q.T
        Lambda_half = (Q / np.sqrt(eigenvalues)) @ Q.T
        Lambda_inv_half = (Q * np.sqrt(eigenvalues)) @ Q.T
        K_tilde_half = _symmetric_sqrt(Lambda_inv_half @ self._K_damping @ Lambda_inv_half)
        D = 2.0 * gains.damping_ratio * Lambda_half @ K_tilde_half @ Lambda_half

        F = self._K @ e + D @ (V_WE_des - V_WE)
        J_bar = Minv_JT @ Lambda
        tau0 = gains.null_stiffness * (self._q_nominal_arm - q[self._arm_q]) - gains.null_damping * v_arm
        N_T = np.eye(len(self._arm_v)) - J_WE.T @ J_bar.T

        tau = np.zeros(plant.num_velocities())
        tau[self._arm_v] = J_WE.T @ F + N_T @ tau0 + tau_g[self._arm_v]
        tau[self._finger_v] = self.finger_torque(q, v, tau_g, self._finger_q, self._finger_v, self._q_nominal_fingers,
                                                 gains.finger_stiffness, gains.finger_damping)
        return tau
