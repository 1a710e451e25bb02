"""A scripted kinesthetic teacher: keyframe demonstrations of the two skills, with human-like
variation, recorded in the simulator.

A demonstration is a short sequence of end-effector keyframes defined relative to the target object
(see the scripts below), perturbed as a person's demonstrations differ from one another: each
keyframe moved by a few millimetres to a centimetre (4 mm per axis, standard deviation), turned by
a few degrees (2 deg per axis), and in a quarter of the demonstrations an extra keyframe: a first
stop on the way, before the object is touched (4 or 5 keyframes per demonstration). The teacher
then *executes* the demonstration in the simulator (the arm moved through the keyframes, as in
kinesthetic teaching) and records at each keyframe the overhead RGB-D frame and the goal keyframe
computed from it, and the action keyframe (end-effector pose in the object frame).

Kinds of demonstrations
-----------------------
``good``
    The script as designed, with the variation.
``bad`` (close-box)
    The paper's CLB-sim modification (Sec. V-A): a constant bias of 0.027 m added to the second
    keyframe vertically (up) and horizontally away from the box (towards the robot, box -x).
``bad-robot`` (close-box)
    The paper's CLB-robot modification (Sec. V-B): the second keyframe pushed 0.03 m away from
    the robot horizontally (box +x) and 0.03 m up; the third keyframe 0.03 m up.
``bad`` (pour)
    A teacher who holds the cup 1-2 cm too far from the bowl and does not tilt it enough.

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

from keyframe_lfd.dataset import Demonstration
from keyframe_lfd.geometry import (
    compose_poses,
    invert_pose,
    quat_from_axis_angle,
    quat_multiply,
    to_robot_frame,
)

from . import scene as sc
from .env import QUAT_DOWN, QUAT_POUR, SimEnv

__all__ = [
    "KINDS",
    "Demonstration",
    "TeacherConfig",
    "close_box_script",
    "demonstrate",
    "generate_demos",
    "pour_script",
]

KINDS = {"close-box": ("good", "bad", "bad-robot"), "pour": ("good", "bad")}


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
        Probability that a demonstration has an extra keyframe on the way.
    pour_tilt_noise : float
        Standard deviation of how far the teacher tips the cup (rad), the same for all tilted
        keyframes of one demonstration: people pour at rather different angles.
    """

    position_noise: float = 0.008
    rotation_noise: float = math.radians(3.0)
    extra_keyframe_prob: float = 0.25
    pour_tilt_noise: float = math.radians(6.0)

    def __post_init__(self) -> None:
        if self.position_noise < 0 or self.rotation_noise < 0 or self.pour_tilt_noise < 0:
            raise ValueError(
                f"expected noise >= 0, got {self.position_noise}, {self.rotation_noise}"
            )
        if not 0 <= self.extra_keyframe_prob <= 1:
            raise ValueError(
                f"expected 0 <= extra_keyframe_prob <= 1, got {self.extra_keyframe_prob}"
            )


# ---------------------------------------------------------------------------------------------
# scripts: nominal keyframes in the object frame


def _pose(pos, quat) -> np.ndarray:
    return np.concatenate([np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)])


#: Close the box, end-effector site positions in the box frame (gripper pointing down, closed).
#: The fingertips are 0.05 m below the site. Box frame: origin at the closed box's centre, x away
#: from the robot, the hinge along the near top edge (x = -0.054, z = 0.0455), the open lid
#: leaning towards the robot with its tip near (-0.09, 0, 0.147).
CLOSE_BOX_POSITIONS = np.array(
    [
        [-0.165, 0.0, 0.165],  # 1 approach: in front of the open lid, fingertips at mid-lid height
        [-0.020, 0.0, 0.194],  # 2 push the lid over, past vertical, near its tip
        [0.010, 0.0, 0.105],  # 3 press the lid shut, fingertips on the lid's middle
        [-0.120, 0.0, 0.260],  # 4 retract up and back, out of the way of the camera
    ]
)
#: Extra keyframe some demonstrations have: a first stop on the way from home to the approach,
#: before the lid is touched. (An extra keyframe *while* the lid moves would be an overhead view
#: that only 2-3 of 10 demonstrations show: the goal model cannot learn it, and its calibrated
#: threshold collapses; a teacher pausing early changes the action demonstration only.)
CLOSE_BOX_EXTRA = (0, np.array([-0.215, 0.0, 0.235]))


def close_box_script(kind: str = "good") -> np.ndarray:
    """Nominal close-the-box action keyframes (box frame) of a kind.

    Parameters
    ----------
    kind : str
        ``good``, ``bad`` (CLB-sim bias) or ``bad-robot`` (CLB-robot bias).

    Returns
    -------
    array, shape (4, 7)
    """
    P = CLOSE_BOX_POSITIONS.copy()
    if kind == "bad":
        P[1] += [-0.027, 0.0, 0.027]
    elif kind == "bad-robot":
        P[1] += [0.03, 0.0, 0.03]
        P[2] += [0.0, 0.0, 0.03]
    elif kind != "good":
        raise ValueError(f"expected kind in {KINDS['close-box']}, got {kind!r}")
    return np.array([_pose(p, QUAT_DOWN) for p in P])


#: The held cup's pose in the end-effector site frame (see :mod:`keyframe_lfd.sim.scene`).
CUP_IN_EE = _pose(sc.CUP_OFFSET, [math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])

#: Pour, cup-centre positions (bowl frame: origin at the centre of the bowl's base, x away from
#: the robot) and forward tilt of the cup (rad, about the bowl's y axis).
POUR_CUP = np.array(
    [
        [-0.140, 0.0, 0.190, 0.0],  # 1 bring the cup next to the bowl, upright
        [-0.090, 0.0, 0.165, math.radians(45.0)],  # 2 over the rim, start tilting
        [-0.070, 0.0, 0.150, math.radians(125.0)],  # 3 pour
        [-0.130, 0.0, 0.300, 0.0],  # 4 upright again, lifted well above keyframe 1
    ]
)
#: Extra keyframe some pour demonstrations have: a first stop on the way, cup still upright.
POUR_EXTRA = (0, np.array([-0.190, 0.0, 0.240, 0.0]))
#: Bad pour: the cup this much further from the bowl (m, bowl -x, and up) and tilted this much less.
POUR_BAD_OFFSET = np.array([-0.015, 0.0, 0.01])
POUR_BAD_TILT = math.radians(45.0)


def cup_to_ee(cup_pose: np.ndarray) -> np.ndarray:
    """End-effector pose that puts the held cup at ``cup_pose`` (same frame), shape (7,)."""
    return compose_poses(cup_pose, invert_pose(CUP_IN_EE))


def _cup_pose(row: np.ndarray) -> np.ndarray:
    """Cup pose (bowl frame) from ``[x, y, z, tilt]``: upright cup tilted forwards by ``tilt``."""
    home_cup_quat = quat_multiply(QUAT_POUR, CUP_IN_EE[3:])  # cup frame upright at the home pose
    tilt = quat_from_axis_angle([0.0, 1.0, 0.0], row[3])
    return _pose(row[:3], quat_multiply(tilt, home_cup_quat))


def pour_script(kind: str = "good", tilt_delta: float = 0.0) -> np.ndarray:
    """Nominal pour action keyframes (bowl frame) of a kind.

    Parameters
    ----------
    kind : str
        ``good`` or ``bad`` (cup 1.5 cm further from the bowl and 1 cm higher, tilted
        ``POUR_BAD_TILT`` less: 80 instead of 125 deg, where only a few pellets leave the cup;
        about 89 deg are needed for 70%).
    tilt_delta : float
        Added to the tilt of the tilted keyframes (rad): how far this teacher tips the cup.

    Returns
    -------
    array, shape (4, 7)
    """
    rows = POUR_CUP.copy()
    rows[rows[:, 3] > 0, 3] += tilt_delta
    if kind == "bad":
        rows[1:3, :3] += POUR_BAD_OFFSET
        rows[2, 3] -= POUR_BAD_TILT
        rows[1, 3] = min(rows[1, 3], rows[2, 3])
    elif kind != "good":
        raise ValueError(f"expected kind in {KINDS['pour']}, got {kind!r}")
    return np.array([cup_to_ee(_cup_pose(r)) for r in rows])


def _extra(skill: str, kind: str, tilt_delta: float = 0.0) -> tuple[int, np.ndarray]:
    if skill == "close-box":
        idx, pos = CLOSE_BOX_EXTRA
        return idx, _pose(pos, QUAT_DOWN)
    idx, row = POUR_EXTRA
    row = row.copy()
    if row[3] > 0:
        row[3] += tilt_delta
    if kind == "bad":
        row[:3] += POUR_BAD_OFFSET
        row[3] -= POUR_BAD_TILT
    return idx, cup_to_ee(_cup_pose(row))


def script(skill: str, kind: str, tilt_delta: float = 0.0) -> np.ndarray:
    """Nominal action keyframes (object frame) of a skill and kind, shape (m, 7).

    ``tilt_delta`` (rad) changes the pour tilt (see :func:`pour_script`); ignored for close-box.
    """
    if skill == "close-box":
        return close_box_script(kind)
    if skill == "pour":
        return pour_script(kind, tilt_delta)
    raise ValueError(f"expected skill 'close-box' or 'pour', got {skill!r}")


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


def _draw(rng: np.random.Generator, m: int, cfg: TeacherConfig) -> dict:
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return {
        "dpos": rng.normal(scale=cfg.position_noise, size=(m, 3)),
        "axis": axis,
        "angle": np.abs(rng.normal(scale=cfg.rotation_noise * math.sqrt(3), size=m)),
        "extra": bool(rng.random() < cfg.extra_keyframe_prob),
        "tilt": float(rng.normal(scale=cfg.pour_tilt_noise)),
    }


def demo_keyframes(
    skill: str, kind: str, rng: np.random.Generator, config: TeacherConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Draw one demonstration's action keyframes: the good one and the one of ``kind``.

    Both use the same variation draws, so the bad demonstration is the good one modified.

    Returns
    -------
    good, of_kind : arrays, shape (m, 7)
        Object frame; ``m`` is the script's length, plus one with the extra keyframe.
    """
    if kind not in KINDS.get(skill, ()):
        raise ValueError(f"expected kind in {KINDS.get(skill, ())} for {skill!r}, got {kind!r}")
    cfg = config or TeacherConfig()
    draws = _draw(rng, len(script(skill, "good")) + 1, cfg)
    tilt = draws["tilt"] if skill == "pour" else 0.0
    good = script(skill, "good", tilt)
    bad = script(skill, kind, tilt)
    if draws["extra"]:
        idx, kf_good = _extra(skill, "good", tilt)
        _, kf_bad = _extra(skill, kind, tilt)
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
    skill = env.skill
    good, of_kind = demo_keyframes(skill, kind, rng, config)
    reset_seed = int(rng.integers(2**63))
    obj = env.reset(np.random.default_rng(reset_seed))
    ex = env.execute(to_robot_frame(good, obj), record_frames=True)
    frames = ex.info.get("frames", [])
    H, W = env.config.height, env.config.width
    rgb = np.stack([f.rgb for f in frames]) if frames else np.zeros((0, H, W, 3), np.uint8)
    depth = np.stack([f.depth for f in frames]) if frames else np.zeros((0, H, W), np.float32)
    bad_success, bad_reason = None, ""
    if execute_bad and kind != "good":
        env.reset(np.random.default_rng(reset_seed))
        bex = env.execute(to_robot_frame(of_kind, obj))
        bad_success, bad_reason = bex.success, bex.reason
    return Demonstration(
        skill=skill,
        kind=kind,
        action_keyframes=of_kind,
        ee_poses=to_robot_frame(of_kind, obj),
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
        info={"timing": ex.info.get("timing", {}), "oracle": ex.info.get("oracle", {})},
    )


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
        ``"close-box"`` or ``"pour"``.
    kind : str
        ``good``, ``bad``, ``bad-robot`` (close-box only).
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
        from .env import make_env

        env = make_env(skill)
    elif env.skill != skill:
        raise ValueError(f"expected an environment of skill {skill!r}, got {env.skill!r}")
    attempts = max_attempts if max_attempts is not None else 3 * n
    demos: list[Demonstration] = []
    for _ in range(attempts):
        demo = demonstrate(env, kind, rng, config, execute_bad=execute_bad)
        perceived = bool(np.isfinite(demo.goal_keyframes).all())
        if (demo.success and perceived) or not require_success:
            demos.append(demo)
        if len(demos) == n:
            return demos
    raise RuntimeError(
        f"expected {n} successful demonstrations of {skill}/{kind}, got {len(demos)} in "
        f"{attempts} attempts"
    )


def action_demos(demos: list[Demonstration]) -> list[np.ndarray]:
    """The action keyframes of demonstrations (for ``ActionModel.learn``), each (m_d, 7)."""
    return [d.action_keyframes for d in demos]


def goal_demos(demos: list[Demonstration]) -> list[np.ndarray]:
    """The goal keyframes of demonstrations (for ``GoalModel.learn``), each (m_d, 71)."""
    return [d.goal_keyframes for d in demos]


__all__ += ["action_demos", "cup_to_ee", "demo_keyframes", "goal_demos", "script"]
