"""Tests of keyframe_lfd.backends.metaworld.demonstrations on the fake Meta-World of
test_metaworld.py: the expert's demonstrations and the bad ones' bias."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.backends.metaworld.demonstrations import bias_keyframes, expert_demos
from keyframe_lfd.backends.metaworld.env import MetaWorldEnv
from keyframe_lfd.backends.metaworld.keyframes import LAYOUT, frame_weights
from keyframe_lfd.backends.metaworld.settings import MetaWorldConfig
from test_metaworld import FakeExpert, FakeMetaWorld, fake_env


@pytest.fixture()
def env():
    return fake_env()


def test_frame_weights_and_the_bias_rule_by_hand():
    frames = np.array([[0, 0, 0, 1, 0, 0, 0], [0.3, 0.4, 0, 1, 0, 0, 0]], dtype=float)
    p = np.array([[0, 0, 0], [0.3, 0.4, 0], [0.15, 0.2, 0], [0, 0.1, 0]])
    # d_o^2 / (d_o^2 + d_g^2): 0 at the object, 1 at the goal, 1/2 halfway
    assert_allclose(frame_weights(p, frames), [0, 1, 0.5, 0.01 / (0.01 + 0.09 + 0.09)])
    X = np.c_[p, frame_weights(p, frames), [-1, 1, 1, 1]]
    bad = bias_keyframes(X, frames, 0.027)  # the default: the keyframe nearest the object
    assert_allclose(bad[0], X[0] + [0, -0.027, 0.027, 0, 0])  # the keyframe at the object
    assert_array_equal(bad[1:], X[1:])
    every = bias_keyframes(X, frames, 0.05, rule="all")
    assert_allclose(every, X + [0, -0.05, 0.05, 0, 0])
    with pytest.raises(ValueError, match="rule: expected"):
        bias_keyframes(X, frames, 0.05, rule="second")


def test_the_away_bias_moves_each_keyframe_along_its_line_from_the_object():
    frames = np.array([[0.1, 0.6, 0.0, 1, 0, 0, 0], [0.3, 0.8, 0.0, 1, 0, 0, 0]], dtype=float)
    # at the object (straight up), 0.2 m above it, 0.3 m along +x and 0.4 m along -y of it
    p = frames[0, :3] + np.array([[0, 0, 0.0005], [0, 0, 0.2], [0.3, 0, 0], [0, -0.4, 0]])
    X = np.c_[p, [0.0, 0.2, 0.5, 0.9], [-1, -1, 1, 1]]
    away = bias_keyframes(X, frames, 0.04, rule="all", direction="away")
    assert_allclose(
        away[:, :3] - X[:, :3], [[0, 0, 0.04], [0, 0, 0.04], [0.04, 0, 0], [0, -0.04, 0]]
    )
    assert_array_equal(away[:, 3:], X[:, 3:])  # the weights and the gripper commands unchanged
    # each moved keyframe is exactly bias further from the object than it was (if not at it)
    before = np.linalg.norm(X[1:, :3] - frames[0, :3], axis=1)
    after = np.linalg.norm(away[1:, :3] - frames[0, :3], axis=1)
    assert_allclose(after - before, 0.04)
    nearest = bias_keyframes(X, frames, 0.04, direction="away")
    assert_allclose(nearest[0, :3] - X[0, :3], [0, 0, 0.04])
    assert_array_equal(nearest[1:], X[1:])
    with pytest.raises(ValueError, match="direction: expected one of"):
        bias_keyframes(X, frames, 0.04, direction="down")


def test_expert_demonstrations_are_executed_keyframes_of_the_expert(env):
    good = expert_demos(env, "good", 3, np.random.default_rng(5))
    bad = expert_demos(env, "bad", 3, np.random.default_rng(5))
    assert len(good) == 3 and len({d.info["placement_seed"] for d in good}) == 3
    for g, b in zip(good, bad, strict=True):
        assert g.skill == "metaworld:fake-pick-place" and g.success
        assert g.action_keyframes.shape[1] == 5
        # the object-frame keyframes are the robot-frame ones through the placement's frames
        assert_allclose(LAYOUT.to_robot_frame(g.action_keyframes, g.object_pose), g.ee_poses)
        assert g.goal_keyframes.shape == (len(g.action_keyframes), 10)
        # the keyframes end where the expert brought the puck: the goal keyframe says so
        assert np.linalg.norm(g.goal_keyframes[-1, :3]) < 0.03
        assert g.action_keyframes[-1, 3] > 0.9  # the last keyframe follows the goal
        # the same placements: a bad demonstration is the good one, every keyframe moved by
        # one bias in [0, 10] cm (the default rule), its goal keyframes the good execution's
        assert b.info["placement_seed"] == g.info["placement_seed"]
        assert_array_equal(b.goal_keyframes, g.goal_keyframes)
        moved = b.ee_poses - g.ee_poses
        assert_allclose(moved[:, 1], -moved[0, 2])
        assert_allclose(moved[:, 2], moved[0, 2])
        assert 0.0 <= moved[0, 2] <= 0.1
        assert_array_equal(moved[:, [0, 3, 4]], 0.0)
    with pytest.raises(ValueError, match="kind: expected one of"):
        expert_demos(env, "bad-robot", 1, np.random.default_rng(0))


def test_a_jittered_bias_varies_per_demonstration_at_the_same_placements(env):
    good = expert_demos(env, "good", 4, np.random.default_rng(5))
    env.config = env.config.replace(bias=0.04, bias_rule="nearest", bias_jitter=1.0)
    bad = expert_demos(env, "bad", 4, np.random.default_rng(5))
    again = expert_demos(env, "bad", 4, np.random.default_rng(5))
    biases = []
    for g, b, b2 in zip(good, bad, again, strict=True):
        assert b.info["placement_seed"] == g.info["placement_seed"]
        moved = b.ee_poses - g.ee_poses
        rows = np.flatnonzero(np.any(moved != 0.0, axis=1))
        assert len(rows) == 1  # the nearest keyframe only, moved -y and +z by one amount
        dy, dz = moved[rows[0], 1], moved[rows[0], 2]
        assert_allclose(-dy, dz)
        biases.append(dz)
        assert_array_equal(b.ee_poses, b2.ee_poses)  # drawn from the placement: reproducible
    assert np.all((np.array(biases) >= 0.0) & (np.array(biases) <= 0.08))
    assert np.ptp(biases) > 0.005  # not the paper's constant bias


def test_a_placement_whose_expert_fails_is_replaced(env):
    class Lazy(FakeExpert):
        def __init__(self):
            self.calls = 0

        def get_action(self, obs):
            self.calls += 1
            return np.zeros(4) if self.calls < 500 else super().get_action(obs)

    env.expert = Lazy()  # fails its first placement (500 steps at rest), then demonstrates
    (demo,) = expert_demos(env, "good", 1, np.random.default_rng(6))
    assert [r["why"] for r in demo.info["replaced"]] == ["the expert did not succeed"]
    env.expert = type("Never", (), {"get_action": lambda self, obs: np.zeros(4)})()
    for keyframes, message in [
        ("each", "no demonstration on 2 placements in a row"),
        ("aligned", "no 1 demonstrations, 2 placements replaced"),
    ]:
        config = MetaWorldConfig.from_settings({"max_tries": 2, "keyframes": keyframes})
        with pytest.raises(RuntimeError, match=message):
            expert_demos(
                MetaWorldEnv("x", FakeMetaWorld(), env.expert, config),
                "good",
                1,
                np.random.default_rng(6),
            )
