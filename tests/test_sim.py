"""Tests of the MuJoCo simulation: oracles, execution, determinism, faults, camera, teacher."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from numpy.testing import assert_array_equal
from scipy.spatial.transform import Rotation

from keyframe_lfd.geometry import to_robot_frame
from keyframe_lfd.perception import N_FEATURES as GOAL_DIM
from keyframe_lfd.sim import get_skill, make_env
from keyframe_lfd.sim import teacher as T
from keyframe_lfd.sim.camera import intrinsics
from keyframe_lfd.sim.skills.close_box import QUAT_DOWN, close_box_oracle
from keyframe_lfd.sim.skills.pour import pellets_in_bowl, pour_oracle


def script(skill: str, kind: str) -> np.ndarray:
    """The teacher's nominal keyframes of a skill and kind, without variation."""
    return get_skill(skill).script(kind, 0.0)


def zeros_observe(rgb, depth, K, T_cam, target_rgb):
    """Stand-in goal keyframe (fast; the perception has its own tests)."""
    return np.zeros(GOAL_DIM)


@pytest.fixture(scope="module")
def clb():
    env = make_env("close-box", observe=zeros_observe)
    yield env
    env.close()


@pytest.fixture(scope="module")
def pour():
    env = make_env("pour", observe=zeros_observe)
    yield env
    env.close()


def run(env, keyframes_object, seed=0):
    obj = env.reset(np.random.default_rng(seed))
    return env.execute(to_robot_frame(keyframes_object, obj))


# ------------------------------------------------------------------------------ oracles (unit)


def test_close_box_oracle_thresholds():
    start = np.array([0.55, 0.0, 0.0515, 1.0, 0.0, 0.0, 0.0])
    assert close_box_oracle(math.radians(9.0), start, start).success
    r = close_box_oracle(math.radians(11.0), start, start)
    assert not r.success and "lid open" in r.reason
    moved = start.copy()
    moved[0] += 0.051
    r = close_box_oracle(0.0, moved, start)
    assert not r.success and "pushed" in r.reason
    tipped = start.copy()
    tipped[3:] = [math.cos(0.25), math.sin(0.25), 0.0, 0.0]  # 28.6 deg about x
    r = close_box_oracle(0.0, tipped, start)
    assert not r.success and "knocked over" in r.reason
    turned = start.copy()
    # yaw is not "knocked over"
    turned[3:] = Rotation.from_euler("z", 0.5).as_quat(scalar_first=True)
    assert close_box_oracle(0.0, turned, start).success


def test_pour_oracle_thresholds():
    assert pour_oracle(21, 30).success
    r = pour_oracle(20, 30)
    assert not r.success and "20/30" in r.reason
    with pytest.raises(ValueError):
        pour_oracle(31, 30)
    bowl = np.array([0.6, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    pts = np.array([[0.6, 0.0, 0.03], [0.6, 0.09, 0.03], [0.6, 0.0, 0.2], [0.7, 0.0, -0.05]])
    assert pellets_in_bowl(pts, bowl, 0.075, 0.065, 0.008).tolist() == [True, False, False, False]


# ------------------------------------------------------------------------------ scripted runs


def test_close_box_scripted_success(clb):
    ex = run(clb, script("close-box", "good"))
    assert ex.success, ex.reason
    assert ex.info["oracle"]["lid_angle_deg"] < 10
    assert ex.observations.shape == (4, GOAL_DIM)
    assert ex.trajectory.ndim == 2 and ex.trajectory.shape[1] == 7


def test_close_box_scripted_failures(clb):
    ex = run(clb, script("close-box", "bad-robot"))
    assert not ex.success and "lid open" in ex.reason
    # a low sweep through the box pushes it away
    sweep = np.array(
        [[-0.16, 0, 0.075, *QUAT_DOWN], [0.12, 0, 0.075, *QUAT_DOWN], [0.12, 0, 0.25, *QUAT_DOWN]]
    )
    ex = run(clb, sweep)
    assert not ex.success and "box pushed" in ex.reason


def test_pour_scripted_success_and_failure(pour):
    ex = run(pour, script("pour", "good"))
    assert ex.success, ex.reason
    assert ex.info["oracle"]["poured_fraction"] >= 0.7
    ex = run(pour, script("pour", "bad"))
    assert not ex.success and "pellets in the bowl" in ex.reason


def test_settle_tolerance_ends_settles_at_rest_and_keeps_the_outcome(pour):
    settled = make_env("pour", observe=zeros_observe, settle_tolerance=0.01)
    try:
        fixed = run(pour, script("pour", "good"))
        early = run(settled, script("pour", "good"))
    finally:
        settled.close()
    assert early.success, early.reason
    assert early.info["timing"]["sim_time"] < fixed.info["timing"]["sim_time"]
    assert early.info["observation_valid"].all()
    with pytest.raises(ValueError, match="settle_tolerance"):
        make_env("pour", observe=zeros_observe, settle_tolerance=0.0)


# ------------------------------------------------------------------------------ batched ticks


def _both_paths(skill: str, robot: str, seed: int = 51, **config) -> list:
    """One execution of the good script with the ticks batched in the kernel and one with a
    Python call per tick, from the same reset: (execution, every step's controls, final qpos)."""
    out = []
    for batched in (True, False):
        env = make_env(skill, robot=robot, observe=zeros_observe, **config)
        try:
            env.batched_ticks = batched
            env._robot.controller.ctrl_log = []
            ex = run(env, script(skill, "good"), seed)
            out.append((ex, np.array(env._robot.controller.ctrl_log), env.data.qpos.copy()))
        finally:
            env.close()
    return out


@pytest.mark.parametrize(
    ("skill", "robot", "config"),
    [
        ("close-box", "stiff", {}),
        ("close-box", "compliant", {}),
        ("pour", "compliant", {"settle_tolerance": 0.01}),
    ],
)
def test_batched_ticks_are_the_per_tick_loop(skill, robot, config):
    """The kernel's batches of ticks run the same ticks as _run's Python loop: the same
    controls at every physics step, the same final state, the same execution."""
    (batched, c_b, q_b), (loop, c_l, q_l) = _both_paths(skill, robot, **config)
    assert len(c_b) > 500
    assert_array_equal(c_b, c_l)
    assert_array_equal(q_b, q_l)
    assert_array_equal(batched.observations, loop.observations)
    assert batched.reason == loop.reason
    assert batched.info["timing"]["sim_time"] == loop.info["timing"]["sim_time"]


def test_batched_ticks_stop_at_the_same_fault():
    """A fault (here the arm's speed limit) ends both paths at the same tick, with the same
    message, and nothing is observed after it."""
    (batched, c_b, _), (loop, c_l, _) = _both_paths("close-box", "stiff", max_speed=0.3)
    assert "physics fault: arm joint speed" in loop.reason
    assert batched.reason == loop.reason
    assert_array_equal(c_b, c_l)
    assert_array_equal(batched.info["observation_valid"], loop.info["observation_valid"])


# ------------------------------------------------------------------------------ determinism


def test_same_seed_same_execution(clb):
    kf = script("close-box", "good")
    a = run(clb, kf, seed=7)
    qa = clb.data.qpos.copy()
    b = run(clb, kf, seed=7)
    qb = clb.data.qpos.copy()
    assert np.array_equal(a.trajectory, b.trajectory)
    assert np.array_equal(a.observations, b.observations)
    assert np.array_equal(qa, qb)
    assert a.success == b.success and a.reason == b.reason


@pytest.mark.slow
def test_same_seed_same_pour(pour):
    kf = script("pour", "good")
    a = run(pour, kf, seed=3)
    qa = pour.data.qpos.copy()
    b = run(pour, kf, seed=3)
    assert np.array_equal(qa, pour.data.qpos)
    assert a.reason == b.reason


def test_reset_places_object_in_region(clb):
    cfg = clb.config
    for seed in range(5):
        pose = clb.reset(np.random.default_rng(seed))
        assert abs(pose[0] - cfg.object_center[0]) <= cfg.position_range
        assert abs(pose[1] - cfg.object_center[1]) <= cfg.position_range
        yaw = 2 * math.atan2(pose[6], pose[3])
        assert abs(yaw) <= cfg.yaw_range + 1e-12
    with pytest.raises(ValueError):
        clb.reset(0)


def test_a_round_bowl_is_placed_without_a_yaw_and_the_draws_stay_the_same(pour):
    cfg = pour.config
    for seed in range(5):
        rng = np.random.default_rng(seed)
        pose = pour.reset(rng)
        assert_array_equal(pose[3:], [1.0, 0.0, 0.0, 0.0])
        assert_array_equal(pour.true_object_pose[3:], [1.0, 0.0, 0.0, 0.0])
        assert abs(pose[0] - cfg.object_center[0]) <= cfg.position_range
        # the position and the (dropped) yaw were drawn as for any object: the next draw is
        # the one after them
        reference = np.random.default_rng(seed)
        reference.uniform(-cfg.position_range, cfg.position_range, size=2)
        reference.uniform(-cfg.yaw_range, cfg.yaw_range)
        assert rng.random() == reference.random()


# ------------------------------------------------------------------------------ faults


def test_nan_keyframes_fail_with_reason_and_run_goes_on(clb):
    obj = clb.reset(np.random.default_rng(0))
    kf = to_robot_frame(script("close-box", "good"), obj)
    kf[1, 0] = np.nan
    ex = clb.execute(kf)
    assert ex.success is False and ex.reason.startswith("invalid keyframes")
    assert ex.observations.shape == (4, GOAL_DIM) and np.isnan(ex.observations).all()
    assert ex.info["observation_valid"].tolist() == [False] * 4
    assert run(clb, script("close-box", "good")).success


def test_unreachable_keyframe_is_reported(clb):
    far = np.array([[1.2, 0.0, 0.2, *QUAT_DOWN]])
    ex = run(clb, far)
    assert not ex.success and ex.reason.startswith("unreachable")
    assert np.isnan(ex.observations).all()
    assert ex.info["unreachable_keyframe"] == 0
    assert ex.info["observation_valid"].tolist() == [False]
    timing = ex.info["timing"]
    assert {"ik", "total"} <= set(timing) and 0 < timing["ik"] <= timing["total"]
    assert ex.trajectory.shape[1] == 7  # the samples planned before the unreachable one


def test_too_long_trajectory_is_refused_before_moving():
    env = make_env("close-box", max_duration=0.5)
    try:
        env.reset(np.random.default_rng(0))
        q0 = env.data.qpos.copy()
        ex = run(env, script("close-box", "good"))
        assert not ex.success and ex.reason.startswith("trajectory too long")
        assert ex.info["observation_valid"].tolist() == [False] * 4
        assert_array_equal(env.data.qpos, q0)
    finally:
        env.close()


def test_physics_fault_ends_execution(clb):
    def poison(rgb, depth, K, T_cam, target_rgb):
        env.data.qvel[:] = np.nan
        return np.zeros(GOAL_DIM)

    env = make_env("close-box", observe=poison)
    try:
        ex = run(env, script("close-box", "good"))
        assert not ex.success and ex.reason.startswith("physics fault")
        assert np.isfinite(ex.observations[0]).all() and np.isnan(ex.observations[1:]).all()
        # the environment recovers at the next reset
        env._observe_fn = zeros_observe
        assert run(env, script("close-box", "good")).success
    finally:
        env.close()


def test_perception_failure_gives_nan_row(clb):
    calls = []

    def flaky(rgb, depth, K, T_cam, target_rgb):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("no segment of the target colour")
        return np.zeros(GOAL_DIM)

    env_observe = clb._observe_fn
    clb._observe_fn = flaky
    try:
        ex = run(clb, script("close-box", "good"))
    finally:
        clb._observe_fn = env_observe
    assert ex.success  # ground truth is unaffected
    assert "perception failed at keyframe 1" in ex.reason
    assert ex.info["observation_valid"].tolist() == [True, False, True, True]
    assert np.isnan(ex.observations[1]).all()


# ------------------------------------------------------------------------------ camera, IK


def test_intrinsics_and_depth_agree_with_geometry(clb):
    obj = clb.reset(np.random.default_rng(0))
    frame = clb.render_overhead()
    K = intrinsics(float(clb.model.cam_fovy[clb.camera.cam_id]), 320, 240)
    assert np.allclose(frame.K, K)
    assert frame.rgb.shape == (240, 320, 3) and frame.depth.shape == (240, 320)
    R, t = frame.T_cam[:3, :3], frame.T_cam[:3, 3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    # a point on the table beside the box: its projection's depth is its optical-axis depth
    p = obj[:3] + np.array([0.0, 0.15, -obj[2]])
    cam = R.T @ (p - t)
    u = K[0, 0] * cam[0] / cam[2] + K[0, 2]
    v = K[1, 1] * cam[1] / cam[2] + K[1, 2]
    assert 0 <= u < 320 and 0 <= v < 240
    assert abs(frame.depth[round(v), round(u)] - cam[2]) < 0.005
    # the box is red in the image where it projects
    c = R.T @ (obj[:3] + np.array([0.03, 0.0, 0.0]) - t)
    uc = round(K[0, 0] * c[0] / c[2] + K[0, 2])
    vc = round(K[1, 1] * c[1] / c[2] + K[1, 2])
    r, g, b = frame.rgb[vc, uc].astype(int)
    assert r > 100 and r > 2 * g and r > 2 * b


@pytest.mark.parametrize("name", ["clb", "pour"])
def test_one_pass_rgbd_equals_separate_colour_and_depth_passes(name, request):
    """The camera reads colour and depth from one render pass: the same images, bit for bit,
    as mujoco.Renderer's colour pass and its depth pass."""
    env = request.getfixturevalue(name)
    env.reset(np.random.default_rng(3))
    frame = env.render_overhead()
    cam = env.camera
    with mujoco.Renderer(env.model, cam.height, cam.width) as r:
        r.update_scene(env.data, camera=cam.cam_id, scene_option=cam._option)
        rgb = r.render()
        r.enable_depth_rendering()
        r.update_scene(env.data, camera=cam.cam_id, scene_option=cam._option)
        depth = r.render()
    depth[depth >= 0.999 * env.model.vis.map.zfar * env.model.stat.extent] = 0.0
    assert_array_equal(frame.rgb, rgb)
    assert_array_equal(frame.depth, depth)


def test_ik_respects_joint_limits(clb):
    res = clb.ik.solve(np.array([0.45, 0.05, 0.25]), QUAT_DOWN, clb.q_home)
    assert res.ok and res.position_error < 2e-3
    assert np.all(res.q >= clb.ik.lower) and np.all(res.q <= clb.ik.upper)
    far = clb.ik.solve(np.array([1.5, 0.0, 0.2]), QUAT_DOWN, clb.q_home)
    assert not far.ok
    assert np.all(far.q >= clb.ik.lower) and np.all(far.q <= clb.ik.upper)


# ------------------------------------------------------------------------------ teacher


def test_teacher_variation_and_bias():
    rng = np.random.default_rng(0)
    good, bad = T.demo_keyframes("close-box", "bad", rng)
    assert 4 <= len(good) <= 6 and good.shape == bad.shape
    diff = bad - good
    k2 = 1 if len(good) == 4 else 2  # the second keyframe of the script
    assert np.allclose(diff[k2, :3], [-0.027, 0.0, 0.027])
    assert np.allclose(np.delete(diff, k2, axis=0), 0.0)
    # the variation is about a centimetre
    nominal = script("close-box", "good")
    if len(good) == 4:
        assert np.abs(good[:, :3] - nominal[:, :3]).max() < 0.03
    good_r, bad_r = T.demo_keyframes("close-box", "bad-robot", np.random.default_rng(1))
    d = bad_r - good_r
    k2 = 1 if len(good_r) == 4 else 2
    assert np.allclose(d[k2, :3], [-0.03, 0.0, 0.04]) and np.allclose(d[k2 + 1, :3], [0, 0, 0.03])
    with pytest.raises(ValueError):
        T.demo_keyframes("pour", "bad-robot", rng)


def test_demonstration_records_frames_and_good_goal(clb):
    demo = T.demonstrate(clb, "bad", np.random.default_rng(0), execute_bad=True)
    m = len(demo.action_keyframes)
    assert demo.success and demo.goal_kind == "good" and demo.action_kind == "bad"
    assert demo.goal_keyframes.shape == (m, GOAL_DIM)
    assert demo.rgb.shape == (m, 240, 320, 3) and demo.depth.shape == (m, 240, 320)
    assert np.allclose(to_robot_frame(demo.action_keyframes, demo.object_pose), demo.ee_poses)
    assert demo.bad_success is not None


# ------------------------------------------------------------------------------ success rates


@pytest.mark.slow
@pytest.mark.parametrize(
    ("skill", "kind", "low", "high"),
    [  # a good model succeeds at least this often, a bad one at most: no bound that cannot fail
        # (close the box's bad models on the physical box, teacher seeds 50-59: 29% and 17%
        # pooled, 3-73% and 0-53% per seed; lab/models_dev.py, docs/decisions/bad-models.md)
        ("close-box", "good", 0.9, None),
        ("close-box", "bad", None, 0.6),
        ("close-box", "bad-robot", None, 0.3),
        ("pour", "good", 0.9, None),
        ("pour", "bad", None, 0.1),
    ],
)
def test_learned_model_success_rates(skill, kind, low, high):
    """Models learned from 10 demonstrations (a development teacher seed), 10 executions each
    (more in lab/models_dev.py)."""
    from keyframe_lfd.models import learn_models
    from keyframe_lfd.sim.evaluate import evaluate

    env = make_env(skill)
    try:
        demos = T.generate_demos(skill, kind, 10, rng=52, env=env)
        action, goal = learn_models(demos, random_state=0)
        ev = evaluate(env, action, goal, n=10, rng=1000)
    finally:
        env.close()
    assert ev.n == 10 and len(ev.trials) == 10
    rate = np.mean([t["oracle"] for t in ev.trials])
    assert ev.oracle_success_rate == rate
    assert (low is None or rate >= low) and (high is None or rate <= high), ev.trials


# ------------------------------------------------------------------------- robot conditions
@pytest.fixture(scope="module")
def seeing():
    """Close the box with the self-filter and the perceived object frame."""
    env = make_env("close-box", self_filter=True, perceived_frame=True)
    yield env
    env.close()


def test_robot_mask_shows_the_robot_not_the_box(seeing):
    seeing.reset(np.random.default_rng(0))
    frame = seeing.render_overhead()
    assert frame.robot_mask is not None and frame.robot_mask.shape == frame.depth.shape
    red = (frame.rgb[..., 0] > 120) & (frame.rgb[..., 1] < 60)  # the box's pixels
    assert red.sum() > 500 and not (frame.robot_mask & red).any()
    # the arm over the box covers it: the mask grows where the box was
    kf = to_robot_frame(script("close-box", "good"), seeing.true_object_pose)
    ex = seeing.execute(kf, record_frames=True)
    masks = [f.robot_mask for f in ex.info["frames"]]
    assert max((m & red).sum() for m in masks) > 0.3 * red.sum()


def test_hidden_features_are_nan_and_marked(seeing):
    seeing.reset(np.random.default_rng(1))
    ex = seeing.execute(to_robot_frame(script("close-box", "good"), seeing.true_object_pose))
    assert ex.success
    H = ex.hidden
    assert H.shape == ex.observations.shape == (4, GOAL_DIM)
    assert np.array_equal(np.isnan(ex.observations), H)  # every NaN is a hidden entry
    assert not H[0].any() and not H[-1].any()  # approach and retreat see the whole box
    assert H[2].any()  # pressing the lid, the hand covers the box
    assert not H[:, 13:17].any()  # colour is never hidden
    assert ex.info["record"]["hidden_keyframes"] == H.any(axis=1).tolist()


def test_perceived_frame_is_close_to_the_truth_and_consistent(seeing):
    offsets, yaws = [], []
    for seed in range(6):
        seen = seeing.reset(np.random.default_rng(seed))
        true = seeing.true_object_pose
        mm, deg = seeing.pose_error()
        assert mm < 40 and deg < 2.0
        # the offset in the box's own frame is the lid: the same at every pose
        yaw = 2 * math.atan2(true[6], true[3])
        c, s = math.cos(yaw), math.sin(yaw)
        d = seen[:2] - true[:2]
        offsets.append([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        yaws.append(deg)
    assert np.std(offsets, axis=0).max() < 0.004  # 4 mm
    # the returned pose is the robot's frame; the oracle still judges the truth
    assert not np.allclose(seen, seeing.true_object_pose)


def test_teacher_records_demonstrations_in_the_perceived_frame(seeing):
    demo = T.demonstrate(seeing, "good", np.random.default_rng(2))
    assert demo.success
    from keyframe_lfd.geometry import to_object_frame

    np.testing.assert_allclose(
        demo.action_keyframes, to_object_frame(demo.ee_poses, demo.object_pose), atol=1e-12
    )
    np.testing.assert_allclose(demo.object_pose, seeing.object_pose)


class FailingReset:
    def reset(self, rng):
        raise RuntimeError("reset: the perception cannot find the object")

    def execute(self, keyframes_robot):  # pragma: no cover - never reached
        raise AssertionError


def test_a_reset_that_fails_is_a_failed_attempt():
    from keyframe_lfd.environment import attempt
    from keyframe_lfd.models import ActionModel

    rng = np.random.default_rng(0)
    demos = [script("close-box", "good") + 0.001 * rng.normal(size=(4, 7)) for _ in range(5)]
    action = ActionModel.learn(demos, random_state=0, n_restarts=1)
    a = attempt(action, None, FailingReset(), 1.0, np.random.default_rng(1))
    assert a.oracle is False and "cannot find the object" in a.reason
