"""Riemannian safety regions as Drake systems (``ncds_drake.safety``, ``skills.modulated``).

* ``ModulatedSkillSystem``: the modulated latent skill from the measured ambient state,
  ẋ = J_Φ(u) [s(‖w‖) f̂(z; o); ∂e/∂z s f̂ − k w], w = z_e − e(z) (``latent.sheet``), held between
  periodic updates (zero-order hold).
  What ``skill_system`` gives for a ``ModulatedSkill``.
* ``RiemannianModulationSystem``: the latent modulation f̂ = G_M(z) f alone, a direct
  feedthrough from (z, f, obstacle centres) to (f̂, [S_D, S_O]). The composable piece.

The obstacle centres o come in on the ``obstacles`` input, in the skill's position
coordinates (for pose skills: metres relative to the pose map's centre c_W), and are passed
to each query as its condition: moving an obstacle reshapes the region at the next update,
without recalibrating, retraining, or changing the shared skill or field.
"""

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from ncds_drake.errors import NCDSError
from ncds_drake.safety.field import SafetyField
from ncds_drake.systems.fault import checked_mode, fault_error, port_problem
from ncds_drake.systems.skill_base import SkillSystem, state_tensor


class ModulatedSkillSystem(SkillSystem):
    """A :class:`~ncds_drake.skills.modulated.ModulatedSkill`, every 1/rate seconds.

    .. pydrake_system::

        name: ModulatedSkillSystem
        input_ports:
        - state
        - obstacles
        - obstacle_velocities (optional)
        output_ports:
        - velocity
        - update_seconds
        - fault
        - latent_state
        - safety
        - manifold_distance

    ``state`` (D) is the measured ambient state, ``obstacles`` (K·P) the obstacle centres
    in the skill's position coordinates, stacked, and ``obstacle_velocities`` (K·P, optional:
    unconnected means at rest) theirs; with them the modulation bends the velocity relative
    to the obstacles' motion (``SafetyField.modulate``). Each period the state is encoded,
    u = Φ⁻¹(x) = [z, z_e], the latent field is modulated at z by the guards for these
    centres and the result pushed forward; ``velocity`` (D) holds ẋ, ``latent_state`` (d) z,
    ``safety`` (2) [S_D, S_O] at z and ``manifold_distance`` (1) ‖w‖. The query is the
    skill's ``fast_query``: float64 numpy, or with ``compile=True`` the AOTInductor package of
    the whole modulated query from the compile cache (``ModulatedSkill.compile``; the centres
    are its input, so a moving obstacle never recompiles), both checked against eager float64.
    """

    numpy_state = True

    def __init__(self, skill, rate: float | None = None, compile: bool = False, on_fault: str = "raise"):
        if skill.kind != "modulated":
            raise NCDSError(f"ModulatedSkillSystem needs a modulated skill (a latent skill and its safety field), "
                            f"got a {skill.kind} skill; use skill_system(skill) for any kind")
        super().__init__(skill, rate, on_fault)
        if compile and skill.compiled is None:
            skill.compile(progress=True)
        self._obstacles = self.DeclareVectorInputPort("obstacles", skill.obstacle_size)
        self._obstacle_velocities = self.DeclareVectorInputPort("obstacle_velocities", skill.obstacle_size)
        self._latent = self.DeclareDiscreteState(skill.latent_dim)
        self._safety = self.DeclareDiscreteState(2)
        self._distance = self.DeclareDiscreteState(1)
        self.declare_updates()
        self.DeclareStateOutputPort("latent_state", self._latent)
        self.DeclareStateOutputPort("safety", self._safety)
        self.DeclareStateOutputPort("manifold_distance", self._distance)

    def query(self, context, x: np.ndarray) -> dict:
        if not self._obstacles.HasValue(context):
            raise NCDSError("the obstacles port is not connected: give the obstacle centres (skill coordinates)")
        moving = self._obstacle_velocities
        velocities = moving.Eval(context) if moving.HasValue(context) else None
        v, u, S = self.skill.fast_query(x, self._obstacles.Eval(context), velocities)
        d = self.skill.latent_dim
        return {self._velocity: v[0], self._latent: u[0, :d], self._safety: S[0],
                self._distance: self.skill.skill.sheet_distance(u)}


class RiemannianModulationSystem(LeafSystem):
    """The latent modulation f̂ = G_M(z) f of a Riemannian safety region (eq. modulation_riemannian).

    .. pydrake_system::

        name: RiemannianModulationSystem
        input_ports:
        - latent_state
        - latent_velocity
        - obstacles
        output_ports:
        - modulated_velocity
        - safety
        - fault

    ``latent_state`` (d) is z, ``latent_velocity`` (d) the latent field's f(z) (or any
    latent velocity to be made safe), ``obstacles`` (P·K, P = 3 for pose skills)
    the K obstacle centres in the skill's position coordinates (for pose skills metres
    relative to c_W), stacked. ``modulated_velocity`` (d) is f̂ = G_O (G_D f + β g) and
    ``safety`` (2) is [S_D, S_O], the data and obstacle guards (unsafe below ρ). Both are
    direct feedthrough, computed once per input change (one cache entry); ``field`` needs
    one α per obstacle (its default). NaN or inf on an input, or a result that is not finite,
    raises ``RuntimeError`` (``on_fault="raise"``), or sends f̂ = 0 and S = 0 (unsafe) with
    ``fault`` = [1.0] (``"stop"``, ``ncds_drake.systems.fault``).
    """

    def __init__(self, field: SafetyField, on_fault: str = "raise"):
        super().__init__()
        self.on_fault = checked_mode(on_fault)
        if not isinstance(field, SafetyField):
            raise NCDSError(f"RiemannianModulationSystem needs a SafetyField, got {type(field).__name__}")
        self.field = field
        d = field.skill.latent_dim
        self._z = self.DeclareVectorInputPort("latent_state", d)
        self._f = self.DeclareVectorInputPort("latent_velocity", d)
        self._o = self.DeclareVectorInputPort("obstacles", len(field.obstacles) * field.position_dim)
        self._cache = self.DeclareCacheEntry(
            "modulated velocity, guards, fault", ValueProducer(allocate=AbstractValue.Make(np.zeros(d + 3)).Clone,
                                                           calc=self._calc),
            {self._z.ticket(), self._f.ticket(), self._o.ticket()})
        self.DeclareVectorOutputPort("modulated_velocity", d,
                                     lambda context, out: out.SetFromVector(self._cache.Eval(context)[:d]),
                                     prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("safety", 2,
                                     lambda context, out: out.SetFromVector(self._cache.Eval(context)[d:d + 2]),
                                     prerequisites_of_calc={self._cache.ticket()})
        self.DeclareVectorOutputPort("fault", 1, lambda context, out: out.SetAtIndex(0, self._cache.Eval(context)[-1]),
                                     prerequisites_of_calc={self._cache.ticket()})

    def _calc(self, context, value):
        d = self.field.skill.latent_dim
        try:
            problem = next(filter(None, (port_problem(port, port.Eval(context)) for port in (self._z, self._f, self._o))),
                           None)
            if problem is not None:
                raise NCDSError(problem)
            dtype = self.field.skill.dtype
            z = state_tensor(self._z.Eval(context), d, dtype)
            f = state_tensor(self._f.Eval(context), d, dtype)
            with torch.no_grad():
                f_hat, S = self.field.modulate(z, f, np.asarray(self._o.Eval(context), dtype=np.float64))
            out = np.concatenate([f_hat[0].double().numpy(), S[0].double().numpy(), [0.0]])
            if not np.all(np.isfinite(out)):
                raise NCDSError("the modulated velocity is not finite")
        except NCDSError as exc:
            if self.on_fault == "raise":
                raise fault_error(self, context, str(exc)) from None
            out = np.zeros(d + 3)
            out[-1] = 1.0
        value.set_value(out)
