"""Obstacle avoidance by matrix modulation: x̂̇ = G(x) f(x) (paper eqs. modulation, matrixD).

G(x) = E(x) D(x) E(x)⁻¹ with E = [r, e₁ … e_{D−1}] and D = diag(λ_r, λ_τ … λ_τ), after
Huber, Billard & Slotine (2019), "Avoidance of convex and concave obstacles with convergence
ensured through contraction" (the paper's Huber2019:ConvexConcaveObstacles), and the
paper's Huber2022ModulationMatrix:

- Γ(x) is an obstacle's distance function: 1 on its (inflated) boundary, > 1 outside,
  < 1 inside, increasing along every ray from its reference point x_r;
- r(x) = (x − x_r)/‖x − x_r‖ is the reference direction, n(x) = ∇Γ/‖∇Γ‖ the normal, and
  e₁ … e_{D−1} an orthonormal basis of the tangent space n⊥;
- λ_r = 1 − (1/Γ)^(1/ρ) and λ_τ = 1 + (1/Γ)^(1/ρ), with ρ > 0 the reactivity (the
  paper writes n(x) for r and λ_n for λ_r). A larger ρ bends the flow further out.

Since all tangent eigenvalues are equal, E D E⁻¹ does not depend on the choice of the e_i:
G = λ_τ I + (λ_r − λ_τ) r nᵀ/(nᵀr), which is what :func:`modulation_matrix` evaluates
(:func:`modulation_basis` gives E itself). On the boundary λ_r = 0, so nᵀ G f = 0 for a
velocity pointing into the obstacle: it cannot be entered.

Margin. An obstacle's ``margin`` inflates its boundary (Γ = 1 there). A controller that
lags its command can still cross it a little; inside the margin, down to the obstacle's own
surface (Γ = ``core_gamma``), Γ < 1 gives λ_r < 0, which turns a velocity pointing inwards
outwards, so the state is pushed back across the boundary. Only a state inside the obstacle
itself is refused (:class:`NCDSError`); ``check_free`` still refuses the margin.

Tail effect. Behind an obstacle a velocity that already points away from it (nᵀf ≥ 0)
would still be bent towards it. As in Khansari-Zadeh & Billard (2012) and Huber et al.
(2019), we then use λ_r = 1; G f stays continuous because the r-component of f vanishes
where nᵀf = 0.

Several obstacles (Khansari-Zadeh & Billard 2012, "A dynamical system approach to realtime
obstacle avoidance", Autonomous Robots, section on multiple obstacles): obstacle k uses
the weighted eigenvalues
λ_r = 1 − w_k (1/Γ_k)^(1/ρ), λ_τ = 1 + w_k (1/Γ_k)^(1/ρ) with
w_k = Π_{i≠k} (Γ_i − 1)/((Γ_k − 1) + (Γ_i − 1)), and G = G_1 G_2 … G_K is the product in
the order of the list (G_K acts first), each factor's tail test made on the velocity it
receives. On the boundary of obstacle k, w_k = 1 and every other w_i = 0, so every other
factor is exactly I and G = G_k: each obstacle stays impenetrable, whatever the order.
Away from the boundaries the order changes G by a commutator of size O(w_i w_k); a fixed
order keeps G f continuous, which sorting the factors by Γ would not.
"""

from dataclasses import dataclass

import numpy as np

from ncds_drake.errors import NCDSError
from ncds_drake.safety.convergence import turned_towards, turning_weight
from ncds_drake.validate import as_states, positive

# Γ ∈ [1 − GAMMA_TOLERANCE, 1) counts as on the boundary, so rounding of a boundary point
# (e.g. c + R·u with ‖u‖ = 1) is not reported as a collision.
GAMMA_TOLERANCE = 1e-9


def _vector(value, name: str, dim: int | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise NCDSError(f"{name} must be a numeric vector; {exc}") from None
    if arr.ndim != 1 or (dim is not None and arr.shape[0] != dim):
        want = f"({dim},)" if dim is not None else "(D,)"
        raise NCDSError(f"{name} has shape {arr.shape}, expected {want}")
    if not np.all(np.isfinite(arr)):
        raise NCDSError(f"{name} contains NaN or inf: {value!r}")
    return arr


def _center(value, kind: str) -> np.ndarray:
    center = _vector(value, f"{kind}.center")
    if center.shape[0] < 2:
        raise NCDSError(f"{kind}.center has dimension {center.shape[0]}; obstacles need D >= 2")
    return center


def _margin(value, kind: str) -> float:
    m = float(value)
    if not np.isfinite(m) or m < 0:
        raise NCDSError(f"{kind}.margin must be a finite number >= 0, got {value!r}")
    return m


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


class Obstacle:
    """A convex obstacle with distance function Γ, normal n and reference direction r.

    Public methods take x of shape (D,) or (B, D) and return one value per state.
    """

    center: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    @property
    def core_gamma(self) -> float:
        """Γ on the obstacle's own surface: radius/(radius + margin), 1 without a margin."""
        margin = getattr(self, "margin", 0.0)
        return 1.0 if not margin else self.radius / (self.radius + margin)

    def _per_state(self, fn, x) -> np.ndarray:
        """Apply a batched ``fn`` to one state (D,) or a batch (B, D), keeping the shape."""
        arr, single = as_states(x, self.dim, "x")
        out = fn(arr)
        return out[0] if single else out

    def gamma(self, x) -> np.ndarray:
        """Γ(x): 1 on the (inflated) boundary, > 1 outside, < 1 inside."""
        return self._per_state(self._gamma, x)

    def normal(self, x) -> np.ndarray:
        """n(x) = ∇Γ/‖∇Γ‖, the outward unit normal of the level set of Γ through x."""
        return self._per_state(self._normal, x)

    def reference_point(self, x) -> np.ndarray:
        """x_r, the point inside the obstacle that r(x) points away from."""
        return self._per_state(self._reference_point, x)

    def reference_direction(self, x) -> np.ndarray:
        """r(x) = (x − x_r)/‖x − x_r‖."""
        return self._per_state(lambda a: _unit(a - self._reference_point(a)), x)

    def signed_distance(self, x) -> np.ndarray:
        """Euclidean distance to the (inflated) surface: positive outside, negative inside."""
        return self._per_state(self._signed_distance, x)

    def _reference_point(self, x):
        return np.broadcast_to(self.center, x.shape)


@dataclass(frozen=True, eq=False)
class Sphere(Obstacle):
    """A ball (a disc in 2-D) of radius ``radius`` inflated by ``margin``.

    Γ(x) = ‖x − c‖ / (radius + margin); the reference point is the centre, so r = n.
    """

    center: np.ndarray
    radius: float
    margin: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "center", _center(self.center, "Sphere"))
        object.__setattr__(self, "radius", positive(self.radius, "Sphere.radius"))
        object.__setattr__(self, "margin", _margin(self.margin, "Sphere.margin"))

    def __str__(self):
        return f"Sphere(center={_fmt(self.center)}, radius={self.radius:.4g}, margin={self.margin:.4g})"

    @property
    def extent(self) -> float:
        return self.radius + self.margin

    def _gamma(self, x):
        return np.linalg.norm(x - self.center, axis=1) / self.extent

    def _normal(self, x):
        return _unit(x - self.center)

    def _signed_distance(self, x):
        return np.linalg.norm(x - self.center, axis=1) - self.extent


@dataclass(frozen=True, eq=False)
class Ellipsoid(Obstacle):
    """An ellipsoid with semi-axes ``axes`` along the columns of ``rotation`` (default I).

    In local coordinates y = Rᵀ(x − c), Γ(x) = ‖A⁻¹ y‖ with A = diag(axes); the reference
    point is the centre. There is no ``margin``: the set of points within m of an
    ellipsoid is not an ellipsoid (and axes + m does not contain it), so inflate the axes
    by a margin checked for the case at hand.
    """

    center: np.ndarray
    axes: np.ndarray
    rotation: np.ndarray | None = None

    def __post_init__(self):
        center = _center(self.center, "Ellipsoid")
        dim = center.shape[0]
        axes = _vector(self.axes, "Ellipsoid.axes", dim)
        if np.any(axes <= 0):
            raise NCDSError(f"Ellipsoid.axes must all be positive, got {_fmt(axes)}")
        if self.rotation is None:
            rotation = np.eye(dim)
        else:
            rotation = np.array(self.rotation, dtype=np.float64)
            if rotation.shape != (dim, dim):
                raise NCDSError(f"Ellipsoid.rotation has shape {rotation.shape}, expected ({dim}, {dim})")
            if not np.all(np.isfinite(rotation)):
                raise NCDSError("Ellipsoid.rotation contains NaN or inf")
            if not np.allclose(rotation.T @ rotation, np.eye(dim), atol=1e-8):
                raise NCDSError("Ellipsoid.rotation must be orthonormal (RᵀR = I); its columns are "
                                "the directions of the axes")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "rotation", rotation)

    def __str__(self):
        return f"Ellipsoid(center={_fmt(self.center)}, axes={_fmt(self.axes)})"

    def _local(self, x):
        return (x - self.center) @ self.rotation

    def _gamma(self, x):
        return np.linalg.norm(self._local(x) / self.axes, axis=1)

    def _normal(self, x):
        return _unit((self._local(x) / self.axes**2) @ self.rotation.T)

    def _signed_distance(self, x):
        y = self._local(x)
        inside = np.linalg.norm(y / self.axes, axis=1) < 1.0
        # The nearest surface point is p_i = a_i² y_i/(a_i² + t) where t is the root of
        # g(t) = Σ (a_i y_i/(a_i² + t))² − 1 in (−a_min², ∞), on which g decreases
        # (Eberly, "Distance from a point to an ellipse, an ellipsoid, a hyperellipsoid").
        # That root is unique only when y has a component along a shortest axis; moving y
        # by 1e-9·a_min (the distance is 1-Lipschitz) restores that.
        a2 = self.axes**2
        shortest = int(np.argmin(self.axes))
        y = y.copy()
        tiny = 1e-9 * self.axes[shortest]
        y_s = y[:, shortest]
        y[:, shortest] = np.where(np.abs(y_s) < tiny, np.where(y_s < 0, -tiny, tiny), y_s)
        lo = np.where(inside, -a2[shortest], 0.0)
        hi = np.where(inside, 0.0, self.axes.max() * np.linalg.norm(y, axis=1))
        for _ in range(200):
            t = 0.5 * (lo + hi)
            g = np.sum((self.axes * y / (a2 + t[:, None]))**2, axis=1) - 1.0
            lo, hi = np.where(g > 0, t, lo), np.where(g > 0, hi, t)
        t = 0.5 * (lo + hi)
        nearest = a2 * y / (a2 + t[:, None])
        distance = np.linalg.norm(y - nearest, axis=1)
        return np.where(inside, -distance, distance)


@dataclass(frozen=True, eq=False)
class Cylinder(Obstacle):
    """An infinite cylinder of radius ``radius`` (inflated by ``margin``) around a line.

    In D ≥ 3 the line passes through ``center`` along ``axis`` (normalised here); Γ(x) is
    the distance from the line divided by radius + margin, and the reference point is the
    nearest point of the line, so r = n is orthogonal to the axis. In D = 2 the cylinder is
    a disc and ``axis`` must be None.
    """

    center: np.ndarray
    radius: float
    axis: np.ndarray | None = None
    margin: float = 0.0

    def __post_init__(self):
        center = _center(self.center, "Cylinder")
        dim = center.shape[0]
        if dim == 2:
            if self.axis is not None:
                raise NCDSError("Cylinder.axis must be None in 2-D, where a cylinder is a disc")
            axis = None
        else:
            if self.axis is None:
                raise NCDSError(f"Cylinder.axis is required in {dim}-D: the direction of its line")
            axis = _vector(self.axis, "Cylinder.axis", dim)
            length = np.linalg.norm(axis)
            if length < 1e-12:
                raise NCDSError("Cylinder.axis must be a nonzero vector")
            axis = axis / length
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", positive(self.radius, "Cylinder.radius"))
        object.__setattr__(self, "axis", axis)
        object.__setattr__(self, "margin", _margin(self.margin, "Cylinder.margin"))

    def __str__(self):
        axis = "None" if self.axis is None else _fmt(self.axis)
        return (f"Cylinder(center={_fmt(self.center)}, radius={self.radius:.4g}, axis={axis}, "
                f"margin={self.margin:.4g})")

    @property
    def extent(self) -> float:
        return self.radius + self.margin

    def _reference_point(self, x):
        if self.axis is None:
            return np.broadcast_to(self.center, x.shape)
        return self.center + np.outer((x - self.center) @ self.axis, self.axis)

    def _radial(self, x):
        return x - self._reference_point(x)

    def _gamma(self, x):
        return np.linalg.norm(self._radial(x), axis=1) / self.extent

    def _normal(self, x):
        return _unit(self._radial(x))

    def _signed_distance(self, x):
        return np.linalg.norm(self._radial(x), axis=1) - self.extent


def as_obstacles(obstacles) -> list[Obstacle]:
    """``obstacles`` (one obstacle or an iterable of them) as a checked list."""
    if isinstance(obstacles, Obstacle):
        return [obstacles]
    try:
        items = list(obstacles)
    except TypeError:
        raise NCDSError(f"obstacles must be a list of Sphere, Ellipsoid or Cylinder, got "
                        f"{type(obstacles).__name__}") from None
    for k, obs in enumerate(items):
        if not isinstance(obs, Obstacle):
            raise NCDSError(f"obstacles[{k}] is a {type(obs).__name__}, expected a Sphere, "
                            f"Ellipsoid or Cylinder")
    return items


def _states(obstacles: list[Obstacle], x, name: str) -> tuple[np.ndarray, bool]:
    if not obstacles:
        dim = np.shape(x)[-1] if np.ndim(x) >= 1 else 1
        return as_states(x, dim, name)
    dim = obstacles[0].dim
    for k, obs in enumerate(obstacles):
        if obs.dim != dim:
            raise NCDSError(f"obstacles[{k}] is {obs.dim}-D but obstacles[0] is {dim}-D")
    return as_states(x, dim, name)


def _require_free(obstacles: list[Obstacle], x: np.ndarray, gammas: np.ndarray, name: str,
                  single: bool, floors=None):
    """Refuse a state with Γ below 1 (the inflated boundary), or below ``floors`` (K,) where given."""
    floors = np.ones(len(obstacles)) if floors is None else np.asarray(floors)
    inside = gammas < floors[:, None] - GAMMA_TOLERANCE
    if not np.any(inside):
        return
    k, b = (int(i) for i in np.argwhere(inside)[0])
    depth = -float(obstacles[k]._signed_distance(x[b:b + 1])[0])
    label = name if single else f"{name}[{b}]"
    raise NCDSError(f"{label} = {_fmt(x[b])} is inside obstacles[{k}] = {obstacles[k]}: "
                    f"Γ = {gammas[k, b]:.4g} < {floors[k]:.4g}, {depth:.4g} below its surface")


def check_free(obstacles, points, name: str = "point"):
    """Raise :class:`NCDSError` if any of ``points`` (D,) or (B, D) is inside an obstacle.

    Use it on a start or target before simulating; the message names the point and the
    obstacle and says how deep the point is.
    """
    obstacles = as_obstacles(obstacles)
    x, single = _states(obstacles, points, name)
    if obstacles:
        _require_free(obstacles, x, np.stack([o._gamma(x) for o in obstacles]), name, single)


def obstacle_weights(gammas) -> np.ndarray:
    """w_k = Π_{i≠k} (Γ_i − 1)/((Γ_k − 1) + (Γ_i − 1)) (Khansari-Zadeh & Billard 2012).

    ``gammas``: (K, B), all ≥ 1. w_k → 1 on the boundary of obstacle k while the others
    → 0; with one obstacle w = 1. A 0/0 ratio (a state on two boundaries at once) counts
    as 1, so every obstacle touched there gets full weight.
    """
    d = np.maximum(np.asarray(gammas, dtype=np.float64) - 1.0, 0.0)
    K = d.shape[0]
    w = np.ones_like(d)
    for k in range(K):
        for i in range(K):
            if i == k:
                continue
            total = d[k] + d[i]
            ratio = np.divide(d[i], total, out=np.ones_like(total), where=total > 0)
            w[k] *= ratio
    return w


def eigenvalues(gamma, reactivity: float = 1.0, weight=1.0) -> tuple[np.ndarray, np.ndarray]:
    """(λ_r, λ_τ) = (1 − w (1/Γ)^(1/ρ), 1 + w (1/Γ)^(1/ρ)) (paper eq. matrixD, w from KZB 2012)."""
    rho = positive(reactivity, "reactivity")
    s = np.asarray(weight) * np.asarray(gamma, dtype=np.float64) ** (-1.0 / rho)
    return 1.0 - s, 1.0 + s


def modulation_basis(obstacle: Obstacle, x) -> np.ndarray:
    """E(x) = [r, e₁ … e_{D−1}] (paper eq. matrixD): (B, D, D), or (D, D) for one state.

    The e_i are the last D − 1 columns of the Householder reflection that maps the first
    unit vector to ±n, an orthonormal basis of n⊥.
    """
    arr, single = as_states(x, obstacle.dim, "x")
    n = obstacle._normal(arr)
    r = _unit(arr - obstacle._reference_point(arr))
    sign = np.where(n[:, 0] >= 0, 1.0, -1.0)
    w = n.copy()
    w[:, 0] += sign
    H = np.eye(obstacle.dim) - 2.0 * w[:, :, None] * w[:, None, :] / np.sum(w * w, axis=1)[:, None, None]
    E = np.concatenate([r[:, :, None], H[:, :, 1:]], axis=2)
    return E[0] if single else E


def _factor(r, n, lam_r, lam_t, v):
    """One obstacle's E D E⁻¹ = λ_τ I + (λ_r − λ_τ) r nᵀ/(nᵀr), with the tail effect removed."""
    lam_r = np.where(np.sum(n * v, axis=1) >= 0.0, 1.0, lam_r)
    D = r.shape[1]
    outer = r[:, :, None] * n[:, None, :] / np.sum(n * r, axis=1)[:, None, None]
    return lam_t[:, None, None] * np.eye(D) + (lam_r - lam_t)[:, None, None] * outer


def obstacles_velocity(weights: np.ndarray, velocities) -> np.ndarray:
    """ẋ_o = Σ_k w_k ẋ_o,k / Σ_k w_k (B, D): the obstacles' velocities by the weights w_k (K, B), so
    on obstacle k's boundary ẋ_o is its own (Khansari-Zadeh & Billard 2012, moving obstacles)."""
    w = weights / np.maximum(weights.sum(axis=0, keepdims=True), 1e-300)
    return np.einsum("kb,kd->bd", w, velocities)


def _modulation(obstacles, x, velocity, reactivity, velocities=None, target=None):
    obstacles = as_obstacles(obstacles)
    arr, single = _states(obstacles, x, "state")
    B, D = arr.shape
    v, v_single = as_states(velocity, D, "velocity")
    if v.shape[0] != B:
        if v.shape[0] != 1:
            raise NCDSError(f"velocity has {v.shape[0]} rows but state has {B}")
        v = np.repeat(v, B, axis=0)
    single = single and v_single
    G = np.broadcast_to(np.eye(D), (B, D, D)).copy()
    if not obstacles:
        positive(reactivity, "reactivity")
        return G, v, single
    if velocities is not None:
        velocities = np.asarray(velocities, dtype=np.float64)
        if velocities.shape != (len(obstacles), D) or not np.all(np.isfinite(velocities)):
            raise NCDSError(f"obstacle velocities must be {len(obstacles)} × {D} finite numbers (one per obstacle), "
                            f"got shape {velocities.shape}")
    gammas = np.stack([o._gamma(arr) for o in obstacles])
    # Inside an obstacle's margin (Γ between its core and 1) λ_r < 0 turns an inward velocity
    # outward; only the obstacle itself is refused.
    _require_free(obstacles, arr, gammas, "state", single, [o.core_gamma for o in obstacles])
    weights = obstacle_weights(np.maximum(gammas, 1.0))
    if target is not None:       # near the obstacles, f's direction turned towards the target
        v = turned_towards(arr, v, target, turning_weight(gammas, reactivity))
    moving = velocities is not None and np.any(velocities != 0)
    if moving:                   # modulate the velocity relative to the obstacles
        v_o = obstacles_velocity(weights, velocities)
        v = v - v_o
    lam_r, lam_t = eigenvalues(gammas, reactivity, weights)
    refs = np.stack([_unit(arr - o._reference_point(arr)) for o in obstacles])
    normals = np.stack([o._normal(arr) for o in obstacles])
    for k in reversed(range(len(obstacles))):
        M = _factor(refs[k], normals[k], lam_r[k], lam_t[k], v)
        v = np.einsum("bij,bj->bi", M, v)
        G = np.einsum("bij,bjk->bik", M, G)
    if moving:
        v = v + v_o
    return G, v, single


def modulation_matrix(obstacles, x, velocity, reactivity: float = 1.0) -> np.ndarray:
    """G(x) = E D E⁻¹ (paper eq. modulation) for the nominal ``velocity`` f(x).

    x, velocity: (D,) or (B, D) (one velocity may serve a batch). Returns (B, D, D), or
    (D, D) for one state; exactly I with no obstacles; several obstacles are combined as
    in the module docstring. G depends on f only through the tail tests nᵀf ≥ 0. A state
    inside an obstacle itself (not just its margin) raises :class:`NCDSError`.
    """
    G, _, single = _modulation(obstacles, x, velocity, reactivity)
    return G[0] if single else G


def modulate(obstacles, x, velocity, reactivity: float = 1.0, velocities=None, target=None) -> np.ndarray:
    """The modulated velocity x̂̇ = G(x) f(x) (paper eq. modulation): (B, D), or (D,).

    ``velocities`` (K, D), the obstacles' own velocities, makes them moving obstacles:
    x̂̇ = G(x)(f(x) − ẋ_o) + ẋ_o, with ẋ_o their weighted velocity (``obstacles_velocity``) and
    G's tail test made on f − ẋ_o (Khansari-Zadeh & Billard 2012). On obstacle k's boundary
    the velocity relative to it has no inward normal part, so it still cannot be entered.

    ``target`` (D,), the field's attractor x*, first turns f's direction towards x* near the
    obstacles (``safety.convergence``), so the modulated field has no stable point on a
    boundary where f's tangential part changes sign (None: f as it is)."""
    _, v, single = _modulation(obstacles, x, velocity, reactivity, velocities, target)
    return v[0] if single else v


def clearance(obstacles, x) -> np.ndarray:
    """Distance from x to the nearest (inflated) obstacle surface, negative inside: (B,).

    Exact for spheres and cylinders; for ellipsoids the nearest surface point is found by
    bisection on its 1-D Lagrange condition (exact to rounding). +inf with no obstacles.
    """
    obstacles = as_obstacles(obstacles)
    arr, single = _states(obstacles, x, "x")
    if not obstacles:
        d = np.full(arr.shape[0], np.inf)
    else:
        d = np.min(np.stack([o._signed_distance(arr) for o in obstacles]), axis=0)
    return d[0] if single else d

