"""The one way a skill enters a Drake Diagram: ``skill_system(skill, rate)`` (``skill_base``)."""

from ncds_drake.errors import NCDSError
from ncds_drake.skills.base import SkillBase
from ncds_drake.systems.conditional_system import ConditionalSkillSystem
from ncds_drake.systems.field_system import VelocityFieldSystem
from ncds_drake.systems.latent_system import LatentSkillSystem
from ncds_drake.systems.safety_system import ModulatedSkillSystem
from ncds_drake.systems.skill_base import SkillSystem


def skill_system(skill, rate: float | None = None, *, hold: str = "first", compile: bool = False,
                 on_fault: str = "raise", condition_rate: float | None = None) -> SkillSystem:
    """The Drake system of a skill of any kind: input ``state``, output ``velocity``.

    Arguments:
        skill: A :class:`~ncds_drake.skills.SkillBase` (``load_skill`` reads any file).
        rate: Updates per second [Hz], the velocity held between them (default by kind,
            ``DEFAULT_RATE``).
        hold: A conditional skill's condition: encoded at t = 0 only (``first``, the
            paper's) or every update (``live``).
        condition_rate: With ``hold="live"``, encode the condition once per frame of this
            rate [Hz] (a camera's) instead of at every update.
        compile: Run a latent or modulated skill's query from its AOTInductor package, a
            plain default skill's from its native library (``Skill.compile``).
        on_fault: A bad input or result raises (``"raise"``) or latches the safe stop, a
            zero velocity and ``fault`` = 1.0 (``"stop"``; ``ncds_drake.systems.fault``).

    Returns:
        A ``VelocityFieldSystem`` (plain), ``LatentSkillSystem`` (latent; also
        ``latent_state``, ``manifold_distance``), ``ConditionalSkillSystem`` (conditional and
        conditional-latent: a ``condition`` input) or ``ModulatedSkillSystem`` (modulated: an
        ``obstacles`` input).
    """
    if not isinstance(skill, SkillBase):
        raise NCDSError(f"skill_system takes a skill (an ncds_drake.skills.SkillBase: load one with load_skill), "
                        f"got {type(skill).__name__}")
    if skill.kind == "modulated":
        return ModulatedSkillSystem(skill, rate, compile=compile, on_fault=on_fault)
    if skill.is_conditional:
        return ConditionalSkillSystem(skill, rate, hold, on_fault=on_fault, condition_rate=condition_rate)
    if skill.is_latent:
        return LatentSkillSystem(skill, rate, compile=compile, on_fault=on_fault)
    return VelocityFieldSystem(skill, rate, on_fault=on_fault, compile=compile)
