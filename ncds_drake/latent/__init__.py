"""The latent model: a VAE whose decoder is an injective flow (``vae``), the spline flows it
is made of (``flows``), and orientations on the first cover of SO(3) / S³ (``lie``)."""

from ncds_drake.latent.vae import LatentVAE, VAEConfig

__all__ = ["LatentVAE", "VAEConfig"]
