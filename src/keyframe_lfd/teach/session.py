"""A person's keyframe demonstrations, recorded from any teachable environment.

A :class:`TeachingSession` is what the paper's teacher does with the robot (its Fig. 2): put
the object somewhere (:meth:`~TeachingSession.place`), guide the hand to a pose
(:meth:`~TeachingSession.move_hand`; on a real arm the person's hands do it), say "keyframe"
(:meth:`~TeachingSession.save_keyframe`: where the hand is, in the object's frame, and what the
overhead camera sees), and, after a few, "done" (:meth:`~TeachingSession.finish_demonstration`)
or "start again" (:meth:`~TeachingSession.discard`). The finished demonstrations are written in
the format of :mod:`keyframe_lfd.dataset` (:meth:`~TeachingSession.write`), the models are
learned from them (:meth:`~TeachingSession.learn`) and the learned skill is shown, judged by the
oracle and the goal model (:meth:`~TeachingSession.play`).

The browser page, the terminal and the native viewer (:mod:`keyframe_lfd.teach`) are thin
clients of it; so is a real robot's driver, which implements
:class:`keyframe_lfd.environment.TeachableEnvironment`. A session is not thread-safe: one thread
owns it (and, in the simulation, its OpenGL contexts).

Refusals are :class:`TeachingError` (a ``ValueError``) whose message says what to do; a refusal
never loses what was recorded: the keyframes of the demonstration in progress stay until it is
finished or discarded, and finished demonstrations stay in :attr:`~TeachingSession.demonstrations`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from keyframe_lfd.environment import Demonstration, TeachableEnvironment, execute_keyframes
from keyframe_lfd.geometry import check_pose, project_pose, to_object_frame, to_robot_frame
from keyframe_lfd.layout import POSE, KeyframeLayout

__all__ = [
    "FRAMES",
    "KIND",
    "CollisionError",
    "Keyframe",
    "PlayResult",
    "TeachingError",
    "TeachingSession",
    "UnreachableError",
]

logger = logging.getLogger(__name__)

#: The frames a pose is given or asked in: the robot's (its base) and the placed object's.
FRAMES = ("robot", "object")
#: The ``kind`` of a person's demonstrations in a file (the scripted teacher's are ``good``...).
KIND = "person"


class TeachingError(ValueError):
    """A request the session refuses; the message says why and what to do instead."""


class UnreachableError(TeachingError):
    """A pose the arm cannot reach within its joint limits (the arm stays where it was)."""


class CollisionError(TeachingError):
    """A keyframe asked for while the robot touches the table (``force=True`` records it)."""


@dataclass(frozen=True)
class Keyframe:
    """One keyframe of the demonstration in progress.

    Attributes
    ----------
    action : array, shape (D,)
        The hand's pose in the object frame (the action keyframe; D = 7 for poses, one more
        with a gripper column).
    hand_pose : array, shape (7,)
        The same pose in the robot frame.
    goal : array, shape (F,)
        The goal features seen at that moment (F = 71); NaN where hidden, or all NaN if the
        camera did not see the object and the keyframe was forced.
    frame : object or None
        The overhead frame (``rgb`` (H, W, 3), ``depth`` (H, W), ``K``, ``T_cam``) if the
        environment renders one.
    warnings : tuple of str
        What was wrong when it was recorded with ``force`` (a table contact, no object seen).
    """

    action: np.ndarray
    hand_pose: np.ndarray
    goal: np.ndarray
    frame: Any = field(default=None, repr=False)
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class PlayResult:
    """One execution of the learned action model, judged.

    Attributes
    ----------
    keyframes : array, shape (m, D)
        What was executed, object frame (the model's mean keyframes, or a sample).
    object_pose : array, shape (7,)
        Where the object was placed for it, robot frame.
    oracle : bool or None
        The environment's ground truth (the simulation's oracle); None where it has none.
    reason : str
        Why the oracle decided so (or why the execution failed).
    accepted : bool
        The goal model's verdict on what the camera saw at the keyframes.
    log_likelihood : float
        ``log p(Q; theta_G)`` of those observations.
    threshold : float
        The goal model's threshold ``tau_s``.
    frames : tuple of array, each (h, w, 3) uint8
        Views of the execution as it ran (empty unless asked for and the environment renders
        them).
    """

    keyframes: np.ndarray
    object_pose: np.ndarray
    oracle: bool | None
    reason: str
    accepted: bool
    log_likelihood: float
    threshold: float
    frames: tuple[np.ndarray, ...] = field(default=(), repr=False)


class _Filming:
    """An environment whose executions also keep views at ``fps`` (``info["video"]``): what
    :func:`~keyframe_lfd.environment.execute_keyframes` runs when a play is to be shown."""

    def __init__(self, env: Any, fps: float, size: tuple[int, int]) -> None:
        self.env, self.fps, self.size = env, fps, size
        self.layout = getattr(env, "layout", None)

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        return self.env.reset(rng)

    def execute(self, keyframes_robot: np.ndarray) -> Any:
        return self.env.execute(keyframes_robot, video_fps=self.fps, video_size=self.size)


class TeachingSession:
    """A person teaching a skill by keyframe demonstrations.

    Parameters
    ----------
    skill : str, optional
        A skill of the simulation (``"close-box"``, the default, ``"pour"``); its environment is
        made (:func:`keyframe_lfd.run.make_skill_env`). With ``env``: the skill's name in the
        file (default: ``env.skill``, else ``"close-box"``).
    seed : int
        Seeds the placements (:meth:`place` without a generator) and the learning.
    env : TeachableEnvironment, optional
        Any environment that reports its hand pose and the goal features it sees (a real robot,
        the simulation); closed by :meth:`close` only if the session made it.
    conditions : keyframe_lfd.run.Conditions, optional
        The simulation's robot conditions when the session makes the environment.

    Raises
    ------
    ValueError
        An environment that is not teachable, a skill that cannot be taught (a Meta-World
        task), or a keyframe layout the session does not record (only a pose of one frame,
        with an optional ``gripper`` column).

    Notes
    -----
    The session places the object once when it starts (:meth:`place`), so it is ready for a
    demonstration. A demonstration belongs to one placement: :meth:`place` refuses while one is
    in progress, and a new demonstration needs a new placement once one was finished,
    discarded or played.
    """

    def __init__(
        self,
        skill: str | None = None,
        seed: int = 0,
        env: TeachableEnvironment | None = None,
        conditions: Any = None,
    ) -> None:
        if isinstance(seed, bool) or int(seed) != seed or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self._own_env = env is None
        if env is None:
            from keyframe_lfd.run import SIMULATION, make_skill_env

            skill = "close-box" if skill is None else skill
            env = make_skill_env(skill, SIMULATION if conditions is None else conditions)
        else:
            env_skill = getattr(env, "skill", None)
            if skill is not None and env_skill is not None and env_skill != skill:
                raise ValueError(f"skill: the environment is of {env_skill!r}, not {skill!r}")
            skill = skill or env_skill or "close-box"
        if not isinstance(env, TeachableEnvironment):
            if self._own_env:
                getattr(env, "close", lambda: None)()
            raise ValueError(
                f"{skill}: expected a TeachableEnvironment (reset, execute, hand_pose, observe), "
                f"got a {type(env).__name__} without "
                + ", ".join(n for n in ("hand_pose", "observe") if not hasattr(env, n))
            )
        self.env: TeachableEnvironment = env
        self.skill: str = str(skill)
        self.layout: KeyframeLayout = getattr(env, "layout", None) or POSE
        self._check_layout()
        self._rng = np.random.default_rng(self.seed)
        self._demos: list[Demonstration] = []
        self._keyframes: list[Keyframe] = []
        self._object_pose = np.zeros(7)
        self._fresh = False  # the scene is a placement no demonstration has used yet
        self._gripper = 0.0
        self.action_model: Any = None
        self.goal_model: Any = None
        self.place()

    # ------------------------------------------------------------------------ the scene
    def _check_layout(self) -> None:
        lay = self.layout
        if not (lay.orientation and len(lay.frames) == 1 and set(lay.extra) <= {"gripper"}):
            raise ValueError(
                f"{self.skill}: a session records keyframes of a pose in one frame (and a "
                f"gripper), not of {', '.join(lay.names)}"
            )

    @property
    def object_pose(self) -> np.ndarray:
        """The placed object's pose, robot frame, shape (7,) (the frame keyframes are in)."""
        return self._object_pose.copy()

    def place(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """A new placement of the object, with the robot at home (the environment's reset).

        Parameters
        ----------
        rng : numpy.random.Generator, optional
            Draws the placement; default: the session's own (from ``seed``).

        Returns
        -------
        array, shape (7,)
            The object's pose, robot frame.

        Raises
        ------
        TeachingError
            A demonstration is in progress (finish or discard it first: its keyframes belong
            to this placement).
        """
        if self._keyframes:
            raise TeachingError(
                f"a demonstration of {len(self._keyframes)} keyframes is in progress: finish "
                "or discard it before a new placement"
            )
        pose = np.asarray(self.env.reset(self._rng if rng is None else rng), dtype=float)
        self._object_pose = check_pose(pose, "object pose from reset").copy()
        self._fresh = True
        self._gripper = 0.0
        return self.object_pose

    def _to_robot(self, pose: np.ndarray, frame: str) -> np.ndarray:
        _check_frame(frame)
        return to_robot_frame(pose, self._object_pose) if frame == "object" else project_pose(pose)

    def hand_pose(self, frame: str = "robot") -> np.ndarray:
        """The hand's pose now, shape (7,), in the robot's frame or the placed object's.

        Raises
        ------
        ValueError
            An unknown frame, or a pose from the environment that is not a finite pose.
        """
        _check_frame(frame)
        pose = check_pose(np.asarray(self.env.hand_pose(), dtype=float), "hand_pose()")
        return to_object_frame(pose, self._object_pose) if frame == "object" else pose.copy()

    def move_hand(
        self,
        position: np.ndarray,
        quat: np.ndarray | None = None,
        frame: str = "robot",
    ) -> np.ndarray:
        """Move the hand to a pose, as kinesthetic guidance would (in the simulation: IK and
        the arm's controller, physics running, so the objects react).

        Parameters
        ----------
        position : array, shape (3,)
            Metres, in ``frame``.
        quat : array, shape (4,), optional
            ``[qw, qx, qy, qz]`` in ``frame`` (normalised); default: the hand's present
            orientation.
        frame : {"robot", "object"}

        Returns
        -------
        array, shape (7,)
            The pose reached, in ``frame``.

        Raises
        ------
        UnreachableError
            Out of reach within the joint limits; the arm stays where it was.
        TeachingError
            An environment whose hand only the person moves (no ``move_hand``), or a physics
            fault while moving (then :meth:`place` anew; the keyframes so far are kept).
        ValueError
            A malformed position, quaternion or frame.
        """
        _check_frame(frame)
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"position: expected 3 finite numbers (m), got {np.asarray(position)}")
        q = self.hand_pose(frame)[3:] if quat is None else np.asarray(quat, dtype=float)
        pose = self._to_robot(check_pose(np.concatenate([p, q]), "pose"), frame)
        mover: Callable[[np.ndarray], Any] | None = getattr(self.env, "move_hand", None)
        if mover is None:
            raise TeachingError(
                f"this {type(self.env).__name__}'s hand is moved by the person (it has no "
                "move_hand): guide the arm, then save the keyframe"
            )
        try:
            mover(pose)
        except ValueError as exc:
            shown = np.array2string(pose[:3], precision=3, separator=", ")
            raise UnreachableError(
                f"out of reach: the hand cannot go to {shown} m (robot frame) with that "
                f"orientation ({exc}); the arm stays where it was"
            ) from None
        except RuntimeError as exc:
            self._fresh = False
            raise TeachingError(
                f"{exc}: place the object anew (the {len(self._keyframes)} keyframes of the "
                "demonstration in progress are kept)"
            ) from None
        return self.hand_pose(frame)

    def grip(self, closed: bool) -> None:
        """Close or open the gripper, for a layout with a ``gripper`` column (recorded with
        each keyframe: 1 closed, 0 open).

        Raises
        ------
        TeachingError
            The skill's keyframes have no gripper column.
        """
        if not isinstance(closed, bool | np.bool_):
            raise ValueError(f"closed: expected true or false, got {closed!r}")
        if "gripper" not in self.layout.extra:
            raise TeachingError(
                f"{self.skill}'s keyframes have no gripper ({', '.join(self.layout.names)}): "
                "its hand keeps the skill's own grip"
            )
        self._gripper = 1.0 if closed else 0.0
        command = getattr(self.env, "grip", None)
        if command is not None:
            command(bool(closed))

    def table_contacts(self) -> list[str]:
        """What of the robot touches the table now (the environment's ``table_contacts``;
        empty where it cannot tell)."""
        probe = getattr(self.env, "table_contacts", None)
        return [] if probe is None else [str(s) for s in probe()]

    def frame(self, width: int = 480, height: int = 360) -> np.ndarray:
        """An RGB image of the scene for display, shape (height, W, 3) uint8: the side view
        beside the overhead camera's (W = width + the overhead scaled to ``height``), or what
        of the two the environment renders.

        Raises
        ------
        TeachingError
            The environment renders no image (a real robot without a camera stream).
        """
        side_fn = getattr(self.env, "render_side", None)
        over_fn = getattr(self.env, "render_overhead", None)
        side = None if side_fn is None else np.asarray(side_fn(width, height), dtype=np.uint8)
        over = None if over_fn is None else np.asarray(over_fn().rgb, dtype=np.uint8)
        if side is not None and over is not None:
            from keyframe_lfd.sim.video import compose_frame

            return compose_frame(side, over)
        if side is None and over is None:
            raise TeachingError(f"this {type(self.env).__name__} renders no image")
        return side if side is not None else over

    # -------------------------------------------------------------------- keyframes
    @property
    def keyframes(self) -> tuple[Keyframe, ...]:
        """The keyframes of the demonstration in progress."""
        return tuple(self._keyframes)

    @property
    def demonstrations(self) -> list[Demonstration]:
        """Every finished demonstration (those :meth:`load` read first), oldest first."""
        return list(self._demos)

    @property
    def placement_used(self) -> bool:
        """Whether the present placement was used up (a demonstration finished or discarded,
        a play, a physics fault): the next demonstration needs :meth:`place`."""
        return not self._fresh and not self._keyframes

    def save_keyframe(self, force: bool = False) -> int:
        """Record a keyframe: the hand's pose in the object frame and the goal features the
        overhead camera sees now (and its frame, where the environment renders one).

        Parameters
        ----------
        force : bool
            Record it although the robot touches the table, or the camera does not see the
            object (its goal features are then NaN); the warning is kept with the keyframe.

        Returns
        -------
        int
            How many keyframes the demonstration in progress has, this one included.

        Raises
        ------
        CollisionError
            The robot touches the table (unless ``force``); logged as a warning.
        TeachingError
            The placement was used up (:meth:`place` first), or the camera does not see the
            object (unless ``force``).
        """
        if not isinstance(force, bool | np.bool_):
            raise ValueError(f"force: expected true or false, got {force!r}")
        if self.placement_used:
            raise TeachingError(
                "this placement was used by the last demonstration (or play): place the "
                "object anew before a new demonstration"
            )
        pose = self.hand_pose("robot")
        warnings: list[str] = []
        contacts = self.table_contacts()
        if contacts:
            what = f"the hand is in collision with the table ({', '.join(contacts)})"
            logger.warning("keyframe %s: %s", len(self._keyframes) + 1, what)
            if not force:
                raise CollisionError(f"{what}: move it up, or record the keyframe anyway (force)")
            warnings.append(what)
        try:
            goal = np.asarray(self.env.observe(), dtype=float).reshape(-1)
        except ValueError as exc:
            what = f"the camera does not see the object ({exc})"
            if not force:
                raise TeachingError(
                    f"{what}: move the hand out of its view, or record the keyframe anyway "
                    "(force; no goal features)"
                ) from None
            warnings.append(what)
            goal = np.full(self._goal_dim(), np.nan)
        if goal.size == 0 or np.isinf(goal).any():
            raise TeachingError(f"observe(): expected finite goal features, got {goal}")
        if self._keyframes and goal.shape != self._keyframes[0].goal.shape:
            raise TeachingError(
                f"observe(): expected {self._keyframes[0].goal.size} goal features as at the "
                f"first keyframe, got {goal.size}"
            )
        render = getattr(self.env, "render_overhead", None)
        frame = None if render is None else render()
        action = to_object_frame(pose, self._object_pose)
        if "gripper" in self.layout.extra:
            action = np.concatenate([action, [self._gripper]])
        self._keyframes.append(Keyframe(action, pose, goal, frame, tuple(warnings)))
        return len(self._keyframes)

    def _goal_dim(self) -> int:
        if self._keyframes:
            return self._keyframes[0].goal.size
        if self._demos:
            return int(np.asarray(self._demos[-1].goal_keyframes).shape[1])
        from keyframe_lfd.perception import N_FEATURES

        return N_FEATURES

    def finish_demonstration(self) -> Demonstration:
        """End the demonstration in progress and keep it (:attr:`demonstrations`).

        Its outcome is the environment's ``judge()`` now where it has one (the simulation's
        oracle), else the teacher's word (success).

        Returns
        -------
        Demonstration
            Kind ``"person"``, validated as :func:`keyframe_lfd.dataset.save` does.

        Raises
        ------
        TeachingError
            Fewer than 2 keyframes (they are kept: save more, or discard), or keyframes that
            do not make a valid demonstration (named).
        """
        from keyframe_lfd.dataset import check_demos

        n = len(self._keyframes)
        if n < 2:
            raise TeachingError(
                f"a demonstration needs at least 2 keyframes, got {n}: save more, or discard it"
            )
        judge = getattr(self.env, "judge", None)
        if judge is not None:
            verdict = judge()
            success, reason = bool(verdict.success), str(verdict.reason)
        else:
            success, reason = True, "taught by a person (no oracle)"
        demo = self._demonstration(success, reason)
        try:
            check_demos([*self._demos, demo], layout=self.layout)
        except ValueError as exc:
            raise TeachingError(f"the demonstration cannot be kept: {exc}") from None
        self._demos.append(demo)
        self._keyframes.clear()
        self._fresh = False
        return demo

    def _demonstration(self, success: bool, reason: str) -> Demonstration:
        kfs = self._keyframes
        frames = [k.frame for k in kfs]
        if all(f is not None for f in frames):
            rgb = np.stack([np.asarray(f.rgb, dtype=np.uint8) for f in frames])
            depth = np.stack([np.asarray(f.depth, dtype=np.float32) for f in frames])
            K, T_cam = np.asarray(frames[0].K, float), np.asarray(frames[0].T_cam, float)
        else:
            rgb, depth = np.zeros((0, 1, 1, 3), np.uint8), np.zeros((0, 1, 1), np.float32)
            K, T_cam = np.eye(3), np.eye(4)
        return Demonstration(
            skill=self.skill,
            kind=KIND,
            action_keyframes=np.array([k.action for k in kfs]),
            ee_poses=np.array([_with_extras(k.hand_pose, k.action, self.layout) for k in kfs]),
            goal_keyframes=np.array([k.goal for k in kfs]),
            object_pose=self._object_pose.copy(),
            rgb=rgb,
            depth=depth,
            K=K,
            T_cam=T_cam,
            success=success,
            reason=reason,
            action_kind=KIND,
            goal_kind=KIND,
            info={"warnings": [list(k.warnings) for k in kfs]},
        )

    def discard(self) -> int:
        """Drop the demonstration in progress; return how many keyframes it had. The scene
        it disturbed needs a new placement before the next one."""
        n = len(self._keyframes)
        self._keyframes.clear()
        self._fresh = False
        return n

    # ------------------------------------------------------------------------ files
    def write(self, path: str | os.PathLike) -> Path:
        """Write every finished demonstration to ``path`` in the format of
        :mod:`keyframe_lfd.dataset`, atomically (a temporary file in the same folder, renamed
        over it), replacing what was there: :meth:`load` it first to append.

        Raises
        ------
        TeachingError
            No finished demonstration to write.
        """
        from keyframe_lfd.dataset import save

        if not self._demos:
            raise TeachingError("nothing to write: no demonstration was finished")
        return save(path, self._demos, skill=self.skill, layout=self.layout)

    def load(self, path: str | os.PathLike) -> int:
        """Take the demonstrations of a file, to append to it: they come first in
        :attr:`demonstrations` (and in what :meth:`write` writes, and the models learn).

        Returns
        -------
        int
            How many were read.

        Raises
        ------
        TeachingError
            A file of another skill or keyframe layout.
        ValueError
            A file that is not a valid dataset (:func:`keyframe_lfd.dataset.load`).
        """
        from keyframe_lfd.dataset import check_demos, load

        data = load(path)
        others = sorted({data.skill, *(d.skill for d in data.demos)} - {self.skill})
        if others:
            raise TeachingError(
                f"{path}: holds demonstrations of {', '.join(others)}, not {self.skill}: "
                "choose another file"
            )
        if data.layout != self.layout:
            raise TeachingError(
                f"{path}: keyframes of {', '.join(data.layout.names)}, not "
                f"{', '.join(self.layout.names)}"
            )
        try:
            check_demos([*data.demos, *self._demos], layout=self.layout)
        except ValueError as exc:
            raise TeachingError(f"{path}: cannot be appended to: {exc}") from None
        self._demos[:0] = data.demos
        return len(data.demos)

    # ------------------------------------------------------------------- the models
    def learn(self, random_state: int | None = None) -> tuple[Any, Any]:
        """Learn the action and goal models from the finished demonstrations
        (:func:`keyframe_lfd.models.learn_models`, as ``keyframe-lfd evaluate --demos``).

        Parameters
        ----------
        random_state : int, optional
            Default: the session's seed.

        Returns
        -------
        (ActionModel, GoalModel)
            Also kept as :attr:`action_model`, :attr:`goal_model`.

        Raises
        ------
        TeachingError
            Fewer than 2 demonstrations, or demonstrations the models cannot be learned from.
        """
        from keyframe_lfd.models import learn_models

        n = len(self._demos)
        if n < 2:
            raise TeachingError(f"learning needs at least 2 demonstrations, got {n}")
        try:
            action, goal = learn_models(
                self._demos,
                random_state=self.seed if random_state is None else random_state,
                layout=self.layout,
                topology=_topology(self.skill),
            )
        except ValueError as exc:
            raise TeachingError(
                f"the models cannot be learned from {n} demonstrations: {exc}"
            ) from None
        self.action_model, self.goal_model = action, goal
        return action, goal

    def play(
        self,
        rng: np.random.Generator | None = None,
        sample: bool = False,
        video_fps: float | None = None,
        video_size: tuple[int, int] = (480, 360),
    ) -> PlayResult:
        """Execute the learned action model at a new placement and judge it (lines 8-9 of
        Algorithm 1, :func:`keyframe_lfd.environment.execute_keyframes`).

        Parameters
        ----------
        rng : numpy.random.Generator, optional
            The placement (and the sample); default: the session's own.
        sample : bool
            A sample of the model (covariance scale 1) instead of its mean keyframes.
        video_fps : float, optional
            Keep views of the execution at this rate (simulated time) in ``frames``, where the
            environment films them (the simulation's side view beside the overhead camera's).
        video_size : (int, int)
            The side view's (width, height).

        Raises
        ------
        TeachingError
            No models learned yet, or a demonstration in progress.
        """
        if self.action_model is None or self.goal_model is None:
            raise TeachingError("learn the models first")
        if self._keyframes:
            raise TeachingError(
                f"a demonstration of {len(self._keyframes)} keyframes is in progress: finish "
                "or discard it before playing the learned skill"
            )
        rng = self._rng if rng is None else rng
        action, goal = self.action_model, self.goal_model
        keys = action.sample(1.0, rng) if sample else action.mean_keyframes()
        films = video_fps is not None and hasattr(self.env, "render_side")
        env: Any = _Filming(self.env, video_fps, video_size) if films else self.env
        result = execute_keyframes(keys, goal, env, rng)
        self._fresh = False
        if np.isfinite(result.object_pose).all():
            self._object_pose = result.object_pose.copy()
        frames: tuple[np.ndarray, ...] = ()
        if films and result.execution is not None:
            from keyframe_lfd.sim.video import compose_frame

            video = result.execution.info.pop("video", [])
            frames = tuple(compose_frame(side, over.rgb) for side, over in video)
        return PlayResult(
            keyframes=np.asarray(keys),
            object_pose=result.object_pose,
            oracle=result.oracle,
            reason=result.reason,
            accepted=bool(result.g),
            log_likelihood=float(result.log_likelihood),
            threshold=float(goal.threshold),
            frames=frames,
        )

    # ------------------------------------------------------------------------ life
    def close(self) -> None:
        """Free the environment if the session made it (its renderers)."""
        if self._own_env:
            close = getattr(self.env, "close", None)
            if close is not None:
                close()

    def __enter__(self) -> TeachingSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")


def _with_extras(pose: np.ndarray, action: np.ndarray, layout: KeyframeLayout) -> np.ndarray:
    """A robot-frame pose (7,) with the action keyframe's extra columns (the gripper)."""
    return np.concatenate([pose, action[7:]]) if layout.extra else pose


def _topology(skill: str) -> str:
    """The HMM topology of a skill's backend (ergodic where the skill is not registered)."""
    try:
        from keyframe_lfd.backends import backend_of

        return backend_of(skill).topology(skill)
    except ValueError:
        return "ergodic"
