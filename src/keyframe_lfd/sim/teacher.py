"""A scripted kinesthetic teacher: keyframe demonstrations of any registered skill, with human-like
variation, recorded in the simulator.

A demonstration is a short sequence of end-effector keyframes defined relative to the target object
by the skill's script (:attr:`keyframe_lfd.sim.skills.Skill.script`), perturbed as a person's
demonstrations differ from one another: each keyframe moved by about a centimetre (8 mm per axis,
standard deviation), turned by a few degrees (3 deg per axis: the rotation angle is drawn with a
standard deviation of sqrt(3) x 3 deg about a random axis), and in a quarter of the demonstrations
an extra keyframe (the skill's first stop on the way, before the object is touched). A skill may
also have a per-demonstration style (pour: how far the teacher tips the cup). The teacher then
*executes* the demonstration in the simulator (the arm moved through the keyframes, as in
kinesthetic teaching) and records at each keyframe the overhead RGB-D frame and the goal keyframe
computed from it, and the action keyframe (end-effector pose in the object frame).

Goal keyframes of bad demonstrations
------------------------------------
The paper shares one goal model between the good and the bad action models ("The goal models are
shared for both action models"; for pour, "we teach a successful goal model using 10
demonstrations [...] but start the self-improvement with unsuccessful action models"). So a bad
demonstration is made from a good one: the good demonstration (same variation draws) is executed
and its goal keyframes, frames and outcome are recorded, and the *action* keyframes are those of the
modified demonstration. ``Demonstration.action_kind`` says which script the action keyframes follow;
``goal_keyframes`` always come from a successful-by-design execution. With
``execute_bad=True`` the modified demonstration is executed too and its own outcome is kept in
``bad_success``/``bad_reason`` (not needed for learning; useful to check the bias does harm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from keyframe_lfd.environment import Demonstration
from keyframe_lfd.geometry import (
    quat_from_axis_angle,
    quat_multiply,
    to_object_frame,
    to_robot_frame,
)

from .env import SimEnv, make_env
from .skills import Skill, get_skill

__all__ = [
    "TeacherConfig",
    "demo_keyframes",
    "demonstrate",
    "generate_demos",
    "modify",
    "reached_poses",
]


@dataclass(frozen=True)
class TeacherConfig:
    """How much the scripted teacher varies between demonstrations.

    Attributes
    ----------
    position_noise : float
        Standard deviation of each keyframe's position perturbation, per axis (m).
    rotation_noise : float
        Standard deviation of each keyframe's rotation perturbation, per axis (rad).
    extra_keyframe_prob : float
        Probability that a demonstration has the skill's extra keyframe on the way.
    scale : float
        Multiplies the position, rotation and style noise: 1 is the teacher as designed.
    """

    position_noise: float = 0.008
    rotation_noise: float = math.radians(3.0)
    extra_keyframe_prob: float = 0.25
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.position_noise < 0 or self.rotation_noise < 0 or self.scale < 0:
            raise ValueError(
                f"expected noise >= 0, got {self.position_noise}, {self.rotation_noise}, "
                f"scale {self.scale}"
            )
        if not 0 <= self.extra_keyframe_prob <= 1:
            raise ValueError(
                f"expected 0 <= extra_keyframe_prob <= 1, got {self.extra_keyframe_prob}"
            )


# ---------------------------------------------------------------------------------------------
# variation and recording


def _perturb(keyframes: np.ndarray, draws: dict) -> np.ndarray:
    """Apply drawn perturbations (object frame) to keyframes, shape (m, 7)."""
    out = keyframes.copy()
    for i in range(len(out)):
        out[i, :3] += draws["dpos"][i]
        dq = quat_from_axis_angle(draws["axis"][i], draws["angle"][i])
        out[i, 3:] = quat_multiply(dq, out[i, 3:])
    return out


def _draw(rng: np.random.Generator, m: int, cfg: TeacherConfig, skill: Skill) -> dict:
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return {
        "dpos": rng.normal(scale=cfg.position_noise * cfg.scale, size=(m, 3)),
        "axis": axis,
        "angle": np.abs(rng.normal(scale=cfg.rotation_noise * cfg.scale * math.sqrt(3), size=m)),
        "extra": bool(rng.random() < cfg.extra_keyframe_prob),
        "style": float(rng.normal(scale=skill.style_noise * cfg.scale)),
    }


def demo_keyframes(
    skill: str | Skill,
    kind: str,
    rng: np.random.Generator,
    config: TeacherConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw one demonstration's action keyframes: the good one and the one of ``kind``.

    Both use the same variation draws, so the bad demonstration is the good one modified.

    Returns
    -------
    good, of_kind : arrays, shape (m, 7)
        Object frame; ``m`` is the script's length, plus one with the extra keyframe.
    """
    spec = skill if isinstance(skill, Skill) else get_skill(skill)
    spec.check_kind(kind)
    cfg = config or TeacherConfig()
    draws = _draw(rng, len(spec.script("good", 0.0)) + 1, cfg, spec)
    style = draws["style"]
    good = spec.script("good", style)
    bad = spec.script(kind, style)
    if draws["extra"] and spec.extra_keyframe is not None:
        idx, kf_good = spec.extra_keyframe("good", style)
        _, kf_bad = spec.extra_keyframe(kind, style)
        good = np.insert(good, idx, kf_good, axis=0)
        bad = np.insert(bad, idx, kf_bad, axis=0)
    m = len(good)
    draws = {k: (v[:m] if isinstance(v, np.ndarray) else v) for k, v in draws.items()}
    return _perturb(good, draws), _perturb(bad, draws)


def demonstrate(
    env: SimEnv,
    kind: str,
    rng: np.random.Generator,
    config: TeacherConfig | None = None,
    execute_bad: bool = False,
) -> Demonstration:
    """Record one demonstration: reset the scene, draw keyframes, execute, record.

    Parameters
    ----------
    env : SimEnv
        The environment of the skill (its ``skill`` decides the script).
    kind : str
        See the module docstring.
    rng : numpy.random.Generator
        Draws the object pose and the teacher's variation.
    config : TeacherConfig, optional
    execute_bad : bool
        Also execute the modified keyframes of a bad kind (from the same start) and record the
        oracle's verdict in ``bad_success``.

    Returns
    -------
    Demonstration
    """
    good, of_kind = demo_keyframes(env.skill_spec, kind, rng, config)
    reset_seed = int(rng.integers(2**63))
    obj = env.reset(np.random.default_rng(reset_seed))  # the object frame the robot knows
    true = env.true_object_pose  # where the teacher, looking at it, puts the keyframes
    commanded = to_robot_frame(good, true)
    ex = env.execute(commanded, record_frames=True)
    # what the robot records: where its hand was at each keyframe, modified as the kind says
    reached = to_object_frame(reached_poses(ex, commanded), true)
    executed = to_robot_frame(modify(reached, good, of_kind), true)
    # the demonstration as the robot records it: in the frame its perception gave (the true
    # one without perceived_frame)
    action = to_object_frame(executed, obj)
    frames = ex.info.get("frames", [])
    H, W = env.config.height, env.config.width
    rgb = np.stack([f.rgb for f in frames]) if frames else np.zeros((0, H, W, 3), np.uint8)
    depth = np.stack([f.depth for f in frames]) if frames else np.zeros((0, H, W), np.float32)
    bad_success, bad_reason = None, ""
    if execute_bad and kind != "good":
        env.reset(np.random.default_rng(reset_seed))
        bex = env.execute(to_robot_frame(of_kind, true))
        bad_success, bad_reason = bex.success, bex.reason
    return Demonstration(
        skill=env.skill,
        kind=kind,
        action_keyframes=action,
        ee_poses=executed,
        goal_keyframes=ex.observations,
        object_pose=obj,
        rgb=rgb,
        depth=depth,
        K=env.camera.K.copy(),
        T_cam=frames[0].T_cam.copy() if frames else np.eye(4),
        success=bool(ex.success),
        reason=ex.reason,
        action_kind=kind,
        goal_kind="good",
        bad_success=bad_success,
        bad_reason=bad_reason,
        info={
            "timing": ex.info.get("timing", {}),
            "oracle": ex.info.get("oracle", {}),
            "perception_failed": bool((np.isnan(ex.observations) & ~_hidden(ex)).any()),
        },
    )


def reached_poses(ex, commanded: np.ndarray) -> np.ndarray:
    """The end-effector pose the arm reached at each keyframe, shape (m, 7), robot frame.

    ``ex.info["ee_poses"]`` (taken when the goal keyframe is), each quaternion on the
    commanded one's hemisphere; a keyframe the execution did not reach keeps its commanded
    pose.
    """
    out = np.array(commanded, dtype=float, copy=True)
    reached = np.asarray(ex.info.get("ee_poses", np.zeros((0, 7))), dtype=float).reshape(-1, 7)
    k = min(len(reached), len(out))
    out[:k] = reached[:k]
    flip = np.sum(out[:, 3:] * commanded[:, 3:], axis=1) < 0
    out[flip, 3:] *= -1.0
    return out


def modify(recorded: np.ndarray, good: np.ndarray, of_kind: np.ndarray) -> np.ndarray:
    """A recorded demonstration modified as ``of_kind`` differs from ``good``, shape (m, 7).

    All in the object frame: each keyframe's position is moved by ``of_kind - good`` and its
    orientation turned by ``q_kind q_good^-1`` (the paper's bad data is "generated by
    modifying good ones"). ``recorded == good`` gives ``of_kind``.
    """
    out = np.array(recorded, dtype=float, copy=True)
    out[:, :3] += of_kind[:, :3] - good[:, :3]
    for i in range(len(out)):
        conj = good[i, 3:] * np.array([1.0, -1.0, -1.0, -1.0])
        turn = quat_multiply(of_kind[i, 3:], conj)
        out[i, 3:] = quat_multiply(turn, out[i, 3:])
    return out


def _hidden(ex) -> np.ndarray:
    return np.zeros(ex.observations.shape, dtype=bool) if ex.hidden is None else ex.hidden


def generate_demos(
    skill: str,
    kind: str,
    n: int,
    rng: np.random.Generator | int = 0,
    env: SimEnv | None = None,
    config: TeacherConfig | None = None,
    execute_bad: bool = False,
    require_success: bool = True,
    max_attempts: int | None = None,
) -> list[Demonstration]:
    """Record ``n`` demonstrations of a skill and kind.

    Parameters
    ----------
    skill : str
        A registered skill.
    kind : str
        One of the skill's kinds (``good``, ``bad``, ...).
    n : int
        Number of demonstrations (> 0).
    rng : numpy.random.Generator or int
        Generator or seed.
    env : SimEnv, optional
        Reused if given (must be of ``skill``); otherwise built with the default configuration.
    config : TeacherConfig, optional
    execute_bad : bool
        See :func:`demonstrate`.
    require_success : bool
        Discard a demonstration whose recorded (good) execution failed or was not perceived at
        some keyframe, as a teacher would redo it, so that the goal keyframes are those of
        successful executions.
    max_attempts : int, optional
        Give up after this many attempts (default ``3 n``).

    Returns
    -------
    list of Demonstration

    Raises
    ------
    RuntimeError
        If fewer than ``n`` successful demonstrations were recorded within ``max_attempts``.
    """
    if n <= 0:
        raise ValueError(f"expected n > 0 demonstrations, got {n}")
    if isinstance(rng, (int, np.integer)):
        rng = np.random.default_rng(int(rng))
    if env is None:
        env = make_env(skill)
    elif env.skill != skill:
        raise ValueError(f"expected an environment of skill {skill!r}, got {env.skill!r}")
    attempts = max_attempts if max_attempts is not None else 3 * n
    demos: list[Demonstration] = []
    for _ in range(attempts):
        demo = demonstrate(env, kind, rng, config, execute_bad=execute_bad)
        # every keyframe seen (or hidden by the robot, which the goal model integrates out)
        perceived = not demo.info.get("perception_failed", False)
        if (demo.success and perceived) or not require_success:
            demos.append(demo)
        if len(demos) == n:
            return demos
    raise RuntimeError(
        f"expected {n} successful demonstrations of {skill}/{kind}, got {len(demos)} in "
        f"{attempts} attempts"
    )
