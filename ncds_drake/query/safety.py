"""A modulated skill's query in float64 numpy: (ẋ, u, [S_D, S_O]) from x and the obstacle centres.

The same field as ``SafetyField.modulate`` inside ``ModulatedSkill.query``, with the
derivatives that the torch path takes by d forward-mode JVPs written in closed form:

- J_μ(z) by d tangents through the decoder's numpy twin (``latent.flows``), the orientation
  head's tangent as in ``query.latent``;
- σ(z) = exp(log σ_d + ½ softplus(a)), a = log κ − log β̃(z), so ∂σ_i/∂z = σ_i gᵀ with
  g = ∇ log σ_i = sigmoid(a) o/h², o = z − c̄ (c̄ = Σ w_k c_k, w = softmax(−‖z − c_k‖²/h²));
  and ∂g/∂z = [sig(1 − sig) (2/h²) o oᵀ + sig (I − (2/h²) Cov_w(c))]/h², Cov_w the
  w-weighted covariance of the centres;
- q = ‖σ‖² gᵀ Ā⁻¹ g, ∂q = 2‖σ‖² ((∂g)ᵀ Ā⁻¹ g + (gᵀ Ā⁻¹ g) g); the obstacle factors
  c_k = 1 + w_k exp(−‖x_P − o_k‖²/2r_k²) through ∂x_P = J_μ's position rows;
- S = α/share (``FAR`` where the share underflows), S_O the soft minimum, ∂S_O = softmax-weighted ∂S_k.

Ā is the mean pullback J_μᵀJ_μ over every 10th demonstration code, recomputed here in
float64 (``SafetyField.mean_pullback`` of the skill in float64). The tangential field (opt-in)
and a geodesic guide are not here: ``SafetyQuery.of`` returns None for such a field.
"""

import math

import numpy as np

from ncds_drake.query.latent import LatentQuery, box_to_ball_tangent


def softplus(a: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, a)


def sigmoid(a: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * a))


class SafetyQuery:
    """The modulated query of a ``ModulatedSkill``'s field in float64 numpy (module docstring)."""

    def __init__(self, field, latent: LatentQuery):
        self.field, self.latent = field, latent
        self.config, self.far = field.config, field.far
        self.d = latent.latent_dim
        var = field.metric.variance
        self.var_centres = var.centres.double().numpy()
        self.log_sigma_data = var.log_sigma_data.double().numpy()
        self.h2, self.log_kappa = var.bandwidth ** 2, math.log(var.kappa)
        self.start, self.P = field.position_start, field.position_dim
        self.radii = np.array([o.radius for o in field.obstacles], dtype=np.float64)
        self.weights = np.array([o.weight for o in field.obstacles], dtype=np.float64)
        self.alphas = np.array([field.alpha_data] + list(field.alphas), dtype=np.float64)
        self.A_inv = np.linalg.inv(self.mean_pullback())
        c = self.config
        mid = 0.5 * (c.rho + c.nu)
        self.xi_ends = (sigmoid(c.k * (c.rho - mid)), sigmoid(c.k * (c.nu - mid)))

    @classmethod
    def of(cls, field, latent: LatentQuery) -> "SafetyQuery | None":
        """The numpy query of ``field``, or None where it has parts this path lacks (the
        tangential field, a guide)."""
        if (field.config.tangential and field.obstacles) or field.guide is not None:
            return None
        return cls(field, latent)

    def mean_pullback(self) -> np.ndarray:
        x = np.concatenate([p[::10] for p in self.field.skill.dataset.positions])
        z = self.latent.chart_inverse(x)[0][:, :self.d]
        J = self.decode(z)[1]
        return np.einsum("bji,bjk->ik", J, J) / len(J)

    def decode(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(μ(z) (B, D), J_μ(z) (B, D, d))."""
        q, d = self.latent, self.d
        u = np.concatenate([z, np.zeros((len(z), q.flow.dim - d))], -1)
        t = np.zeros((d, len(z), q.flow.dim))
        t[np.arange(d), :, np.arange(d)] = 1.0
        xt, t = q.flow.forward(u, t)
        x = xt * q.scale + q.center
        t = t * q.scale
        for i in q.orientation:
            w = np.tanh(x[:, i:i + 3])
            t[..., i:i + 3] = math.pi * box_to_ball_tangent(w, (1.0 - w * w) * t[..., i:i + 3])
            peak = np.abs(w).max(-1, keepdims=True)
            norm = np.sqrt((w * w).sum(-1, keepdims=True))
            x[:, i:i + 3] = math.pi * w * np.where(norm > 0, peak / np.where(norm > 0, norm, 1.0), 0.0)
        return x, np.moveaxis(t, 0, -1)

    def variance(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(σ (B, D), g = ∇ log σ_i (B, d), ∂g/∂z (B, d, d)) of ``DecoderVariance``."""
        diff = z[:, None, :] - self.var_centres                                # (B, N, d)
        sq = (diff * diff).sum(-1) / self.h2
        top = (-sq).max(-1, keepdims=True)
        e = np.exp(-sq - top)
        total = e.sum(-1, keepdims=True)
        w = e / total
        a = self.log_kappa - (np.log(total) + top)                             # log κ − log β̃
        sig = sigmoid(a)
        sigma = np.exp(self.log_sigma_data + 0.5 * softplus(a))
        mean = w @ self.var_centres
        offset = z - mean
        g = sig * offset / self.h2
        spread = self.var_centres - mean[:, None, :]
        cov = np.einsum("bn,bni,bnj->bij", w, spread, spread)
        eye = np.eye(self.d)
        dg = ((sig * (1.0 - sig) * 2.0 / self.h2)[..., None] * offset[:, :, None] * offset[:, None, :]
              + sig[..., None] * (eye - 2.0 / self.h2 * cov)) / self.h2
        return sigma, g, dg

    def guards(self, z: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """([S_D, S_O] (B, 2), their gradients (B, 2, d)) at latent points z (B, d), as
        ``SafetyField.distance_and_gradient``; ``centres`` (K, P)."""
        return self.guards_and_rate(z, centres)[:2]

    def guards_and_rate(self, z: np.ndarray, centres: np.ndarray, velocities: np.ndarray | None = None):
        """``guards`` and, for obstacle velocities ȯ (K, P), Ṡ_o (B,) = Σ_k ∂S_O/∂o_k · ȯ_k
        (``SafetyField.obstacle_rate``; ∂c_k/∂o_k = (c_k − 1)(x_P − o_k)/r_k²), else None."""
        d = self.d
        x, J = self.decode(z)
        sigma, g, dg = self.variance(z)
        s2 = (sigma * sigma).sum(-1)
        Ag = g @ self.A_inv.T
        m = (g * Ag).sum(-1)
        q = s2 * m
        dq = 2.0 * s2[:, None] * (np.einsum("bij,bi->bj", dg, Ag) + m[:, None] * g)
        root = np.sqrt(1.0 + q)
        shares, d_shares = [(root - 1.0)[:, None]], [(dq / (2.0 * root[:, None]))[:, None]]
        if len(self.radii):
            p = x[:, self.start:self.start + self.P]
            dp = J[:, self.start:self.start + self.P]                          # (B, P, d)
            rel = p[:, None, :] - centres                                       # (B, K, P)
            bump = self.weights * np.exp(-(rel * rel).sum(-1) / (2.0 * self.radii ** 2))
            c = 1.0 + bump
            dc = -(bump / self.radii ** 2)[..., None] * np.einsum("bkp,bpi->bki", rel, dp)
            shares.append(c ** (0.5 * d) - 1.0)
            slope = 0.5 * d * c ** (0.5 * d - 1.0)
            d_shares.append(slope[..., None] * dc)
            if velocities is not None:
                share_rate = slope * bump / self.radii ** 2 * np.einsum("bkp,kp->bk", rel, velocities)
        share, d_share = np.concatenate(shares, -1), np.concatenate(d_shares, 1)
        safe = share > self.alphas / self.far
        fields = np.where(safe, self.alphas / np.where(safe, share, 1.0), self.far)
        scale = np.where(safe, -fields / np.where(safe, share, 1.0), 0.0)           # ∂S/∂share
        d_fields = scale[..., None] * d_share
        if len(self.radii) == 0:
            return (np.concatenate([fields, np.full_like(fields, self.far)], -1),
                    np.concatenate([d_fields, np.zeros_like(d_fields)], 1), None if velocities is None
                    else np.zeros(len(z)))
        tau = self.config.smoothing
        low = (-fields[:, 1:] / tau).max(-1, keepdims=True)
        e = np.exp(-fields[:, 1:] / tau - low)
        S_O = -tau * (np.log(e.sum(-1)) + low[:, 0])
        w = e / e.sum(-1, keepdims=True)
        dS_O = np.einsum("bk,bki->bi", w, d_fields[:, 1:])
        rate = None if velocities is None else (w * scale[:, 1:] * share_rate).sum(-1)
        return np.stack([fields[:, 0], S_O], -1), np.stack([d_fields[:, 0], dS_O], 1), rate

    def xi(self, S: np.ndarray, start: float, end: float) -> np.ndarray:
        """Ξ (``safety.field.xi``)."""
        c = self.config
        sig = sigmoid(c.k * (S - 0.5 * (c.rho + c.nu)))
        if not c.exact:
            return start + (end - start) * sig
        lo, hi = self.xi_ends
        return start + (end - start) * np.clip((sig - lo) / (hi - lo), 0.0, 1.0)

    def guard(self, S: np.ndarray, grad: np.ndarray, v: np.ndarray) -> np.ndarray:
        """G v = λ_τ v + (λ_n − λ_τ) n (n·v) of one guard (``SafetyField.guard_factor``, tail effect)."""
        norm = np.sqrt((grad * grad).sum(-1, keepdims=True))
        n = np.where(norm > 0, grad / np.where(norm > 0, norm, 1.0), 0.0)
        along = (n * v).sum(-1)
        lam_n = np.where(along >= 0, 1.0, self.xi(S, 0.0, 1.0))
        lam_t = self.xi(S, 2.0, 1.0)
        return lam_t[:, None] * v + ((lam_n - lam_t) * along)[:, None] * n

    def modulate(self, z: np.ndarray, f: np.ndarray, centres: np.ndarray,
                 velocities: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f̂_rel = G_O (G_D f − w) (B, d), w (B, d), [S_D, S_O] (B, 2)); w = 0 without obstacle
        velocities (K, P), else w = −a Ṡ_o ∇S_O/‖∇S_O‖² (``SafetyField.modulate_relative``)."""
        S, grad, rate = self.guards_and_rate(z, centres, velocities)
        v = self.guard(S[:, 0], grad[:, 0], f)
        if rate is None:
            return self.guard(S[:, 1], grad[:, 1], v), np.zeros_like(v), S
        g = grad[:, 1]
        sq = (g * g).sum(-1, keepdims=True)
        rate = rate * self.xi(S[:, 1], 1.0, 0.0)                         # the guard's activity a
        w = np.where(sq > 0, -rate[:, None] * g / np.where(sq > 0, sq, 1.0), 0.0)
        return self.guard(S[:, 1], g, v - w), w, S

    def __call__(self, x: np.ndarray, centres: np.ndarray,
                 velocities: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ẋ (B, D), u (B, D), [S_D, S_O] (B, 2)) at states x (B, D), obstacle centres (K, P)
        and, for moving obstacles, their velocities (K, P) (``ModulatedSkill.query``)."""
        q = self.latent
        u, saved = q.chart_inverse(x)
        z = np.ascontiguousarray(u[:, :self.d])
        f_rel, w, S = self.modulate(z, q.latent(z), centres, velocities)
        u_dot = q.chart_velocity(u, f_rel)
        u_dot[:, :self.d] += w                 # the obstacles' pace, outside the gate
        if q.sheet is not None:                # and the sheet follows it: ẇ_e = −k w_e still
            u_dot[:, self.d:] += q.sheet.rate_np(z, w)
        return q.push_forward(saved, u_dot), u, S
