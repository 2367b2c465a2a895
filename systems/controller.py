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
  with K_d the design stiffness, K̃ = Λ^{-1/2} K_d Λ^{-1/2} and D = 2ζ Λ^{1/2} K̃^{1/2} Λ^{1/2}.
  In the coordinates y = Λ^{1/2} x every mode of the linearised, frozen-Λ closed loop is
  then damped by ζ, and D is symmetric positive definite. K_d equals K except on
  zero-stiffness axes, where the ``damping_reference`` stiffnesses are used instead, so
  velocity tracking there has the time constant of a critically damped spring of that
  stiffness. D/2ζ is the matrix geometric mean Λ # K_d, which is symmetric in its
  arguments; with S = K_d^{1/2} (diagonal) and B = S Λ⁻¹ S = Q diag(μ) Qᵀ, one
  eigendecomposition gives both Λ = SQ diag(μ⁻¹) (SQ)ᵀ and D = 2ζ SQ diag(μ^{-1/2}) (SQ)ᵀ.
* ``J̄ = M⁻¹ Jᵀ Λ`` is the dynamically consistent pseudo-inverse, so the posture torque
  ``τ₀ = K_n (q_nominal − q) − D_n q̇`` does not disturb the task-space motion.
* ``τ_g = −CalcGravityGeneralizedForces``. The fingers are held at their nominal opening by
  a joint PD plus gravity compensation.

Torques are clipped to the actuators' effort limits. Clipping is never silent: the
``saturated`` output is 1.0 on every evaluation where some actuator was clipped (log it
with a VectorLogSink to count saturated steps). A desired twist above Franka's Cartesian
speed limits is scaled down uniformly to them (``limited``), and so is one whose least-norm
joint velocity Jᵀ(JJᵀ)⁻¹V_des needs more than ``JOINT_SPEED_SHARE`` of a joint's velocity
limit (Franka stops on a joint velocity beyond its limit). NaN or inf on any input, or a
twist beyond twice those limits, raises ``RuntimeError`` naming the port, or with
``on_fault="stop"`` sends the safe stop and sets ``fault`` (``ncds_drake.systems.fault``).

Everything after Drake's kinematics (J, M, the gravity forces, X_WE) runs in the native
library of ``impedance_native`` (``impedance_law.cpp``) once it has matched ``numpy_tau``, the
same law in numpy, on ``PARITY_STATES`` states; ``native=False`` keeps numpy, and where no C++
compiler builds the library the numpy law runs and the log says so once. The library's call
also checks the inputs and holds the twist to ``CARTESIAN_SPEED_LIMIT`` (``_checked_tau``), so
a good step runs no Python checks; an input it refuses goes through the Python checks, which
name the port.

The mass matrix used for Λ and J̄ is the arm block of the plant's (it includes the
reflected rotor inertia of the drives and treats the PD-held fingers as locked). Near a
singularity the eigenvalues of Λ⁻¹ are floored at 1e-9 of the largest (Λ stays bounded;
the effort limits then cap the torque); there Λ and D come from Λ⁻¹'s own eigenvalues.
"""

import logging
from dataclasses import dataclass, fields

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.linalg import lapack

from ncds_drake.errors import NCDSError
from ncds_drake.systems import impedance_native
from ncds_drake.systems.fault import FAULT_FACTOR, not_finite
from ncds_drake.systems.stations.panda import ARM_JOINTS, FINGER_JOINTS, HOME_Q, TCP_FRAME
from ncds_drake.systems.torque_command import JOINT_SPEED_SHARE, TorqueCommandSystem, index_of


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


#: Franka's Cartesian speed limits per component of a desired twist [rad/s, m/s] (2.5 rad/s
#: rotation, 1.7 m/s translation): above them it is scaled down to them, beyond twice them a fault.
CARTESIAN_SPEED_LIMIT = np.repeat([2.5, 1.7], 3)
FLOOR = 1e-9   # eigenvalues of Λ⁻¹ below FLOOR · the largest are raised to it
JOINT_DAMPING = 1e-4   # δ of the damped least-norm joint velocity [m², rad²]
PARITY = 1e-9         # the native law's largest relative difference from the numpy law
PARITY_STATES = 16    # states the native law is checked on before a controller uses it

log = logging.getLogger(__name__)
_WARNED = False       # the numpy fallback is reported once per process


def _symmetric_sqrt(A: np.ndarray) -> np.ndarray:
    eigenvalues, Q = np.linalg.eigh(0.5 * (A + A.T))
    return (Q * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ Q.T


def floored_inertia_and_damping(Lambda_inv: np.ndarray, K_damping: np.ndarray, damping_ratio: float):
    """Λ and D from the eigenvalues of Λ⁻¹, floored at FLOOR · the largest (module docstring)."""
    eigenvalues, Q = np.linalg.eigh(0.5 * (Lambda_inv + Lambda_inv.T))
    eigenvalues = np.maximum(eigenvalues, FLOOR * max(eigenvalues.max(), 1e-12))
    Lambda = (Q / eigenvalues) @ Q.T
    Lambda_half = (Q / np.sqrt(eigenvalues)) @ Q.T
    Lambda_inv_half = (Q * np.sqrt(eigenvalues)) @ Q.T
    K_tilde_half = _symmetric_sqrt(Lambda_inv_half @ K_damping @ Lambda_inv_half)
    return Lambda, 2.0 * damping_ratio * Lambda_half @ K_tilde_half @ Lambda_half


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
      * ``limited``: [1.0] if the desired twist had a component above ``CARTESIAN_SPEED_LIMIT``,
        or needed more than ``JOINT_SPEED_SHARE`` of a joint's velocity limit, and was scaled
        down uniformly (direction kept).
      * ``fault``: [1.0] if an input was bad (NaN or inf; a desired twist component beyond
        twice ``CARTESIAN_SPEED_LIMIT``) and ``on_fault="stop"`` sent the safe stop
        (``ncds_drake.systems.fault``); with ``"raise"`` such an input raises ``RuntimeError``.

    The outputs depend on the input ports only, so the controller adds no algebraic loop.
    ``plant`` must be finalized; the controller keeps its own plant context.
    """

    def __init__(self, plant, frame_name: str = TCP_FRAME, gains: ImpedanceGains = ImpedanceGains(),
                 q_nominal=HOME_Q, on_fault: str = "raise", native: bool | None = None):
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
        self._arm_q = index_of([joint.position_start() for joint in arm])
        self._arm_v = index_of([joint.velocity_start() for joint in arm])
        arm_v = np.arange(plant.num_velocities())[self._arm_v]
        self._arm_vv = np.ix_(arm_v, arm_v) if isinstance(self._arm_v, np.ndarray) else (self._arm_v, self._arm_v)
        fingers = [plant.GetJointByName(name, instance) for name in FINGER_JOINTS
                   if plant.HasJointNamed(name, instance)]
        self._finger_q = index_of([joint.position_start() for joint in fingers])
        self._finger_v = index_of([joint.velocity_start() for joint in fingers])
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()
        self._joint_speed_limit = plant.GetVelocityUpperLimits()[self._arm_v]
        self._joint_speed_scale = 1.0 / self._joint_speed_limit

        q_nominal = np.asarray(q_nominal, dtype=float).ravel()
        if q_nominal.size not in (len(arm), len(arm) + len(fingers)) or not np.all(np.isfinite(q_nominal)):
            raise ValueError(f"q_nominal must hold {len(arm)} arm (optionally + {len(fingers)} finger) "
                             f"finite values, got {q_nominal.size}")
        self._q_nominal_arm = q_nominal[:len(arm)].copy()
        self._q_nominal_fingers = (q_nominal[len(arm):].copy() if q_nominal.size > len(arm)
                                   else np.zeros(len(fingers)))
        self._pd_gain, self._pd_offset, self._driven = self._joint_pd(gains)
        self._arm_x_v = index_of(self._nq + np.arange(self._nv)[self._arm_v])   # the arm's q̇ within x

        self._k = gains.task_stiffness                       # K's diagonal
        self._springs = (bool(np.any(self._k[:3] > 0)), bool(np.any(self._k[3:] > 0)))
        self._K_damping = np.diag(gains.damping_design_stiffness)
        S = np.sqrt(gains.damping_design_stiffness)          # S = K_d^{1/2}
        # Same-shape products (B = Λ⁻¹ ⊙ S Sᵀ, SQ = Q ⊙ S 1ᵀ) cost a third of broadcasting ones.
        self._SS, self._S_rows = np.outer(S, S), np.outer(S, np.ones(6))
        # Eigenvalues of B = S Λ⁻¹ S are those of Λ⁻¹ scaled by a factor in [min S², max S²]
        # (Ostrowski), so min μ / max S² ≥ FLOOR · max μ / min S² means the floor is not reached.
        self._S2_min, self._S2_max = float(S.min() ** 2), float(S.max() ** 2)
        self._two_zeta = 2.0 * gains.damping_ratio
        self._p_EoEo = np.zeros(3)
        self._world = plant.world_frame()
        nx = self._nq + self._nv
        self._state_port = self.DeclareVectorInputPort("plant_state", nx)
        self._pose_port = self.DeclareAbstractInputPort("desired_pose", AbstractValue.Make(RigidTransform()))
        self._velocity_port = self.DeclareVectorInputPort("desired_velocity", 6)
        self._declare_command(plant, self._state_port, self._velocity_port, [self._pose_port], "impedance command",
                              on_fault, CARTESIAN_SPEED_LIMIT)
        self._law = self._native_law(native)

    @property
    def native(self) -> bool:
        """Whether the law runs in the native library (``impedance_native``) or in numpy."""
        return self._law is not None

    def _native_law(self, native: bool | None):
        """The checked native law, or None for the numpy one: ``native=None`` takes the library
        when it builds and agrees with the numpy law on the parity states (else one warning),
        ``True`` requires it (NCDSError), ``False`` never loads it."""
        if native is not None and not isinstance(native, bool):
            raise NCDSError(f"native must be True, False or None, got {native!r}")
        if native is False:
            return None
        try:
            if not isinstance(self._arm_v, slice):
                raise NCDSError("the native law needs the arm's velocities contiguous in the plant's")
            path, info = impedance_native.library_path()
            gains = self._gains
            params = np.concatenate([self._k, np.sqrt(gains.damping_design_stiffness), gains.damping_design_stiffness,
                                     [self._two_zeta, gains.damping_ratio, FLOOR, self._S2_min, self._S2_max,
                                      JOINT_DAMPING, JOINT_SPEED_SHARE], self._joint_speed_scale,
                                     self._scaled_limit, FAULT_FACTOR * self.velocity_limit])
            law = impedance_native.NativeLaw(path, params, (self._nq, self._nv, self._arm_v.start), self._pd_gain,
                                             self._pd_offset, self._driven, info)
            error = self._law_error(law)
            if not error <= PARITY:
                impedance_native.discard(path)
                raise NCDSError(f"the native impedance law differs from the numpy law by {error:.3g} (relative)")
            law.info["parity"] = error
            return law
        except (NCDSError, OSError) as exc:
            if native:
                raise NCDSError(f"{type(self).__name__}(native=True): {exc}") from None
            global _WARNED
            if not _WARNED:
                log.warning("the Cartesian impedance controller runs its numpy law (about 0.1 ms more per step): %s",
                            exc)
                _WARNED = True
            return None

    def _law_error(self, law) -> float:
        """max |τ_native − τ_numpy| / max(1, max |τ_numpy|) (and inf where a flag differs, or a bad
        input is not refused) on ``PARITY_STATES`` states within the joint limits, one of them
        singular (the floored route), every other one with V_des 1.5× its Cartesian limit; the
        numpy side is what ``torque_command`` does without the library (the limit, then the law)."""
        plant, rng = self._plant, np.random.default_rng(0)
        lo, hi = plant.GetPositionLowerLimits()[self._arm_q], plant.GetPositionUpperLimits()[self._arm_q]
        worst = 0.0
        for trial in range(PARITY_STATES):
            q = plant.GetDefaultPositions()      # other bodies (a free one's quaternion) as the plant has them
            q[self._arm_q] = 0.0 if trial == 0 else rng.uniform(lo, hi)
            x = np.concatenate([q, rng.normal(0.0, 0.5, self._nv)])
            X_des = RigidTransform(RotationMatrix(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3))),
                                   rng.normal([0.4, 0.0, 0.4], 0.2))
            V_des = rng.normal(0.0, 0.5, 6)
            if trial % 2:
                V_des *= 1.5 / float((np.abs(V_des) / self._scaled_limit).max())
            ratio = float((np.abs(V_des) / self._scaled_limit).max())
            expected, scaled, _ = self.numpy_tau(x, X_des, V_des / ratio if ratio > 1.0 else V_des)
            tau, native_scaled, _ = self._native_tau(law, x, X_des, V_des)
            if (scaled or ratio > 1.0) != native_scaled:
                return float("inf")
            worst = max(worst, float(np.max(np.abs(tau - expected))) / max(1.0, float(np.max(np.abs(expected)))))
        bad_state = np.concatenate([q, np.full(self._nv, np.nan)])
        bad_pose = RigidTransform(RotationMatrix(), np.array([np.nan, 0.0, 0.0]))
        beyond = 2.5 * self.velocity_limit
        if any(self._native_tau(law, *inputs) is not None for inputs in (
                (bad_state, X_des, V_des), (x, bad_pose, V_des), (x, X_des, beyond), (x, X_des, V_des * np.nan))):
            return float("inf")
        return worst

    @property
    def gains(self) -> ImpedanceGains:
        return self._gains

    def _joint_pd(self, gains: ImpedanceGains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(G, c, m) with G x + c = [τ₀ on the arm's rows; the fingers' PD on theirs], τ₀ = K_n (q_nom − q) − D_n q̇
        and the fingers' K_f (q_nom − q) − D_f q̇, every other row 0; m is 1 on the arm's and
        fingers' rows (those that get gravity compensation), 0 on others."""
        rows = {name: np.arange(size)[index] for name, size, index in (
            ("arm_q", self._nq, self._arm_q), ("arm_v", self._nv, self._arm_v),
            ("finger_q", self._nq, self._finger_q), ("finger_v", self._nv, self._finger_v))}
        G, c, m = np.zeros((self._nv, self._nq + self._nv)), np.zeros(self._nv), np.zeros(self._nv)
        for part, stiffness, damping, q_nominal in (
                ("arm", gains.null_stiffness, gains.null_damping, self._q_nominal_arm),
                ("finger", gains.finger_stiffness, gains.finger_damping, self._q_nominal_fingers)):
            v_rows = rows[f"{part}_v"]
            G[v_rows, rows[f"{part}_q"]] = -stiffness
            G[v_rows, self._nq + v_rows] = -damping
            c[v_rows] = stiffness * q_nominal
            m[v_rows] = 1.0
        return G, c, m

    def _spring(self, X_WE_des: RigidTransform) -> np.ndarray:
        """K e, e = [log(R_des R_WEᵀ); p_des − p_WE]; an axis group without stiffness is 0 (its
        error is not computed)."""
        Ke = np.zeros(6)
        rotation, translation = self._springs
        if rotation or translation:
            X_WE = self._plant.CalcRelativeTransform(self._plant_context, self._world, self._frame_E)
            if rotation:
                angle_axis = X_WE_des.rotation().multiply(X_WE.rotation().inverse()).ToAngleAxis()
                Ke[:3] = self._k[:3] * (angle_axis.angle() * angle_axis.axis())
            if translation:
                Ke[3:] = self._k[3:] * (X_WE_des.translation() - X_WE.translation())
        return Ke

    def _damping_and_null_force(self, J_WE: np.ndarray, Minv_JT: np.ndarray, V_err: np.ndarray,
                                tau0: np.ndarray) -> np.ndarray:
        """D (V_des − V) − Λ (M⁻¹Jᵀ)ᵀ τ₀ (module docstring): away from singularities from one
        eigendecomposition B = Q diag(μ) Qᵀ, as SQ (2ζ μ^{-1/2} ⊙ (SQ)ᵀ V_err − μ⁻¹ ⊙ (SQ)ᵀ (M⁻¹Jᵀ)ᵀ τ₀)."""
        Lambda_inv = np.dot(J_WE, Minv_JT)
        # LAPACK directly (numpy's eigh reaches LAPACK through much more Python)
        mu, Q, info = lapack.dsyev(Lambda_inv * self._SS, 1, 1)
        if info != 0:
            raise RuntimeError(f"{type(self).__name__}: the eigendecomposition of Λ⁻¹ failed (LAPACK info {info})")
        null = np.dot(tau0, Minv_JT)
        mu_min, mu_max = mu[[0, -1]].tolist()
        if mu_min / self._S2_max < FLOOR * max(mu_max / self._S2_min, 1e-12):
            Lambda, D = floored_inertia_and_damping(Lambda_inv, self._K_damping, self._gains.damping_ratio)
            return np.dot(D, V_err) - np.dot(Lambda, null)
        SQ = Q * self._S_rows
        inverse = 1.0 / mu
        w = self._two_zeta * np.sqrt(inverse) * np.dot(V_err, SQ) - inverse * np.dot(null, SQ)
        return np.dot(SQ, w)

    def joint_speed_ratio(self, J_WE: np.ndarray, V_WE_des: np.ndarray) -> float:
        """max_i |q̇_i| / q̇_max,i of the least-norm joint velocity q̇ = Jᵀ(J Jᵀ + δI)⁻¹ V_des that
        realizes the desired twist (δ = ``JOINT_DAMPING``: bounded near a singularity)."""
        JJT = np.dot(J_WE, J_WE.T)
        JJT.flat[::7] += JOINT_DAMPING
        _, y, info = lapack.dposv(JJT, V_WE_des)   # Cholesky: SPD
        if info != 0:
            raise RuntimeError(f"{type(self).__name__}: J Jᵀ + δI is not positive definite (LAPACK info {info})")
        return float((np.abs(np.dot(y, J_WE)) * self._joint_speed_scale).max())

    def _checked_tau(self, context, x: np.ndarray):
        """The native law checks the inputs and applies ``CARTESIAN_SPEED_LIMIT`` in the same
        call (``impedance_law.cpp``); a bad input returns None, and ``torque_command`` then
        finds the port and raises or stops as without it."""
        if self._law is None:
            return None
        return self._native_tau(self._law, x, self._pose_port.Eval(context), self._velocity_port.Eval(context))

    def _tau(self, context, x: np.ndarray, V_WE_des: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        X_WE_des = self._pose_port.Eval(context)
        if self._law is not None:
            result = self._native_tau(self._law, x, X_WE_des, V_WE_des)
            if result is not None:
                return result
        return self.numpy_tau(x, X_WE_des, V_WE_des)

    def _native_tau(self, law, x: np.ndarray, X_WE_des: RigidTransform, V_WE_des: np.ndarray):
        """The law through ``impedance_native``: Drake's kinematics here, the rest in the library;
        None where the library refuses an input (not finite, beyond the fault bound)."""
        plant, ctx = self._plant, self._plant_context
        if not_finite(x):                 # Drake's SetPositionsAndVelocities exits the process on one
            return None
        plant.SetPositionsAndVelocities(ctx, x)
        J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, self._frame_E, self._p_EoEo, self._world,
                                              self._world)
        X_WE = plant.CalcRelativeTransform(ctx, self._world, self._frame_E)
        result = law(J, plant.CalcMassMatrix(ctx), plant.CalcGravityGeneralizedForces(ctx), x,
                     X_WE.GetAsMatrix34(), X_WE_des.GetAsMatrix34(), V_WE_des)
        return None if result is None else (result[0], result[1], False)

    def numpy_tau(self, x: np.ndarray, X_WE_des: RigidTransform, V_WE_des: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """The law in numpy (the reference of the native library): (τ, scaled to the joints'
        limits, False)."""
        plant, ctx = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(ctx, x)
        J_WE = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kV, self._frame_E, self._p_EoEo, self._world, self._world)[:, self._arm_v]
        ratio = self.joint_speed_ratio(J_WE, V_WE_des) / JOINT_SPEED_SHARE
        if ratio > 1.0:                   # the joints would need more than their share of the limits
            V_WE_des = V_WE_des / ratio
        M = plant.CalcMassMatrix(ctx)[self._arm_vv]

        # Λ⁻¹ = J M⁻¹ Jᵀ; with J̄ = M⁻¹ Jᵀ Λ the null-space term is (I − Jᵀ J̄ᵀ) τ₀ = τ₀ − Jᵀ Λ (M⁻¹Jᵀ)ᵀ τ₀.
        _, Minv_JT, info = lapack.dposv(M, J_WE.T)      # Cholesky: M is SPD
        if info != 0:
            raise RuntimeError(f"{type(self).__name__}: the arm's mass matrix is not positive definite "
                               f"(LAPACK info {info})")
        # The joint PDs in one product: [τ₀ on the arm; the fingers' PD], τ₀ = K_n (q_nom − q) − D_n q̇.
        tau = np.dot(self._pd_gain, x) + self._pd_offset
        tau0 = tau[self._arm_v]
        V_err = V_WE_des - np.dot(J_WE, x[self._arm_x_v])
        F = self._spring(X_WE_des) + self._damping_and_null_force(J_WE, Minv_JT, V_err, tau0)
        tau -= self._driven * plant.CalcGravityGeneralizedForces(ctx)     # + τ_g = −(gravity forces), arm and fingers
        tau[self._arm_v] += np.dot(F, J_WE)
        return tau, ratio > 1.0, False
