"""A Meta-World task's demonstrations: its scripted expert's, good and bad (:func:`expert_demos`).

A demonstration is made as a kinesthetic teacher's is. The task's scripted expert runs from a
new placement until ``info["success"]`` (and ``hold_steps`` more) and its trajectory is
recorded; keyframes are extracted from it
(:mod:`keyframe_lfd.backends.metaworld.keyframes`); the robot executes them at the same
placement and the goal keyframes are what it observed. Meta-World's ``info["success"]`` thus
makes the demonstrations as well as judging executions: it ends the expert's recording at its
first success, and a placement is replaced where the expert does not succeed or where its
keyframes, executed, do not (the teacher gives successful demonstrations).

Bad demonstrations are the good ones with one rule for every task (:func:`bias_keyframes`):
every keyframe moved up and towards the robot by 3 cm, give or take 3 cm (uniform), drawn per
demonstration (``DemonstrationSettings.bias``, ``bias_rule``, ``bias_jitter``;
docs/decisions/metaworld.md, "Meta-World: the bad demonstrations").
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from keyframe_lfd.backends.metaworld.env import OBS_HAND, SKILL_PREFIX, MetaWorldEnv
from keyframe_lfd.backends.metaworld.keyframes import (
    LAYOUT,
    align_keyframes,
    debounce,
    extract_keyframes,
    frame_weights,
)
from keyframe_lfd.backends.metaworld.settings import BIAS_DIRECTIONS, MetaWorldConfig
from keyframe_lfd.environment import Demonstration

__all__ = ["KINDS", "bias_keyframes", "expert_demos"]

#: The demonstrations :func:`expert_demos` makes: the expert's, and the expert's biased.
KINDS = ("good", "bad")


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
    hold, rest_speed = env.config.demonstrations, env.config.execution.rest_speed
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
            if first is not None and len(grip) >= first + hold.hold_steps:
                still = np.linalg.norm(obs[-1][OBS_HAND] - obs[-2][OBS_HAND]) < rest_speed
                if still or len(grip) >= first + hold.max_hold_steps:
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
    if env.config.extraction.keyframes == "aligned":
        return _aligned_demos(env, kind, n, rng)
    max_tries = env.config.demonstrations.max_tries
    demos = []
    while len(demos) < n:
        replaced: list[dict[str, Any]] = []
        for _ in range(max_tries):
            demo = _demonstrate(env, kind, rng)
            if isinstance(demo, Demonstration):
                break
            replaced.append(demo)
        else:
            raise RuntimeError(
                f"{env.task}: no demonstration on {max_tries} placements in a row: {replaced}"
            )
        demo.info["replaced"] = replaced
        demos.append(demo)
    return demos


def _bias(config: MetaWorldConfig, placement_seed: int | None) -> float:
    """The bias of one bad demonstration (:attr:`DemonstrationSettings.bias_jitter`), m."""
    demos = config.demonstrations
    if demos.bias_jitter == 0.0:
        return demos.bias
    u = np.random.default_rng([27, placement_seed or 0]).uniform(-1.0, 1.0)
    return demos.bias * (1.0 + demos.bias_jitter * u)


def _expert_failed(rec: _Recording) -> dict[str, Any]:
    """Why a placement was replaced: its expert did not succeed (``info["replaced"]``)."""
    return {"placement_seed": rec.seed, "why": "the expert did not succeed"}


def _demonstrate(env: MetaWorldEnv, kind: str, rng: np.random.Generator) -> Any:
    """One demonstration at a new placement, or why there is none (a dict)."""
    rec = _record_expert(env, rng)
    if rec.success_step is None:
        return _expert_failed(rec)
    keys, command = extract_keyframes(rec.obs[:, OBS_HAND], _debounced(env, rec), env.config)
    return _demonstration(env, kind, rec, keys, command)


def _debounced(env: MetaWorldEnv, rec: _Recording) -> np.ndarray:
    ext = env.config.extraction
    return debounce(rec.grip, ext.min_grip_run, ext.grip_change)


def _aligned_demos(
    env: MetaWorldEnv, kind: str, n: int, rng: np.random.Generator
) -> list[Demonstration]:
    """:func:`expert_demos` with ``keyframes="aligned"``: ``n`` successful recordings of the
    expert, their keyframes aligned (:func:`align_keyframes`), each executed at its own
    placement; recordings whose keyframes fail are replaced by new ones and the keyframes of
    all are aligned again, until every one succeeds."""
    cfg = env.config
    max_tries = cfg.demonstrations.max_tries
    recordings: list[_Recording] = []
    replaced: list[dict[str, Any]] = []
    while True:
        while len(recordings) < n:
            if len(replaced) >= max_tries * n:
                raise RuntimeError(
                    f"{env.task}: no {n} demonstrations, {len(replaced)} placements replaced: "
                    f"{replaced[-max_tries:]}"
                )
            rec = _record_expert(env, rng)
            if rec.success_step is None:
                replaced.append(_expert_failed(rec))
            else:
                recordings.append(rec)
        tracks = [(r.obs[:, OBS_HAND], _debounced(env, r), r.frames[0, :3]) for r in recordings]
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
    positions = rec.obs[keys][:, OBS_HAND]
    ext = env.config.extraction
    weights = frame_weights(positions, rec.frames, ext.frame_rule, ext.contact_radius)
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
            env.config.demonstrations.bias_rule,
            env.config.demonstrations.bias_direction,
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
