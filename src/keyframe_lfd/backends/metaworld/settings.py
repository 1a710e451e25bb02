"""A Meta-World task's settings: three frozen groups composed into :class:`MetaWorldConfig`.

- :class:`ExecutionSettings`: how :class:`~keyframe_lfd.backends.metaworld.MetaWorldEnv`
  resets, executes keyframes and judges an execution;
- :class:`ExtractionSettings`: how keyframes are made of an expert's recording
  (:mod:`keyframe_lfd.backends.metaworld.keyframes`);
- :class:`DemonstrationSettings`: how the expert's demonstrations are recorded and biased
  (:mod:`keyframe_lfd.backends.metaworld.demonstrations`).

The 27 settings keep one flat name each, which is how the command line sets them
(``--metaworld frame_rule=contact,keyframes=aligned``: :meth:`MetaWorldConfig.parse`) and how a
run folder's ``config.json`` records them (:meth:`MetaWorldConfig.to_settings`, in the order of
:data:`SETTINGS`); :meth:`MetaWorldConfig.from_settings` makes a config of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from keyframe_lfd.settings import parse_fields

__all__ = [
    "BIAS_DIRECTIONS",
    "FRAME_RULES",
    "SETTINGS",
    "DemonstrationSettings",
    "ExecutionSettings",
    "ExtractionSettings",
    "MetaWorldConfig",
]

#: The rules of :func:`~keyframe_lfd.backends.metaworld.frame_weights`.
FRAME_RULES = ("distance", "contact")
#: The directions of :func:`~keyframe_lfd.backends.metaworld.bias_keyframes`.
BIAS_DIRECTIONS = ("up_towards_robot", "away")

#: Every setting's name, in the order a run folder's ``config.json`` records them (the order of
#: the one flat dataclass they were before the groups); each is a field of one group.
SETTINGS = (
    "max_linear_speed",
    "min_segment_time",
    "settle_steps",
    "max_settle_steps",
    "rest_speed",
    "final_steps",
    "offset_gain",
    "max_offset",
    "max_reset_steps",
    "object_rest",
    "hold_steps",
    "max_hold_steps",
    "path_tolerance",
    "min_gap",
    "grip_change",
    "min_grip_run",
    "max_grip_wait",
    "frame_rule",
    "contact_radius",
    "bias",
    "bias_rule",
    "bias_jitter",
    "bias_direction",
    "success",
    "max_tries",
    "keyframes",
    "align_grip_scale",
)


@dataclass(frozen=True)
class ExecutionSettings:
    """How keyframes are executed in Meta-World and an execution is judged.

    Attributes
    ----------
    max_linear_speed : float
        Peak hand speed of the quintic segments, m/s (Meta-World's action moves the hand at most
        1 cm per step, 0.8 m/s).
    min_segment_time : float
        Shortest segment, s.
    settle_steps, max_settle_steps : int
        The hand is held at each keyframe at least ``settle_steps`` and at most
        ``max_settle_steps`` steps, until the hand and the gripper are at rest
        (``rest_speed``); then its goal keyframe is observed.
    rest_speed : float
        Hand motion (m) and change of Meta-World's gripper opening (its unit, 0 to 1) per step
        below which they are at rest (also for a recording's rests and the expert's hold).
    final_steps : int
        Steps held after the last keyframe before the oracle is read.
    offset_gain, max_offset : float
        How fast the hand's offset from Meta-World's mocap follows the hand's error, per step,
        and its largest size, m (see :meth:`MetaWorldEnv._step`).
    max_reset_steps : int
        After a reset the hand is held until the objects are at rest (they move less than
        ``object_rest`` in a step), at most this many steps.
    object_rest : float
        Metres per step.
    success : {"any", "end"}
        The oracle: ``info["success"]`` at any step of the execution (Meta-World's own
        evaluation, ``metaworld.evaluation``, ends an episode at its first success), or at the
        end (after ``final_steps``): docs/decisions/metaworld.md, "Meta-World: success at any
        step".
    """

    max_linear_speed: float = 0.5
    min_segment_time: float = 0.1
    settle_steps: int = 3
    max_settle_steps: int = 40
    rest_speed: float = 1e-3
    final_steps: int = 10
    offset_gain: float = 0.1
    max_offset: float = 0.05
    max_reset_steps: int = 40
    object_rest: float = 1e-4
    success: str = "any"

    def __post_init__(self) -> None:
        # a misspelt value would otherwise silently mean "end"
        if self.success not in ("any", "end"):
            raise ValueError(f"success: expected 'any' or 'end', got {self.success!r}")


@dataclass(frozen=True)
class ExtractionSettings:
    """How keyframes are made of an expert's recorded trajectory.

    Attributes
    ----------
    path_tolerance : float
        The straight segments between a demonstration's keyframes stay this close to its path,
        m (:func:`extract_keyframes`).
    min_gap : int
        Keyframes of a demonstration closer than this many steps are merged (the later kept).
    grip_change : float
        A change of the expert's gripper command larger than this makes a keyframe.
    min_grip_run : int
        An expert's gripper command that holds fewer steps than this is chatter: the command
        before it holds on (:func:`debounce`).
    max_grip_wait : int
        A demonstration's gripper change acts at the hand's first rest within this many steps
        of it (:func:`extract_keyframes`).
    frame_rule : {"distance", "contact"}
        How a demonstration's keyframes choose between the object's and the goal's frame
        (:func:`frame_weights`); why ``"distance"`` is the default: docs/decisions/metaworld.md,
        "Meta-World: the approach in the object's frame".
    contact_radius : float
        The ``"contact"`` rule's neighbourhood of the hand's nearest approach to a frame, m.
    keyframes : {"each", "aligned"}
        Each demonstration's own keyframes (:func:`extract_keyframes`), or one demonstration's
        keyframes carried to the others along an alignment of their trajectories
        (:func:`align_keyframes`): docs/decisions/metaworld.md, "Meta-World: keyframes aligned
        across demonstrations".
    align_grip_scale : float
        In the alignment, a unit of the gripper command weighs as this many metres of the
        hand's path (:func:`align_keyframes`).
    """

    path_tolerance: float = 0.01
    min_gap: int = 4
    grip_change: float = 0.2
    min_grip_run: int = 20
    max_grip_wait: int = 30
    frame_rule: str = "distance"
    contact_radius: float = 0.01
    keyframes: str = "each"
    align_grip_scale: float = 0.05

    def __post_init__(self) -> None:
        # a misspelt value would otherwise silently mean the last rule
        if self.frame_rule not in FRAME_RULES:
            raise ValueError(f"frame_rule: expected one of {FRAME_RULES}, got {self.frame_rule!r}")
        if not self.contact_radius >= 0.0:
            raise ValueError(
                f"contact_radius: expected a distance >= 0 m, got {self.contact_radius!r}"
            )
        if self.keyframes not in ("each", "aligned"):
            raise ValueError(f"keyframes: expected 'each' or 'aligned', got {self.keyframes!r}")


@dataclass(frozen=True)
class DemonstrationSettings:
    """How the expert's demonstrations are recorded, and the bad ones biased.

    Attributes
    ----------
    hold_steps, max_hold_steps : int
        An expert demonstration runs on after its first success at least ``hold_steps`` and
        at most ``max_hold_steps``, until the hand is at rest (``rest_speed``).
    max_tries : int
        Placements tried per demonstration before giving up on an expert that keeps failing.
    bias : float
        The bad demonstrations' bias, m (see :func:`bias_keyframes`).
    bias_rule : {"nearest", "all"}
        Which keyframes are biased: every one (the default: a teacher who misjudged where the
        object is) or the one nearest the object (the paper's Sec. V-A).
    bias_jitter : float
        Each bad demonstration's bias is ``bias * (1 + bias_jitter * u)``, ``u`` uniform in
        [-1, 1] and drawn from the demonstration's placement seed (so the good and the bad
        demonstrations of a seed stay at the same placements). 0: the paper's constant bias.
    bias_direction : {"up_towards_robot", "away"}
        Which way the bias moves a keyframe (:func:`bias_keyframes`): up and towards the robot
        (the default), or away from the object's start along the line to the keyframe.

    The rule, its size, its jitter and its direction, and why: docs/decisions/metaworld.md,
    "Meta-World: the bad demonstrations".
    """

    hold_steps: int = 10
    max_hold_steps: int = 60
    max_tries: int = 20
    bias: float = 0.03
    bias_rule: str = "all"
    bias_jitter: float = 1.0
    bias_direction: str = "up_towards_robot"

    def __post_init__(self) -> None:
        if self.bias_rule not in ("nearest", "all"):
            raise ValueError(f"bias_rule: expected 'nearest' or 'all', got {self.bias_rule!r}")
        if self.bias_direction not in BIAS_DIRECTIONS:
            raise ValueError(
                f"bias_direction: expected one of {BIAS_DIRECTIONS}, got {self.bias_direction!r}"
            )
        if not 0.0 <= self.bias_jitter <= 1.0:
            raise ValueError(f"bias_jitter: expected a number in [0, 1], got {self.bias_jitter!r}")


@dataclass(frozen=True)
class MetaWorldConfig:
    """How keyframes are executed in Meta-World and demonstrations are made of its experts.

    Its settings are set and recorded by their flat names (:data:`SETTINGS`):
    ``MetaWorldConfig.from_settings({"bias": 0.05})``, ``config.replace(bias=0.05)``,
    ``config.to_settings()``.

    Attributes
    ----------
    execution : ExecutionSettings
    extraction : ExtractionSettings
    demonstrations : DemonstrationSettings
    """

    execution: ExecutionSettings = field(default_factory=ExecutionSettings)
    extraction: ExtractionSettings = field(default_factory=ExtractionSettings)
    demonstrations: DemonstrationSettings = field(default_factory=DemonstrationSettings)

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any] | None = None) -> MetaWorldConfig:
        """The defaults with ``settings`` (setting -> value) changed; an unknown setting raises
        ``ValueError`` naming the settings, as a bad value does."""
        settings = dict(settings or {})
        names = list(SETTINGS)
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise ValueError(f"metaworld: unknown {unknown}; expected some of {names}")
        groups = {}
        for group in dataclasses.fields(cls):
            kind = group.default_factory  # the group's dataclass
            own = {f.name for f in dataclasses.fields(kind)}
            groups[group.name] = kind(**{k: v for k, v in settings.items() if k in own})
        return cls(**groups)

    def replace(self, **settings: Any) -> MetaWorldConfig:
        """This config with ``settings`` (by their flat names) changed, checked as
        :meth:`from_settings` checks them: ``config.replace(bias=0.05, bias_rule="nearest")``."""
        return type(self).from_settings({**self.to_settings(), **settings})

    def to_settings(self) -> dict[str, Any]:
        """Every setting, name -> value, in the order of :data:`SETTINGS`: what a run folder's
        ``config.json`` records and :meth:`from_settings` takes back."""
        values = {}
        for group in dataclasses.fields(self):
            part = getattr(self, group.name)
            values.update({f.name: getattr(part, f.name) for f in dataclasses.fields(part)})
        return {name: values[name] for name in SETTINGS}

    @classmethod
    def parse(cls, text: str) -> dict[str, Any]:
        """``"frame_rule=contact,keyframes=aligned"`` -> ``{"frame_rule": "contact",
        "keyframes": "aligned"}``: each value converted to its setting's type
        (:func:`keyframe_lfd.settings.parse_fields`) and the whole checked
        (:meth:`from_settings`)."""
        defaults = cls().to_settings()
        flat = dataclasses.make_dataclass(  # the settings as one dataclass, for parse_fields
            "MetaWorldSettings",
            [(k, type(v), field(default=v)) for k, v in defaults.items()],
            frozen=True,
        )
        out = parse_fields(text, flat, "metaworld")
        cls.from_settings(out)
        return out

    def changed(self) -> dict[str, Any]:
        """The settings that differ from the defaults (what :meth:`from_settings` takes back)."""
        default = type(self)().to_settings()
        return {k: v for k, v in self.to_settings().items() if v != default[k]}

    @classmethod
    def recorded_changes(cls, recorded: Any) -> dict[str, Any]:
        """The settings a run's record (``{"config": {...}, "version": ...}``, as
        ``config.json`` and ``summary.json`` keep it under ``"metaworld"``) changed from today's
        defaults; ``{}`` without a record. A record from before a setting existed ran with its
        default."""
        if not isinstance(recorded, Mapping) or not isinstance(recorded.get("config"), Mapping):
            return {}
        return cls.from_settings(recorded["config"]).changed()
