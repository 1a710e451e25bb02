"""A Meta-World v3 task as a :class:`keyframe_lfd.environment.Environment`, by its own name.

Meta-World (Farama, ``metaworld`` 3.1.1) is used as a library: its goal-observable task classes
(``metaworld.env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE``), its own task sampling and seeding,
its scripted experts (``metaworld.policies.ENV_POLICY_MAP``) and its success signal
(``info["success"]``). Every task with a scripted policy runs by name (:func:`task_names`,
:func:`make_env`); the skill of the run layer is ``"metaworld:<task>"`` (:data:`SKILL_PREFIX`).

``reset(rng)``
    A placement drawn by Meta-World's own sampler (its ``_random_reset_space``, seeded with
    ``env.seed``), the seed drawn from ``rng``; returns the frames ``(2, 7)``: the first object's
    position and the goal's, unrotated (Meta-World randomises positions only). They are read
    once the scene is at rest, the hand held where reset left it: the observation ``reset``
    itself returns reports, for some tasks, the previous placement's object, and some objects
    are dropped into place (docs/decisions/metaworld.md, "Meta-World: the frames of the scene
    at rest").
``execute(keyframes)``
    A rest-to-rest quintic through the keyframes' positions from the hand's
    (:class:`keyframe_lfd.trajectory.QuinticTrajectory`), sampled at Meta-World's control rate
    (``1 / env.dt``). Each step's action moves Meta-World's mocap to the next point plus the
    hand's offset from the mocap at rest (measured at reset), clipped to Meta-World's [-1, 1].
    A keyframe's gripper command is given when the keyframe is reached and holds until the
    next, as a keyframe demonstration records it; at each keyframe the hand is held until it
    and the gripper are at rest, then the goal keyframe is observed. The oracle is
    ``info["success"]`` at any step of the execution and ``final_steps`` more, as Meta-World's
    own evaluation counts an episode (``ExecutionSettings.success``); it judges the methods'
    executions and, when the demonstrations are made, the expert's and its keyframes'.
Goal keyframes (:func:`goal_features`)
    The object state of Meta-World's observation, not our perception: per object (one or two),
    its position relative to the goal, relative to where it started, and its quaternion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from keyframe_lfd.backends.metaworld.keyframes import LAYOUT
from keyframe_lfd.backends.metaworld.settings import MetaWorldConfig
from keyframe_lfd.environment import Execution
from keyframe_lfd.trajectory import QuinticTrajectory

__all__ = [
    "OBS_GOAL",
    "OBS_HAND",
    "OBS_OBJECTS",
    "SKILL_PREFIX",
    "MetaWorldEnv",
    "goal_features",
    "make_env",
    "metaworld_version",
    "task_names",
]

#: A run layer skill ``"metaworld:<task>"`` is the Meta-World task ``<task>``.
SKILL_PREFIX = "metaworld:"

#: Meta-World's 39-D observation: hand (3), gripper opening (1), two objects of position (3) and
#: quaternion (4), the previous frame (18), the goal position (3).
OBS_HAND, OBS_OBJECTS, OBS_GOAL = slice(0, 3), slice(4, 18), slice(36, 39)
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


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
    objs = np.asarray(obs, dtype=float)[OBS_OBJECTS].reshape(2, 7)[:n_objects]
    first = np.asarray(start, dtype=float)[OBS_OBJECTS].reshape(2, 7)[:n_objects]
    goal = np.asarray(obs, dtype=float)[OBS_GOAL]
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
        self.offset = self._mocap() - self.obs[OBS_HAND]
        hold = self.obs[OBS_HAND].copy()
        for _ in range(self.config.execution.max_reset_steps):  # the scene comes to rest
            before = self.obs[OBS_OBJECTS].copy()
            obs = self._step(hold, self.grip)[0]
            if np.max(np.abs(obs[OBS_OBJECTS] - before)) < self.config.execution.object_rest:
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
                np.concatenate([self.start[OBS_GOAL], _IDENTITY]),
            ]
        )

    def hand(self) -> np.ndarray:
        """The hand's position (Meta-World's end effector) in the last observation, (3,)."""
        if self.obs is None:
            raise RuntimeError("reset() first: no observation yet")
        return self.obs[OBS_HAND].copy()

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
        cfg = self.config.execution
        self.offset = self.offset + cfg.offset_gain * (target - self.obs[OBS_HAND])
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
            ``info["success"]`` at any step (or at the end: ``ExecutionSettings.success``),
            ``info["record"]`` with the placement's seed, the
            steps run and whether success was seen at any step.
        """
        cfg = self.config.execution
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
        rest_speed = self.config.execution.rest_speed
        return bool(np.linalg.norm(moved[:3]) < rest_speed) and bool(moved[3] < rest_speed)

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
