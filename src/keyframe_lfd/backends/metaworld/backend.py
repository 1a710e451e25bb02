"""Meta-World's backend: its v3 tasks with a scripted policy, named ``"metaworld:<task>"``.

The task's scripted expert is the teacher (:func:`expert_demos`), its Sawyer has no robot
conditions to change, its settings are a :class:`MetaWorldConfig` (recorded in a run folder's
``config.json`` under ``"metaworld"`` with Meta-World's version), its models are left-right,
and its films come from one of Meta-World's own cameras. Needs the ``metaworld`` extra.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from keyframe_lfd.environment import Execution
from keyframe_lfd.layout import KeyframeLayout

__all__ = ["CAMERA", "MetaWorldBackend"]

#: The camera of a Meta-World run's films when none is asked for (one of Meta-World's own).
CAMERA = "corner"
#: A run's before/after films keep a frame every this many steps.
FILM_STRIDE = 4


def _mw() -> Any:
    from keyframe_lfd.backends import metaworld

    return metaworld


class MetaWorldBackend:
    """The :class:`keyframe_lfd.backends.Backend` of Meta-World's tasks."""

    camera: str | None = CAMERA
    rerun: bool = False
    skills_help = "a Meta-World task, metaworld:<task> (its expert's demonstrations)"
    kinds_help = "metaworld:<task>: good, bad"

    @staticmethod
    def task(skill: str) -> str:
        """``"metaworld:box-close-v3"`` -> ``"box-close-v3"``."""
        return skill.partition(":")[2]

    def check_skill(self, skill: str) -> None:
        try:
            known = _mw().task_names()
        except ImportError as exc:
            raise ValueError(
                f"{skill}: Meta-World is not installed (pip install 'keyframe_lfd[metaworld]'): "
                f"{exc}"
            ) from None
        task = self.task(skill)
        if task not in known:
            raise ValueError(
                f"expected a Meta-World task with a scripted policy, got {task!r}; "
                f"the tasks: {', '.join(sorted(known))}"
            )

    def kinds(self, skill: str) -> tuple[str, ...]:
        return tuple(_mw().KINDS)

    def layout(self, skill: str) -> KeyframeLayout:
        return _mw().LAYOUT

    def topology(self, skill: str) -> str:
        return _mw().TOPOLOGY

    def settings(self, skill: str, changes: Mapping[str, Any] | None) -> Any:
        return _mw().MetaWorldConfig.from_settings(changes)

    def parse_settings(self, text: str) -> dict[str, Any]:
        return _mw().MetaWorldConfig.parse(text)

    def check_conditions(self, skill: str, conditions: Any) -> None:
        if conditions != type(conditions)():  # anything but the simulation's defaults
            raise ValueError(
                f"the robot-condition options are the simulation's; {skill}'s Sawyer has none, "
                f"got {conditions.describe()}"
            )

    def make_env(self, skill: str, conditions: Any, settings: Any, camera: str | None) -> Any:
        return _mw().make_env(self.task(skill), settings, camera=camera)

    def teacher_demos(
        self, skill: str, kind: str, n: int, rng: Any, env: Any, conditions: Any
    ) -> list[Any]:
        return _mw().expert_demos(env, kind, n, rng=rng)

    def outcome_bins(self, skill: str) -> None:
        return None  # info["success"] alone: no measurement to bin

    def record(self, skill: str, settings: Any) -> dict[str, Any]:
        return {
            "metaworld": {
                "config": settings.to_settings(),
                "version": _mw().metaworld_version(),
            }
        }

    def recorded_changes(self, config: Mapping[str, Any]) -> dict[str, Any]:
        return _mw().MetaWorldConfig.recorded_changes(config.get("metaworld"))

    def record_rows(self, config: Mapping[str, Any]) -> list[tuple[str, str]]:
        """Meta-World's version and the settings changed from the defaults."""
        recorded = config.get("metaworld")
        if not isinstance(recorded, Mapping) or not isinstance(recorded.get("config"), Mapping):
            return []
        changed = self.recorded_changes(config)
        return [
            ("Meta-World", str(recorded.get("version") or "-")),
            ("Meta-World settings changed", json.dumps(changed) if changed else "none"),
        ]

    def film(self, env: Any, keyframes_robot: Any, path: Path, fps: float | None) -> Execution:
        """A frame every :data:`FILM_STRIDE` steps (``fps`` None), or every ``1 / (fps dt)``
        steps so that it plays at about ``fps`` in simulated time, at half resolution."""
        from keyframe_lfd.sim.video import save_video

        stride = FILM_STRIDE if fps is None else max(1, round(1.0 / (fps * env.env.dt)))
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        images, ex = env.render_execution(keyframes_robot, stride=stride)
        save_video([im[::2, ::2] for im in images], path, fps=1.0 / (stride * env.env.dt))
        return ex
