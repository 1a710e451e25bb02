"""The skills of the simulation, registered in one place.

======================  ============================================================
``close-box``           close the lid of an open box (:mod:`.close_box`)
``pour``                pour pellets from a held cup into a bowl (:mod:`.pour`)
======================  ============================================================

Adding a skill: build a :class:`Skill` record (objects, colour, posture, teacher script, scene
binding with its oracle) and :func:`register_skill` it; ``make_env(name)``, the teacher and the
command line then know it. See the tutorial docs/site/tutorials/your-own-skill.md.
"""

from __future__ import annotations

from .base import OracleResult, OutcomeBins, Posture, Skill, SkillScene
from .close_box import CLOSE_BOX
from .pour import POUR

__all__ = [
    "SKILLS",
    "OracleResult",
    "OutcomeBins",
    "Posture",
    "Skill",
    "SkillScene",
    "get_skill",
    "register_skill",
]

#: The registry: skill name -> Skill.
SKILLS: dict[str, Skill] = {}


def register_skill(skill: Skill, replace: bool = False) -> Skill:
    """Make a skill known to ``make_env``, the teacher and the command line.

    Raises
    ------
    ValueError
        If a skill of that name is registered already (unless ``replace``).
    """
    if skill.name in SKILLS and not replace:
        raise ValueError(f"a skill named {skill.name!r} is registered already")
    SKILLS[skill.name] = skill
    return skill


def get_skill(name: str) -> Skill:
    """The registered skill of that name; a ValueError naming the known ones otherwise."""
    try:
        return SKILLS[name]
    except KeyError:
        raise ValueError(f"expected skill in {tuple(SKILLS)}, got {name!r}") from None


register_skill(CLOSE_BOX)
register_skill(POUR)
