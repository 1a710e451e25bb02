"""Tests of the Gymnasium environments: registration, check_env, one episode, rewards, bad input."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from numpy.testing import assert_allclose, assert_array_equal

import keyframe_lfd.gym as kgym
from keyframe_lfd.geometry import to_robot_frame
from keyframe_lfd.perception import N_FEATURES
from keyframe_lfd.sim import get_skill, make_env

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def script(skill: str, kind: str = "good") -> np.ndarray:
    return get_skill(skill).script(kind, 0.0)


@pytest.fixture(scope="module")
def clb_goal():
    """A goal model of close-box from four teacher demonstrations (about 2 s)."""
    return kgym.teacher_goal_model("close-box", n_demos=4, seed=0)


# ------------------------------------------------------------------------------ registration
def test_importing_the_module_registers_both_ids():
    for env_id, skill in kgym.ENV_IDS.items():
        spec = gymnasium.spec(env_id)
        assert spec.entry_point == "keyframe_lfd.gym:KeyframeEnv"
        assert spec.kwargs["skill"] == skill
    assert set(kgym.ENV_IDS) == {"keyframe_lfd/CloseBox-v0", "keyframe_lfd/Pour-v0"}


@pytest.mark.parametrize(
    "registration",
    ["import keyframe_lfd.gym", "import keyframe_lfd.gym as m; gymnasium.register_envs(m)"],
)
def test_registration_as_gymnasium_1_users_do_it(registration):
    """In a fresh interpreter: the ids are unknown until the module is imported, then made."""
    code = (
        "import gymnasium\n"
        "assert 'keyframe_lfd/CloseBox-v0' not in gymnasium.registry\n"
        f"{registration}\n"
        "env = gymnasium.make('keyframe_lfd/CloseBox-v0')\n"
        "print(env.unwrapped.skill)\n"
        "env.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "close-box"
    # no dead plugin entry point: Gymnasium 1.x loads none
    assert "entry-points" not in tomllib.loads(PYPROJECT.read_text())["project"]


def test_make_with_the_module_prefix():
    env = gymnasium.make("keyframe_lfd.gym:keyframe_lfd/Pour-v0")
    assert env.unwrapped.skill == "pour"
    env.close()


# ------------------------------------------------------------------------------------ check_env
@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("keyframe_lfd/CloseBox-v0", {}),
        ("keyframe_lfd/Pour-v0", {}),
        ("keyframe_lfd/CloseBox-v0", {"obs_mode": "rgbd", "render_mode": "rgb_array"}),
        ("keyframe_lfd/Pour-v0", {"obs_mode": "rgbd", "render_mode": "rgb_array"}),
        (
            "keyframe_lfd/CloseBox-v0",
            {"robot": "compliant", "self_filter": True, "perceived_frame": True},
        ),
    ],
)
def test_check_env_passes_without_warnings(env_id, kwargs):
    env = gymnasium.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


def test_check_env_passes_with_a_goal_model(clb_goal):
    env = gymnasium.make("keyframe_lfd/CloseBox-v0", goal_model=clb_goal)
    check_env(env.unwrapped)
    env.close()


# ------------------------------------------------------------------------------------- episodes
def test_one_episode_through_gymnasium():
    env = gymnasium.make("keyframe_lfd/CloseBox-v0")
    obs, info = env.reset(seed=3)
    assert obs.shape == (7,) and obs.dtype == np.float64
    assert env.observation_space.contains(obs)
    assert_allclose(obs, info["object_pose"], atol=1e-6)
    action = env.unwrapped.keyframes_to_action(script("close-box"))
    assert env.action_space.contains(action)
    obs2, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (1.0, True, False)  # the oracle's verdict
    assert info["success"] is True and info["is_success"] is True
    assert info["reason"].startswith("lid closed")
    assert info["goal_accepted"] is None and info["log_likelihood"] is None
    # max_keyframes = 6 rows, the first n_keyframes = 4 executed
    assert info["n_keyframes"] == 4 and info["observations"].shape == (6, N_FEATURES)
    assert np.isfinite(info["observations"]).all()
    assert (info["observations"][:4] != 0).any(axis=1).all()
    assert_array_equal(info["observations"][4:], 0.0)
    assert_array_equal(info["observation_valid"], [True] * 4 + [False] * 2)
    X = to_robot_frame(script("close-box"), obs)
    assert_allclose(info["keyframes_robot"][:4], X, atol=1e-12)
    ex = env.unwrapped.last_execution  # the whole execution
    assert ex.trajectory.shape[1] == 7 and len(ex.trajectory) > 100
    assert_allclose(ex.trajectory[-1, :3], X[-1, :3], atol=1e-9)  # it ends at the last keyframe
    assert_array_equal(obs2, obs)  # the frame the keyframes were in
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(action)  # an episode is one step
    env.close()


def test_the_same_seed_gives_the_same_episode():
    env = kgym.KeyframeEnv("pour")
    action = env.keyframes_to_action(script("pour", "bad"))
    outs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        outs.append((obs, *env.step(action)))
    for a, b in zip(outs[0], outs[1], strict=True):
        if isinstance(a, dict):
            assert a["reason"] == b["reason"]
            assert_array_equal(a["observations"], b["observations"])
        else:
            assert_array_equal(a, b)
    assert outs[0][2] == 0.0  # the bad pour spills
    env.close()


def test_infos_stack_in_a_vector_environment():
    """Fixed shapes in info: a vector environment batches executions of different lengths (an
    unreachable action and a real one) and episodes with different keyframe counts."""
    envs = gymnasium.make_vec("keyframe_lfd/CloseBox-v0", num_envs=2, vectorization_mode="sync")
    envs.reset(seed=0, options={"n_keyframes": 4})
    good = kgym.KeyframeEnv.keyframes_to_action(envs.envs[0].unwrapped, script("close-box"))
    far = np.tile([0.0, 0.0, 0.9, 1.0, 0.0, 0.0, 0.0], 6)
    _, reward, terminated, _, info = envs.step(np.stack([good, far]))
    assert_array_equal(reward, [1.0, 0.0]) and terminated.all()
    assert info["observations"].shape == (2, 6, N_FEATURES)
    assert list(info["success"]) == [True, False]
    assert info["reason"][1].startswith("unreachable")
    envs.close()


def test_info_gives_back_the_executions_observations_nan_for_nan():
    """The NaN-free info and goal_observations reproduce Execution.observations and hidden; the
    self-filter hides features while the arm presses the lid."""
    options = {"self_filter": True}
    env = kgym.KeyframeEnv("close-box", **options)
    obs, _ = env.reset(seed=2)
    _, _, _, _, info = env.step(env.keyframes_to_action(script("close-box")))
    sim = make_env("close-box", **options)
    pose = sim.reset(np.random.default_rng(2))  # reset(seed=2) seeds np_random with 2
    assert_allclose(pose, info["object_pose"])
    ex = sim.execute(to_robot_frame(script("close-box"), pose))
    Q, hidden = kgym.goal_observations(info)
    assert hidden.any()
    assert_array_equal(hidden, ex.hidden)
    assert_array_equal(Q, ex.observations)  # NaN where NaN
    assert np.isnan(Q).sum() == hidden.sum()
    sim.close()
    env.close()


def test_reward_is_the_goal_models_verdict(clb_goal, tmp_path):
    action = kgym.KeyframeEnv.keyframes_to_action
    env = gymnasium.make("keyframe_lfd/CloseBox-v0", goal_model=clb_goal)
    env.reset(seed=4)
    _, reward, _, _, info = env.step(action(env.unwrapped, script("close-box")))
    assert info["success"] and info["goal_accepted"] is True and reward == 1.0
    assert info["log_likelihood"] > clb_goal.threshold
    assert clb_goal.monitor(*kgym.goal_observations(info))
    env.close()
    # a goal model that rejects everything: the reward follows it, not the oracle
    path = tmp_path / "goal.json"
    clb_goal.with_threshold(1e12).save(path)
    env = gymnasium.make("keyframe_lfd/CloseBox-v0", goal_model=str(path))
    env.reset(seed=4)
    _, reward, _, _, info = env.step(action(env.unwrapped, script("close-box")))
    assert info["success"] and info["goal_accepted"] is False and reward == 0.0
    env.close()


def test_a_goal_model_of_another_skill_rejects_without_raising(clb_goal):
    env = kgym.KeyframeEnv("pour", goal_model=clb_goal)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.tile([0.0, 0, 0.9, 1, 0, 0, 0], 6))  # unreachable
    assert reward == 0.0 and info["goal_accepted"] is False
    assert info["log_likelihood"] == -np.inf
    env.close()


def test_n_keyframes_from_the_constructor_and_from_reset_options():
    env = kgym.KeyframeEnv("close-box", max_keyframes=5, n_keyframes=3)
    assert env.action_space.shape == (35,)
    action = env.keyframes_to_action(script("close-box"))  # 4 rows padded to 5
    assert_array_equal(action.reshape(5, 7)[4], action.reshape(5, 7)[3])
    _, info = env.reset(seed=0)
    assert info["n_keyframes"] == 3
    _, _, _, _, info = env.step(action)
    assert info["observations"].shape == (5, N_FEATURES) and info["keyframes"].shape == (5, 7)
    assert_array_equal(info["observation_valid"], [True] * 3 + [False] * 2)
    assert_allclose(info["keyframes"][:3], script("close-box")[:3], atol=1e-12)
    assert len(env.last_execution.observations) == 3
    _, info = env.reset(seed=0, options={"n_keyframes": 4})
    assert info["n_keyframes"] == 4
    _, reward, _, _, info = env.step(action)
    assert reward == 1.0 and info["observation_valid"][:4].all()
    assert len(env.last_execution.observations) == 4
    _, info = env.reset(seed=0)  # the option holds for one episode
    assert info["n_keyframes"] == 3
    with pytest.raises(ValueError, match=r"n_keyframes: expected an integer in \[1, "):
        env.reset(options={"n_keyframes": 6})
    with pytest.raises(ValueError, match="expected only 'n_keyframes'"):
        env.reset(options={"keyframes": 2})
    env.close()


# ------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("shape", [(41,), (43,), (6, 6), (7, 6), (1, 42)])
def test_an_action_of_the_wrong_size_names_the_expected_shape(shape):
    env = gymnasium.make("keyframe_lfd/CloseBox-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape("expected shape (42,)")) as exc:
        env.step(np.zeros(shape))
    assert f"got shape {shape}" in str(exc.value)
    env.close()


def test_a_zero_quaternion_is_a_failed_execution():
    # an action of the space (0 is within the bounds) that no robot can execute
    env = kgym.KeyframeEnv("close-box")
    env.reset(seed=0)
    X = script("close-box").copy()
    X[1, 3:] = 0.0
    action = np.concatenate([X.ravel(), np.zeros(14)])
    assert env.action_space.contains(action)
    obs, reward, terminated, _, info = env.step(action)
    assert (reward, terminated, info["success"]) == (0.0, True, False)
    assert info["reason"].startswith("invalid keyframes")
    assert not info["observation_valid"].any()
    assert np.isfinite(info["keyframes"]).all()
    env.close()


@pytest.mark.parametrize(
    "where, value, named",
    [
        ((1, 3), np.nan, "nan at keyframe 1 qw (flat index 10"),
        ((0, 0), np.inf, "inf at keyframe 0 x (flat index 0"),
        ((5, 2), -np.inf, "-inf at keyframe 5 z (flat index 37"),  # a row not executed: too
    ],
)
def test_a_non_finite_action_is_refused_and_the_trial_goes_on(where, value, named):
    env = gymnasium.make("keyframe_lfd/CloseBox-v0")
    obs, _ = env.reset(seed=0)
    X = script("close-box")
    good = np.concatenate([X.ravel(), np.tile(X[-1], 2)])
    bad = good.reshape(6, 7).copy()
    bad[where] = value
    assert not env.action_space.contains(bad.ravel())
    for action in (bad.ravel(), bad):  # flat, and (max_keyframes, 7)
        with pytest.raises(ValueError, match="action: expected finite values") as exc:
            env.step(action)
        assert named in str(exc.value) and "nothing was executed" in str(exc.value)
    # nothing ran: the same trial takes the good action and closes the box
    assert env.unwrapped.last_execution is None
    obs_after, reward, terminated, _, info = env.step(good)
    assert (reward, terminated) == (1.0, True)
    assert_array_equal(info["object_pose"], obs)
    env.close()


def test_quaternions_are_normalised():
    env = kgym.KeyframeEnv("close-box")
    X = script("close-box").copy()
    X[:, 3:] *= 3.0
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.concatenate([X.ravel(), np.zeros(14)]))
    assert reward == 1.0
    assert_allclose(np.linalg.norm(info["keyframes"][:4, 3:], axis=1), 1.0)
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"obs_mode": "rgb"}, "obs_mode: expected one of"),
        ({"render_mode": "human"}, "render_mode: expected one of"),
        ({"max_keyframes": 0}, "max_keyframes: expected a positive integer"),
        ({"n_keyframes": 7}, "n_keyframes: expected an integer"),
        ({"robot": "soft"}, "robot: expected one of"),
        ({"arm": "stiff"}, r"conditions: unknown \['arm'\]"),
        ({"self_filter": "yes"}, "self_filter: expected true or false"),
        ({"skill": "juggle"}, "juggle"),
    ],
)
def test_bad_options_are_explained(kwargs, message):
    with pytest.raises(ValueError, match=message):
        kgym.KeyframeEnv(**kwargs)


# ------------------------------------------------------------------------------------ rendering
def test_render_is_the_side_view_beside_the_overhead_view():
    env = gymnasium.make("keyframe_lfd/Pour-v0", render_mode="rgb_array", obs_mode="rgbd")
    obs, _ = env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (360, 480 + 480, 3) and frame.dtype == np.uint8
    assert obs["rgb"].shape == (240, 320, 3) and obs["depth"].shape == (240, 320)
    assert obs["depth"].max() > 0.5  # the table, metres away
    # the overhead half is the observation's image, scaled 1.5x (nearest neighbour)
    assert_array_equal(frame[::3, 480::3], obs["rgb"][::2, ::2])
    env.close()
    env = kgym.KeyframeEnv("pour")
    env.reset(seed=1)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()
    env.close()  # a second close is allowed


# -------------------------------------------------------------------------------------- example
@pytest.mark.slow
@pytest.mark.parametrize("method", ["cma", "random"])
def test_the_example_runs_a_search_through_gymnasium(method, capsys):
    path = Path(__file__).resolve().parents[1] / "examples" / "gym_cmaes.py"
    spec = importlib.util.spec_from_file_location("gym_cmaes", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    argv = ["--method", method, "--generations", "1", "--popsize", "3", "--n-eval", "1"]
    assert example.main([*argv, "--n-demos", "4"]) == 0
    out = capsys.readouterr().out
    assert "initial keyframes: goal model accepts" in out
    assert "generation  1: goal model accepts" in out and "final keyframes" in out
