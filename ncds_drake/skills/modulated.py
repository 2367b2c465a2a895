"""The obstacle-aware latent skill: a latent skill inside its Riemannian safety region.

It wraps a :class:`~ncds_drake.skills.latent.LatentSkill` and a
:class:`~ncds_drake.safety.field.SafetyField`: in the chart u = [z, z_e],

    ż = s(‖w_e‖) f̂(z; o) + w,   f̂ = G_O (G_D f − w + β g)   (eq. modulation_riemannian),
    ẇ_e = −k w_e,               ẋ = J_Φ(u) u̇,   w_e = z_e − e(z) (the target sheet, ``latent.sheet``),

so the decoded motion stays on the demonstrations' region and out of the obstacles. Its
condition is the obstacle centres o (K, P) in the skill's position coordinates (``None``:
the field's own), so moving an obstacle is a new condition, never a change of the skill.
Obstacles that move at known velocities ȯ give w, the latent velocity that keeps pace with
them (``SafetyField.modulate_relative``; w = 0 at rest); w is not gated by s, so a hand off
the manifold, where s holds the latent field back, still keeps pace.

Queries (``velocity``, ``fast_query``, the Drake system) run in float64 numpy
(``query.safety``: S and ∇S with their JVPs in closed form), checked against the eager
torch query in float64 when first used; after ``compile()`` they run the AOTInductor package
of the whole modulated query, the centres an input (``compiled``). A field with the
tangential term or a guide answers them eagerly.
"""

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.query.latent import LatentQuery
from ncds_drake.query.safety import SafetyQuery
from ncds_drake.safety.field import SafetyField
from ncds_drake.skills.base import Field, SkillBase, finite
from ncds_drake.skills.latent import LatentSkill, checked_fast_error
from ncds_drake.validate import as_states


class ModulatedSkill(SkillBase, kind="modulated"):
    """ẋ of a latent skill modulated by a safety field (module docstring)."""

    is_latent = True
    is_conditional = True

    def __init__(self, field: SafetyField):
        self.field = field
        self.skill: LatentSkill = field.skill
        self.dataset = self.skill.dataset
        self.metadata = self.skill.metadata
        self.compiled = None        # the AOTInductor query [x, o] ↦ [ẋ, u, S], after ``compile()``
        self.compile_error = None
        self.fast = None            # the float64 numpy query (``query.safety.SafetyQuery``), built at first use
        self.fast_error = None

    @property
    def dim(self) -> int:
        return self.skill.dim

    @property
    def latent_dim(self) -> int:
        return self.skill.latent_dim

    @property
    def target(self) -> np.ndarray:
        return self.skill.target

    @property
    def dtype(self) -> torch.dtype:
        return self.skill.dtype

    @property
    def obstacle_size(self) -> int:
        """K·P, the entries of a flattened condition."""
        return len(self.field.obstacles) * self.field.position_dim

    def to(self, dtype: torch.dtype) -> "ModulatedSkill":
        f = self.field
        return ModulatedSkill(SafetyField(self.skill.to(dtype), f.obstacles, f.config, f.metric.variance,
                                          f.position_start, f.alphas))

    def bind(self, condition) -> "ModulatedSkill":
        """The skill with its obstacles at ``condition`` (a field of its own; the skill stays
        conditional; its fast and compiled queries are shared, the centres being their input)."""
        if condition is None:
            return self
        other = ModulatedSkill(self.field.moved(condition))
        other.fast, other.fast_error, other.compiled, other.compile_error = \
            self.fast, self.fast_error, self.compiled, self.compile_error
        return other

    def compile(self, tolerance: float = 1e-5, *, cache=None, progress: bool = False) -> "ModulatedSkill":
        """Compile the modulated query [x, o] ↦ (ẋ, u, S) with AOTInductor, or load it from the
        compile cache (``compiled.compile_query``), checked against the eager query in float64
        at the field's own centres (refused above ``tolerance``); ``fast_query`` then runs it."""
        from ncds_drake.compiled import compile_query

        self.compiled = compile_query(self, tolerance=tolerance, cache=cache, progress=progress)
        self.compile_error = self.compiled.info["parity"]
        return self

    def fast_query(self, x: np.ndarray, centres=None, velocities=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ẋ (B, D), u (B, D), [S_D, S_O] (B, 2)), float64, for states x (B, D) float64, the
        obstacle centres (K, P) or (K·P,) (``None``: the field's own) and their velocities
        (same shape; ``None``: at rest; ``SafetyField.modulate``): what ``velocity`` and the
        Drake system answer with; eager for a field the fast paths lack (module docstring).
        The compiled query has no velocity input: moving obstacles with velocities are refused there."""
        c = self.field.centres() if centres is None else self.field.check_centres(centres)
        o_dot = None if velocities is None else self.field.check_velocities(velocities)
        if o_dot is not None and not np.any(o_dot):
            o_dot = None
        if self.compiled is not None:
            if o_dot is not None:
                raise NCDSError("the compiled modulated query takes no obstacle velocities: run it with compile "
                                "false (the numpy query) for moving obstacles")
            x = np.asarray(x, dtype=np.float64)
            out = self.compiled(np.ascontiguousarray(np.concatenate([x, np.broadcast_to(c.reshape(1, -1),
                                                                                      (len(x), c.size))], -1)))
            D = self.dim
            return out[:, :D], out[:, D:2 * D], out[:, 2 * D:]
        if self.fast is None:
            self.fast = self.checked_fast_query()
        if self.fast is False:
            with torch.no_grad():
                return tuple(t.double().numpy() for t in self.query(torch.from_numpy(x).to(self.dtype), c, o_dot))
        return self.fast(x, c, o_dot)

    def checked_fast_query(self):
        """The numpy query (False where the field has parts it lacks), checked against the eager
        query in float64 on every 25th demonstration sample; above FAST_TOLERANCE an NCDSError."""
        fast = SafetyQuery.of(self.field, LatentQuery(self.skill))
        if fast is None:
            return False
        reference, c = self.to(torch.float64), self.field.centres()

        def eager(x):
            with torch.no_grad():
                return [t.numpy() for t in reference.query(torch.from_numpy(x), c)]
        self.fast_error = checked_fast_error(lambda x: list(fast(x, c)), eager, self.dataset, "modulated")
        return fast

    def velocity(self, x, *, condition=None) -> np.ndarray:
        """As :meth:`SkillBase.velocity` (``condition``: the obstacle centres), through ``fast_query``."""
        arr, single = as_states(x, self.dim, "state")
        v = finite(self.fast_query(arr, condition)[0], "the velocity")
        return v[0] if single else v

    def modulated(self, condition):
        """z ↦ f̂(z) at the obstacle centres ``condition`` (checked once)."""
        centres = None if condition is None else self.field.check_centres(condition)
        return lambda z: self.field.modulate(z, self.skill.latent_field(z), centres)[0]

    def query(self, x: torch.Tensor, condition=None, velocities=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(ẋ (B, D), u (B, D), [S_D, S_O] (B, 2)) at ambient states x (B, D), the obstacles at
        ``condition`` moving at ``velocities`` (``None``: at rest)."""
        sk = self.skill
        u = sk.chart_coordinates(x)
        z = u[:, :sk.latent_dim].contiguous()
        f_rel, w, S = self.field.modulate_relative(z, sk.latent_field(z), condition, velocities)
        u_dot = sk.chart_velocity(u, f_rel)
        w = w.to(u_dot.dtype)              # the obstacles' pace, outside the gate; the sheet follows it
        z_e_dot = u_dot[:, sk.latent_dim:] if sk.sheet is None else u_dot[:, sk.latent_dim:] + sk.sheet.rate(z, w)
        u_dot = torch.cat([u_dot[:, :sk.latent_dim] + w, z_e_dot], -1)
        return sk.push_forward(u, u_dot), u, S

    def field_at(self, condition, batch: int) -> Field:
        centres = None if condition is None else self.field.check_centres(condition)
        return lambda x: self.query(x, centres)[0]

    def chart_rollout(self, x, steps, dt, method, condition) -> torch.Tensor:
        """Modulated integral curves (in the chart, decoded); a start inside an obstacle is refused."""
        self.field.check_start(x.double().numpy(), condition)
        return self.skill.chart_rollout(x, steps, dt, method, None, latent_velocity=self.modulated(condition))

    def payload(self) -> dict:
        return {"latent": self.skill.to_dict(), "safety": self.field.to_dict()}

    @classmethod
    def from_payload(cls, d: dict, path) -> "ModulatedSkill":
        return cls(SafetyField.from_dict(LatentSkill.from_payload(d["latent"], path), d["safety"]))
