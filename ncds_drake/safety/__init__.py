"""Obstacle avoidance: modulation matrices in the ambient space (``modulation``), and
Riemannian safety regions in a latent skill's latent space: the decoder's pullback metric
(``riemann``), the scaled-distance field and its modulation (``field``), the calibration
of α (``calibration``) and geodesic guides for the tangential field (``guides``)."""

from ncds_drake.safety.field import SafetyConfig, SafetyField

__all__ = ["SafetyConfig", "SafetyField"]
