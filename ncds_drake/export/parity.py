"""Parity of an exported field with its skill, on random states of the demonstrations' box.

The reference is the skill's own query in float64 (``skill.to(torch.float64).velocity``):
for the default plain skill that is ``skill.velocity`` itself (its numpy float64 path). A
float32 torch query (latent skills, the paper's NCDS) carries its own round-off, up to about
1e-4 relative through a spline chart's inverse; the export computes in float64, so it is
checked against the same weights in float64, not against that round-off.
"""

import numpy as np
import torch

from ncds_drake.evaluation.metrics import enlarge

STATES = 1000       # random states of the check
ENLARGE = 0.5       # the demonstrations' bounding box grown by 50%
TOLERANCE = 1e-5    # largest relative error an export may have
FLOOR = 1e-3        # ‖ẋ‖ below FLOOR × the median speed counts as FLOOR × the median (the equilibrium)


def parity_states(skill, count: int = STATES, seed: int = 0) -> np.ndarray:
    """``count`` uniform random states (count, D) of the demonstrations' box grown by 50%."""
    lo, hi = enlarge(*skill.dataset.bounds(), ENLARGE)
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, skill.dim))


def reference_velocity(skill, states: np.ndarray) -> np.ndarray:
    """ẋ of the skill at ``states``, computed in float64 (module docstring)."""
    return skill.to(torch.float64).velocity(states)


def relative_error(velocity: np.ndarray, reference: np.ndarray) -> float:
    """max over states of ‖v − v_ref‖ / ‖v_ref‖, the denominator at least FLOOR × the median
    ‖v_ref‖ (so a state at the equilibrium, where v_ref = 0, is judged by the field's scale);
    inf when any exported velocity is not finite."""
    if not np.all(np.isfinite(velocity)):
        return float("inf")
    speed = np.linalg.norm(reference, axis=-1)
    denominator = np.maximum(speed, FLOOR * np.median(speed))
    return float(np.max(np.linalg.norm(velocity - reference, axis=-1) / denominator))
