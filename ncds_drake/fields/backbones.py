"""Frozen image backbones for the image condition encoder (paper Sec. vision-based grasp-and-drop).

- ``small-cnn`` (default): three strided convolutions and a 4×4 average pool, 1024
  features that keep where things are in the image. Its weights are fixed by a seed and
  saved in every skill that uses it, so a skill file is complete on its own.
- ``torchvision:NAME`` (e.g. ``torchvision:resnet18``, the paper's): a torchvision model
  with its default pretrained weights, only when torchvision is installed and the weight
  file is already in the local torch hub cache. Nothing is downloaded: a missing file is an
  :class:`NCDSError` that names where it was looked for.

A backbone maps float images (B, 3, H, W) in [0, 1] to features (B, F) and is never trained.
"""

from pathlib import Path

import torch
from torch import nn

from ncds_drake.errors import NCDSError

BACKBONES = ("small-cnn", "torchvision:NAME")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class SmallCNN(nn.Module):
    """conv 5×5/2 (16) → conv 3×3/2 (32) → conv 3×3/2 (64), ReLU, 4×4 average pool: 1024 features."""

    def __init__(self, seed: int = 0):
        super().__init__()
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        self.net = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten())
        torch.random.set_rng_state(generator_state)
        self.features = 64 * 16

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images - 0.5)


class TorchvisionBackbone(nn.Module):
    """A torchvision classifier with its local pretrained weights; ImageNet normalisation inside."""

    def __init__(self, name: str):
        super().__init__()
        try:
            import torchvision
        except ImportError:
            raise NCDSError(f"backbone 'torchvision:{name}' needs torchvision, which is not installed; "
                            "use the default 'small-cnn'") from None
        try:
            weights = torchvision.models.get_model_weights(name).DEFAULT
        except (ValueError, KeyError):
            raise NCDSError(f"torchvision has no model {name!r} with pretrained weights") from None
        file = Path(torch.hub.get_dir()) / "checkpoints" / Path(weights.url).name
        if not file.is_file():
            raise NCDSError(f"the weights of torchvision:{name} are not present locally (looked for {file}); "
                            "ncds-drake never downloads weights at run time: place the file there first")
        self.net = torchvision.models.get_model(name, weights=None)
        self.net.load_state_dict(torch.load(file, map_location="cpu", weights_only=True))
        self.features = int(self.net(torch.zeros(1, 3, 64, 64)).shape[-1])
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net((images - self.mean) / self.std)


def make_backbone(name: str) -> nn.Module:
    """The frozen backbone ``name`` (see the module docstring), in eval mode, no gradients."""
    if name == "small-cnn":
        backbone = SmallCNN()
    elif name.startswith("torchvision:") and name.partition(":")[2]:
        backbone = TorchvisionBackbone(name.partition(":")[2])
    else:
        raise NCDSError(f"unknown backbone {name!r}; expected one of {BACKBONES}")
    for p in backbone.parameters():
        p.requires_grad_(False)
    return backbone.eval()
