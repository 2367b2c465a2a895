"""Skills: the one contract (:class:`SkillBase`) and every kind that implements it.

Importing this package registers every kind with the loader, so :func:`load_skill` (or
``Skill.load``) reads any skill file.
"""

from ncds_drake.skills.base import SkillBase, load_skill
from ncds_drake.skills.conditional import BoundSkill, ConditionalSkill
from ncds_drake.skills.conditional_latent import ConditionalLatentSkill
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.skills.modulated import ModulatedSkill
from ncds_drake.skills.plain import Skill

__all__ = ["BoundSkill", "ConditionalLatentSkill", "ConditionalSkill", "LatentSkill", "ModulatedSkill", "Skill",
           "SkillBase", "load_skill"]
