"""Turning a velocity towards the target near obstacles, before modulation.

Modulation (``safety.modulation``) keeps a convex obstacle impenetrable, but it cannot move a
point on the boundary where the field's tangential part changes sign from one side of the
obstacle to the other: there G f = 0. A linear field towards the target x* has no such stable
point: on the boundary its tangential part points away from the one line through x* and the
obstacle's reference point, a saddle (Huber, Billard & Slotine 2019). A learned contracting
field converges onto its demonstrations, so around an obstacle placed on a demonstrated path
its tangential parts point towards the path from both sides, and a hand coming along the path
stops on the obstacle's upstream boundary.

So, near the obstacles, the velocity's direction is turned towards the convergence direction
c(x) = (x* − x)/‖x* − x‖ before it is modulated, keeping its speed (after Huber, Billard &
Slotine 2022, "Avoidance of concave obstacles through rotation of nonlinear dynamics", which
rotates a nonlinear field towards a convergence dynamics near obstacles):

    f̃ = ‖f‖ slerp(f/‖f‖, c; b),  b(x) = max_k (1/Γ_k(x))^(2/ρ) ∈ (0, 1],

b = 1 on every boundary (the direction there is c's) and b → 0 away from the obstacles (f's
own direction). slerp(a, c; b) = (sin((1 − b)φ) a + sin(bφ) c)/sin φ, cos φ = a·c, is the
great-circle interpolation, so no blend of opposite vectors cancels the speed; where a and c
are (anti)parallel to 1e-9 the direction is left as a. Far from the obstacles (b ≈ 0) the
field, and its contraction, are unchanged; near them the turned field is not a contraction
certificate (neither is the modulation itself).
"""

import numpy as np

from ncds_drake.errors import NCDSError

PARALLEL = 1e-9     # sin φ below this: a and c (anti)parallel, the direction left as it is


def turning_weight(gammas: np.ndarray, reactivity: float) -> np.ndarray:
    """b = max_k (1/Γ_k)^(2/ρ) (B,) from the obstacles' Γ (K, B), each ≥ 1 (module docstring)."""
    return np.max(np.maximum(gammas, 1.0) ** (-2.0 / reactivity), axis=0)


def turned_towards(x: np.ndarray, velocity: np.ndarray, target: np.ndarray, b: np.ndarray) -> np.ndarray:
    """f̃ = ‖f‖ slerp(f/‖f‖, (x* − x)/‖x* − x‖; b) (B, D) for states x, velocities f (B, D),
    the target x* (D,) and weights b (B,) (module docstring); at the target itself, f."""
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (x.shape[1],) or not np.all(np.isfinite(target)):
        raise NCDSError(f"the target must be {x.shape[1]} finite numbers, got shape {target.shape}")
    speed = np.linalg.norm(velocity, axis=1, keepdims=True)
    to_target = target - x
    distance = np.linalg.norm(to_target, axis=1, keepdims=True)
    a = np.divide(velocity, speed, out=np.zeros_like(velocity), where=speed > 0)
    c = np.divide(to_target, distance, out=np.zeros_like(to_target), where=distance > 0)
    cos = np.clip(np.sum(a * c, axis=1, keepdims=True), -1.0, 1.0)
    phi = np.arccos(cos)
    sin = np.sin(phi)
    turn = (sin > PARALLEL) & (speed > 0) & (distance > 0)
    safe = np.where(turn, sin, 1.0)
    b = np.asarray(b, dtype=np.float64)[:, None]
    direction = (np.sin((1.0 - b) * phi) * a + np.sin(b * phi) * c) / safe
    return np.where(turn, speed * direction, velocity)
