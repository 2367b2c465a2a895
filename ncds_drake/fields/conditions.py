"""Condition encoders: the task variable ϖ a conditional NCDS sees (paper Sec. CNCDS).

Each encoder checks a raw condition (:meth:`check`, a clear :class:`NCDSError` naming what
was expected) and maps it to an :class:`Encoded`: the embedding fed to J_θ([x, ϖ]) with
the state, and, for tasks with classes, the class logits. Three kinds:

- ``vector``: a plain vector of R numbers (e.g. a target [x*, y*] or a shape value),
  standardised with the training conditions' mean and spread;
- ``label``: a task index k in 0..K−1 through a learned embedding table (E entries);
- ``image``: an RGB image (H, W, 3) uint8 through a frozen backbone (``backbones.py``) and a
  trained fully connected head to E entries, plus a linear classifier on the embedding
  whose logits the cross-entropy loss L_CE = −Σ y_k log ŷ_k trains (paper Sec. vision-based
  grasp-and-drop: ResNet18 features → one 1000-node layer → a 3-D embedding).
"""

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.fields.backbones import make_backbone

KINDS = ("vector", "label", "image")


@dataclass
class ConditionConfig:
    """What the condition is and how it is encoded (saved inside the skill file)."""

    kind: str = "vector"
    size: int = 1                   # vector: R entries; label, image: K classes
    embedding: int = 3              # E, the embedding of a label or an image (a vector is its own)
    image_shape: tuple = (64, 64, 3)  # (H, W, 3) of an image condition
    backbone: str = "small-cnn"
    head_hidden: int = 1000         # the fully connected head's single hidden layer
    ce_weight: float = 1.0          # weight of L_CE in the training loss (image)
    center: list = field(default_factory=list)   # vector: standardisation, fitted on the training conditions
    scale: list = field(default_factory=list)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise NCDSError(f"unknown condition kind {self.kind!r}; expected one of {KINDS}")
        for name in ("size", "embedding", "head_hidden"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise NCDSError(f"condition {name} must be a positive integer, got {getattr(self, name)!r}")
        if self.kind != "vector" and self.size < 2:
            raise NCDSError(f"a {self.kind} condition needs at least 2 classes, got {self.size}")
        self.image_shape = tuple(int(s) for s in self.image_shape)
        if len(self.image_shape) != 3 or self.image_shape[2] != 3 or min(self.image_shape[:2]) < 8:
            raise NCDSError(f"image_shape must be (H, W, 3) with H, W >= 8, got {self.image_shape}")
        if not self.ce_weight >= 0:
            raise NCDSError(f"ce_weight must be >= 0, got {self.ce_weight}")
        self.center, self.scale = [float(c) for c in self.center], [float(s) for s in self.scale]

    @property
    def out_dim(self) -> int:
        """C, the entries of the embedding the field's networks see."""
        return self.size if self.kind == "vector" else self.embedding

    def to_dict(self) -> dict:
        d = asdict(self)
        d["image_shape"] = list(self.image_shape)
        return d


@dataclass
class Encoded:
    """An encoded batch of conditions: the embedding (B, C) and, with classes, logits (B, K)."""

    embedding: torch.Tensor
    logits: torch.Tensor | None = None

    def weights(self) -> torch.Tensor | None:
        """Class probabilities softmax(logits) (B, K), or None without classes."""
        return None if self.logits is None else torch.softmax(self.logits, dim=-1)


class VectorEncoder(nn.Module):
    """ϖ ↦ (ϖ − m) / s, with m and s the training conditions' mean and spread."""

    def __init__(self, config: ConditionConfig):
        super().__init__()
        R = config.size
        center = torch.tensor(config.center or [0.0] * R, dtype=torch.float32)
        scale = torch.tensor(config.scale or [1.0] * R, dtype=torch.float32)
        if center.shape != (R,) or scale.shape != (R,) or not bool(torch.all(scale > 0)):
            raise NCDSError(f"a vector condition's center and scale must be {R} numbers (scale > 0)")
        self.register_buffer("center", center)
        self.register_buffer("scale", scale)

    def forward(self, condition: torch.Tensor) -> Encoded:
        return Encoded((condition - self.center) / self.scale)


class LabelEncoder(nn.Module):
    """k ↦ a learned embedding e_k (E entries); the logits are one-hot (the label is known)."""

    def __init__(self, config: ConditionConfig):
        super().__init__()
        self.table = nn.Embedding(config.size, config.embedding)
        self.classes = config.size

    def forward(self, condition: torch.Tensor) -> Encoded:
        one_hot = nn.functional.one_hot(condition.long(), self.classes).to(self.table.weight.dtype)
        return Encoded(self.table(condition.long()), logits=torch.log(one_hot.clamp_min(1e-30)))


class ImageEncoder(nn.Module):
    """image ↦ head(backbone(image)) (E entries), the backbone frozen; logits = classifier(embedding)."""

    def __init__(self, config: ConditionConfig):
        super().__init__()
        self.backbone = make_backbone(config.backbone)
        self.head = nn.Sequential(nn.Linear(self.backbone.features, config.head_hidden), nn.ReLU(),
                                  nn.Linear(config.head_hidden, config.embedding))
        self.classifier = nn.Linear(config.embedding, config.size)
        self.register_buffer("feature_mean", torch.zeros(self.backbone.features))
        self.register_buffer("feature_scale", torch.ones(self.backbone.features))

    def fit_feature_normalisation(self, features: torch.Tensor) -> None:
        """Standardise the head's input with the training images' feature mean and spread
        (fixed afterwards, saved with the skill): the head then trains at any backbone's scale."""
        self.feature_mean.copy_(features.mean(dim=0))
        self.feature_scale.copy_(features.std(dim=0).clamp_min(1e-3 * float(features.std()) + 1e-12))

    def train(self, mode: bool = True):
        super().train(mode)
        self.backbone.eval()   # frozen: never in training mode
        return self

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """The frozen backbone's features (B, F) of uint8 images (B, H, W, 3)."""
        with torch.no_grad():
            x = images.permute(0, 3, 1, 2).to(self.head[0].weight.dtype) / 255.0
            return self.backbone(x)

    def from_features(self, features: torch.Tensor) -> Encoded:
        """The trained part: embedding and logits from backbone features (training uses this
        on features computed once, since the backbone never changes)."""
        embedding = self.head((features - self.feature_mean) / self.feature_scale)
        return Encoded(embedding, logits=self.classifier(embedding))

    def forward(self, condition: torch.Tensor) -> Encoded:
        return self.from_features(self.features(condition))


def make_encoder(config: ConditionConfig) -> nn.Module:
    return {"vector": VectorEncoder, "label": LabelEncoder, "image": ImageEncoder}[config.kind](config)


def check_condition(config: ConditionConfig, condition, batch: int | None = None) -> tuple[torch.Tensor, bool]:
    """A raw condition as a batched tensor and whether it was a single one; NCDSError for a
    wrong size, type, shape, dtype or value. ``batch``: the states' count it must match
    (a single condition is repeated for every state)."""
    if condition is None:
        raise NCDSError(f"this is a conditional skill: give a {_expected(config)}")
    if config.kind == "vector":
        try:
            arr = np.asarray(condition, dtype=np.float64)
        except (TypeError, ValueError):
            raise NCDSError(f"the condition must be numeric: a {_expected(config)}") from None
        single = arr.ndim <= 1
        arr = arr.reshape(1, -1) if single else arr
        if arr.ndim != 2 or arr.shape[1] != config.size:
            raise NCDSError(f"the condition has shape {np.shape(condition)}; expected a {_expected(config)}")
        if not np.all(np.isfinite(arr)):
            raise NCDSError("the condition contains NaN or inf")
        tensor = torch.from_numpy(arr).float()
    elif config.kind == "label":
        arr = np.asarray(condition)
        if arr.dtype.kind not in "iu" and not (arr.dtype.kind == "f" and np.all(np.isfinite(arr))
                                              and np.all(arr == np.round(arr))):
            raise NCDSError(f"the condition must be an integer task label; got {condition!r} "
                            f"(expected a {_expected(config)})")
        single = arr.ndim == 0
        arr = arr.reshape(-1).astype(np.int64)
        if np.any((arr < 0) | (arr >= config.size)):
            raise NCDSError(f"task label {arr.tolist()} out of range; expected a {_expected(config)}")
        tensor = torch.from_numpy(arr)
    else:
        arr = np.asarray(condition)
        H, W, _ = config.image_shape
        if arr.dtype != np.uint8:
            raise NCDSError(f"the image has dtype {arr.dtype}; expected uint8 RGB, a {_expected(config)}")
        single = arr.ndim == 3
        arr = arr[None] if single else arr
        if arr.ndim != 4 or arr.shape[1:] != (H, W, 3):
            raise NCDSError(f"the image has shape {np.shape(condition)}; expected a {_expected(config)}")
        tensor = torch.from_numpy(np.ascontiguousarray(arr))
    if batch is not None and len(tensor) != batch:
        if len(tensor) != 1:
            raise NCDSError(f"{len(tensor)} conditions for {batch} states; give one condition or one per state")
        tensor = tensor.expand(batch, *tensor.shape[1:])
    return tensor, single


def _expected(config: ConditionConfig) -> str:
    if config.kind == "vector":
        return f"vector condition of {config.size} number(s), shape ({config.size},) or (B, {config.size})"
    if config.kind == "label":
        return f"task label: an integer in 0..{config.size - 1}"
    H, W, _ = config.image_shape
    return f"uint8 RGB image of shape ({H}, {W}, 3) or a batch (B, {H}, {W}, 3)"
