"""The configuration of one velocity-field model (saved inside the skill file).

``FieldConfig.model`` names the model: the paper's ``ncds`` (``ncds.py``), the certified
``metric`` (``contraction_metric.py``) and ``potential`` (``potential.py``), or the
ablation baselines ``mlp`` and ``node`` (``baselines.py``). The NCDS options (regulariser,
Jacobian form, anchor, integrator) apply to ``ncds`` only; the ``chart_*`` options to
``metric`` only; ``dim``, ``hidden`` and ``epsilon`` (the certified models' rate μ) to all.

A bare ``FieldConfig(dim)`` is the paper's NCDS. What a user gets without options — from
``train_skill(dataset)`` and ``ncds-drake train`` — is :func:`default_config`: the
certified ``metric`` model, whose contraction holds for the field the code computes.
"""

import math
from dataclasses import asdict, dataclass

from ncds_drake.errors import NCDSError
from ncds_drake.fields.contraction import ACTIVATIONS
from ncds_drake.fields.integrate import ODEINT_METHODS
from ncds_drake.fields.regularisation import REGULARISERS

ANCHORS = ("target", "learned", "pinned")
JACOBIANS = ("symmetric", "asymmetric", "unconstrained")
MODELS = ("ncds", "mlp", "node", "potential", "metric")
CHARTS = ("coupling", "spline")
MAX_NODES = 1024          # Gauss–Legendre nodes K: exact to degree 2K − 1 (K = 8 agreed with dopri5 to 1e-8)
MAX_WEIGHTS = 10 ** 8     # weights of the networks (400 MB in float32): a guard against a typo, not a model limit
RATE = 4.0  # the default certified rate μ of ``default_config``, per mean demonstration duration
RADIAL = 2.0  # the default start β of the metric chart's radial term (``default_config``)


@dataclass
class FieldConfig:
    """Architecture and numerics of one field model (module docstring)."""

    dim: int
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    epsilon: float = 1e-2           # ε of eq. Jacobian_simple (the start value when learned)
    regulariser: str = "constant"   # see regularisation.py
    beta: float = 0.1               # weight β of the spread loss
    spread_cap: float = 2.0         # cap c of the spread loss (model units, 1/s)
    epsilon_floor: float = 1e-10    # lower bound of a learned ε (paper: 1e-10)
    jacobian: str = "symmetric"     # "symmetric", "asymmetric" (plus a skew part) or "unconstrained"
    model: str = "ncds"             # "ncds", the certified "potential" / "metric", or the baselines "mlp" / "node"
    anchor: str = "target"          # "target", "learned" or "pinned"
    integrator: str = "quadrature"  # "quadrature" or a torchdiffeq method ("dopri5", "rk4", …)
    nodes: int = 16                 # Gauss–Legendre nodes K (or fixed steps for rk4/euler)
    rtol: float = 1e-7              # odeint tolerances, adaptive methods only
    atol: float = 1e-9
    condition_dim: int = 0          # C: entries of the condition embedding ϖ the networks see
    chart: str = "coupling"         # metric: the chart ψ, "coupling" (fields/coupling.py) or "spline" (zuko)
    chart_layers: int = 8           # coupling layers of ψ
    chart_width: int = 64           # random features and hidden units of each coupling's conditioner
    chart_bandwidth: float = 0.5    # length scale of the random features (model units)
    chart_regularisation: float = 0.03  # weight λ of the chart's near-isometry penalty (contraction_metric.py)
    chart_radial: float = 0.0       # start value of β of the chart's radial term (fields/radial.py); 0 = off

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        if self.dim < 1:
            raise NCDSError(f"dim must be >= 1, got {self.dim}")
        if not self.hidden or min(self.hidden) < 1:
            raise NCDSError(f"hidden layers must be positive widths, got {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise NCDSError(f"unknown activation {self.activation!r}; expected one of {sorted(ACTIVATIONS)}")
        if not self.epsilon > 0:
            raise NCDSError(f"epsilon must be > 0 for Ĵ to be negative definite, got {self.epsilon}")
        if self.regulariser not in REGULARISERS:
            raise NCDSError(f"unknown regulariser {self.regulariser!r}; expected one of {REGULARISERS}")
        if self.jacobian not in JACOBIANS:
            raise NCDSError(f"unknown Jacobian form {self.jacobian!r}; expected one of {JACOBIANS}")
        if self.model not in MODELS:
            raise NCDSError(f"unknown model {self.model!r}; expected one of {MODELS}")
        if self.jacobian == "asymmetric" and self.dim < 2:
            raise NCDSError("an asymmetric Jacobian needs D >= 2 (there is no skew-symmetric part in 1-D)")
        if not 0 < self.epsilon_floor <= self.epsilon:
            raise NCDSError(f"epsilon_floor must be in (0, epsilon={self.epsilon}], got {self.epsilon_floor}")
        if not (self.beta >= 0 and self.spread_cap > 0):
            raise NCDSError(f"beta must be >= 0 and spread_cap > 0, got {self.beta} and {self.spread_cap}")
        if self.anchor not in ANCHORS:
            raise NCDSError(f"unknown anchor {self.anchor!r}; expected one of {ANCHORS}")
        if self.integrator != "quadrature" and self.integrator not in ODEINT_METHODS:
            raise NCDSError(f"unknown integrator {self.integrator!r}; expected 'quadrature' "
                            f"or one of {ODEINT_METHODS}")
        if not 1 <= self.nodes <= MAX_NODES:
            raise NCDSError(f"nodes must be in 1..{MAX_NODES}, got {self.nodes}")
        if not (math.isfinite(self.epsilon) and math.isfinite(self.beta)):
            raise NCDSError(f"epsilon and beta must be finite, got {self.epsilon} and {self.beta}")
        widths = (self.dim + self.condition_dim, *self.hidden, self.dim * self.dim)
        weights = sum(a * b for a, b in zip(widths, widths[1:])) + self.chart_layers * self.chart_width ** 2
        if weights > MAX_WEIGHTS:
            raise NCDSError(f"hidden {self.hidden} (or the chart's {self.chart_layers} × {self.chart_width}) make about "
                            f"{weights:.2g} weights, more than {MAX_WEIGHTS:.0e}: is a width mistyped?")
        if int(self.condition_dim) != self.condition_dim or self.condition_dim < 0:
            raise NCDSError(f"condition_dim must be an integer >= 0, got {self.condition_dim!r}")
        self.condition_dim = int(self.condition_dim)
        if self.chart not in CHARTS:
            raise NCDSError(f"unknown chart {self.chart!r}; expected one of {CHARTS}")
        if self.chart_layers < 1 or self.chart_width < 1 or not self.chart_bandwidth > 0 or self.chart_regularisation < 0:
            raise NCDSError(f"chart_layers and chart_width must be >= 1, chart_bandwidth > 0 and chart_regularisation "
                            f">= 0, got {self.chart_layers}, {self.chart_width}, {self.chart_bandwidth}, "
                            f"{self.chart_regularisation}")

        if not (math.isfinite(self.chart_radial) and self.chart_radial >= 0):
            raise NCDSError(f"chart_radial (the radial term's start β) must be finite and >= 0, got {self.chart_radial}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def default_config(dataset, **overrides) -> FieldConfig:
    """The product default for ``dataset``: the certified ``metric`` model with rate
    μ = RATE / T, T the demonstrations' mean duration, so every shape gets the same number
    of e-folds per demonstration whatever its speed, and the chart's radial term on
    (start β = RADIAL; ``overrides`` replace any field)."""
    options = {"model": "metric", **overrides}
    if options["model"] in ("metric", "potential") and "epsilon" not in overrides:
        options["epsilon"] = RATE / dataset.duration()
    if options["model"] == "metric":
        options.setdefault("chart_radial", RADIAL)
    return FieldConfig(dim=dataset.dim, **options)
