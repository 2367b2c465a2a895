"""Funnel samples: demonstrated velocities plus a pull back toward the demonstrations.

Velocity MSE only sees the demonstrations, so nothing tells the field what to do a few
millimetres beside them. Each sample (x_i, ẋ_i) gets ``copies`` displaced twins

    x' = x_i + δ,   ẋ' = ẋ_i − k δ,   δ ~ N(0, σ² I),

which ask curves that start beside a demonstration to move with it while closing the gap
at rate k (in model units: σ is a fraction of the demos' largest distance to the target;
k = ``rate`` / T, T the mean demonstration duration). The twins are drawn once, seeded, so
the loss of an epoch does not jitter and early stopping sees a steady signal. This shapes
the field off the data only; a certified model contracts whatever it is trained on.
"""

import numpy as np


def funnel_samples(x: np.ndarray, xdot: np.ndarray, sigma: float, rate: float, duration: float,
                   copies: int = 1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(x, ẋ) with ``copies`` displaced twins of every sample appended (module docstring)."""
    if sigma <= 0 or copies < 1:
        return x, xdot
    rng = np.random.default_rng(seed)
    delta = rng.normal(scale=sigma, size=(copies,) + x.shape)
    k = rate / duration
    twins_x = (x[None] + delta).reshape(-1, x.shape[1])
    twins_v = (xdot[None] - k * delta).reshape(-1, x.shape[1])
    return np.concatenate([x, twins_x]), np.concatenate([xdot, twins_v])
