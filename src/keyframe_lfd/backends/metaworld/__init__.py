"""Meta-World v3 tasks, by their own names, as :class:`keyframe_lfd.environment.Environment`\\ s.

Any Meta-World task with a scripted policy runs as the skill ``"metaworld:<task>"``
(``pip install 'keyframe_lfd[metaworld]'``; Meta-World is imported only when a task is made):

- :mod:`~keyframe_lfd.backends.metaworld.settings`: :class:`MetaWorldConfig`, the task's
  settings in three groups (:class:`ExecutionSettings`, :class:`ExtractionSettings`,
  :class:`DemonstrationSettings`), set and recorded by their flat names;
- :mod:`~keyframe_lfd.backends.metaworld.env`: :class:`MetaWorldEnv` and :func:`make_env`, the
  task's placements, the execution of keyframes and Meta-World's ``info["success"]`` as the
  oracle; :func:`goal_features`, the goal keyframes; :func:`task_names`;
- :mod:`~keyframe_lfd.backends.metaworld.keyframes`: what a keyframe is (:data:`LAYOUT`,
  :data:`TOPOLOGY`) and how keyframes are found in an expert's recording
  (:func:`extract_keyframes`, :func:`align_keyframes`, :func:`frame_weights`);
- :mod:`~keyframe_lfd.backends.metaworld.demonstrations`: the scripted expert's good and bad
  demonstrations (:func:`expert_demos`, :func:`bias_keyframes`).

Why each choice: docs/decisions/metaworld.md.
"""

from keyframe_lfd.backends.metaworld.demonstrations import KINDS, bias_keyframes, expert_demos
from keyframe_lfd.backends.metaworld.env import (
    SKILL_PREFIX,
    MetaWorldEnv,
    goal_features,
    make_env,
    metaworld_version,
    task_names,
)
from keyframe_lfd.backends.metaworld.keyframes import (
    LAYOUT,
    TOPOLOGY,
    align_keyframes,
    debounce,
    dtw_first_match,
    extract_keyframes,
    frame_weights,
)
from keyframe_lfd.backends.metaworld.settings import (
    BIAS_DIRECTIONS,
    FRAME_RULES,
    SETTINGS,
    DemonstrationSettings,
    ExecutionSettings,
    ExtractionSettings,
    MetaWorldConfig,
)

__all__ = [
    "BIAS_DIRECTIONS",
    "FRAME_RULES",
    "KINDS",
    "LAYOUT",
    "SETTINGS",
    "SKILL_PREFIX",
    "TOPOLOGY",
    "DemonstrationSettings",
    "ExecutionSettings",
    "ExtractionSettings",
    "MetaWorldConfig",
    "MetaWorldEnv",
    "align_keyframes",
    "bias_keyframes",
    "debounce",
    "dtw_first_match",
    "expert_demos",
    "extract_keyframes",
    "frame_weights",
    "goal_features",
    "make_env",
    "metaworld_version",
    "task_names",
]
