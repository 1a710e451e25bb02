"""What a skill is to the simulation: one :class:`Skill` record.

A skill brings its objects (MJCF), the colour the perception looks for, where the arm starts
(:class:`Posture`), where the overhead camera looks, the scripted teacher's keyframes of each kind
of demonstration, and a :class:`SkillScene` that puts the objects at a trial's pose and judges
the outcome from the simulator's state (the oracle, never from pixels). Everything that differs
between skills is here and in the skill's own file; the environment, the teacher and the
experiments are written once for all skills.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

__all__ = [
    "CAMERA_FOVY",
    "CAMERA_TARGET",
    "OracleResult",
    "OutcomeBins",
    "Posture",
    "SimHost",
    "Skill",
    "SkillScene",
]

#: Where the overhead camera looks by default (robot frame, m), and its vertical field of view.
CAMERA_TARGET = (0.56, 0.0, 0.05)
CAMERA_FOVY = 45.0


@dataclass(frozen=True)
class OracleResult:
    """The oracle's verdict on an execution: the ground truth of the simulation.

    Attributes
    ----------
    success : bool
    reason : str
        Human-readable: what was measured against which threshold.
    measurements : dict
        The measured quantities (floats), for logs.
    """

    success: bool
    reason: str
    measurements: dict


@dataclass(frozen=True)
class OutcomeBins:
    """How far an execution got, in bins of one oracle measurement: the rows of the table of
    the goal model's verdicts that experiment reports give (a goal model's errors sit near the
    oracle's threshold; this table shows how near).

    Attributes
    ----------
    measure : str
        Key of :attr:`OracleResult.measurements` (e.g. ``"pellets_in_bowl"``).
    label : str
        Column heading, e.g. ``"pellets in the bowl"``.
    bins : tuple of (str, float, float)
        ``(row label, lo, hi)``: a measurement ``x`` with ``lo <= x < hi`` is in the row.
    note : str
        Where the oracle's threshold lies, for the table's caption.
    """

    measure: str
    label: str
    bins: tuple[tuple[str, float, float], ...]
    note: str = ""

    def __post_init__(self) -> None:
        if not self.bins:
            raise ValueError("OutcomeBins.bins: expected at least one (label, lo, hi), got none")
        for label, lo, hi in self.bins:
            if not lo < hi:
                raise ValueError(f"OutcomeBins.bins: expected lo < hi, got {label!r}: {lo}, {hi}")

    def row(self, value: float) -> int | None:
        """Index of the bin ``value`` falls in, or None (outside every bin, or NaN)."""
        for k, (_, lo, hi) in enumerate(self.bins):
            if lo <= value < hi:
                return k
        return None


@dataclass(frozen=True)
class Posture:
    """Where the arm starts a trial and how it holds its hand.

    Attributes
    ----------
    q_rest : tuple of 7 float
        Rest posture of the arm's joints (rad): the inverse kinematics' null-space pull, and the
        start of the search for the home posture.
    home_quat : tuple of 4 float
        End-effector orientation at the home pose, ``[w, x, y, z]`` (the home position is the
        :class:`~keyframe_lfd.sim.env.SimConfig` field ``home_position``).
    fingers : float
        Finger opening held throughout, m (0 closed).
    """

    q_rest: tuple[float, ...]
    home_quat: tuple[float, float, float, float]
    fingers: float = 0.0


class SimHost(Protocol):
    """What a skill's scene may use of the simulated environment it is bound to
    (:class:`keyframe_lfd.sim.env.SimEnv` is one)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    config: Any  # SimConfig: object_center, home_position, ...

    def set_robot_home(self) -> None:
        """Put the arm at its home posture and the fingers at the skill's opening."""
        ...

    def hold_home(self, nstep: int) -> None:
        """Run ``nstep`` physics steps with the arm holding its home posture."""
        ...


class SkillScene(Protocol):
    """A skill's objects in one built environment: placed at reset, judged at the end."""

    def reset(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Put the robot at home and the object at ``position`` (x, y) with yaw ``quat``.

        Returns the object's pose (7,), robot frame: the frame the action keyframes are in.
        """
        ...

    def judge(self, start_pose: np.ndarray) -> OracleResult:
        """The oracle's verdict on the present state; ``start_pose`` is what reset returned."""
        ...


@dataclass(frozen=True)
class Skill:
    """One skill, as data (registered with :func:`keyframe_lfd.sim.skills.register_skill`).

    Attributes
    ----------
    name : str
        As on the command line (``close-box``).
    description : str
        One line, for ``--help``.
    objects_xml : str
        MJCF bodies of the skill's objects, inserted in the world body (their geoms are drawn
        by the overhead camera when in the default class ``scene``).
    target_rgb : tuple of 3 float
        The colour of the object the perception segments, in [0, 1].
    posture : Posture
    kinds : mapping of str to str
        The scripted teacher's kinds of demonstrations, each with a description; ``good``
        first.
    script : callable(kind, style) -> array, shape (m, 7)
        The teacher's nominal keyframes of a kind, in the object frame. ``style`` is one draw of
        N(0, ``style_noise``) per demonstration (pour: how far this teacher tips the cup).
    extra_keyframe : callable(kind, style) -> (int, array (7,)), optional
        A keyframe some demonstrations have (a first stop on the way): where it is inserted
        and its pose.
    scene : callable(SimHost) -> SkillScene
        Binds the skill to a built environment (indices of its joints and bodies, any
        preparation such as settling the pellets).
    config : mapping
        :class:`~keyframe_lfd.sim.env.SimConfig` defaults of the skill (``object_center``,
        ``home_position``, ``settle_time``, ...).
    camera_target : tuple of 3 float
        Where the overhead camera looks, robot frame (m).
    camera_fovy : float
        Its vertical field of view, degrees.
    style_noise : float
        Standard deviation of the per-demonstration ``style`` draw.
    symmetric : bool
        The object looks the same at every yaw (a bowl): it is placed without one
        (:meth:`keyframe_lfd.sim.env.SimEnv.reset`) and a perceived object frame has none
        (:meth:`keyframe_lfd.sim.env.SimEnv.perceived_pose`).
    outcome : OutcomeBins, optional
        The oracle measurement the experiment reports tabulate the goal model's verdicts by.
    edit_model : callable(mujoco.MjSpec), optional
        Edits the compiled scene's spec before compilation (pour attaches the cup to the hand).
    """

    name: str
    description: str
    objects_xml: str
    target_rgb: tuple[float, float, float]
    posture: Posture
    kinds: Mapping[str, str]
    script: Callable[[str, float], np.ndarray]
    scene: Callable[[SimHost], SkillScene]
    extra_keyframe: Callable[[str, float], tuple[int, np.ndarray]] | None = None
    config: Mapping[str, Any] = field(default_factory=dict)
    camera_target: tuple[float, float, float] = CAMERA_TARGET
    camera_fovy: float = CAMERA_FOVY
    style_noise: float = 0.0
    symmetric: bool = False
    outcome: OutcomeBins | None = None
    edit_model: Callable[[mujoco.MjSpec], None] | None = None

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"name: expected a non-empty string, got {self.name!r}")
        if "good" not in self.kinds:
            raise ValueError(f"{self.name}: expected a 'good' kind of demonstration, got none")
        if len(self.posture.q_rest) != 7 or len(self.posture.home_quat) != 4:
            raise ValueError(
                f"{self.name}: expected a posture with 7 joint angles and a 4-quaternion, got "
                f"{len(self.posture.q_rest)} and {len(self.posture.home_quat)}"
            )

    def check_kind(self, kind: str) -> None:
        """Raise a ValueError naming the kinds of this skill unless ``kind`` is one."""
        if kind not in self.kinds:
            raise ValueError(
                f"expected kind in {tuple(self.kinds)} for {self.name!r}, got {kind!r}"
            )
