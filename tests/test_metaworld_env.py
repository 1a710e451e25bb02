"""Tests of keyframe_lfd.backends.metaworld.env on the fake Meta-World of test_metaworld.py."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.backends.metaworld.env import MetaWorldEnv, goal_features
from keyframe_lfd.backends.metaworld.settings import ExecutionSettings, MetaWorldConfig
from keyframe_lfd.trajectory import QuinticTrajectory
from test_metaworld import GRASP_Z, SAG, FakeExpert, FakeMetaWorld, fake_env


@pytest.fixture()
def env():
    return fake_env()


# ------------------------------------------------------------------------------------ reset
def test_reset_draws_one_seed_and_reads_the_scene_at_rest(env):
    rng = np.random.default_rng(7)
    frames = env.reset(rng)
    seed = int(np.random.default_rng(7).integers(2**31 - 1))
    assert env.env.seeds == [seed] and env.placement_seed == seed
    # Meta-World's own placement of that seed, the puck landed (it was dropped 5 cm)
    placement = np.random.default_rng(seed)
    obj = np.r_[placement.uniform([-0.1, 0.5], [0.1, 0.6]), 0.02]
    goal = np.r_[placement.uniform([-0.1, 0.75], [0.1, 0.85]), 0.1]
    assert frames.shape == (2, 7)
    assert_allclose(frames[0], np.r_[obj, 1, 0, 0, 0])
    assert_allclose(frames[1], np.r_[goal, 1, 0, 0, 0])
    # the hand held still: the offset of the mocap at rest is measured
    assert_allclose(env.offset, -SAG, atol=1e-9)
    assert not np.array_equal(env.reset(rng), frames)  # the next reset: a new placement
    assert_array_equal(env.place(seed), frames)  # the same seed: the same placement


# ---------------------------------------------------------------------------------- execute
def robot_keyframes(frames):
    """Pick the puck (open above it, closing when at it) and bring it to the goal, robot
    frame."""
    obj, goal = frames[0, :3], frames[1, :3]
    return np.array(
        [
            [*(obj + [0, 0, 0.1]), 0.0, -1.0],
            [*(obj + [0, 0, GRASP_Z]), 0.0, 1.0],
            [*(obj + [0, 0, 0.1]), 0.0, 1.0],
            [*(goal + [0, 0, GRASP_Z]), 1.0, 1.0],
        ]
    )


def test_execute_drives_the_hand_along_the_quintic_and_succeeds(env):
    frames = env.reset(np.random.default_rng(1))
    start_hand, start_grip, start = env.hand(), env.grip, env.obs.copy()
    X = robot_keyframes(frames)
    ex = env.execute(X)
    assert ex.success is True and ex.reason == "info['success'] seen"
    # the commands: the quintic through the keyframes from the hand, as trajectory.py makes it
    poses = np.hstack([np.vstack([start_hand, X[:, :3]]), np.tile([1.0, 0, 0, 0], (5, 1))])
    traj = QuinticTrajectory.fit(poses, max_linear_speed=0.5, min_segment_time=0.1)
    t, expected = traj.sample(1 / env.env.dt)
    # every point of the quintic is commanded, in order; the holds at keyframes repeat one
    C = ex.trajectory
    assert C.shape[1] == 4
    new = np.r_[True, np.any(C[1:, :3] != C[:-1, :3], axis=1)]
    assert_array_equal(C[new, :3], expected[1:, :3])
    # a keyframe's gripper command is given when it is reached and holds until the next
    segment = np.searchsorted(traj.keyframe_sample_indices(1 / env.env.dt), np.arange(1, len(t)))
    assert_array_equal(C[new, 3], np.r_[start_grip, X[:, 4]][segment - 1])
    # one goal keyframe per keyframe, the scene's state at it
    assert ex.observations.shape == (4, 10)
    last = ex.observations[-1]
    assert_allclose(last, goal_features(env.obs, start, 1), atol=1e-3)  # and still after
    assert np.linalg.norm(last[:3]) < 0.03  # the puck at the goal
    assert_allclose(last[3:6], env.obs[4:7] - start[4:7], atol=1e-3)
    assert ex.info["record"]["placement_seed"] == env.placement_seed
    assert ex.info["record"]["steps"] == len(C)


def test_an_execution_that_misses_the_puck_fails(env):
    frames = env.reset(np.random.default_rng(2))
    X = robot_keyframes(frames)
    X[1, 2] += 0.05  # closes 5 cm above the puck
    ex = env.execute(X)
    assert ex.success is False and "no info['success']" in ex.reason


def test_bad_keyframes_are_refused_not_raised(env):
    env.reset(np.random.default_rng(3))
    ex = env.execute(np.zeros((3, 7)))
    assert ex.success is False and ex.reason.startswith("invalid keyframes")
    assert ex.observations.shape == (3, 10) and np.isnan(ex.observations).all()
    env.env.max_path_length = 60  # Meta-World's episode has too few steps left
    env.reset(np.random.default_rng(3))
    ex = env.execute(robot_keyframes(env.frames()))
    assert ex.success is False and ex.reason.startswith("trajectory too long")
    assert env.env.curr_path_length < 60  # nothing ran past Meta-World's limit


def test_goal_features_by_hand():
    start, obs = np.zeros(39), np.zeros(39)
    start[4:7] = [0.1, 0.5, 0.02]
    obs[4:11] = [0.2, 0.7, 0.1, 0.0, 1.0, 0.0, 0.0]
    obs[11:18] = [0.3, 0.6, 0.05, 1.0, 0.0, 0.0, 0.0]
    obs[36:39] = [0.2, 0.8, 0.1]
    assert_allclose(goal_features(obs, start, 1), [0, -0.1, 0, 0.1, 0.2, 0.08, 0, 1, 0, 0])
    two = goal_features(obs, start, 2)
    assert two.shape == (20,)
    assert_allclose(two[10:], [0.1, -0.2, -0.05, 0.3, 0.6, 0.05, 1, 0, 0, 0])


def test_success_at_any_step_as_meta_worlds_evaluation_or_at_the_end():
    # the puck brought to the goal, then carried 10 cm past it: Meta-World's evaluation counts
    # the first success; "end" asks for the puck still there
    outcomes = {}
    for when in ("any", "end"):
        env = MetaWorldEnv(
            "fake-pick-place",
            FakeMetaWorld(),
            FakeExpert(),
            MetaWorldConfig(execution=ExecutionSettings(success=when)),
        )
        frames = env.reset(np.random.default_rng(3))
        X = robot_keyframes(frames)
        X = np.vstack([X, X[-1] + [0.1, 0, 0, 0, 0]])
        ex = env.execute(X)
        assert ex.info["record"]["success_seen"] is True
        outcomes[when] = (ex.success, ex.reason)
    assert outcomes["any"] == (True, "info['success'] seen")
    assert outcomes["end"] == (False, "no info['success'] at the end (seen on the way)")


def test_render_execution_films_the_same_execution_every_stride_steps(env):
    keys = np.array([[0.0, 0.55, 0.15, 0.0, -1.0], [0.05, 0.7, 0.12, 0.5, -1.0]])
    env.place(11)
    plain = env.execute(keys)
    env.place(11)
    frames, filmed = env.render_execution(keys, stride=4)
    assert_array_equal(filmed.trajectory, plain.trajectory)  # filming changes nothing
    assert filmed.success == plain.success
    # one frame at each multiple of 4 of Meta-World's step counter, over the execution's steps
    end = env.env.curr_path_length
    start = end - len(filmed.trajectory)
    assert len(frames) == len([t for t in range(start + 1, end + 1) if t % 4 == 0]) > 10
    assert all(f.shape == (16, 16, 3) and f.dtype == np.uint8 for f in frames)
    assert env._frames is None  # and stops filming
    with pytest.raises(ValueError, match="stride"):
        env.render_execution(keys, stride=0)
