"""Riemannian safety regions as Drake systems (``ncds_drake.safety``).

Two systems share one :class:`~ncds_drake.safety.SafetyField` (one α per obstacle):

* ``RiemannianModulationSystem``: the latent modulation f̂ = G_M(z) f alone, a direct
  feedthrough from (z, f, obstacle centres) to (f̂, [S_D, S_O]). The composable piece.
* ``SafeLatentSkillSystem``: the whole modulated latent skill from the measured ambient
  state, ẋ = J_Φ(u) [s(‖z_e‖) f̂(z); −k z_e], held between periodic updates (zero-order
  hold, like ``LatentSkillSystem``). What the ``safety_region`` scenario runs.

Obstacles move through the ``obstacle_position`` input: the field is moved
(``SafetyField.move``, no recalibration and no retraining) whenever the input differs
from the field's current centres, so a constant input costs one comparison per step. A
field may be shared by several systems (the scenario's map drawing moves it too): each
system compares against the field's own centres before using it, never a private copy.
"""

import time

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from ncds_drake.errors import NCDSError
from ncds_drake.systems.pose import POSE_CENTRE
from ncds_drake.validate import as_states


def _check_field(field, who: str):
    from ncds_drake.latent_skill import LatentSkill
    from ncds_drake.safety import SafetyField
    if not isinstance(field, SafetyField):
        raise NCDSError(f"{who} needs a SafetyField (ncds_drake.safety), got {type(field).__name__}")
    if not isinstance(field.skill, LatentSkill):
        raise NCDSError(f"{who} needs a latent skill (kind 'latent'), got {type(field.skill).__name__}")
    if field.alphas is None or len(field.alphas) != len(field.obstacles):
        raise NCDSError(f"{who}: the safety field has {0 if field.alphas is None else len(field.alphas)} α "
                        f"value(s) for {len(field.obstacles)} obstacle(s); recalibrate it (field.calibrate())")


def _centres(field) -> np.ndarray:
    """The field's current obstacle centres, flattened (K·P,)."""
    return np.array([c for o in field.obstacles for c in o.center], dtype=np.float64)


def _batch(value, dim: int, dtype, name: str = "state") -> torch.Tensor:
    """One state as a fresh (1, dim) tensor. A copy with standard strides: ``as_states`` adds
    the batch axis as a stride-0 view, which torch.compile's guards take for a new input
    layout (one recompile, seconds long, in the middle of a run)."""
    x, _ = as_states(value, dim, name)
    return torch.from_numpy(x.copy()).to(dtype)      # numpy's copy has C strides (torch.tensor keeps the 0)


def move_obstacles(field, centres_flat: np.ndarray) -> bool:
    """Move the field's obstacles to ``centres_flat`` (K·P,), in skill coordinates, unless they are
    already there; True if they moved. Raises NCDSError for a non-finite centre or one that
    covers the target (``SafetyField.move``)."""
    if np.array_equal(centres_flat, _centres(field)):
        return False
    if not np.all(np.isfinite(centres_flat)):
        raise NCDSError(f"obstacle position is not finite: {centres_flat.tolist()}")
    field.move(centres_flat.reshape(len(field.obstacles), -1))
    return True


class RiemannianModulationSystem(LeafSystem):
    """The latent modulation f̂ = G_M(z) f of a Riemannian safety region (eq. modulation_riemannian).

    .. pydrake_system::

        name: RiemannianModulationSystem
        input_ports:
        - latent_state
        - latent_velocity
        - obstacle_position
        output_ports:
        - modulated_velocity
        - safety

    ``latent_state`` (d) is z, ``latent_velocity`` (d) the latent field's f(z) (or any
    latent velocity to be made safe), ``obstacle_position`` (P·K, P = 3 for pose skills)
    the K obstacle centres in the skill's position coordinates (for pose skills metres
    relative to c_W), stacked. ``modulated_velocity`` (d) is f̂ = G_O (G_D f + β g) and
    ``safety`` (2) is [S_D, S_O], the data and obstacle guards (unsafe below ρ). Both are
    direct feedthrough, computed once per input change (one cache entry); ``field`` needs
    one α per obstacle (its default).
    """

    def __init__(self, field):
        super().__init__()
        _check_field(field, "RiemannianModulationSystem")
        self.field = field
        d = field.skill.latent_dim
        self._z = self.DeclareVectorInputPort("latent_state", d)
        self._f = self.DeclareVectorInputPort("latent_velocity", d)
        self._o = self.DeclareVectorInputPort("obstacle_position", len(_centres(field)))
        self._cache = self.DeclareCacheEntry(
            "modulated velocity and guards", ValueProducer(allocate=AbstractValue.Make(np.zeros(d + 2)).Clone,
                                                           calc=self._calc),
            {self._z.ticket(), self._f.ticket(), self._o.ticket()})
        self.DeclareVectorOutputPort("modulated_velocity", d,
                                     lambda context, out: out.SetFromVector(self._cache.Eval(context)[:d]),
                                     prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("safety", 2, lambda context, out: out.SetFromVector(self._cache.Eval(context)[d:]),
                                     prerequisites_of_calc={self._cache.ticket()})

    def _calc(self, context, value):
        d = self.field.skill.latent_dim
        try:
            dtype = self.field.skill.dtype
            z = _batch(self._z.Eval(context), d, dtype, "latent state")
            f = _batch(self._f.Eval(context), d, dtype, "latent velocity")
            move_obstacles(self.field, np.asarray(self._o.Eval(context), dtype=np.float64))
            with torch.no_grad():
                f_hat, S = self.field.modulate(z, f)
            out = np.concatenate([f_hat[0].double().numpy(), S[0].double().numpy()])
            if not np.all(np.isfinite(out)):
                raise NCDSError("the modulated velocity is not finite")
        except NCDSError as exc:
            raise RuntimeError(f"RiemannianModulationSystem at t={context.get_time():.3f} s: {exc}") from None
        value.set_value(out)


class SafeLatentSkillSystem(LeafSystem):
    """A latent skill inside its Riemannian safety region, every 1/rate seconds (``SafetyField.query``).

    .. pydrake_system::

        name: SafeLatentSkillSystem
        input_ports:
        - state
        - obstacle_position
        output_ports:
        - velocity
        - latent_state
        - safety
        - manifold_distance

    ``state`` (D) is the measured ambient state, ``obstacle_position`` (P·K) the obstacle
    centres in the WORLD frame [m], stacked; the skill sees o − ``centre_W`` (c_W of the
    pose map). Each period the state is encoded, u = Φ⁻¹(x) = [z, z_e], the latent field is
    modulated at z by the field's guards and the result pushed forward; ``velocity`` (D)
    holds ẋ (zero-order hold), ``latent_state`` (d) z, ``safety`` (2) [S_D, S_O] at z and
    ``manifold_distance`` (1) ‖z_e‖. Moving the obstacle input during a run reshapes the
    region at the next update. ``compile=True`` compiles the skill's chart passes and the
    field's decoder Jacobian (tens of seconds once each). Each update's wall time is kept
    in ``update_seconds`` (cleared by ``reset_timing``).
    """

    def __init__(self, field, rate: float = 100.0, centre_W=POSE_CENTRE, compile: bool = False):
        super().__init__()
        _check_field(field, "SafeLatentSkillSystem")
        if not (np.isfinite(rate) and rate > 0):
            raise NCDSError(f"field rate must be a positive number of Hz, got {rate}")
        self.field, self.skill, self.rate = field, field.skill, float(rate)
        K, P = len(field.obstacles), field.metric.ambient.position_dim
        centre_W = np.asarray(centre_W, dtype=np.float64).reshape(-1)
        if K and centre_W.shape != (P,):
            raise NCDSError(f"centre_W must have the obstacles' {P} position entries, got {centre_W.tolist()}")
        self._offset = np.tile(centre_W, K)
        if compile:
            if self.skill.compile_error is None:
                self.skill.compile()
            if getattr(field, "compile_error", None) is None:
                field.compile()
            # One query now, as the simulation will make it: SafetyField.query hands the
            # decoder a latent slice of u (strided), a layout compile()'s check never made,
            # and that first recompile (seconds) belongs here, not inside a run.
            self._query(_batch(self.skill.dataset.positions[0][0], self.skill.dim, self.skill.dtype))
        D, d = self.skill.dim, self.skill.latent_dim
        self._state = self.DeclareVectorInputPort("state", D)
        self._obstacles = self.DeclareVectorInputPort("obstacle_position", K * P)
        self._velocity = self.DeclareDiscreteState(D)
        self._latent = self.DeclareDiscreteState(d)
        self._safety = self.DeclareDiscreteState(2)
        self._distance = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("velocity", self._velocity)
        self.DeclareStateOutputPort("latent_state", self._latent)
        self.DeclareStateOutputPort("safety", self._safety)
        self.DeclareStateOutputPort("manifold_distance", self._distance)
        self.update_seconds = []

    def _query(self, x: torch.Tensor):
        with torch.no_grad():
            v, u, S = self.field.query(x)
        return (t[0].double().numpy() for t in (v, u, S))

    def reset_timing(self) -> None:
        self.update_seconds = []

    def _update(self, context, discrete_state):
        start = time.perf_counter()
        try:
            x = _batch(self._state.Eval(context), self.skill.dim, self.skill.dtype)
            move_obstacles(self.field, np.asarray(self._obstacles.Eval(context), dtype=np.float64) - self._offset)
            v, u, S = self._query(x)
            if not np.all(np.isfinite(v)):
                raise NCDSError("the modulated velocity is not finite")
        except NCDSError as exc:
            raise RuntimeError(f"SafeLatentSkillSystem at t={context.get_time():.3f} s: {exc}") from None
        d = self.skill.latent_dim
        discrete_state.get_mutable_vector(self._velocity).SetFromVector(v)
        discrete_state.get_mutable_vector(self._latent).SetFromVector(u[:d])
        discrete_state.get_mutable_vector(self._safety).SetFromVector(S)
        discrete_state.get_mutable_vector(self._distance).SetFromVector([np.linalg.norm(u[d:])])
        self.update_seconds.append(time.perf_counter() - start)
