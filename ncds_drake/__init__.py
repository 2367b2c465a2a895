"""ncds-drake: Neural Contractive Dynamical Systems (NCDS) as a toolbox.

The core (this package) is plain PyTorch/numpy and never imports Drake; the Drake
layer lives in :mod:`ncds_drake.systems`. A :class:`~ncds_drake.skill.Skill` is the one
object that passes between them.
"""

__version__ = "0.1.0"

from ncds_drake.errors import NCDSError, SkillFileError  # noqa: E402
from ncds_drake.ncds import NCDS, NCDSConfig  # noqa: E402
from ncds_drake.skill import Skill  # noqa: E402
from ncds_drake.train import TrainConfig, train_skill  # noqa: E402

__all__ = ["NCDS", "NCDSConfig", "NCDSError", "Skill", "SkillFileError", "TrainConfig",
           "train_skill", "__version__"]
