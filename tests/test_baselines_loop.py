"""Tests of keyframe_lfd.baselines.loop and the package: the reward, the configuration, runs in
an environment (run_baseline) on the push task of tests/test_improve.py, the saved state,
resuming and the summary."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.baselines import (
    METHODS,
    REWARDS,
    BaselineConfig,
    BaselineState,
    SearchStart,
    goal_reward,
    params_to_keyframes,
    resume_state,
    rollout_rewards,
    run_baseline,
    search_start,
)
from keyframe_lfd.improve import read_log
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.models import ActionModel
from keyframe_lfd.runfolder import RunWriter
from test_baselines_parametrisation import POSE_GRIPPER
from test_improve import (
    GRIPPER,
    CrashingEnv,
    GripperPushEnv,
    PushEnv,
    demo,
    gripper_demo,
    push_goal_model,
)

# ---------------------------------------------------------------------------------------------
# reward
# ---------------------------------------------------------------------------------------------


def test_goal_reward_binary_is_monitor_and_clipped_is_min():
    ll = np.array([-50.0, -10.0, -9.99, 3.0, -np.inf])
    assert_array_equal(goal_reward(ll, -10.0), [0.0, 0.0, 1.0, 1.0, 0.0])  # monitor: ll > tau
    assert_array_equal(goal_reward(ll[:4], -10.0, "clipped"), [-50.0, -10.0, -10.0, -10.0])
    assert_array_equal(goal_reward(ll, -10.0, "clipped", floor=-40.0), [-40, -10, -10, -10, -40])
    with pytest.raises(ValueError, match="-inf"):
        goal_reward(ll, -10.0, "clipped")
    with pytest.raises(ValueError, match="NaN at index 1"):
        goal_reward([0.0, np.nan], -10.0)
    with pytest.raises(ValueError, match="kind"):
        goal_reward(ll, -10.0, "likelihood")


# ---------------------------------------------------------------------------------------------
# the budget of a run
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_updates": 0}, "n_updates.*at least one update.*got 0"),
        ({"n_updates": -3}, "n_updates"),
        ({"n_updates": 2.5}, "n_updates"),
        ({"n_updates": 10, "n_rollouts": 0}, "n_rollouts"),
    ],
)
def test_budget_below_one_update_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaselineConfig(**kwargs)


def test_the_budget_counts_executions():
    assert BaselineConfig(n_updates=20, n_rollouts=5).n_executions == 100


# ---------------------------------------------------------------------------------------------
# runs in an environment (run_baseline), on the push task of tests/test_improve.py
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def push_goal():
    return push_goal_model()


@pytest.fixture(scope="module")
def push_action():
    """Algorithm 1's bad push model: its optimalPath pushes to 2.3 cm, success needs 3 cm."""
    rng = np.random.default_rng(1)
    return ActionModel.learn(
        [demo(rng, push_x=0.02) for _ in range(10)], random_state=0, n_restarts=2
    )


def first_at_80(episodes):
    rates = [e["oracle_success_rate"] for e in episodes]
    return next((e for e, r in enumerate(rates) if e >= 1 and r >= 0.8), None)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("reward", REWARDS)
def test_each_optimiser_fixes_the_bad_push_model_within_its_budget(
    method, reward, push_goal, push_action
):
    """The start fails; within fig8's budget (10 updates of 5) the mean succeeds on at least 8 of
    12 seeds, judged by the oracle at new object poses, rewarded by the goal model only.

    Measured over 24 seeds: CMA-ES 24 (both rewards), PoWER 24 / 23, PI^BB 20 / 19 (binary /
    clipped) reach 80%, all at a median of 1 update. PI^BB keeps no memory: after a batch of
    failures its mean and spread follow them (see PIBB)."""
    cfg = BaselineConfig(method, reward, n_updates=10, n_eval=4)
    firsts = []
    for seed in range(12):
        result = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=seed)
        assert result.episodes[0]["oracle_success_rate"] == 0.0  # the start fails
        assert len(result.iterations) == 50 and len(result.means) == 11
        firsts.append(first_at_80(result.episodes))
    assert sum(f is not None for f in firsts) >= 8, firsts
    assert np.median([99 if f is None else f for f in firsts]) <= 2, firsts


def test_a_baseline_run_is_its_seed(push_goal, push_action):
    cfg = BaselineConfig("cma-es", n_updates=3, n_eval=2)
    a = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=4)
    b = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=np.random.default_rng(4))
    assert a.iterations == b.iterations and a.episodes == b.episodes
    c = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=5)
    assert c.iterations != a.iterations
    # the object poses come from the run's generator, the candidates from the optimiser's
    poses = [it["object_pose"] for it in a.iterations]
    assert len({tuple(p) for p in poses}) == len(poses)


class ContraryGoal:
    """A goal model that disagrees with the oracle on every push: it accepts exactly the
    executions whose last observation looks like a failure (PushEnv's -1)."""

    threshold = 0.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        ll = -float(Q[-1].mean())  # > 0 where the push fell short
        return (ll > self.threshold, ll) if return_log_likelihood else ll > self.threshold


@pytest.mark.parametrize("reward", REWARDS)
def test_the_searches_are_rewarded_by_the_goal_model_not_the_oracle(reward, push_action):
    cfg = BaselineConfig("power", reward, n_updates=3, n_eval=1)
    result = run_baseline(ContraryGoal(), push_action, PushEnv(), cfg, rng=0)
    for u, episode in enumerate(result.episodes[1:], start=1):
        batch = [it for it in result.iterations if it["episode"] == u]
        g = np.array([it["g"] for it in batch])
        oracle = np.array([it["oracle"] for it in batch])
        assert_array_equal(g, ~oracle)  # the goal model says the opposite of the oracle
        told = np.array(episode["rewards"])
        if reward == "binary":
            assert_array_equal(told, g)
        else:
            lls = [it["log_likelihood"] for it in batch]
            assert_allclose(told, rollout_rewards(lls, ContraryGoal.threshold, "clipped"))


def test_a_crashed_execution_is_a_failed_rollout(push_goal, push_action):
    for reward in REWARDS:
        cfg = BaselineConfig("pi-bb", reward, n_updates=2, n_eval=1)
        result = run_baseline(push_goal, push_action, CrashingEnv(), cfg, rng=0)
        crashed = [it for it in result.iterations if it["reason"].startswith("error")]
        assert crashed and all(it["g"] == 0 and it["oracle"] is False for it in crashed)
        assert "simulated physics blow-up" in crashed[0]["reason"]
        assert len(result.episodes) == 3  # the run went on to its end
        for e in result.episodes[1:]:
            assert np.all(np.isfinite(e["rewards"]))


def test_rollout_rewards_rank_unscorable_executions_last():
    assert_array_equal(rollout_rewards([-50.0, -np.inf, 3.0], -10.0), [0.0, 0.0, 1.0])
    assert_array_equal(
        rollout_rewards([-50.0, -np.inf, 3.0], -10.0, "clipped"), [-50.0, -51.0, -10.0]
    )
    assert_array_equal(rollout_rewards([-np.inf, -np.inf], -10.0, "clipped"), [-11.0, -11.0])
    with pytest.raises(ValueError, match="NaN at index 1"):
        rollout_rewards([-5.0, np.nan], -10.0, "clipped")


class NaNGoal:
    """A goal model whose log-likelihood is NaN: the reward would be NaN."""

    threshold = -10.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        return False, float("nan")


@pytest.mark.parametrize("reward", REWARDS)
def test_a_nan_reward_is_refused_and_named(reward, push_action):
    cfg = BaselineConfig("cma-es", reward, n_updates=2, n_eval=0)
    with pytest.raises(ValueError, match="NaN at index 0"):
        run_baseline(NaNGoal(), push_action, PushEnv(), cfg, rng=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "reinforce"}, "unknown method 'reinforce'"),
        ({"n_updates": 0}, "n_updates.*at least one update.*got 0"),
        ({"reward": "likelihood"}, "reward: expected one of"),
        ({"n_rollouts": 0}, "n_rollouts"),
        ({"n_eval": -1}, "n_eval"),
    ],
)
def test_bad_baseline_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaselineConfig(**kwargs)


def test_power_with_the_clipped_reward_weights_by_exp():
    assert BaselineConfig("power", "clipped").optimizer_options() == {"reward_transform": "exp"}
    assert BaselineConfig("power").optimizer_options() == {}
    assert BaselineConfig("cma-es", options={"sigma0": 2.0}).optimizer_options() == {"sigma0": 2.0}


class Interrupt(Exception):
    pass


@pytest.mark.parametrize("method", METHODS)
def test_an_interrupted_baseline_run_resumes_exactly(method, push_goal, push_action, tmp_path):
    cfg = BaselineConfig(method, n_updates=4, n_eval=2)
    ref = tmp_path / "reference"
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=3, out_dir=ref, metadata={"seed": 3})

    def stop(kind, rec):  # mid-update: 2 of update 3's rollouts have run
        if kind == "iteration" and rec["episode"] == 3 and rec["iteration"] == 2:
            raise Interrupt

    cut = tmp_path / "cut"
    with pytest.raises(Interrupt):
        run_baseline(
            push_goal, push_action, PushEnv(), cfg, 3, cut, progress=stop, metadata={"seed": 3}
        )
    assert not json.loads((cut / "summary.json").read_text())["done"]
    result = run_baseline(push_goal, None, PushEnv(), out_dir=cut, resume=True)
    assert read_log(cut / "log.jsonl") == read_log(ref / "log.jsonl")
    assert json.loads((cut / "summary.json").read_text()) == json.loads(
        (ref / "summary.json").read_text()
    )
    assert len(result.iterations) == 20 and len(result.episodes) == 5
    with pytest.raises(ValueError, match="no run to resume"):
        run_baseline(push_goal, None, PushEnv(), out_dir=tmp_path / "none", resume=True)
    with pytest.raises(ValueError, match="started with"):
        run_baseline(push_goal, None, PushEnv(), BaselineConfig("pi-bb"), out_dir=cut, resume=True)


def test_baseline_run_folder(push_goal, push_action, tmp_path):
    cfg = BaselineConfig("cma-es", n_updates=2, n_rollouts=3, n_eval=2)
    run_baseline(
        push_goal, push_action, PushEnv(), cfg, rng=0, out_dir=tmp_path, metadata={"skill": "push"}
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["done"] and summary["skill"] == "push" and summary["method"] == "cma-es"
    assert summary["search"]["sigma0"] == 1.0 and summary["search"]["n_keyframes"] == 2
    assert [e["episode"] for e in summary["episodes"]] == [1, 2]
    log = read_log(tmp_path / "log.jsonl")
    assert [r["type"] for r in log] == ["episode"] + (["iteration"] * 3 + ["episode"]) * 2
    assert all(len(r["evaluation"]) == 2 for r in log if r["type"] == "episode")
    # a rollout's keyframes are its parameters, as keyframes
    it = log[1]
    ref = ActionModel.load(tmp_path / "models" / "action_initial.json").mean_keyframes()[:, 3:]
    assert_allclose(params_to_keyframes(np.array(it["params"]), ref), it["sample"], atol=1e-12)
    assert json.loads((tmp_path / "config.json").read_text())["baseline"] == cfg.to_dict()
    from keyframe_lfd.report import write_report

    assert "cma-es" in write_report(tmp_path).read_text()  # the run report reads it


def test_accepted_samples_count_the_accepted_rollouts_only(push_goal, push_action, tmp_path):
    """An update's ``accepted_samples`` is the running count of rollouts the goal model
    accepted, and ``sample_acceptance_rate`` the share in its batch; the evaluations of the
    mean (which the goal model also accepts) are not samples. Counted here from the log."""
    cfg = BaselineConfig("cma-es", n_updates=4, n_rollouts=5, n_eval=4)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=2, out_dir=tmp_path)
    log = read_log(tmp_path / "log.jsonl")
    episodes = [r for r in log if r["type"] == "episode"]
    accepted, counts, rates = 0, [], []
    for e in range(1, cfg.n_updates + 1):
        batch = [bool(r["g"]) for r in log if r["type"] == "iteration" and r["episode"] == e]
        assert len(batch) == cfg.n_rollouts
        accepted += sum(batch)
        counts.append(accepted)
        rates.append(sum(batch) / len(batch))
    assert [r["accepted_samples"] for r in episodes] == [0, *counts]
    assert_allclose([r["sample_acceptance_rate"] for r in episodes[1:]], rates)
    assert episodes[0]["sample_acceptance_rate"] is None
    # the test can tell: some evaluations were accepted too
    assert sum(bool(a["g"]) for r in episodes for a in r["evaluation"]) > 0


# ---------------------------------------------------------------------------------------------
# the reward and the configuration: exact messages, defaults, bounds
# ---------------------------------------------------------------------------------------------


def _message(call, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as exc:
        call(*args, **kwargs)
    return str(exc.value)


def test_goal_reward_names_what_it_expected():
    assert _message(goal_reward, [[1.0, 2.0], [3.0, 4.0]], 0.0) == (
        "log_likelihoods: expected shape (n,), got (2, 2)"
    )
    assert _message(goal_reward, "abc", 0.0) == "log_likelihoods: expected a numeric array, got str"
    # the first NaN is named
    assert _message(goal_reward, [0.0, 1.0, np.nan, np.nan], 0.0) == (
        "log_likelihoods: expected no NaN, got NaN at index 2"
    )
    assert _message(goal_reward, [0.0], np.inf) == "threshold: expected a finite tau_s, got inf"
    assert _message(goal_reward, [0.0], np.nan, "clipped") == (
        "threshold: expected a finite tau_s, got nan"
    )
    for floor in (-10.0, -5.0, np.nan):
        assert _message(goal_reward, [0.0], -10.0, "clipped", floor=floor) == (
            f"floor: expected a value below threshold -10.0, got {floor!r}"
        )
    assert _message(goal_reward, [-50.0, -np.inf], -10.0, "clipped") == (
        "clipped log-likelihood rewards (pass a finite floor): expected finite values, got 1 "
        "non-finite (-inf), first at index 1"
    )
    assert _message(goal_reward, [0.0], 0.0, "likelihood") == (
        "kind: expected 'binary' or 'clipped', got 'likelihood'"
    )


def test_goal_reward_of_one_log_likelihood_and_a_floor_just_below_the_threshold():
    assert_array_equal(goal_reward(3.0, 0.0), [1.0])  # a scalar is a batch of one
    assert_array_equal(goal_reward([-1.0, 1.0], 0.0, "binary"), [0.0, 1.0])
    out = goal_reward([-50.0, -10.5, 3.0], -10.0, "clipped", floor=-10.25)
    assert_array_equal(out, [-10.25, -10.25, -10.0])
    assert out.dtype == np.float64


def test_rollout_rewards_are_binary_by_default_and_name_bad_input():
    assert_array_equal(rollout_rewards([-1.0, 1.0, -np.inf], 0.0), [0.0, 1.0, 0.0])
    assert _message(rollout_rewards, "abc", 0.0) == (
        "log_likelihoods: expected a numeric array, got str"
    )
    assert _message(rollout_rewards, [0.0], 0.0, "likelihood") == (
        "kind: expected 'binary' or 'clipped', got 'likelihood'"
    )
    # the floor is one nat below the worst finite reward, or below the threshold if that is lower
    assert_array_equal(
        rollout_rewards([-np.inf, -5.0, 2.0], -10.0, "clipped"), [-11.0, -10.0, -10.0]
    )
    assert_array_equal(rollout_rewards(-np.inf, -3.5, "clipped"), [-4.5])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"method": 3},
            "method: expected one of ('cma-es', 'pi-bb', 'power'), got unknown method 3",
        ),
        (
            {"method": "reinforce"},
            "method: expected one of ('cma-es', 'pi-bb', 'power'), got unknown method 'reinforce'",
        ),
        (
            {"reward": "likelihood"},
            "reward: expected one of ('binary', 'clipped'), got 'likelihood'",
        ),
        (
            {"n_updates": 0},
            "n_updates: expected an integer >= 1 (a budget of at least one update), got 0",
        ),
        ({"n_rollouts": 0}, "n_rollouts: expected an integer >= 1 (executions per update), got 0"),
        ({"n_eval": -1}, "n_eval: expected an integer >= 0, got -1"),
        ({"n_eval": 1.0}, "n_eval: expected an integer >= 0, got 1.0"),
        ({"options": ["sigma0"]}, "options: expected a dict with str keys, got ['sigma0']"),
        ({"options": {1: 2}}, "options: expected a dict with str keys, got {1: 2}"),
    ],
)
def test_a_bad_baseline_config_is_refused_with_its_exact_message(kwargs, message):
    assert _message(BaselineConfig, **kwargs) == message


def test_the_smallest_budget_and_no_evaluation_are_accepted():
    cfg = BaselineConfig("Pi-BB", n_updates=1, n_rollouts=1, n_eval=0, options={"a": 1})
    assert cfg.n_executions == 1
    assert cfg.to_dict() == {
        "method": "pi-bb",
        "reward": "binary",
        "n_updates": 1,
        "n_rollouts": 1,
        "n_eval": 0,
        "options": {"a": 1},
        "evaluation": "mean",
    }
    assert BaselineConfig("CMA-ES").to_dict()["method"] == "cma-es"


def test_only_power_with_the_clipped_reward_gets_the_exp_transform():
    assert BaselineConfig("cma-es", "clipped").optimizer_options() == {}
    assert BaselineConfig("pi-bb", "clipped", options={"h": 5.0}).optimizer_options() == {"h": 5.0}
    assert BaselineConfig("PoWER", "clipped").optimizer_options() == {"reward_transform": "exp"}
    # an explicit transform is the caller's
    own = BaselineConfig("power", "clipped", options={"reward_transform": "none"})
    assert own.optimizer_options() == {"reward_transform": "none"}
    opts = own.optimizer_options()
    opts["n_best"] = 3  # a copy: the config is unchanged
    assert own.options == {"reward_transform": "none"}


# ---------------------------------------------------------------------------------------------
# the saved state and the summary of a run
# ---------------------------------------------------------------------------------------------
GRIPPER_START = SearchStart(
    reference_quats=np.zeros((2, 0)),
    mean=np.arange(10.0) / 10,
    covariance=np.diag(np.linspace(1e-4, 1e-3, 10)),
    path=(0, 2),
    layout=GRIPPER,
)


def _state(start=GRIPPER_START, config=None, **kwargs):
    return BaselineState(
        config=config or BaselineConfig("pi-bb", "clipped", 3, 4, 2, {"h": 5.0}),
        rng=np.random.default_rng(5),
        optimizer_seed=12345,
        start=start,
        **kwargs,
    )


def test_a_baseline_state_round_trips_through_json():
    """Every field, through JSON text; the optimiser's generator is the one of its seed."""
    state = _state(
        update=2,
        episodes=[{"episode": 0, "rewards": None}, {"episode": 1, "rewards": [1.0, 0.0]}],
        means=[[0.5] * 10, [0.25] * 10],
        n_log_lines=7,
        metadata={"seed": 3},
        done=True,
    )
    back = BaselineState.from_json(json.loads(json.dumps(state.to_json())))
    assert back.config == state.config
    assert back.rng.bit_generator.state == state.rng.bit_generator.state
    assert back.optimizer_seed == 12345
    assert_array_equal(back.opt_rng.random(3), np.random.default_rng(12345).random(3))
    assert back.start.layout == GRIPPER and back.start.path == (0, 2)
    for name in ("reference_quats", "mean", "covariance"):
        got, want = getattr(back.start, name), getattr(state.start, name)
        assert got.dtype == np.float64 and got.shape == want.shape, name
        assert_array_equal(got, want)
    assert (back.update, back.episodes, back.means) == (2, state.episodes, state.means)
    assert (back.n_log_lines, back.metadata, back.done) == (7, {"seed": 3}, True)
    assert BaselineState.from_json(_state().to_json()).done is False


def test_a_state_written_with_integers_loads_as_floats():
    """A hand-edited state.json may hold whole numbers; the start's arrays are floats."""
    d = _state().to_json()
    d["start"]["mean"] = list(range(10))
    d["start"]["covariance"] = np.eye(10, dtype=int).tolist()
    d["start"]["reference_quats"] = [[1, 0, 0, 0]] * 2
    d["start"]["layout"] = None  # a state written before layouts: the pose
    start = BaselineState.from_json(d).start
    assert start.layout == POSE
    for name in ("reference_quats", "mean", "covariance"):
        assert getattr(start, name).dtype == np.float64, name
    assert_array_equal(start.mean, np.arange(10.0))


@pytest.mark.parametrize(
    ("layout", "block", "rotation"),
    [(GRIPPER, 5, None), (POSE_GRIPPER, 7, slice(3, 6)), (KeyframeLayout(), 6, slice(3, 6))],
)
def test_the_summary_describes_the_search_start(layout, block, rotation, tmp_path):
    """What resume_state writes to summary.json: the method, the reward and the start's
    dimension, keyframes and exploration spreads (mm, degrees), against numpy on the
    covariance's diagonal; sigma0 for CMA-ES only."""
    m = 3
    stds = np.linspace(0.001, 0.03, block * m)
    start = SearchStart(
        reference_quats=np.tile([1.0, 0.0, 0.0, 0.0], (m, 1))
        if layout.orientation
        else np.zeros((m, 0)),
        mean=np.zeros(block * m),
        covariance=np.diag(stds**2),
        path=(0, 1, 2),
        layout=layout,
    )
    for cfg, sigma0 in (
        (BaselineConfig("CMA-ES", "clipped", options={"sigma0": 0.5}), 0.5),
        (BaselineConfig("cma-es"), 1.0),
        (BaselineConfig("power"), None),
    ):
        store = RunWriter(tmp_path / cfg.method / str(sigma0))
        state = _state(start, cfg)
        store.start(state, "baseline", {})
        store.save_state(state)
        back = resume_state(tmp_path / cfg.method / str(sigma0), None)
        assert back.config.to_dict() == cfg.to_dict()
        summary = json.loads((tmp_path / cfg.method / str(sigma0) / "summary.json").read_text())
        assert summary["method"] == cfg.method.lower() and summary["reward"] == cfg.reward
        search = summary["search"]
        assert search["dim"] == block * m and search["n_keyframes"] == m
        per = stds.reshape(m, block)
        pos = 1000 * per[:, :3]
        assert search["position_std_mm"] == pytest.approx(
            {"min": pos.min(), "median": np.median(pos), "max": pos.max()}
        )
        if rotation is None:
            assert "rotation_std_deg" not in search
        else:
            rot = np.degrees(per[:, rotation])
            assert search["rotation_std_deg"] == pytest.approx(
                {"min": rot.min(), "median": np.median(rot), "max": rot.max()}
            )
        if sigma0 is None:
            assert "sigma0" not in search
        else:
            assert search["sigma0"] == sigma0


def test_resume_state_takes_a_folder_or_its_writer(tmp_path):
    state = _state()
    store = RunWriter(tmp_path)
    store.start(state, "baseline", {})
    store.save_state(state)
    assert resume_state(tmp_path, state.config).config == state.config
    assert resume_state(str(tmp_path), None).optimizer_seed == 12345
    assert resume_state(RunWriter(tmp_path), None).start.layout == GRIPPER
    with pytest.raises(ValueError, match="started with"):
        resume_state(tmp_path, BaselineConfig())


def test_a_new_run_needs_the_initial_action_model_and_its_default_seed_is_0(push_goal, push_action):
    assert _message(run_baseline, push_goal, None, PushEnv()) == (
        "action_model: expected the initial ActionModel, got None"
    )
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=1)
    default = run_baseline(push_goal, push_action, PushEnv(), cfg)
    seeded = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=0)
    assert default.iterations == seeded.iterations and default.episodes == seeded.episodes


def test_the_optimisers_seed_is_the_first_draw_of_the_runs_generator(
    push_goal, push_action, tmp_path
):
    """One draw below 2**63 - 1 seeds the optimiser's own generator (numpy's, independently)."""
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=0)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=2, out_dir=tmp_path)
    saved = json.loads((tmp_path / "state.json").read_text())
    assert saved["optimizer_seed"] == int(np.random.default_rng(2).integers(2**63 - 1))
    assert saved["optimizer_seed"] == 2412946043537042528


def its_of(log):
    """The rollouts of a run's log."""
    return [r for r in log if r["type"] == "iteration"]


class NoOracleEnv(PushEnv):
    """PushEnv that does not know the truth (as a real robot without a checker)."""

    def execute(self, keyframes_robot):
        return dataclasses.replace(super().execute(keyframes_robot), success=None)


@pytest.mark.parametrize("method", ["PI-BB", "CMA-ES"])
def test_a_runs_progress_and_records_follow_each_rollout_and_update(
    method, push_goal, push_action, tmp_path
):
    """The calls to ``progress`` are the log's records, in order; an update's record holds its
    rewards and their mean, the fixed fields of an episode record, and CMA-ES's step size."""
    cfg = BaselineConfig(method, "clipped", n_updates=2, n_rollouts=2, n_eval=1)
    calls = []
    result = run_baseline(
        push_goal,
        push_action,
        PushEnv(),
        cfg,
        rng=1,
        out_dir=tmp_path,
        progress=lambda kind, rec: calls.append((kind, rec)),
    )
    log = read_log(tmp_path / "log.jsonl")
    assert [k for k, _ in calls] == [r["type"] for r in log]
    # every execution ran in the environment (none is an error), the start's evaluation too
    evaluated = [a for r in log if r["type"] == "episode" for a in r["evaluation"]]
    assert len(evaluated) == 3 and log[0]["evaluation"]
    assert all(a["reason"] in ("reached", "short") for a in evaluated + its_of(log))
    assert [k for k, _ in calls] == ["episode"] + (["iteration"] * 2 + ["episode"]) * 2
    for (_kind, rec), line in zip(calls, log, strict=True):
        assert {k: v for k, v in line.items() if k not in ("type", "evaluation")} == {
            k: v for k, v in rec.items() if k != "type"
        }
    its = [rec for kind, rec in calls if kind == "iteration"]
    assert [(r["episode"], r["iteration"]) for r in its] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert all(r["type"] == "iteration" and r["method"] == method.lower() for r in its)
    episodes = [rec for kind, rec in calls if kind == "episode"]
    assert episodes == result.episodes
    assert [e["episode"] for e in episodes] == [0, 1, 2]
    assert episodes[0]["rewards"] is None and episodes[0]["mean_reward"] is None
    for e in episodes:
        assert (e["coverage"], e["forgotten"], e["mean_lambda"]) == (None, False, None)
        assert e["n_states"] == len(result.start.path) == 2
        step = e["step_size"]
        assert (step is None) == (method == "PI-BB"), step
    for e in episodes[1:]:
        assert len(e["rewards"]) == 2 and e["mean_reward"] == pytest.approx(np.mean(e["rewards"]))
        batch = [r for r in its if r["episode"] == e["episode"]]
        assert_allclose(
            e["rewards"],
            rollout_rewards([r["log_likelihood"] for r in batch], push_goal.threshold, "clipped"),
        )
    assert_allclose(result.means[0], result.start.mean)
    assert result.means.dtype == np.float64 and result.means.shape == (3, result.start.mean.size)
    assert (tmp_path / "models" / "goal.json").exists()
    assert (tmp_path / "models" / "action_initial.json").exists()


def test_without_evaluations_or_an_oracle_the_rates_are_unknown(push_goal, push_action):
    result = run_baseline(
        push_goal, push_action, PushEnv(), BaselineConfig("pi-bb", n_updates=1, n_eval=0)
    )
    for e in result.episodes:
        assert (e["oracle_success_rate"], e["goal_acceptance_rate"]) == (None, None)
    result = run_baseline(
        push_goal, push_action, NoOracleEnv(), BaselineConfig("pi-bb", n_updates=1, n_eval=3)
    )
    for e in result.episodes:
        assert e["oracle_success_rate"] is None
        assert e["goal_acceptance_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)


def test_a_crashed_rollout_gets_the_lowest_clipped_reward(push_goal, push_action):
    """An execution the goal model cannot score ranks last: one nat below the batch's worst."""
    cfg = BaselineConfig("pi-bb", "clipped", n_updates=2, n_rollouts=5, n_eval=0)
    result = run_baseline(push_goal, push_action, CrashingEnv(), cfg, rng=0)
    seen = 0
    for e in result.episodes[1:]:
        batch = [it for it in result.iterations if it["episode"] == e["episode"]]
        crashed = [it["reason"].startswith("error") for it in batch]
        scored = [r for r, c in zip(e["rewards"], crashed, strict=True) if not c]
        for r, c in zip(e["rewards"], crashed, strict=True):
            if c:
                seen += 1
                assert r == min(min(scored), push_goal.threshold) - 1.0
    assert seen > 0


@pytest.mark.parametrize(("episode", "iteration"), [(1, 1), (2, 2)])
def test_a_run_interrupted_in_its_first_updates_resumes_exactly(
    episode, iteration, push_goal, push_action, tmp_path
):
    """Cut after the start's evaluation, within update 1 (the start is not evaluated again) or
    update 2."""
    cfg = BaselineConfig("cma-es", n_updates=2, n_rollouts=2, n_eval=1)
    ref = tmp_path / "reference"
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=3, out_dir=ref)

    def stop(kind, rec):
        if kind == "iteration" and (rec["episode"], rec["iteration"]) == (episode, iteration):
            raise Interrupt

    cut = tmp_path / "cut"
    with pytest.raises(Interrupt):
        run_baseline(push_goal, push_action, PushEnv(), cfg, 3, cut, progress=stop)
    result = run_baseline(push_goal, None, PushEnv(), cfg, out_dir=cut, resume=True)
    assert read_log(cut / "log.jsonl") == read_log(ref / "log.jsonl")
    assert [e["episode"] for e in result.episodes] == [0, 1, 2]


class UnscoredGoal:
    """A goal model that gives no log-likelihood (None) for a push that fell short."""

    threshold = 0.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        ok = float(Q[-1].mean()) > 0
        return (ok, 1.0 if ok else None) if return_log_likelihood else ok


@pytest.mark.parametrize("reward", REWARDS)
def test_a_rollout_without_a_log_likelihood_is_rewarded_as_impossible(reward, push_action):
    """None is -inf: the worst reward of its batch (0, or one nat below the worst finite)."""
    cfg = BaselineConfig("pi-bb", reward, n_updates=3, n_rollouts=4, n_eval=0)
    result = run_baseline(UnscoredGoal(), push_action, PushEnv(), cfg, rng=0)
    unscored = 0
    for e in result.episodes[1:]:
        batch = [it for it in result.iterations if it["episode"] == e["episode"]]
        for it, r in zip(batch, e["rewards"], strict=True):
            if it["log_likelihood"] is None:
                unscored += 1
                assert r == (0.0 if reward == "binary" else -1.0)
            else:
                assert r == (1.0 if reward == "binary" else 0.0)
    assert unscored > 0


def test_a_resumed_runs_means_are_floats_even_if_saved_as_whole_numbers(
    push_goal, push_action, tmp_path
):
    """A state.json whose means were written as integers (by hand, by another tool) still gives
    BaselineResult.means as a float array."""
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=0)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=0, out_dir=tmp_path)
    path = tmp_path / "state.json"
    saved = json.loads(path.read_text())
    saved["means"] = [[round(v) for v in m] for m in saved["means"]]
    path.write_text(json.dumps(saved))
    result = run_baseline(push_goal, None, PushEnv(), out_dir=tmp_path, resume=True)
    assert result.means.dtype == np.float64
    assert_array_equal(result.means, np.array(saved["means"], dtype=float))


# ---------------------------------------------------------------------------------------------
# other keyframe layouts: a search over positions, a goal weight and a gripper command
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def gripper_action():
    rng = np.random.default_rng(1)
    return ActionModel.learn(
        [gripper_demo(rng, push_x=0.02) for _ in range(10)],
        random_state=0,
        n_restarts=2,
        layout=GRIPPER,
    )


@pytest.mark.parametrize("method", ["cma-es", "power"])
def test_the_searches_fix_a_bad_model_of_another_layout(method, push_goal, gripper_action):
    """Positions, a goal weight and a gripper command, searched as they are; the budget of
    fig8 (10 updates of 5), at least 8 of 12 seeds."""
    start = search_start(gripper_action)
    assert start.layout == GRIPPER and start.reference_quats.shape == (2, 0)
    assert_array_equal(start.mean, gripper_action.mean_keyframes().ravel())
    cfg = BaselineConfig(method, "binary", n_updates=10, n_eval=4)
    firsts = []
    for seed in range(12):
        result = run_baseline(push_goal, gripper_action, GripperPushEnv(), cfg, rng=seed)
        assert result.episodes[0]["oracle_success_rate"] == 0.0
        assert all(len(it["params"]) == 10 for it in result.iterations)
        firsts.append(first_at_80(result.episodes))
    assert sum(f is not None for f in firsts) >= 8, firsts


# ---------------------------------------------------------------------------------------------
# the package
# ---------------------------------------------------------------------------------------------


def test_the_package_exports_what_the_single_module_did():
    """``from keyframe_lfd.baselines import X`` keeps working for every public name the module
    had before it became a package, each the object of the module that defines it."""
    import sys

    import keyframe_lfd.baselines as package
    from keyframe_lfd.baselines import loop, optimisers

    assert sorted(package.__all__) == sorted(
        "CMAES METHODS PIBB REWARDS BaselineConfig BaselineResult BaselineState Optimizer PoWER "
        "SearchStart exploration_covariance goal_reward keyframes_to_params make_optimizer "
        "params_to_keyframes resume_state rollout_rewards run_baseline search_start".split()
    )
    assert package.METHODS is optimisers.METHODS and package.REWARDS is loop.REWARDS
    for name in set(package.__all__) - {"METHODS", "REWARDS"}:
        obj = getattr(package, name)
        assert obj.__module__.startswith("keyframe_lfd.baselines."), name
        assert getattr(sys.modules[obj.__module__], name) is obj, name


def test_a_search_named_in_capitals_resumes_from_its_own_folder(push_goal, push_action, tmp_path):
    cfg = BaselineConfig("CMA-ES", n_updates=1, n_rollouts=2, n_eval=1)
    assert cfg == BaselineConfig("cma-es", n_updates=1, n_rollouts=2, n_eval=1)
    assert cfg.method == "cma-es"
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=1, out_dir=tmp_path)
    state = resume_state(tmp_path, BaselineConfig("CMA-ES", n_updates=1, n_rollouts=2, n_eval=1))
    assert state.config == cfg


# ---------------------------------------------------------------------------------------------
# both evaluations: the search distribution's samples, then its mean
# ---------------------------------------------------------------------------------------------


def test_search_samples_have_the_distributions_moments():
    from keyframe_lfd.baselines.loop import search_samples

    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    cov = A @ A.T + 0.1 * np.eye(3)
    mean = np.array([1.0, -2.0, 0.5])
    X = search_samples(mean, cov, 200_000, np.random.default_rng(1))
    assert X.shape == (200_000, 3)
    assert_allclose(X.mean(axis=0), mean, atol=0.02)
    assert_allclose(np.cov(X.T), cov, rtol=0.02, atol=0.01)
    # a covariance singular up to rounding (an eigenvalue of -1e-18): no spread along it
    u = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    flat = np.eye(3) - np.outer(u, u) - 1e-18 * np.outer(u, u)
    Y = search_samples(np.zeros(3), flat, 1000, np.random.default_rng(2))
    assert np.all(np.isfinite(Y))
    assert_allclose(Y @ u, 0.0, atol=1e-6)  # sqrt of an eigenvalue at rounding, ~1e-8


def test_both_evaluations_of_a_search_leave_its_rollouts_as_they_were(
    push_goal, push_action, tmp_path
):
    def go(evaluation, name, **kw):
        cfg = BaselineConfig("cma-es", n_updates=2, n_rollouts=3, n_eval=3, evaluation=evaluation)
        out = tmp_path / name
        result = run_baseline(
            push_goal, push_action, PushEnv(), cfg, rng=4, out_dir=out, eval_rng=6, **kw
        )
        return result, read_log(out / "log.jsonl")

    result, log = go("both", "both")
    episodes = [r for r in log if r["type"] == "episode"]
    assert len(episodes) == 3
    for rec, mean in zip(episodes, result.means, strict=True):
        deployed = result.start.keyframes(mean)
        assert len(rec["evaluation"]) == len(rec["sample_evaluation"]) == 3
        for ev in rec["evaluation"]:  # the mean, at new object poses
            assert_allclose(ev["sample"], deployed)
        assert len({tuple(ev["object_pose"]) for ev in rec["evaluation"]}) == 3
        assert all(not np.allclose(ev["sample"], deployed) for ev in rec["sample_evaluation"])
        for key, evs in (("mean", rec["evaluation"]), ("sample", rec["sample_evaluation"])):
            assert rec[f"{key}_oracle_success_rate"] == pytest.approx(
                sum(bool(ev["oracle"]) for ev in evs) / 3
            )
            assert rec[f"{key}_goal_acceptance_rate"] == pytest.approx(
                sum(int(ev["g"]) for ev in evs) / 3
            )
        assert rec["oracle_success_rate"] == rec["mean_oracle_success_rate"]  # a search's own
    _, mean_only = go("mean", "mean")
    rollouts = lambda lg: [r["sample"] for r in lg if r["type"] == "iteration"]  # noqa: E731
    assert rollouts(mean_only) == rollouts(log)  # the evaluations drew from their own generator

    def stop(kind, rec):
        if kind == "iteration" and rec["episode"] == 2 and rec["iteration"] == 1:
            raise Interrupt

    with pytest.raises(Interrupt):
        go("both", "cut", progress=stop)
    run_baseline(push_goal, None, PushEnv(), out_dir=tmp_path / "cut", resume=True)
    assert read_log(tmp_path / "cut" / "log.jsonl") == log
    with pytest.raises(ValueError, match="evaluation: expected 'mean' or 'both', got 'sample'"):
        BaselineConfig(evaluation="sample")
