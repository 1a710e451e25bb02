"""Meta-World v3 tasks as :class:`keyframe_lfd.environment.Environment`\\ s, by their own names.

Meta-World (Farama, ``metaworld`` 3.1.1) is used as a library: its goal-observable task classes
(``metaworld.env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE``), its own task sampling and seeding,
its scripted experts (``metaworld.policies.ENV_POLICY_MAP``) and its success signal
(``info["success"]``). Every task with a scripted policy runs by name (:func:`task_names`); the
skill of the run layer is ``"metaworld:<task>"`` (:data:`SKILL_PREFIX`).

Keyframes (:data:`LAYOUT`)
    The Sawyer's gripper keeps one orientation (Meta-World's action has none), so a keyframe is
    a position, a frame weight and a gripper command: ``[x, y, z, w_goal, gripper]``. Its frame
    is the object's moved towards the task's goal by ``w_goal`` (:class:`keyframe_lfd.layout.
    KeyframeLayout`): a task such as ``box-close`` places the lid and the box independently, and
    a keyframe that carries the lid is fixed relative to the box, not to the lid's start. The
    weight is the keyframe's inverse-distance blend of the two (:func:`frame_weights`; its
    ``"contact"`` rule, an option, puts the approach in the object's frame alone).
``reset(rng)``
    A placement drawn by Meta-World's own sampler (its ``_random_reset_space``, seeded with
    ``env.seed``), the seed drawn from ``rng``; returns the frames ``(2, 7)``: the first object's
    position and the goal's, unrotated (Meta-World randomises positions only). They are read
    once the scene is at rest, the hand held where reset left it: the observation ``reset``
    itself returns reports, for some tasks, the previous placement's object, and some objects
    are dropped into place (docs/decisions.md, "Meta-World: the frames of the scene at rest").
``execute(keyframes)``
    A rest-to-rest quintic through the keyframes' positions from the hand's
    (:class:`keyframe_lfd.trajectory.QuinticTrajectory`), sampled at Meta-World's control rate
    (``1 / env.dt``). Each step's action moves Meta-World's mocap to the next point plus the
    hand's offset from the mocap at rest (measured at reset), clipped to Meta-World's [-1, 1].
    A keyframe's gripper command is given when the keyframe is reached and holds until the
    next, as a keyframe demonstration records it; at each keyframe the hand is held until it
    and the gripper are at rest, then the goal keyframe is observed. The oracle is
    ``info["success"]`` at any step of the execution and ``final_steps`` more, as Meta-World's
    own evaluation counts an episode (evaluation only; ``MetaWorldConfig.success``).
Goal keyframes (:func:`goal_features`)
    The object state of Meta-World's observation, not our perception: per object (one or two),
    its position relative to the goal, relative to where it started, and its quaternion.
Demonstrations (:func:`expert_demos`)
    The task's scripted expert run from a new placement until ``info["success"]`` (and
    ``hold_steps`` more), its trajectory recorded and keyframes extracted from it
    (where the gripper command changes and where the hand's path turns:
    :func:`extract_keyframes`; optionally, ``keyframes="aligned"``, one demonstration's
    keyframes carried to all by dynamic time warping: :func:`align_keyframes`); a placement
    whose expert fails is replaced. Bad demonstrations
    are the good ones with one rule for every task (:func:`bias_keyframes`): every keyframe
    moved up and towards the robot by 3 cm, give or take 3 cm (uniform), drawn per
    demonstration (``MetaWorldConfig.bias``, ``bias_rule``, ``bias_jitter``).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from keyframe_lfd.environment import Demonstration, Execution
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.settings import parse_fields
from keyframe_lfd.trajectory import QuinticTrajectory

__all__ = [
    "BIAS_DIRECTIONS",
    "FRAME_RULES",
    "KINDS",
    "LAYOUT",
    "SKILL_PREFIX",
    "TOPOLOGY",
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

#: A run layer skill ``"metaworld:<task>"`` is the Meta-World task ``<task>``.
SKILL_PREFIX = "metaworld:"
#: Positions, the goal frame's weight and Meta-World's gripper command; no orientation.
LAYOUT = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))
#: The models' HMM transitions for every task (docs/decisions.md, "Meta-World: left-right
#: models"): an expert goes down to a handle and back up through the same place.
TOPOLOGY = "left-right"
#: The demonstrations :func:`expert_demos` makes: the expert's, and the expert's biased.
KINDS = ("good", "bad")

# Meta-World's 39-D observation: hand (3), gripper opening (1), two objects of position (3) and
# quaternion (4), the previous frame (18), the goal position (3)
_HAND, _OBJECTS, _GOAL = slice(0, 3), slice(4, 18), slice(36, 39)
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
#: The rules of :func:`frame_weights`.
FRAME_RULES = ("distance", "contact")
#: The directions of :func:`bias_keyframes`.
BIAS_DIRECTIONS = ("up_towards_robot", "away")


@dataclass(frozen=True)
class MetaWorldConfig:
    """How keyframes are executed in Meta-World and demonstrations are made of its experts.

    Attributes
    ----------
    max_linear_speed : float
        Peak hand speed of the quintic segments, m/s (Meta-World's action moves the hand at most
        1 cm per step, 0.8 m/s).
    min_segment_time : float
        Shortest segment, s.
    settle_steps, max_settle_steps : int
        The hand is held at each keyframe at least ``settle_steps`` and at most
        ``max_settle_steps`` steps, until the hand and the gripper are at rest (they move less
        than ``rest_speed`` in a step); then its goal keyframe is observed.
    rest_speed : float
        Hand motion (m) and change of Meta-World's gripper opening (its unit, 0 to 1) per step
        below which they are at rest.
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
    hold_steps, max_hold_steps : int
        An expert demonstration runs on after its first success at least ``hold_steps`` and
        at most ``max_hold_steps``, until the hand is at rest (``rest_speed``).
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
        (:func:`frame_weights`). ``"contact"`` with ``keyframes="aligned"`` lifts box-close's
        good model (42-47% to 75% on development seeds) but leaves Algorithm 1 less to find
        (80% within 10 episodes on 5 of the nine reported tasks against 6 by distance):
        docs/decisions.md, "Meta-World: the approach in the object's frame".
    contact_radius : float
        The ``"contact"`` rule's neighbourhood of the hand's nearest approach to a frame, m.
    bias : float
        The bad demonstrations' bias, m (see :func:`bias_keyframes`).
    bias_rule : {"nearest", "all"}
        Which keyframes are biased: every one (the default: a teacher who misjudged where the
        object is) or the one nearest the object (the paper's Sec. V-A, whose 2.7 cm the next
        keyframe undoes on most of Meta-World's tasks). The default rule, 3 cm on every
        keyframe, jittered, was chosen on development seed 50: docs/decisions.md, "Meta-World:
        the bad demonstrations".
    bias_jitter : float
        Each bad demonstration's bias is ``bias * (1 + bias_jitter * u)``, ``u`` uniform in
        [-1, 1] and drawn from the demonstration's placement seed (so the good and the bad
        demonstrations of a seed stay at the same placements). 0: the paper's constant bias.
        A person's bad demonstrations vary as their good ones do; the scripted expert's do not,
        and a constant bias then gives a bad model that no sample of Algorithm 1 corrects
        (docs/decisions.md, "Meta-World: the bad demonstrations").
    bias_direction : {"up_towards_robot", "away"}
        Which way the bias moves a keyframe (:func:`bias_keyframes`): up and towards the robot
        (the default), or away from the object's start along the line to the keyframe, which
        lengthens the motions of pushes and pulls and so starts fewer tasks bad (3 of the nine
        reported against 7, development seeds 50-52: docs/decisions.md, "Meta-World: the bad
        demonstrations").
    success : {"any", "end"}
        The oracle: ``info["success"]`` at any step of the execution (Meta-World's own
        evaluation, ``metaworld.evaluation``, ends an episode at its first success), or at the
        end (after ``final_steps``).
    max_tries : int
        Placements tried per demonstration before giving up on an expert that keeps failing.
    keyframes : {"each", "aligned"}
        Each demonstration's own keyframes (:func:`extract_keyframes`), or the keyframes of one
        of the demonstrations carried to the others along an alignment of their trajectories
        (:func:`align_keyframes`), so that a keyframe means the same in every demonstration
        (see ``frame_rule`` for why ``"each"`` stays the default).
    align_grip_scale : float
        In the alignment, a unit of the gripper command weighs as this many metres of the
        hand's path (:func:`align_keyframes`).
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
    hold_steps: int = 10
    max_hold_steps: int = 60
    path_tolerance: float = 0.01
    min_gap: int = 4
    grip_change: float = 0.2
    min_grip_run: int = 20
    max_grip_wait: int = 30
    frame_rule: str = "distance"
    contact_radius: float = 0.01
    bias: float = 0.03
    bias_rule: str = "all"
    bias_jitter: float = 1.0
    bias_direction: str = "up_towards_robot"
    success: str = "any"
    max_tries: int = 20
    keyframes: str = "each"
    align_grip_scale: float = 0.05

    def __post_init__(self) -> None:
        # a misspelt value would otherwise silently mean "end" / the last rule
        if self.success not in ("any", "end"):
            raise ValueError(f"success: expected 'any' or 'end', got {self.success!r}")
        if self.frame_rule not in FRAME_RULES:
            raise ValueError(f"frame_rule: expected one of {FRAME_RULES}, got {self.frame_rule!r}")
        if not self.contact_radius >= 0.0:
            raise ValueError(
                f"contact_radius: expected a distance >= 0 m, got {self.contact_radius!r}"
            )
        if self.bias_rule not in ("nearest", "all"):
            raise ValueError(f"bias_rule: expected 'nearest' or 'all', got {self.bias_rule!r}")
        if self.bias_direction not in BIAS_DIRECTIONS:
            raise ValueError(
                f"bias_direction: expected one of {BIAS_DIRECTIONS}, got {self.bias_direction!r}"
            )
        if not 0.0 <= self.bias_jitter <= 1.0:
            raise ValueError(f"bias_jitter: expected a number in [0, 1], got {self.bias_jitter!r}")
        if self.keyframes not in ("each", "aligned"):
            raise ValueError(f"keyframes: expected 'each' or 'aligned', got {self.keyframes!r}")

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any] | None = None) -> MetaWorldConfig:
        """The defaults with ``settings`` (field -> value) changed; an unknown field raises
        ``ValueError`` naming the fields, as a bad value does."""
        settings = dict(settings or {})
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise ValueError(f"metaworld: unknown {unknown}; expected some of {names}")
        return cls(**settings)

    @classmethod
    def parse(cls, text: str) -> dict[str, Any]:
        """``"frame_rule=contact,keyframes=aligned"`` -> ``{"frame_rule": "contact",
        "keyframes": "aligned"}``: each value converted to its field's type
        (:func:`keyframe_lfd.settings.parse_fields`) and the whole checked
        (:meth:`from_settings`)."""
        out = parse_fields(text, cls, "metaworld")
        cls.from_settings(out)
        return out

    def changed(self) -> dict[str, Any]:
        """The fields that differ from the defaults (what :meth:`from_settings` takes back)."""
        default = type(self)()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(default, f.name)
        }

    @classmethod
    def recorded_changes(cls, recorded: Any) -> dict[str, Any]:
        """The fields a run's record (``{"config": {...}, "version": ...}``, as ``config.json``
        and ``summary.json`` keep it under ``"metaworld"``) changed from today's defaults; ``{}``
        without a record. A record from before a field existed ran with its default."""
        if not isinstance(recorded, Mapping) or not isinstance(recorded.get("config"), Mapping):
            return {}
        return cls.from_settings(recorded["config"]).changed()


# ------------------------------------------------------------------------------------ Meta-World
def metaworld_version() -> str | None:
    """The installed Meta-World's version (None without it), for a run's ``config.json``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("metaworld")
    except PackageNotFoundError:
        return None


def task_names() -> list[str]:
    """Meta-World's v3 tasks that have a scripted policy, in Meta-World's order."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    from metaworld.policies import ENV_POLICY_MAP

    return [name for name in ALL_V3_ENVIRONMENTS if name in ENV_POLICY_MAP]


def _check_task(task: str) -> None:
    names = task_names()
    if task not in names:
        raise ValueError(
            f"expected a Meta-World v3 task with a scripted policy, got {task!r}; the tasks: "
            + ", ".join(names)
        )


def _meta_env(task: str, camera: str | None = None) -> Any:
    """Meta-World's goal-observable environment of ``task`` (its own class, seed 0); with a
    ``camera`` (one of Meta-World's: ``"corner"``, ``"corner2"``, ``"topview"``, ...), it renders
    RGB frames from it."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"]
    if camera is None:
        return cls(seed=0)
    import mujoco

    env = cls(seed=0, render_mode="rgb_array")
    cam = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        env.close()
        names = [env.model.camera(i).name for i in range(env.model.ncam)]
        raise ValueError(f"camera: expected one of Meta-World's {names}, got {camera!r}")
    env.mujoco_renderer.camera_id = cam
    return env


def _expert(task: str) -> Any:
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[task]()


def make_env(
    task: str, config: MetaWorldConfig | None = None, camera: str | None = None
) -> MetaWorldEnv:
    """The :class:`MetaWorldEnv` of a Meta-World task by its name (e.g. ``"box-close-v3"``);
    with a ``camera`` of Meta-World's, one that can :meth:`~MetaWorldEnv.render_execution`."""
    _check_task(task)
    return MetaWorldEnv(task, _meta_env(task, camera), _expert(task), config)


# ------------------------------------------------------------------------------- goal keyframes
def goal_features(obs: np.ndarray, start: np.ndarray, n_objects: int) -> np.ndarray:
    """The goal keyframe of an observation: the objects' state, where the goal is.

    Parameters
    ----------
    obs, start : array, shape (39,)
        Meta-World's observation now and at the start of the execution.
    n_objects : int
        1 or 2: how many objects the task observes.

    Returns
    -------
    array, shape (10 n_objects,)
        Per object: position minus the goal's (3), position minus its start (3), quaternion (4).
    """
    objs = np.asarray(obs, dtype=float)[_OBJECTS].reshape(2, 7)[:n_objects]
    first = np.asarray(start, dtype=float)[_OBJECTS].reshape(2, 7)[:n_objects]
    goal = np.asarray(obs, dtype=float)[_GOAL]
    out = [
        np.concatenate([o[:3] - goal, o[:3] - s[:3], o[3:]])
        for o, s in zip(objs, first, strict=True)
    ]
    return np.concatenate(out)


# ------------------------------------------------------------------------------- the environment
class MetaWorldEnv:
    """A Meta-World task as an :class:`~keyframe_lfd.environment.Environment` (module docstring).

    Parameters
    ----------
    task : str
        Meta-World's name of the task.
    env : object
        Meta-World's environment of the task (``reset``, ``step``, ``seed``, ``data.mocap_pos``,
        ``dt``, ``max_path_length``, ``curr_path_length``); :func:`make_env` makes it.
    expert : object, optional
        Its scripted policy (``get_action(obs)``), for :func:`expert_demos`.
    config : MetaWorldConfig, optional
    """

    layout = LAYOUT

    def __init__(
        self, task: str, env: Any, expert: Any = None, config: MetaWorldConfig | None = None
    ) -> None:
        self.task = task
        self.env = env
        self.expert = expert
        self.config = config or MetaWorldConfig()
        self.obs: np.ndarray | None = None
        self.start: np.ndarray | None = None
        self.n_objects = 1
        self.placement_seed: int | None = None
        self.grip = -1.0
        self.offset = np.zeros(3)
        self._frames: list[np.ndarray] | None = None  # collected by render_execution
        self._stride = 1

    # ------------------------------------------------------------------------------ reset
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """A new placement from Meta-World's sampler, seeded from ``rng`` (one draw).

        Returns
        -------
        array, shape (2, 7)
            The object's and the goal's frames, robot frame.
        """
        return self.place(int(rng.integers(2**31 - 1)))

    def place(self, seed: int) -> np.ndarray:
        """The placement of Meta-World's sampler seeded with ``seed`` (what :meth:`reset` draws);
        returns its frames (2, 7)."""
        env = self.env
        env.seeded_rand_vec = True  # sample placements from env.np_random (Meta-World's own)
        env._freeze_rand_vec = (
            False  # every reset a new placement, as the goal-observable init does
        )
        env.seed(seed)
        obs, _ = env.reset()
        self.obs = np.asarray(obs, dtype=float)
        self.grip = -1.0  # Meta-World's reset opens the gripper
        self.offset = self._mocap() - self.obs[_HAND]
        hold = self.obs[_HAND].copy()
        for _ in range(self.config.max_reset_steps):  # the scene comes to rest
            before = self.obs[_OBJECTS].copy()
            obs = self._step(hold, self.grip)[0]
            if np.max(np.abs(obs[_OBJECTS] - before)) < self.config.object_rest:
                break
        self.placement_seed = seed
        self.obs = self.start = obs
        self.n_objects = 2 if np.any(obs[11:18] != 0.0) else 1
        return self.frames()

    def frames(self) -> np.ndarray:
        """The frames of the current placement, (2, 7): object, goal."""
        if self.start is None:
            raise RuntimeError("reset() first: no placement yet")
        return np.stack(
            [
                np.concatenate([self.start[4:7], _IDENTITY]),
                np.concatenate([self.start[_GOAL], _IDENTITY]),
            ]
        )

    def hand(self) -> np.ndarray:
        """The hand's position (Meta-World's end effector) in the last observation, (3,)."""
        if self.obs is None:
            raise RuntimeError("reset() first: no observation yet")
        return self.obs[_HAND].copy()

    def _mocap(self) -> np.ndarray:
        return np.array(self.env.data.mocap_pos[0], dtype=float)

    def _step(self, target: np.ndarray, grip: float) -> tuple[np.ndarray, dict]:
        """One Meta-World step towards a hand position: the mocap displacement to the target
        plus the hand's offset from the mocap, clipped to [-1, 1] as Meta-World clips it. The
        offset integrates the hand's error (``offset_gain`` per step, at most ``max_offset``):
        a load or a contact that holds the hand off its target is pushed through."""
        action = np.empty(4)
        target = np.asarray(target, dtype=float)
        move = target + self.offset - self._mocap()
        action[:3] = np.clip(move / self.env.action_scale, -1.0, 1.0)
        action[3] = np.clip(grip, -1.0, 1.0)
        obs, _, _, _, info = self.env.step(action)
        self.obs = np.asarray(obs, dtype=float)
        if self._frames is not None and self.env.curr_path_length % self._stride == 0:
            # Meta-World's frames come bottom row first, from every camera (all seven of
            # box-close's checked by eye, flipped: topview to gripperPOV upright)
            self._frames.append(np.asarray(self.env.render(), dtype=np.uint8)[::-1])
        cfg = self.config
        self.offset = self.offset + cfg.offset_gain * (target - self.obs[_HAND])
        norm = float(np.linalg.norm(self.offset))
        if norm > cfg.max_offset:
            self.offset *= cfg.max_offset / norm
        return self.obs, info

    def steps_left(self) -> int:
        """Steps before Meta-World's ``max_path_length`` ends the episode."""
        return int(self.env.max_path_length - self.env.curr_path_length)

    # ---------------------------------------------------------------------------- execute
    def execute(self, keyframes_robot: np.ndarray) -> Execution:
        """Drive the hand through execution keyframes (m, 5), robot frame, and judge it.

        Returns
        -------
        Execution
            ``observations`` (m, 10 n_objects) (NaN rows: keyframes not reached),
            ``trajectory`` (T, 4): the commanded positions and gripper commands, ``success``:
            ``info["success"]`` at any step (or at the end: ``MetaWorldConfig.success``),
            ``info["record"]`` with the placement's seed, the
            steps run and whether success was seen at any step.
        """
        cfg = self.config
        try:
            X = LAYOUT.check(keyframes_robot, "keyframes_robot")
        except ValueError as exc:
            return self._refused(keyframes_robot, f"invalid keyframes: {exc}")
        if self.start is None:
            raise RuntimeError("reset() first: no placement yet")
        m = len(X)
        positions = np.vstack([self.hand(), X[:, :3]])
        traj = QuinticTrajectory.fit(
            np.hstack([positions, np.tile(_IDENTITY, (m + 1, 1))]),
            max_linear_speed=cfg.max_linear_speed,
            min_segment_time=cfg.min_segment_time,
        )
        rate = 1.0 / float(self.env.dt)
        _, poses = traj.sample(rate)
        key_idx = traj.keyframe_sample_indices(rate)[1:]
        needed = len(poses) - 1 + m * cfg.settle_steps + cfg.final_steps
        if needed > self.steps_left():
            return self._refused(
                X,
                f"trajectory too long: {needed} steps > the {self.steps_left()} Meta-World's "
                f"max_path_length leaves",
            )
        Q = np.full((m, 10 * self.n_objects), np.nan)
        commands = []
        seen_success = False
        info: dict = {}
        k = 0
        for i in range(1, len(poses)):
            target = poses[i, :3]
            _, info = self._step(target, self.grip)
            commands.append([*target, self.grip])
            seen_success |= bool(info.get("success"))
            while k < m and key_idx[k] == i:
                self.grip = float(X[k, 4])
                # the steps the rest of the execution needs at least: never past max_path_length
                reserve = len(poses) - 1 - i + (m - k - 1) * cfg.settle_steps + cfg.final_steps
                for s in range(cfg.max_settle_steps):
                    if s >= cfg.settle_steps and self.steps_left() <= reserve:
                        break
                    before = self.obs[:4].copy()
                    _, info = self._step(target, self.grip)
                    commands.append([*target, self.grip])
                    seen_success |= bool(info.get("success"))
                    if s + 1 >= cfg.settle_steps and self._at_rest(before):
                        break
                Q[k] = goal_features(self.obs, self.start, self.n_objects)
                k += 1
        for _ in range(cfg.final_steps):
            _, info = self._step(poses[-1, :3], self.grip)
            commands.append([*poses[-1, :3], self.grip])
            seen_success |= bool(info.get("success"))
        if cfg.success == "any":  # Meta-World's evaluation: an episode ends at its first success
            success = seen_success
            reason = "info['success'] seen" if success else "no info['success'] at any step"
        else:
            success = bool(info.get("success"))
            reason = (
                "info['success'] at the end"
                if success
                else "no info['success'] at the end"
                + (" (seen on the way)" if seen_success else "")
            )
        record = {
            "placement_seed": self.placement_seed,
            "steps": len(commands),
            "success_seen": seen_success,
        }
        return Execution(
            observations=Q,
            trajectory=np.array(commands),
            success=success,
            reason=reason,
            info={"record": record, "keyframe_times": traj.times[1:].copy()},
        )

    def _at_rest(self, before: np.ndarray) -> bool:
        """The hand and the gripper moved less than ``rest_speed`` in the last step."""
        moved = np.abs(self.obs[:4] - before)
        return bool(np.linalg.norm(moved[:3]) < self.config.rest_speed) and bool(
            moved[3] < self.config.rest_speed
        )

    def _refused(self, keyframes: Any, reason: str) -> Execution:
        n = len(keyframes) if np.ndim(keyframes) == 2 and len(keyframes) else 1
        return Execution(
            np.full((n, 10 * self.n_objects), np.nan),
            np.zeros((0, 4)),
            False,
            reason,
            {"record": {"placement_seed": self.placement_seed, "steps": 0}},
        )

    def render_execution(
        self, keyframes_robot: np.ndarray, stride: int = 4
    ) -> tuple[list[np.ndarray], Execution]:
        """:meth:`execute`, rendering a frame every ``stride`` Meta-World steps from the camera
        :func:`make_env` was given.

        Returns
        -------
        frames : list of array, each (h, w, 3), uint8
            Upright, at ``1 / (stride * env.dt)`` frames per second of simulated time.
        execution : Execution
        """
        if stride < 1:
            raise ValueError(f"stride: expected an integer >= 1, got {stride!r}")
        self._frames, self._stride = [], int(stride)
        try:
            execution = self.execute(keyframes_robot)
            return self._frames, execution
        finally:
            self._frames = None

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


# --------------------------------------------------------------------------- demonstrations
def debounce(grip: np.ndarray, min_run: int, tolerance: float = 0.2) -> np.ndarray:
    """A gripper command without its chatter: every run of one command (changes within
    ``tolerance``) shorter than ``min_run`` steps, but the first, takes the command before it.

    The box-close expert, for one, loosens its grip for a few steps whenever the lid slides in
    it (docs/decisions.md, "Meta-World: keyframes where the gripper changes and the path turns").

    Parameters
    ----------
    grip : array, shape (T,)
    min_run : int
    tolerance : float

    Returns
    -------
    array, shape (T,)
    """
    g = np.array(grip, dtype=float)
    start = 0
    while start < len(g):
        end = start + 1
        while end < len(g) and abs(g[end] - g[start]) <= tolerance:
            end += 1
        if start > 0 and end - start < min_run:
            g[start:end] = g[start - 1]
        start = end
    return g


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of ``points`` (n, 3) to the segment from ``a`` to ``b``, (n,)."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom == 0.0 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _simplify(path: np.ndarray, tolerance: float) -> list[int]:
    """Ramer-Douglas-Peucker: indices of the points whose straight segments stay within
    ``tolerance`` of ``path`` (n, 3), the first and the last included."""
    keep = {0, len(path) - 1}
    stack = [(0, len(path) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = _segment_distances(path[i + 1 : j], path[i], path[j])
        k = int(np.argmax(d))
        if d[k] > tolerance:
            keep.add(i + 1 + k)
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return sorted(keep)


def extract_keyframes(
    hand: np.ndarray, grip: np.ndarray, config: MetaWorldConfig | None = None
) -> tuple[list[int], np.ndarray]:
    """The keyframes of a recorded trajectory: where the hand comes to rest, where its path
    turns, where the gripper acts, and the end.

    * A rest: a run of steps in which the hand moves less than ``rest_speed``; its keyframe is
      the run's last step, where the hand leaves (the rest before the first move is the start).
    * A turn: the path between rests is simplified by Ramer-Douglas-Peucker, the fewest points
      whose straight segments stay within ``path_tolerance`` of it (the execution moves in
      straight segments between keyframes).
    * A gripper change acts where the hand is at rest at it, or where it next comes to rest
      within ``max_grip_wait`` steps, else at the step of the change: a keyframe's command is
      given on arrival and the hand waits for the gripper, so an expert that changes its
      command on the way and then waits makes the same demonstration.

    Keyframes fewer than ``min_gap`` steps apart are merged into the later
    (docs/decisions.md, "Meta-World: keyframes where the hand rests, the path turns and the
    gripper acts").

    Parameters
    ----------
    hand : array, shape (T + 1, 3)
        The hand's positions, before each step and after the last.
    grip : array, shape (T,)
        The gripper command of each step (:func:`debounce` it first).
    config : MetaWorldConfig, optional

    Returns
    -------
    keys : list of int
        Indices into ``hand``, increasing, without the start 0, the last ``T``.
    commands : array, shape (len(keys),)
        The gripper command given at each keyframe and held on the way to the next: the
        expert's, each change delayed to where it acts.
    """
    cfg = config or MetaWorldConfig()
    hand = np.asarray(hand, dtype=float)
    grip = np.asarray(grip, dtype=float)
    if hand.ndim != 2 or hand.shape[1] != 3 or len(hand) != len(grip) + 1 or len(grip) < 1:
        raise ValueError(
            f"hand, grip: expected shapes (T + 1, 3) and (T,) with T >= 1, got {hand.shape} "
            f"and {grip.shape}"
        )
    n = len(grip)
    still = np.linalg.norm(np.diff(hand, axis=0), axis=1) < cfg.rest_speed  # during step t
    rests: list[tuple[int, int]] = []  # (first, last) hand index of each rest
    t = 0
    while t < n:
        if not still[t]:
            t += 1
            continue
        u = t
        while u < n and still[u]:
            u += 1
        if t > 0:
            rests.append((t, u))
        t = u
    keys = {last for _, last in rests if last < n} | {n}
    bounds = [0, *sorted({b for r in rests for b in r if b <= n}), n]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b - a >= 2:
            keys |= {a + i for i in _simplify(hand[a : b + 1], cfg.path_tolerance)}
    acting = grip.copy()
    for c in (t for t in range(1, n) if abs(grip[t] - grip[t - 1]) > cfg.grip_change):
        wait = [first for first, last in rests if last >= c and first <= c + cfg.max_grip_wait]
        at = max(wait[0], c) if wait else c
        acting[c:at] = grip[c - 1]
        keys.add(at)
    keys.discard(0)
    merged: list[int] = []
    for k in sorted(keys):
        if merged and k - merged[-1] < cfg.min_gap:
            merged[-1] = k
        else:
            merged.append(k)
    return merged, acting[np.minimum(merged, n - 1)]


def dtw_first_match(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dynamic time warping of two sequences: for each row of ``a`` (n, d), the first row of
    ``b`` (m, d) the optimal warping path matches it to, (n,) int.

    The path runs from (0, 0) to (n - 1, m - 1) in steps of one row of either or both, and
    minimises the sum of the Euclidean distances of the rows it matches.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise ValueError(
            f"a, b: expected shapes (n, d) and (m, d), n, m >= 1, got {a.shape} and {b.shape}"
        )
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        # from above or the diagonal, for every column at once; then from the left, in order
        row = np.minimum(acc[i - 1, 1:], acc[i - 1, :-1]) + cost[i - 1]
        out = acc[i]
        left = np.inf
        for j in range(m):
            left = min(row[j], left + cost[i - 1, j])
            out[j + 1] = left
    first = np.full(n, m, dtype=int)
    i, j = n, m
    while i > 0 and j > 0:
        first[i - 1] = min(first[i - 1], j - 1)
        step = int(np.argmin([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]]))
        i, j = (i - 1, j - 1) if step == 0 else ((i - 1, j) if step == 1 else (i, j - 1))
    return first


def align_keyframes(
    tracks: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    config: MetaWorldConfig | None = None,
) -> list[tuple[list[int], np.ndarray]]:
    """Keyframes that mean the same in every demonstration: one demonstration's keyframes
    carried to the others.

    Each demonstration's own keyframes (:func:`extract_keyframes`) vary in number: a turn or a
    rest near its threshold is kept in some demonstrations and not in others, and an action
    model's state then mixes two kinds of keyframe (box-close's grasp with a turn 2 cm after
    it: docs/decisions.md, "Meta-World: keyframes aligned across demonstrations"). Here the
    reference is the demonstration with the median number of its own keyframes (the first
    such). Each other one gets the reference's keyframes at the steps that a dynamic time warping
    (:func:`dtw_first_match`) matches to them. The warping is over the hand's path relative to
    the object's start and the gripper command, weighted by ``align_grip_scale`` metres per
    unit. A carried keyframe lands on the first matched step, one step after the keyframe
    before it at least, and the last keyframe on the demonstration's end. The gripper commands
    are the reference's.

    Parameters
    ----------
    tracks : list of (hand, grip, object)
        Per demonstration: the hand's positions (T + 1, 3), the gripper command (T,)
        (:func:`debounce` it first) and the object's start position (3,).
    config : MetaWorldConfig, optional

    Returns
    -------
    list of (keys, commands)
        As :func:`extract_keyframes` returns them, one per demonstration, in order, each with
        the reference's number of keyframes.
    """
    cfg = config or MetaWorldConfig()
    own = [extract_keyframes(hand, grip, cfg) for hand, grip, _ in tracks]
    if len(own) < 2:
        return own
    counts = [len(keys) for keys, _ in own]
    ref = int(np.flatnonzero(np.array(counts) == int(np.sort(counts)[len(counts) // 2]))[0])

    def features(hand: np.ndarray, grip: np.ndarray, obj: np.ndarray) -> np.ndarray:
        g = np.concatenate([grip[:1], grip]) * cfg.align_grip_scale  # one per hand position
        return np.column_stack([np.asarray(hand, dtype=float) - obj, g])

    ref_keys, ref_commands = own[ref]
    ref_features = features(*tracks[ref])
    out = []
    for d, (hand, grip, obj) in enumerate(tracks):
        if d == ref:
            out.append((list(ref_keys), ref_commands.copy()))
            continue
        match = dtw_first_match(ref_features, features(hand, grip, obj))
        end = len(grip)
        keys = []
        for k in ref_keys[:-1]:
            keys.append(min(max(int(match[k]), keys[-1] + 1 if keys else 1), end))
        keys.append(end)
        out.append((keys, ref_commands.copy()))
    return out


def frame_weights(
    positions: np.ndarray, frames: np.ndarray, rule: str = "distance", radius: float = 0.01
) -> np.ndarray:
    """How much each keyframe of one demonstration follows the goal (0: the object, 1: the goal).

    ``"distance"``: inverse-distance weights of the two frames, ``w = d_o^2 / (d_o^2 + d_g^2)``
    (Shepard's weights, power 2), ``d_o``, ``d_g`` the distances from the keyframe's position to
    the object's and to the goal's (docs/decisions.md, "Meta-World: a keyframe's frame follows
    the nearer of object and goal").

    ``"contact"``: the same between the object and the goal, but the approach follows the object
    alone (w = 0 up to the last keyframe within ``radius`` of the hand's nearest approach to the
    object) and what comes after the goal is reached follows the goal alone (w = 1 from the first
    keyframe within ``radius`` of the nearest approach to the goal, when that comes later). A
    keyframe high over the object is about as far from both frames; by distance it would move
    with a third of how the goal's offset from the object changes between placements
    (docs/decisions.md, "Meta-World: the approach in the object's frame").

    Parameters
    ----------
    positions : array, shape (m, 3)
        Robot frame, in the demonstration's order.
    frames : array, shape (2, 7)
    rule : {"distance", "contact"}
    radius : float
        Metres (``"contact"``).

    Returns
    -------
    array, shape (m,)
    """
    if rule not in FRAME_RULES:
        raise ValueError(f"rule: expected one of {FRAME_RULES}, got {rule!r}")
    p = np.asarray(positions, dtype=float)
    d_o = np.sum((p - frames[0, :3]) ** 2, axis=1)
    d_g = np.sum((p - frames[1, :3]) ** 2, axis=1)
    total = d_o + d_g
    w = np.divide(d_o, total, out=np.zeros_like(total), where=total > 0)
    if rule == "contact" and len(p):
        r_o, r_g = np.sqrt(d_o), np.sqrt(d_g)
        last_at_object = int(np.flatnonzero(r_o <= r_o.min() + radius)[-1])
        first_at_goal = int(np.flatnonzero(r_g <= r_g.min() + radius)[0])
        w[: last_at_object + 1] = 0.0
        if first_at_goal > last_at_object:
            w[first_at_goal:] = 1.0
    return w


def bias_keyframes(
    keyframes_robot: np.ndarray,
    frames: np.ndarray,
    bias: float,
    rule: str = "nearest",
    direction: str = "up_towards_robot",
) -> np.ndarray:
    """The bad demonstrations' rule, the same for every task: keyframes moved by ``bias``.
    ``rule="nearest"``: the one nearest the object, as the paper's Sec. V-A biases its second
    keyframe away from the box; ``"all"`` (the default of :class:`MetaWorldConfig`): every
    keyframe (a teacher who misjudged where the object is).

    ``direction="up_towards_robot"`` (the default of :class:`MetaWorldConfig`) moves each by
    ``bias`` up (+z) and ``bias`` towards the robot (-y); ``"away"`` moves each by ``bias`` along
    the line from the object's start to the keyframe, away from the object (straight up for a
    keyframe within 1 mm of it), as the paper's Sec. V-A words it.

    Parameters
    ----------
    keyframes_robot : array, shape (m, 5)
        A demonstration's keyframes, robot frame.
    frames : array, shape (2, 7)
    bias : float
        Metres.
    rule : {"all", "nearest"}
    direction : {"up_towards_robot", "away"}

    Returns
    -------
    array, shape (m, 5)
        A copy; the weights and gripper commands unchanged.
    """
    out = np.array(keyframes_robot, dtype=float)
    if rule not in ("all", "nearest"):
        raise ValueError(f"rule: expected 'all' or 'nearest', got {rule!r}")
    if direction not in BIAS_DIRECTIONS:
        raise ValueError(f"direction: expected one of {BIAS_DIRECTIONS}, got {direction!r}")
    offsets = out[:, :3] - frames[0, :3]
    if rule == "all":
        k = np.arange(len(out))
    else:
        k = np.array([int(np.argmin(np.linalg.norm(offsets, axis=1)))])
    if direction == "up_towards_robot":
        out[k, 1] -= bias
        out[k, 2] += bias
    else:
        norm = np.linalg.norm(offsets[k], axis=1, keepdims=True)
        unit = np.where(norm > 1e-3, offsets[k] / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
        out[k, :3] += bias * unit
    return out


@dataclass(frozen=True)
class _Recording:
    frames: np.ndarray
    obs: np.ndarray  # (T + 1, 39)
    grip: np.ndarray  # (T,)
    success_step: int | None
    seed: int | None


def _record_expert(env: MetaWorldEnv, rng: np.random.Generator) -> _Recording:
    """Run the task's expert from a new placement until its first success and until its hand
    is at rest after it (or the end of the episode)."""
    cfg = env.config
    frames = env.reset(rng)
    obs = [env.obs]
    grip = []
    first = None
    with warnings.catch_warnings():
        # Meta-World's experts warn that their gains exceed the action's [-1, 1]; it clips them
        warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
        while env.steps_left() > 0:
            action = np.asarray(env.expert.get_action(env.obs), dtype=float)
            o, _, _, _, info = env.env.step(action)
            env.obs = np.asarray(o, dtype=float)
            obs.append(env.obs)
            grip.append(float(action[3]))
            if first is None and info.get("success"):
                first = len(grip)
            if first is not None and len(grip) >= first + cfg.hold_steps:
                still = np.linalg.norm(obs[-1][_HAND] - obs[-2][_HAND]) < cfg.rest_speed
                if still or len(grip) >= first + cfg.max_hold_steps:
                    break
    return _Recording(frames, np.array(obs), np.array(grip), first, env.placement_seed)


def expert_demos(
    env: MetaWorldEnv, kind: str, n: int, rng: np.random.Generator
) -> list[Demonstration]:
    """``n`` demonstrations of the task's scripted expert, each at a new placement.

    A demonstration is made as a kinesthetic teacher's is: the expert runs from a new placement
    and its trajectory is recorded; keyframes are extracted from it (:func:`extract_keyframes`);
    then the robot executes those keyframes at the same placement (:meth:`MetaWorldEnv.execute`)
    and the goal keyframes are what it observed, at rest, at each keyframe. A placement whose
    expert fails, or whose keyframes do not succeed when executed, is replaced by a new one (the
    teacher gives successful demonstrations).

    Parameters
    ----------
    env : MetaWorldEnv
        With its ``expert``.
    kind : {"good", "bad"}
        ``"bad"``: the action keyframes of each good demonstration biased
        (:func:`bias_keyframes`); the goal keyframes stay the good execution's, as the paper
        shares one goal model between the good and the bad action models.
    n : int
    rng : numpy.random.Generator
        The placements' seeds.

    Returns
    -------
    list of Demonstration
        ``action_keyframes`` (m, 5) in the object frame (:data:`LAYOUT`), ``ee_poses`` the same
        in the robot frame, ``goal_keyframes`` (m, 10 n_objects), ``object_pose`` the frames
        (2, 7); ``info`` holds the placement's seed, the keyframe steps and the placements that
        were replaced.

    Raises
    ------
    RuntimeError
        ``max_tries`` placements in a row gave no demonstration (``keyframes="aligned"``:
        ``max_tries * n`` placements were replaced in all).
    """
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    if env.expert is None:
        raise ValueError(f"{env.task}: the environment has no scripted expert")
    cfg = env.config
    if cfg.keyframes == "aligned":
        return _aligned_demos(env, kind, n, rng)
    demos = []
    while len(demos) < n:
        replaced: list[dict[str, Any]] = []
        for _ in range(cfg.max_tries):
            demo = _demonstrate(env, kind, rng)
            if isinstance(demo, Demonstration):
                break
            replaced.append(demo)
        else:
            raise RuntimeError(
                f"{env.task}: no demonstration on {cfg.max_tries} placements in a row: {replaced}"
            )
        demo.info["replaced"] = replaced
        demos.append(demo)
    return demos


def _bias(config: MetaWorldConfig, placement_seed: int | None) -> float:
    """The bias of one bad demonstration (:attr:`MetaWorldConfig.bias_jitter`), m."""
    if config.bias_jitter == 0.0:
        return config.bias
    u = np.random.default_rng([27, placement_seed or 0]).uniform(-1.0, 1.0)
    return config.bias * (1.0 + config.bias_jitter * u)


def _expert_failed(rec: _Recording) -> dict[str, Any]:
    """Why a placement was replaced: its expert did not succeed (``info["replaced"]``)."""
    return {"placement_seed": rec.seed, "why": "the expert did not succeed"}


def _demonstrate(env: MetaWorldEnv, kind: str, rng: np.random.Generator) -> Any:
    """One demonstration at a new placement, or why there is none (a dict)."""
    rec = _record_expert(env, rng)
    if rec.success_step is None:
        return _expert_failed(rec)
    keys, command = extract_keyframes(rec.obs[:, _HAND], _debounced(env, rec), env.config)
    return _demonstration(env, kind, rec, keys, command)


def _debounced(env: MetaWorldEnv, rec: _Recording) -> np.ndarray:
    return debounce(rec.grip, env.config.min_grip_run, env.config.grip_change)


def _aligned_demos(
    env: MetaWorldEnv, kind: str, n: int, rng: np.random.Generator
) -> list[Demonstration]:
    """:func:`expert_demos` with ``keyframes="aligned"``: ``n`` successful recordings of the
    expert, their keyframes aligned (:func:`align_keyframes`), each executed at its own
    placement; recordings whose keyframes fail are replaced by new ones and the keyframes of
    all are aligned again, until every one succeeds."""
    cfg = env.config
    recordings: list[_Recording] = []
    replaced: list[dict[str, Any]] = []
    while True:
        while len(recordings) < n:
            if len(replaced) >= cfg.max_tries * n:
                raise RuntimeError(
                    f"{env.task}: no {n} demonstrations, {len(replaced)} placements replaced: "
                    f"{replaced[-cfg.max_tries :]}"
                )
            rec = _record_expert(env, rng)
            if rec.success_step is None:
                replaced.append(_expert_failed(rec))
            else:
                recordings.append(rec)
        tracks = [(r.obs[:, _HAND], _debounced(env, r), r.frames[0, :3]) for r in recordings]
        made = [
            _demonstration(env, kind, r, keys, command)
            for r, (keys, command) in zip(recordings, align_keyframes(tracks, cfg), strict=True)
        ]
        failed = [i for i, d in enumerate(made) if not isinstance(d, Demonstration)]
        if not failed:
            break
        replaced += [made[i] for i in failed]
        recordings = [r for i, r in enumerate(recordings) if i not in failed]
    for demo in made:
        demo.info["replaced"] = list(replaced)
    return made


def _demonstration(
    env: MetaWorldEnv, kind: str, rec: _Recording, keys: list[int], command: np.ndarray
) -> Any:
    """The demonstration of one recording and its keyframes, or why there is none (a dict)."""
    positions = rec.obs[keys][:, _HAND]
    cfg = env.config
    weights = frame_weights(positions, rec.frames, cfg.frame_rule, cfg.contact_radius)
    robot = np.column_stack([positions, weights, command])
    action = LAYOUT.to_object_frame(robot, rec.frames)
    frames = env.place(rec.seed)  # the same placement, at rest as the expert found it
    execution = env.execute(LAYOUT.to_robot_frame(action, frames))
    if not execution.success:
        return {"placement_seed": rec.seed, "why": f"its keyframes failed: {execution.reason}"}
    if kind == "bad":
        robot = bias_keyframes(
            robot,
            rec.frames,
            _bias(env.config, rec.seed),
            env.config.bias_rule,
            env.config.bias_direction,
        )
        action = LAYOUT.to_object_frame(robot, rec.frames)
    return Demonstration(
        skill=SKILL_PREFIX + env.task,
        kind=kind,
        action_keyframes=action,
        ee_poses=robot,
        goal_keyframes=execution.observations,
        object_pose=rec.frames,
        rgb=np.zeros((0, 0, 0, 3), dtype=np.uint8),
        depth=np.zeros((0, 0, 0), dtype=np.float32),
        K=np.eye(3),
        T_cam=np.eye(4),
        success=True,
        reason=f"the expert's first success at step {rec.success_step}; its keyframes: "
        + execution.reason,
        action_kind=kind,
        goal_kind="good",
        info={"placement_seed": rec.seed, "keyframe_steps": keys},
    )
