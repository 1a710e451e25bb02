"""Tests of keyframe_lfd.adapters.metaworld against a small fake with Meta-World's interface.

Meta-World itself is not installed for `make test` (it pins its own MuJoCo: `make
check-metaworld` runs the adapter on the real tasks). The fake has what the adapter uses of a
Meta-World v3 environment -- ``seed``, ``reset``, ``step`` with a 4-D action (mocap displacement
times ``action_scale``, gripper effort), ``data.mocap_pos``, ``dt``, ``max_path_length``,
``curr_path_length``, the 39-D observation, ``info["success"]`` -- and a scripted expert: a
hand that lags its mocap, a gripper that closes over a few steps, a puck that is carried when
grasped and must be brought to a goal.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.adapters import metaworld as mw
from keyframe_lfd.trajectory import QuinticTrajectory

HAND_START = np.array([0.0, 0.6, 0.2])
SAG = np.array([0.0, 0.0, -0.005])  # the hand hangs 5 mm below its mocap at rest
GRASP_Z = 0.03  # the hand is 3 cm above the puck's centre when it holds it


class _Data:
    def __init__(self) -> None:
        self.mocap_pos = np.zeros((1, 3))


class FakeMetaWorld:
    """A pick-and-place task with Meta-World's interface (see the module docstring)."""

    action_scale = 1.0 / 100
    dt = 0.0125
    max_path_length = 500

    def __init__(self) -> None:
        self.data = _Data()
        self.seeded_rand_vec = False
        self._freeze_rand_vec = True
        self.np_random = np.random.default_rng(0)
        self.curr_path_length = 0
        self.seeds: list[int] = []

    def seed(self, seed: int) -> list[int]:
        self.np_random = np.random.default_rng(seed)
        self.seeds.append(seed)
        return [seed]

    def reset(self, seed=None, options=None):
        assert self.seeded_rand_vec and not self._freeze_rand_vec  # a new placement per reset
        self.curr_path_length = 0
        self.obj = np.r_[self.np_random.uniform([-0.1, 0.5], [0.1, 0.6]), 0.02]
        self.obj[2] += 0.05  # dropped into place: it lands in the first steps
        self.goal = np.r_[self.np_random.uniform([-0.1, 0.75], [0.1, 0.85]), 0.1]
        self.data.mocap_pos[0] = HAND_START
        self.hand = HAND_START + SAG
        self.opening = 1.0
        self.held = False
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        obs = np.zeros(39)
        obs[:3], obs[3] = self.hand, self.opening
        obs[4:7], obs[7:11] = self.obj, [1.0, 0.0, 0.0, 0.0]
        obs[36:39] = self.goal
        return obs

    def step(self, action):
        assert len(action) == 4
        if self.curr_path_length >= self.max_path_length:
            raise ValueError("You must reset the env manually once truncate==True")
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        self.data.mocap_pos[0] = self.data.mocap_pos[0] + a[:3] * self.action_scale
        self.hand = self.hand + 0.5 * (self.data.mocap_pos[0] + SAG - self.hand)
        target_opening = 1.0 - 0.7 * (a[3] + 1.0) / 2.0
        self.opening += 0.25 * (target_opening - self.opening)
        near = np.linalg.norm(self.hand - (self.obj + [0, 0, GRASP_Z])) < 0.015
        self.held = self.opening < 0.5 and (self.held or near)
        if self.held:
            self.obj = self.hand - [0, 0, GRASP_Z]
        else:
            self.obj[2] = max(0.02, self.obj[2] - 0.01)
        self.curr_path_length += 1
        success = float(np.linalg.norm(self.obj - self.goal) < 0.03)
        truncated = self.curr_path_length == self.max_path_length
        return self._obs(), 0.0, False, truncated, {"success": success}

    def render(self) -> np.ndarray:
        """A 16 x 16 frame whose brightness is the hand's height (a camera of the fake)."""
        return np.full((16, 16, 3), int(np.clip(self.hand[2], 0, 1) * 255), dtype=np.uint8)


class FakeExpert:
    """Above the puck, down to it, close, lift, to the goal: Meta-World's policy style (a
    proportional move towards the current waypoint, the gripper a function of the state)."""

    def get_action(self, obs):
        hand, opening, puck, goal = obs[:3], obs[3], obs[4:7], obs[36:39]
        grasp = puck + [0, 0, GRASP_Z]
        if np.linalg.norm(hand[:2] - puck[:2]) > 0.01 and hand[2] > grasp[2] + 0.02:
            to, grip = np.r_[puck[:2], 0.15], -1.0
        elif puck[2] < 0.04 and opening > 0.45:
            to = grasp
            grip = 1.0 if np.linalg.norm(hand - grasp) < 0.01 else -1.0
        else:
            to, grip = goal + [0, 0, GRASP_Z], 1.0
        return np.r_[np.clip(25.0 * (to - hand), -1, 1), grip]


@pytest.fixture()
def env():
    return mw.MetaWorldEnv("fake-pick-place", FakeMetaWorld(), FakeExpert())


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
    assert_allclose(last, mw.goal_features(env.obs, start, 1), atol=1e-3)  # and still after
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
    assert_allclose(mw.goal_features(obs, start, 1), [0, -0.1, 0, 0.1, 0.2, 0.08, 0, 1, 0, 0])
    two = mw.goal_features(obs, start, 2)
    assert two.shape == (20,)
    assert_allclose(two[10:], [0.1, -0.2, -0.05, 0.3, 0.6, 0.05, 1, 0, 0, 0])


# -------------------------------------------------------------------------- demonstrations
def test_keyframes_where_the_hand_rests_the_path_turns_and_the_gripper_acts():
    # an L: 20 steps along x, then 20 along y; the gripper closes at step 30 on the way and
    # acts where the hand comes to rest, at 40, until the end
    hand = np.vstack(
        [
            np.c_[np.linspace(0, 0.2, 21), np.zeros(21), np.zeros(21)],
            np.c_[np.full(20, 0.2), np.linspace(0.01, 0.2, 20), np.zeros(20)],
            np.tile([0.2, 0.2, 0.0], (10, 1)),
        ]
    )
    grip = np.where(np.arange(len(hand) - 1) < 30, -1.0, 1.0)
    keys, commands = mw.extract_keyframes(hand, grip)
    assert keys == [20, 40, len(grip)]
    # the command given at each keyframe: the change acts at the rest, not at the corner
    assert_array_equal(commands, [-1.0, 1.0, 1.0])
    # a tolerance wider than the L: no corner; keyframes closer than min_gap merge into the later
    wide = mw.extract_keyframes(hand, grip, mw.MetaWorldConfig(path_tolerance=0.5))
    assert wide[0] == [40, 50]
    cfg = mw.MetaWorldConfig(path_tolerance=0.5, min_gap=12)
    assert mw.extract_keyframes(hand, grip, cfg)[0] == [len(grip)]
    # a change that no rest follows acts where it happens
    moving = np.c_[np.linspace(0, 0.5, 51), np.zeros(51), np.zeros(51)]
    keys, commands = mw.extract_keyframes(moving, grip)
    assert keys == [30, 50]
    assert_array_equal(commands, [1.0, 1.0])
    with pytest.raises(ValueError, match=r"\(T \+ 1, 3\) and \(T,\)"):
        mw.extract_keyframes(hand, grip[:-1])


def test_debounce_removes_short_runs_but_the_first():
    g = np.array([0.5] * 3 + [1.0] * 10 + [0.5] * 2 + [1.0] * 6 + [0.5] * 12)
    assert_array_equal(
        mw.debounce(g, min_run=5), [0.5] * 3 + [1.0] * 10 + [1.0] * 2 + [1.0] * 6 + [0.5] * 12
    )
    assert_array_equal(mw.debounce(g, min_run=1), g)


def test_frame_weights_and_the_bias_rule_by_hand():
    frames = np.array([[0, 0, 0, 1, 0, 0, 0], [0.3, 0.4, 0, 1, 0, 0, 0]], dtype=float)
    p = np.array([[0, 0, 0], [0.3, 0.4, 0], [0.15, 0.2, 0], [0, 0.1, 0]])
    # d_o^2 / (d_o^2 + d_g^2): 0 at the object, 1 at the goal, 1/2 halfway
    assert_allclose(mw.frame_weights(p, frames), [0, 1, 0.5, 0.01 / (0.01 + 0.09 + 0.09)])
    X = np.c_[p, mw.frame_weights(p, frames), [-1, 1, 1, 1]]
    bad = mw.bias_keyframes(X, frames, 0.027)  # the default: the keyframe nearest the object
    assert_allclose(bad[0], X[0] + [0, -0.027, 0.027, 0, 0])  # the keyframe at the object
    assert_array_equal(bad[1:], X[1:])
    every = mw.bias_keyframes(X, frames, 0.05, rule="all")
    assert_allclose(every, X + [0, -0.05, 0.05, 0, 0])
    with pytest.raises(ValueError, match="rule: expected"):
        mw.bias_keyframes(X, frames, 0.05, rule="second")


def test_the_away_bias_moves_each_keyframe_along_its_line_from_the_object():
    frames = np.array([[0.1, 0.6, 0.0, 1, 0, 0, 0], [0.3, 0.8, 0.0, 1, 0, 0, 0]], dtype=float)
    # at the object (straight up), 0.2 m above it, 0.3 m along +x and 0.4 m along -y of it
    p = frames[0, :3] + np.array([[0, 0, 0.0005], [0, 0, 0.2], [0.3, 0, 0], [0, -0.4, 0]])
    X = np.c_[p, [0.0, 0.2, 0.5, 0.9], [-1, -1, 1, 1]]
    away = mw.bias_keyframes(X, frames, 0.04, rule="all", direction="away")
    assert_allclose(
        away[:, :3] - X[:, :3], [[0, 0, 0.04], [0, 0, 0.04], [0.04, 0, 0], [0, -0.04, 0]]
    )
    assert_array_equal(away[:, 3:], X[:, 3:])  # the weights and the gripper commands unchanged
    # each moved keyframe is exactly bias further from the object than it was (if not at it)
    before = np.linalg.norm(X[1:, :3] - frames[0, :3], axis=1)
    after = np.linalg.norm(away[1:, :3] - frames[0, :3], axis=1)
    assert_allclose(after - before, 0.04)
    nearest = mw.bias_keyframes(X, frames, 0.04, direction="away")
    assert_allclose(nearest[0, :3] - X[0, :3], [0, 0, 0.04])
    assert_array_equal(nearest[1:], X[1:])
    with pytest.raises(ValueError, match="direction: expected one of"):
        mw.bias_keyframes(X, frames, 0.04, direction="down")


def test_the_contact_rule_puts_the_approach_in_the_objects_frame_and_the_retreat_in_the_goals():
    frames = np.array([[0, 0, 0, 1, 0, 0, 0], [0.3, 0, 0, 1, 0, 0, 0]], dtype=float)
    p = np.array(
        [
            [0.1, 0, 0.2],  # high over the object: about as far from both frames
            [0, 0, 0.05],  # the grasp, the nearest approach to the object
            [0.005, 0, 0.05],  # at rest by it, within the 1 cm radius
            [0.15, 0, 0.1],  # carried halfway
            [0.3, 0, 0.02],  # at the goal
            [0.3, 0, 0.2],  # leaving it
        ]
    )
    d_o = np.sum(p**2, axis=1)
    d_g = np.sum((p - [0.3, 0, 0]) ** 2, axis=1)
    shepard = d_o / (d_o + d_g)
    assert_allclose(mw.frame_weights(p, frames), shepard)
    contact = mw.frame_weights(p, frames, "contact", radius=0.01)
    assert_allclose(contact, [0, 0, 0, shepard[3], 1, 1])
    # with no radius only the nearest approaches themselves are cut to their frame
    assert_allclose(mw.frame_weights(p, frames, "contact", radius=0.0), [0, 0, *shepard[2:4], 1, 1])
    # a goal reached before the object is left (a press whose goal is by the object): the
    # object's frame wins, the later keyframes keep their distance weights
    near = np.array([[0.3, 0, 0.1], [0.02, 0, 0], [0.0, 0, 0.0], [0.25, 0, 0.1]])
    w = mw.frame_weights(
        near, np.array([[0, 0, 0, 1, 0, 0, 0], [0.02, 0, 0, 1, 0, 0, 0]]), "contact"
    )
    assert_array_equal(w[:3], 0.0)
    assert 0.0 < w[3] < 1.0
    with pytest.raises(ValueError, match="rule: expected"):
        mw.frame_weights(p, frames, "nearest")
    with pytest.raises(ValueError, match="frame_rule: expected"):
        mw.MetaWorldConfig(frame_rule="nearest")


def test_success_at_any_step_as_meta_worlds_evaluation_or_at_the_end():
    # the puck brought to the goal, then carried 10 cm past it: Meta-World's evaluation counts
    # the first success; "end" asks for the puck still there
    outcomes = {}
    for when in ("any", "end"):
        env = mw.MetaWorldEnv(
            "fake-pick-place", FakeMetaWorld(), FakeExpert(), mw.MetaWorldConfig(success=when)
        )
        frames = env.reset(np.random.default_rng(3))
        X = robot_keyframes(frames)
        X = np.vstack([X, X[-1] + [0.1, 0, 0, 0, 0]])
        ex = env.execute(X)
        assert ex.info["record"]["success_seen"] is True
        outcomes[when] = (ex.success, ex.reason)
    assert outcomes["any"] == (True, "info['success'] seen")
    assert outcomes["end"] == (False, "no info['success'] at the end (seen on the way)")


def test_expert_demonstrations_are_executed_keyframes_of_the_expert(env):
    good = mw.expert_demos(env, "good", 3, np.random.default_rng(5))
    bad = mw.expert_demos(env, "bad", 3, np.random.default_rng(5))
    assert len(good) == 3 and len({d.info["placement_seed"] for d in good}) == 3
    for g, b in zip(good, bad, strict=True):
        assert g.skill == "metaworld:fake-pick-place" and g.success
        assert g.action_keyframes.shape[1] == 5
        # the object-frame keyframes are the robot-frame ones through the placement's frames
        assert_allclose(mw.LAYOUT.to_robot_frame(g.action_keyframes, g.object_pose), g.ee_poses)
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
        mw.expert_demos(env, "bad-robot", 1, np.random.default_rng(0))


def test_a_jittered_bias_varies_per_demonstration_at_the_same_placements(env):
    good = mw.expert_demos(env, "good", 4, np.random.default_rng(5))
    env.config = dataclasses.replace(env.config, bias=0.04, bias_rule="nearest", bias_jitter=1.0)
    bad = mw.expert_demos(env, "bad", 4, np.random.default_rng(5))
    again = mw.expert_demos(env, "bad", 4, np.random.default_rng(5))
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
    (demo,) = mw.expert_demos(env, "good", 1, np.random.default_rng(6))
    assert [r["why"] for r in demo.info["replaced"]] == ["the expert did not succeed"]
    env.expert = type("Never", (), {"get_action": lambda self, obs: np.zeros(4)})()
    for keyframes, message in [
        ("each", "no demonstration on 2 placements in a row"),
        ("aligned", "no 1 demonstrations, 2 placements replaced"),
    ]:
        config = mw.MetaWorldConfig(max_tries=2, keyframes=keyframes)
        with pytest.raises(RuntimeError, match=message):
            mw.expert_demos(
                mw.MetaWorldEnv("x", FakeMetaWorld(), env.expert, config),
                "good",
                1,
                np.random.default_rng(6),
            )


# ------------------------------------------------------------------ the run layer, the experiment
@pytest.fixture()
def fake_metaworld(monkeypatch):
    """Meta-World's tasks as the fake: ``metaworld:fake-pick-place`` resolves to it."""
    use_fake_metaworld(monkeypatch)


def use_fake_metaworld(monkeypatch) -> None:
    """Meta-World's tasks as the fake (:func:`fake_metaworld`), for other test files."""
    monkeypatch.setattr(mw, "task_names", lambda: ["fake-pick-place"])
    monkeypatch.setattr(
        mw,
        "make_env",
        lambda task, config=None, camera=None: mw.MetaWorldEnv(
            task, FakeMetaWorld(), FakeExpert(), config
        ),
    )


def test_a_metaworld_skill_runs_through_the_run_layer(fake_metaworld, tmp_path):
    from keyframe_lfd.run import RunFolder, RunSpec, method_config, run_one, seed_streams

    cfg = method_config("alg1", n_episodes=1, n_iterations=2, n_eval=2, n_restarts=2)
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, cfg)
    summary = run_one(spec, tmp_path / "run")
    assert summary["skill"] == "metaworld:fake-pick-place" and len(summary["episodes"]) == 1
    folder = RunFolder(tmp_path / "run")
    # the folder says how the environment made the bad demonstrations and executed
    recorded = folder.config()["metaworld"]
    assert recorded["config"] == dataclasses.asdict(mw.MetaWorldConfig())
    assert recorded["config"]["bias_rule"] == "all" and "version" in recorded
    from keyframe_lfd.models import ActionModel

    action = folder.load_model(ActionModel, "action_initial")
    assert action.layout == mw.LAYOUT
    # the teacher's stream of the seed drew the demonstrations' placements
    demos = mw.expert_demos(mw.make_env("fake-pick-place"), "bad", 10, seed_streams(3).teacher)
    again = ActionModel.learn(
        [d.action_keyframes for d in demos], random_state=3, layout=mw.LAYOUT, topology=mw.TOPOLOGY
    )
    assert_allclose(again.mean_keyframes(), action.mean_keyframes())
    with pytest.raises(ValueError, match="got 'no-such-task'; the tasks: fake-pick-place"):
        RunSpec("metaworld:no-such-task", "bad", 3, cfg)
    with pytest.raises(ValueError, match="no robot conditions"):
        from keyframe_lfd.run import ROBOT, make_skill_env

        make_skill_env("metaworld:fake-pick-place", ROBOT)


def test_a_runs_metaworld_settings_reach_its_demonstrations_and_its_folder(
    fake_metaworld, tmp_path
):
    from keyframe_lfd.experiments import _metaworld, run_experiment
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.run import RunFolder, RunSpec, method_config, run_one, seed_streams

    cfg = method_config("alg1", n_episodes=1, n_iterations=2, n_eval=2, n_restarts=2)
    settings = {"bias_rule": "nearest", "bias": 0.05}
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, cfg, metaworld=settings)
    run_one(spec, tmp_path / "run")
    folder = RunFolder(tmp_path / "run")
    recorded = folder.config()["metaworld"]["config"]
    assert recorded == dataclasses.asdict(mw.MetaWorldConfig(bias_rule="nearest", bias=0.05))
    # the initial model is the one learned from the demonstrations under these settings
    env = mw.make_env("fake-pick-place", mw.MetaWorldConfig(bias_rule="nearest", bias=0.05))
    demos = mw.expert_demos(env, "bad", 10, seed_streams(3).teacher)
    again = ActionModel.learn(
        [d.action_keyframes for d in demos], random_state=3, layout=mw.LAYOUT, topology=mw.TOPOLOGY
    )
    action = folder.load_model(ActionModel, "action_initial")
    assert_allclose(again.mean_keyframes(), action.mean_keyframes())
    default = mw.expert_demos(mw.make_env("fake-pick-place"), "bad", 10, seed_streams(3).teacher)
    assert not np.allclose(default[0].action_keyframes, demos[0].action_keyframes)
    # the folder gives the settings back, and a run of other settings is not reused from it
    assert RunSpec.from_config(folder.config()).metaworld == settings
    with pytest.raises(ValueError, match="a run with the Meta-World settings"):
        run_one(RunSpec("metaworld:fake-pick-place", "bad", 3, cfg), tmp_path / "run")
    assert run_one(spec, tmp_path / "run")["reused"]
    with pytest.raises(ValueError, match="not one"):
        RunSpec("close-box", "bad", 3, cfg, metaworld={"bias": 0.05})
    with pytest.raises(ValueError, match="unknown \\['biass'\\]"):
        RunSpec("metaworld:fake-pick-place", "bad", 3, cfg, metaworld={"biass": 0.05})
    # the experiment gives every run the settings, and only the metaworld experiment has them
    for v in _metaworld({}, ["fake-pick-place"], {"frame_rule": "contact", "bias": 0.03}):
        assert v.metaworld == {"frame_rule": "contact"}  # 0.03 is the default
    with pytest.raises(ValueError, match="only the metaworld experiment"):
        run_experiment("fig7", tmp_path / "y", metaworld={"bias": 0.05}, show_progress=False)


def test_metaworld_settings_parse_to_their_fields_types():
    got = mw.MetaWorldConfig.parse("frame_rule=contact, bias=0.05,max_tries=3")
    assert got == {"frame_rule": "contact", "bias": 0.05, "max_tries": 3}
    assert type(got["max_tries"]) is int and type(got["bias"]) is float
    config = mw.MetaWorldConfig.from_settings(got)
    assert mw.MetaWorldConfig.from_settings(config.changed()) == config
    assert mw.MetaWorldConfig().changed() == {}
    for text, message in (
        ("frame_rule", "expected KEY=VALUE"),
        ("radius=0.01", "unknown 'radius'"),
        ("max_tries=2.5", "max_tries must be an integer"),
        ("keyframes=own", "keyframes: expected 'each' or 'aligned'"),
    ):
        with pytest.raises(ValueError, match=message):
            mw.MetaWorldConfig.parse(text)


@pytest.mark.slow
def test_the_metaworld_experiment_tables_each_task(fake_metaworld, tmp_path):
    from keyframe_lfd.experiments import run_experiment
    from keyframe_lfd.metrics import episode_held

    summary = run_experiment(
        "metaworld",
        tmp_path,
        seeds=[0, 1],
        workers=1,
        show_progress=False,
        tasks=["fake-pick-place"],
        n_episodes=2,
        n_iterations=2,
        n_eval=2,
        n_restarts=1,
    )
    assert not summary["errors"], summary["errors"]
    row = summary["tasks"]["fake-pick-place"]
    v = summary["variants"]
    # the table is read off the variants' runs, medians over the seeds
    good = [r["oracle_success_rate"][0] for r in v["fake-pick-place, good"]["runs"]]
    assert row["good_success"] == np.median(good)
    alg1 = v["fake-pick-place, alg1"]["runs"]
    assert row["alg1"]["initial"] == np.median([r["oracle_success_rate"][0] for r in alg1])
    assert row["alg1"]["final"] == np.median([r["oracle_success_rate"][-1] for r in alg1])
    held = [episode_held(r["oracle_success_rate"]) for r in alg1]
    expected_held = np.median([np.inf if h is None else h for h in held])
    assert row["alg1"]["episode_held"] == (None if np.isinf(expected_held) else expected_held)
    for m in ("cma-es", "pi-bb", "power"):
        assert row[m]["seeds"] == 2 and len(row[m]["curves"]["0"]) == 3
    rec = row["recognition"]
    assert rec["n"] == rec["tp"] + rec["tn"] + rec["fp"] + rec["fn"] > 0
    assert set(row["criteria"]) == {
        "good >= 90%",
        "bad initial <= 40%",
        "alg1 >= 80% within 10",
        "recognition >= 90%",
    }
    # what Algorithm 1 had to learn from, counted again from the runs' own log files
    import json

    for seed, counts in row["alg1_samples"]["per_seed"].items():
        log = tmp_path / "runs" / "fake-pick-place, alg1" / f"seed_{int(seed):03d}" / "log.jsonl"
        its = [json.loads(x) for x in log.read_text().splitlines()]
        its = [x for x in its if x["type"] == "iteration"]
        assert counts["samples"] == len(its) == 2 * 2  # episodes x iterations
        assert counts["succeeded"] == sum(x["oracle"] for x in its)
        assert counts["accepted"] == sum(bool(x["g"]) for x in its)
        assert counts["accepted_failures"] == sum(bool(x["g"]) and not x["oracle"] for x in its)
    run = tmp_path / "runs" / "fake-pick-place, alg1" / "seed_000" / "summary.json"
    assert row["alg1_samples"]["k"] == json.loads(run.read_text())["config"]["k"] == 10
    # a reason for every unmet criterion, and only for those
    assert set(row["why"]) == {c for c, ok in row["criteria"].items() if ok is False}
    report = (tmp_path / "report.md").read_text()
    assert "## Meta-World tasks" in report and "fake-pick-place" in report
    for reason in row["why"].values():
        assert reason in report
    assert (tmp_path / "report.html").is_file()
    with pytest.raises(ValueError, match="unknown: \\['box-close-v3'\\]"):
        run_experiment("metaworld", tmp_path / "x", tasks=["box-close-v3"], show_progress=False)
    with pytest.raises(ValueError, match="only the metaworld experiment"):
        run_experiment("fig7", tmp_path / "y", tasks=["fake-pick-place"], show_progress=False)


def test_the_metaworld_experiment_evaluates_each_episode_with_5_executions(fake_metaworld):
    """As the paper's robot experiments (Sec. V-B); the searches get the same evaluation, and an
    override reaches both."""
    from keyframe_lfd.experiments import METAWORLD_EVALUATIONS, _metaworld

    assert METAWORLD_EVALUATIONS == 5
    for over, n in (({}, 5), ({"n_eval": 3}, 3)):
        for v in _metaworld(over, tasks=["fake-pick-place"]):
            assert v.config["n_eval"] == n, v.name
    # Algorithm 1's own settings reach its runs (the good and the bad model's), not the searches'
    for v in _metaworld({"k": 5, "alpha": 1.0}, tasks=["fake-pick-place"]):
        assert (v.config.get("k"), v.config.get("alpha")) == (
            (5, 1.0) if v.method == "alg1" else (None, None)
        ), v.name


def test_a_misspelt_option_or_an_impossible_value_raises():
    with pytest.raises(ValueError, match="success: expected 'any' or 'end'"):
        mw.MetaWorldConfig(success="ANY")
    with pytest.raises(ValueError, match="bias_rule: expected 'nearest' or 'all'"):
        mw.MetaWorldConfig(bias_rule="second")
    with pytest.raises(ValueError, match=r"bias_jitter: expected a number in \[0, 1\]"):
        mw.MetaWorldConfig(bias_jitter=1.5)
    with pytest.raises(ValueError, match="bias_direction: expected one of"):
        mw.MetaWorldConfig(bias_direction="up")
    with pytest.raises(ValueError, match="keyframes: expected 'each' or 'aligned'"):
        mw.MetaWorldConfig(keyframes="own")
    with pytest.raises(ValueError, match="contact_radius: expected a distance >= 0 m"):
        mw.MetaWorldConfig(contact_radius=-0.01)
    with pytest.raises(ValueError, match="contact_radius"):
        mw.MetaWorldConfig(contact_radius=float("nan"))


def test_each_unmet_criterion_says_why_in_its_own_numbers():
    from keyframe_lfd.experiments import _metaworld_why

    def row(**kw):
        base = {
            "good_success": 1.0,
            "good_success_per_seed": {"0": 1.0, "1": 1.0},
            "alg1": {"initial": 0.2, "episode_first_80": 3.0},
            "alg1_samples": {
                "median": {
                    "samples": 50,
                    "succeeded": 30,
                    "accepted": 28,
                    "accepted_failures": 2,
                    "rejected_successes": 4,
                },
                "k": 10,
            },
            "recognition": {"n": 100, "fp": 3, "fn": 4, "precision": 0.9, "recall": 0.88},
            "criteria": {
                "good >= 90%": True,
                "bad initial <= 40%": True,
                "alg1 >= 80% within 10": True,
                "recognition >= 90%": True,
            },
        }
        for k, v in kw.items():
            base[k] = v
        return base

    assert _metaworld_why(row()) == {}
    crit = dict.fromkeys(row()["criteria"], False)
    why = _metaworld_why(
        row(
            criteria=crit,
            good_success=0.4,
            good_success_per_seed={"0": 0.6, "1": 0.2},
            alg1={"initial": 0.8, "episode_first_80": None},
        )
    )
    assert set(why) == set(crit)
    assert "seed 0 60%, seed 1 20%" in why["good >= 90%"]
    assert "starts at 80%" in why["bad initial <= 40%"]
    assert "accepted 3 failures and rejected 4 successes" in why["recognition >= 90%"]
    # 30 successes per seed are enough to forget (k = 10) and few failures were accepted:
    # the counts, and when it reached 80%
    assert why["alg1 >= 80% within 10"].endswith("the median first >= 80% is never")
    few = row(criteria=crit)
    few["alg1_samples"]["median"].update(succeeded=4, accepted=3, accepted_failures=1)
    assert _metaworld_why(few)["alg1 >= 80% within 10"].startswith("too few successes")
    lax = row(criteria=crit)
    lax["alg1_samples"]["median"].update(accepted=30, accepted_failures=15)
    assert _metaworld_why(lax)["alg1 >= 80% within 10"].startswith("the goal model accepts")
    # the best threshold, chosen with the oracle, tells a wrong threshold from a poor model
    for best, says in ((0.95, "the threshold rule is what fails"), (0.8, "does not separate")):
        rec = {**row()["recognition"], "best_threshold_accuracy": best}
        sentence = _metaworld_why(row(criteria=crit, recognition=rec))["recognition >= 90%"]
        assert f"would give {best:.0%}" in sentence and says in sentence
    assert "best threshold" not in why["recognition >= 90%"]  # not measured: not said


# ------------------------------------------------------------------ keyframes aligned by DTW
def _warping_paths(n: int, m: int):
    """Every warping path from (0, 0) to (n - 1, m - 1), steps of one row of either or both."""
    if n == 1 and m == 1:
        yield [(0, 0)]
        return
    for di, dj in ((1, 1), (1, 0), (0, 1)):
        if n - di >= 1 and m - dj >= 1:
            for path in _warping_paths(n - di, m - dj):
                yield [*path, (n - 1, m - 1)]


def test_dtw_first_match_follows_an_optimal_warping_path_by_brute_force():
    rng = np.random.default_rng(0)
    for n, m in [(1, 1), (1, 4), (4, 1), (3, 5), (5, 3), (5, 5)]:
        a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        cost = np.linalg.norm(a[:, None] - b[None], axis=2)
        paths = list(_warping_paths(n, m))
        totals = np.array([sum(cost[i, j] for i, j in p) for p in paths])
        optimal = [p for p, t in zip(paths, totals, strict=True) if t <= totals.min() + 1e-12]
        firsts = {tuple(min(j for i, j in p if i == r) for r in range(n)) for p in optimal}
        assert tuple(mw.dtw_first_match(a, b)) in firsts
    # a sequence against itself slowed down: each row meets its first copy
    a = np.arange(4.0)[:, None]
    assert_array_equal(mw.dtw_first_match(a, np.repeat(a, 3, axis=0)), [0, 3, 6, 9])
    with pytest.raises(ValueError, match=r"expected shapes \(n, d\) and \(m, d\)"):
        mw.dtw_first_match(np.zeros((3, 2)), np.zeros((3, 3)))


def test_aligned_keyframes_give_every_demonstration_the_references_keyframes():
    # three recordings of one motion: over the object, rest; down, rest, close; on through a
    # bend to the goal, rest. The bend is sharp enough to be a keyframe in one recording only.
    def track(speed: float, bend: float):
        points = [[0.05, 0, 0.2], [0, 0, 0.2], [0, 0, 0.05], [0, 0.1, 0.075 + bend], [0, 0.2, 0.1]]
        hand = [np.array(points[0], dtype=float)]
        for i, (a, b) in enumerate(zip(points[:-1], points[1:], strict=True)):
            hand += list(np.linspace(a, b, int(30 / speed) + 1)[1:])
            if i != 2:  # no rest at the bend
                hand += [hand[-1]] * 6
        hand = np.array(hand)
        grip = np.full(len(hand) - 1, -1.0)
        grip[int(np.flatnonzero(hand[:, 2] <= 0.05)[0]) :] = 1.0
        return hand, grip, np.zeros(3)

    tracks = [track(1.0, 0.002), track(0.8, 0.02), track(1.25, 0.002)]
    own = [mw.extract_keyframes(h, g) for h, g, _ in tracks]
    counts = [len(k) for k, _ in own]
    assert counts[1] == counts[0] + 1 == counts[2] + 1  # the bend: a keyframe of one only
    aligned = mw.align_keyframes(tracks)
    assert aligned[0][0] == own[0][0]  # the reference: the first with the median count
    for (keys, commands), (hand, grip, _) in zip(aligned, tracks, strict=True):
        assert len(keys) == counts[0] and keys[-1] == len(grip)
        assert np.all(np.diff(keys) > 0) and keys[0] >= 1
        assert_array_equal(commands, own[0][1])
        # every carried keyframe lands where the reference's is on the shared path
        assert_allclose(hand[keys], tracks[0][0][own[0][0]], atol=0.003)


# ------------------------------------------------------------------ improve on a Meta-World task
def test_improve_runs_a_metaworld_task_by_name(fake_metaworld, tmp_path, capsys):
    from keyframe_lfd.cli import main
    from keyframe_lfd.run import RunFolder

    out = tmp_path / "run"
    argv = ["improve", "--skill", "metaworld:fake-pick-place", "--episodes", "1"]
    argv += ["--iterations", "2", "--n-eval", "2", "--seed", "3", "--out", str(out)]
    assert main([*argv, "--metaworld", "bias=0.05"]) == 0
    said = capsys.readouterr().out
    assert "metaworld:fake-pick-place: oracle success" in said
    config = RunFolder(out).config()
    assert (
        config["skill"] == "metaworld:fake-pick-place"
        and config["metaworld"]["config"]["bias"] == 0.05
    )
    assert sorted(p.name for p in out.glob("*.gif")) == ["after.gif", "before.gif"]
    report = (out / "report.md").read_text()
    assert '| Meta-World settings changed | {"bias": 0.05} |' in report
    # a resumed run keeps its settings; other ones are refused, not mixed into the run
    assert main([*argv, "--resume", "--metaworld", "bias=0.02"]) == 2
    assert "the run in" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0


def test_evaluate_scores_a_metaworld_tasks_model_by_name(fake_metaworld, capsys):
    from keyframe_lfd.cli import main

    argv = ["evaluate", "--skill", "metaworld:fake-pick-place", "--kind", "good", "-n", "3"]
    assert main([*argv, "--seed", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n"] == 3 and 0.0 <= result["oracle_success_rate"] <= 1.0
    assert main([*argv, "--robot-conditions"]) == 2
    assert "no robot conditions" in capsys.readouterr().err


def test_render_films_a_metaworld_tasks_model_by_name(fake_metaworld, tmp_path, capsys):
    from PIL import Image, ImageSequence

    from keyframe_lfd.cli import main
    from keyframe_lfd.models import ActionModel

    base = ["render", "--skill", "metaworld:fake-pick-place", "--kind", "good", "--seed", "3"]
    out = tmp_path / "mean.gif"
    assert main([*base, "--mean", "--fps", "20", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert said.startswith(f"wrote {out}: ") and ("success" in said or "failure" in said)
    with Image.open(out) as gif:
        # half the fake camera's 16 x 16; a frame every 4 steps of 12.5 ms plays at 20 fps
        # (Pillow merges repeated frames into one of their summed duration)
        durations = [f.info["duration"] for f in ImageSequence.Iterator(gif)]
        assert gif.size == (8, 8) and len(durations) > 10
        assert min(durations) == pytest.approx(50, abs=1)
    # a model of another layout (our 7-D poses) is refused by name, before anything is written
    poses = [np.tile([0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], (3, 1)) for _ in range(4)]
    for d in poses:
        d[:, 0] += np.random.default_rng(len(d)).normal(0, 0.01, 3)
    model = tmp_path / "pose.json"
    ActionModel.learn(poses, random_state=0, n_restarts=1).save(model)
    assert main([*base, "--model", str(model), "--out", str(tmp_path / "x.gif")]) == 2
    assert "expected a Meta-World model's 5" in capsys.readouterr().err
    assert main([*base, "--rerun", str(tmp_path / "r.rrd"), "--out", str(tmp_path / "x.gif")]) == 2
    assert "a Meta-World task has --camera" in capsys.readouterr().err
    argv = ["render", "--skill", "pour", "--camera", "corner", "--out", str(tmp_path / "x.gif")]
    assert main(argv) == 2
    assert "camera: Meta-World's cameras; pour films" in capsys.readouterr().err
    assert not (tmp_path / "x.gif").exists()


def test_demo_writes_the_expert_demonstrations_improve_learns_from(
    fake_metaworld, tmp_path, capsys
):
    from keyframe_lfd.cli import main
    from keyframe_lfd.dataset import load
    from keyframe_lfd.run import teacher_demos

    path = tmp_path / "demos.h5"
    argv = ["demo", "--skill", "metaworld:fake-pick-place", "--kind", "bad", "-n", "3"]
    assert main([*argv, "--seed", "3", "--out", str(path)]) == 0
    assert capsys.readouterr().out.startswith("wrote 3 bad demonstrations of metaworld:fake")
    written = load(path)
    assert written.layout == mw.LAYOUT and written.skill == "metaworld:fake-pick-place"
    theirs = teacher_demos("metaworld:fake-pick-place", "bad", 3, 3)
    for a, b in zip(written.demos, theirs, strict=True):
        assert_array_equal(a.action_keyframes, b.action_keyframes)
        assert_array_equal(a.goal_keyframes, b.goal_keyframes)
        assert_array_equal(a.object_pose, b.object_pose)
    # the file is what evaluate, improve and render learn from; another skill refuses it
    argv = ["evaluate", "--skill", "metaworld:fake-pick-place", "--demos", str(path), "-n", "2"]
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n"] == 2
    assert main(["evaluate", "--skill", "close-box", "--demos", str(path)]) == 2
    assert "expected demonstrations of close-box" in capsys.readouterr().err


def test_improve_refuses_what_a_metaworld_task_does_not_have(fake_metaworld, tmp_path, capsys):
    from keyframe_lfd.cli import main

    base = ["improve", "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit):
        main([*base, "--skill", "metaworld:no-such-task"])
    assert "got 'no-such-task'; the tasks: fake-pick-place" in capsys.readouterr().err
    for extra, says in (
        (
            ["--skill", "metaworld:fake-pick-place", "--kind", "ugly"],
            "must be one of ('good', 'bad')",
        ),
        (["--skill", "metaworld:fake-pick-place", "--robot-conditions"], "Sawyer has none"),
        (["--skill", "close-box", "--metaworld", "bias=0.05"], "close-box is not one"),
        (["--skill", "metaworld:fake-pick-place", "--metaworld", "bias"], "expected KEY=VALUE"),
    ):
        assert main(base + extra) == 2, extra
        assert says in capsys.readouterr().err, extra
    assert not (tmp_path / "x").exists()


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
