"""ncds-drake: Neural Contractive Dynamical Systems (NCDS) as a toolbox.

The core (this package) is plain PyTorch/numpy and never imports Drake; the Drake layer
lives in :mod:`ncds_drake.systems`. A skill (:class:`~ncds_drake.skills.SkillBase`) is the
one object that passes between them.
"""

from ncds_drake.errors import NCDSError, SkillFileError  # noqa: E402
from ncds_drake.fields.config import FieldConfig  # noqa: E402
from ncds_drake.skills import SkillBase, load_skill  # noqa: E402
from ncds_drake.skills.plain import Skill  # noqa: E402
from ncds_drake.training.loop import TrainConfig  # noqa: E402
from ncds_drake.training.plain import train_skill  # noqa: E402
from ncds_drake.version import __version__  # noqa: E402,F401

__all__ = ["FieldConfig", "NCDSError", "Skill", "SkillBase", "SkillFileError", "TrainConfig", "load_skill",
           "train_skill", "__version__"]
