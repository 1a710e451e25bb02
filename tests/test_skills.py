"""Tests of keyframe_lfd.sim.skills: the registry, and a third skill defined here, end to end.

The third skill is the recipe of docs/site/tutorials/your-own-skill.md ("Adding a skill: the
recipe", linked from the README) carried out: push a green block into a
marked area on the table. Nothing outside this file knows it; registering it makes ``make_env``,
the teacher, learning and evaluation work on it.
"""

from __future__ import annotations

import numpy as np
import pytest

from keyframe_lfd.sim import SKILLS, OracleResult, Posture, Skill, get_skill, register_skill
from keyframe_lfd.sim.skills.close_box import CLOSE_BOX, QUAT_DOWN


def test_the_two_skills_are_registered():
    assert set(SKILLS) >= {"close-box", "pour"}
    assert get_skill("pour").name == "pour"
    assert list(get_skill("close-box").kinds)[0] == "good"


def test_unknown_skill_and_kind_are_named():
    with pytest.raises(ValueError, match=r"expected skill in \('close-box', 'pour'"):
        get_skill("juggle")
    with pytest.raises(ValueError, match="expected kind in .* for 'pour', got 'bad-robot'"):
        get_skill("pour").check_kind("bad-robot")


def test_a_name_is_registered_once():
    with pytest.raises(ValueError, match="registered already"):
        register_skill(CLOSE_BOX)


def test_a_skill_needs_a_good_kind_and_a_7_joint_posture():
    kw = dict(
        name="x",
        description="",
        objects_xml="",
        target_rgb=(1.0, 0.0, 0.0),
        script=lambda kind, style: np.zeros((1, 7)),
        scene=lambda env: None,
    )
    with pytest.raises(ValueError, match="'good' kind"):
        Skill(posture=Posture((0.0,) * 7, (1.0, 0.0, 0.0, 0.0)), kinds={"bad": ""}, **kw)
    with pytest.raises(ValueError, match="7 joint angles"):
        Skill(posture=Posture((0.0,) * 6, (1.0, 0.0, 0.0, 0.0)), kinds={"good": ""}, **kw)


# ---------------------------------------------------------------------------- a third skill
BLOCK_RGB = (0.1, 0.75, 0.2)
BLOCK_HALF = 0.025
#: Where the marked area is, in the block's start frame (m), and its half-size.
AREA_OFFSET = np.array([0.08, 0.0])
AREA_HALF = 0.03


def push_script(kind: str, style: float) -> np.ndarray:
    """Site positions in the block frame (origin at the block's centre; fingertips are 5 cm
    below the site): above and behind the block, down behind it, push 8 cm, lift."""
    P = np.array([[-0.10, 0.0, 0.12], [-0.065, 0.0, 0.05], [0.04, 0.0, 0.05], [0.0, 0.0, 0.16]])
    return np.array([[*p, *QUAT_DOWN] for p in P])


def _site_script(points) -> np.ndarray:
    return np.array([[*p, *QUAT_DOWN] for p in points])


#: Pushes that miss the area (block frame, four keyframes as :func:`push_script`): from the
#: block's side, about 8 cm sideways; from behind, over 20 cm forward (the area is 5 to 11 cm
#: ahead).
MISSES = {
    "sideways": _site_script(
        [[0.0, -0.10, 0.12], [0.0, -0.065, 0.05], [0.0, 0.04, 0.05], [0.0, 0.0, 0.16]]
    ),
    "past the area": _site_script(
        [[-0.10, 0.0, 0.12], [-0.065, 0.0, 0.05], [0.20, 0.0, 0.05], [0.15, 0.0, 0.16]]
    ),
}


class BlockScene:
    def __init__(self, env):
        import mujoco

        self.env, self.mujoco = env, mujoco
        self.qadr = env.model.jnt_qposadr[env.model.joint("block_free").id]

    def reset(self, position, quat):
        self.mujoco.mj_resetData(self.env.model, self.env.data)
        self.env.set_robot_home()
        q = self.env.data.qpos
        q[self.qadr : self.qadr + 3] = [position[0], position[1], BLOCK_HALF]
        q[self.qadr + 3 : self.qadr + 7] = quat
        return np.array([position[0], position[1], BLOCK_HALF, *quat])

    def judge(self, start_pose):
        from keyframe_lfd.geometry import to_object_frame

        pose = self.env.data.qpos[self.qadr : self.qadr + 7].copy()
        rel = to_object_frame(pose, start_pose)  # the block's end pose in its start frame
        off = np.abs(rel[:2] - AREA_OFFSET)
        ok = bool(np.all(off < AREA_HALF))
        return OracleResult(ok, f"block {100 * rel[0]:.1f} cm forward", {"dx": float(rel[0])})


PUSH_BLOCK = Skill(
    name="push-block",
    description="push a block into a marked area",
    objects_xml=(
        '<body name="block" pos="0.5 0 0.025"><freejoint name="block_free"/>'
        f'<geom type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" mass="0.2" '
        f'rgba="{" ".join(map(str, BLOCK_RGB))} 1" friction="0.5 0.01 0.001"/></body>'
        # the marked area: a thin grey-white patch the camera sees and nothing touches
        '<geom name="area" type="box" pos="0.58 0 0.0005" size="0.03 0.03 0.0005" '
        'rgba="0.95 0.95 0.95 1" contype="0" conaffinity="0"/>'
    ),
    target_rgb=BLOCK_RGB,
    posture=CLOSE_BOX.posture,
    kinds={"good": "push from behind, 8 cm"},
    script=push_script,
    scene=BlockScene,
    config={"object_center": (0.5, 0.0), "home_position": (0.35, 0.0, 0.30), "yaw_range": 0.1},
)


@pytest.fixture
def push_block():
    register_skill(PUSH_BLOCK)
    yield PUSH_BLOCK
    SKILLS.pop(PUSH_BLOCK.name)


@pytest.mark.slow
def test_a_third_skill_demo_learn_evaluate(push_block):
    from keyframe_lfd.geometry import to_robot_frame
    from keyframe_lfd.models import learn_models
    from keyframe_lfd.sim import evaluate, generate_demos, make_env

    env = make_env("push-block")
    try:
        demos = generate_demos("push-block", "good", 10, rng=3, env=env)  # the paper's count
        assert all(d.success for d in demos)
        assert all(np.isfinite(d.goal_keyframes).all() for d in demos)
        action, goal = learn_models(demos, random_state=0)
        ev = evaluate(env, action, goal, n=6, rng=4)
        # pushes that miss the area: the block pushed sideways, and pushed far past it
        rng, misses = np.random.default_rng(5), []
        for script in MISSES.values():
            for _ in range(2):
                env.reset(rng)
                ex = env.execute(to_robot_frame(script, env.true_object_pose))
                misses.append((ex.success, goal.monitor(ex.observations), ex.reason))
    finally:
        env.close()
    # the learned skill pushes the block into the area, and the goal model, which has only ever
    # seen successes, accepts most of them
    assert ev.oracle_success_rate >= 5 / 6, ev.trials
    assert ev.goal_acceptance_rate >= 4 / 6, ev.trials
    # and it rejects every push that misses the area (the oracle agrees they missed)
    assert not any(oracle for oracle, _, _ in misses), misses
    assert not any(accepted for _, accepted, _ in misses), misses
