"""Projection onto the decoder's manifold: the latent points whose decodings are nearest to
given ambient positions (an obstacle's centre, the points of a scene placed on the data)."""

import numpy as np
import torch


def project_to_manifold(skill, points, z0, entries: slice = slice(0, 3), iterations: int = 300,
                        lr: float = 0.02) -> np.ndarray:
    """argmin_z ‖μ(z)[entries] − p‖² for each row p of ``points`` (K, P), by Adam from the
    codes ``z0`` (K, d); returns the codes (K, d). The points need not lie on the manifold:
    the result is the code of their nearest decoded position (a local minimum near z0)."""
    target = torch.as_tensor(np.atleast_2d(points), dtype=skill.dtype)
    z = torch.as_tensor(np.atleast_2d(z0), dtype=skill.dtype).clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    with torch.enable_grad():
        for _ in range(int(iterations)):
            opt.zero_grad()
            ((skill.vae.decode(z)[:, entries] - target) ** 2).sum().backward()
            opt.step()
    return z.detach().double().numpy()
