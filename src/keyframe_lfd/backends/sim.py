"""The simulation's backend: our MuJoCo world (:mod:`keyframe_lfd.sim`) and its skills.

Its skills are those of :data:`keyframe_lfd.sim.SKILLS` (``close-box``, ``pour``, and any that
:func:`keyframe_lfd.sim.register_skill` adds), named without a backend. Its robot runs under
every :class:`keyframe_lfd.run.Conditions`; it has no settings of its own (the conditions are
its settings); the scripted teacher demonstrates; its films show the side view next to the
overhead camera with the perceived segment drawn.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from keyframe_lfd.environment import Execution
from keyframe_lfd.layout import POSE, KeyframeLayout

__all__ = ["SimBackend"]


class SimBackend:
    """The :class:`keyframe_lfd.backends.Backend` of our simulation."""

    camera: str | None = None
    rerun: bool = True

    @property
    def skills_help(self) -> str:
        from keyframe_lfd.sim.skills import SKILLS

        return ", ".join(SKILLS)

    @property
    def kinds_help(self) -> str:
        from keyframe_lfd.sim.skills import SKILLS

        return "; ".join(f"{name}: {', '.join(s.kinds)}" for name, s in SKILLS.items())

    def check_skill(self, skill: str) -> None:
        from keyframe_lfd.sim.skills import get_skill

        get_skill(skill)

    def kinds(self, skill: str) -> tuple[str, ...]:
        from keyframe_lfd.sim.skills import get_skill

        return tuple(get_skill(skill).kinds)

    def layout(self, skill: str) -> KeyframeLayout:
        return POSE

    def topology(self, skill: str) -> str:
        return "ergodic"

    def settings(self, skill: str, changes: Mapping[str, Any] | None) -> None:
        if changes:
            raise ValueError(
                f"settings: the simulation's skills take none ({skill!r}: its robot conditions "
                f"are keyframe_lfd.run.Conditions); got {dict(changes)}"
            )
        return None

    def parse_settings(self, text: str) -> dict[str, Any]:
        if text.strip():
            raise ValueError(f"settings: the simulation's skills take none, got {text!r}")
        return {}

    def check_conditions(self, skill: str, conditions: Any) -> None:
        return None  # the conditions' own checks are all there is

    def make_env(self, skill: str, conditions: Any, settings: Any, camera: str | None) -> Any:
        if camera is not None:
            raise ValueError(
                f"camera: Meta-World's cameras; {skill} films its side and overhead views"
            )
        from keyframe_lfd.sim import make_env

        return make_env(skill, **conditions.env())

    def teacher_demos(
        self, skill: str, kind: str, n: int, rng: Any, env: Any, conditions: Any
    ) -> list[Any]:
        from keyframe_lfd.sim.teacher import generate_demos

        return generate_demos(skill, kind, n, rng=rng, env=env, config=conditions.teacher())

    def outcome_bins(self, skill: str) -> Any:
        from keyframe_lfd.sim.skills import get_skill

        return get_skill(skill).outcome

    def record(self, skill: str, settings: Any) -> dict[str, Any]:
        return {}

    def recorded_changes(self, config: Mapping[str, Any]) -> dict[str, Any]:
        return {}

    def record_rows(self, config: Mapping[str, Any]) -> list[tuple[str, str]]:
        return []  # the conditions are the run's own rows

    def film(self, env: Any, keyframes_robot: Any, path: Path, fps: float | None) -> Execution:
        """The side view next to the overhead camera's (segment drawn), ``fps`` 10 by default."""
        from keyframe_lfd.sim.video import render_execution, save_video

        fps = 10.0 if fps is None else fps
        frames, ex = render_execution(env, keyframes_robot, fps=fps)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        save_video(frames, path, fps=fps)
        return ex
