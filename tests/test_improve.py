"""Tests of keyframe_lfd.improve: Eq. 1 by hand, Algorithm 1 on a cheap fake environment."""

from __future__ import annotations

import builtins
import dataclasses
import json
import math
import multiprocessing as mp
import os
import platform
import signal
import time
import warnings
import zlib
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd import models, runfolder
from keyframe_lfd.environment import Attempt, Execution, attempt
from keyframe_lfd.geometry import to_object_frame
from keyframe_lfd.improve import (
    EpisodeRecord,
    FailureModel,
    ImproveConfig,
    RunState,
    forget_user_data,
    read_log,
    rejected_in_a_row,
    resume_state,
    sample_avoiding_failures,
    self_improve,
    step_size,
)
from keyframe_lfd.improve import _map as _map  # the MAP variant's line 18
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.models import TOL_PER_OBSERVATION, ActionModel, GoalModel

# ------------------------------------------------------------------------------------- Eq. 1


@pytest.mark.parametrize(
    "r, h, alpha",
    [(0.25, 1.75, 0.5), (0.1, 1.75, 1.0), (0.9, 1.0, 0.5), (0.6, 3.0, 1.0), (0.5, 1.75, 0.5)],
)
def test_step_size_by_hand(r, h, alpha):
    # f(r, h, alpha) = 1 + alpha (1 - exp(-log^2((1-r)/r) / h)), evaluated with math, not numpy
    expected = 1 + alpha * (1 - math.exp(-(math.log((1 - r) / r) ** 2) / h))
    assert step_size(r, h, alpha) == pytest.approx(expected, rel=1e-12)


def test_step_size_known_value():
    # r = 0.25: log(3)^2 = 1.206949; / 1.75 = 0.689685; exp(-.) = 0.501734; 1 + 0.5 * 0.498266
    assert step_size(0.25, 1.75, 0.5) == pytest.approx(1.249133, abs=1e-6)


def test_step_size_limits_symmetry_and_minimum():
    assert step_size(0.0, 1.75, 0.5) == 1.5
    assert step_size(1.0, 1.75, 1.0) == 2.0
    r = np.linspace(0, 1, 101)
    f = step_size(r, 1.75, 0.5)
    assert f.shape == (101,) and np.all(np.isfinite(f))
    assert_allclose(f, f[::-1], atol=1e-12)
    assert np.argmin(f) == 50 and f[50] == pytest.approx(1.0)
    assert np.all((f >= 1) & (f <= 1.5))
    # continuous at the ends: the limit of the formula is 1 + alpha
    assert step_size(1e-9, 1.75, 0.5) == pytest.approx(1.5, abs=1e-3)


def test_step_size_rejects_bad_input():
    with pytest.raises(ValueError, match=r"r: expected success ratios in \[0, 1\]"):
        step_size(1.5)
    with pytest.raises(ValueError, match="h: expected"):
        step_size(0.5, h=0.0)
    with pytest.raises(ValueError, match="alpha: expected"):
        step_size(0.5, alpha=-1)


def test_forget_user_data_counts_only_samples():
    pad = [0, 1] * 5
    assert not forget_user_data(pad + [1] * 9, k=10, n_initial=10)
    assert forget_user_data(pad + [1] * 10, k=10, n_initial=10)
    assert not forget_user_data(pad + [0, 1] * 9, k=10, n_initial=10)


# ----------------------------------------------------------------------------- fake environment
GOAL_DIM = 3
SUCCESS_X = 0.03  # the push keyframe must reach x > 3 cm in the object frame


class PushEnv:
    """A cheap environment with a known success region.

    The object sits at a random planar pose. A 2-keyframe skill succeeds iff its second keyframe,
    in the object frame, has x > SUCCESS_X. The goal observation at each keyframe is a 3-D
    feature: the first keyframe always looks alike; the last looks like a success (+1) or a
    failure (-1), with noise.
    """

    def __init__(self, seed=0):
        self.noise = np.random.default_rng(seed)
        self.calls = 0

    def reset(self, rng):
        x, y, yaw = rng.uniform([0.4, -0.1, -0.3], [0.6, 0.1, 0.3])
        self.pose = np.array([x, y, 0.0, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        return self.pose

    def execute(self, keyframes_robot):
        self.calls += 1
        kf = to_object_frame(keyframes_robot, self.pose)
        success = bool(kf[-1, 0] > SUCCESS_X)
        # deterministic given the keyframes (like a simulation): noise seeded from the input
        rng = np.random.default_rng(zlib.crc32(np.round(kf, 9).tobytes()))
        Q = 0.1 * rng.standard_normal((len(kf), GOAL_DIM))
        Q[-1] += 1.0 if success else -1.0
        return Execution(
            observations=Q,
            trajectory=keyframes_robot,
            success=success,
            reason="reached" if success else "short",
        )


def demo(rng, push_x):
    return np.array(
        [
            [-0.10 + 0.01 * rng.standard_normal(), 0.0, 0.1, 0.0, 1.0, 0.0, 0.0],
            [push_x + 0.02 * rng.standard_normal(), 0.0, 0.05, 0.0, 1.0, 0.0, 0.0],
        ]
    )


def push_goal_model() -> GoalModel:
    """The push task's goal model: 10 two-keyframe demonstrations that end at 1 (also used by
    tests/test_baselines_loop.py)."""
    rng = np.random.default_rng(0)
    good = []
    for _ in range(10):
        q = 0.1 * rng.standard_normal((2, GOAL_DIM))
        q[-1] += 1.0
        good.append(q)
    return GoalModel.learn(good, random_state=0, n_restarts=3)


@pytest.fixture(scope="module")
def goal_model():
    return push_goal_model()


@pytest.fixture(scope="module")
def bad_demos():
    rng = np.random.default_rng(1)
    return [demo(rng, push_x=0.02) for _ in range(10)]  # mostly short of 5 cm


SMALL = ImproveConfig(n_episodes=6, n_iterations=5, window=10, k=5, n_eval=10, n_restarts=2)


def bounded_progress(config, then=None):
    """A progress callback that lets a run report at most what ``config`` makes it report
    (episode 0, then per episode its iterations and the episode): one more call is a
    :class:`Crash`, so a run that does not end fails its test instead of hanging. ``then``
    is called with every report."""
    limit, calls = 1 + config.n_episodes * (config.n_iterations + 1), []

    def progress(kind, rec):
        calls.append(kind)
        if len(calls) > limit:
            raise Crash(f"more than {limit} progress reports: the run does not end")
        if then is not None:
            then(kind, rec)

    return progress


def run(goal_model, bad_demos, config=SMALL, seed=0, **kw):
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=2)
    kw["progress"] = bounded_progress(config, kw.get("progress"))
    return self_improve(goal_model, action, bad_demos, PushEnv(), config, rng=seed, **kw)


def test_goal_model_judges_the_fake_env_correctly(goal_model):
    env = PushEnv()
    rng = np.random.default_rng(2)
    for x, expected in [(0.1, True), (0.0, False)]:
        pose = env.reset(rng)
        kf = np.array([[-0.1, 0, 0.1, 0, 1, 0, 0], [x, 0, 0.05, 0, 1, 0, 0]])
        ex = env.execute(ActionModel.to_robot_frame(kf, pose))
        assert ex.success is expected
        assert goal_model.monitor(ex.observations) is expected


SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def runs_over_seeds(goal_model, bad_demos):
    return {seed: run(goal_model, bad_demos, seed=seed) for seed in SEEDS}


def test_self_improvement_fixes_a_bad_model(runs_over_seeds):
    # a claim over seeds, not one lucky seed: on seeds 0-15 (in groups of four) the initial
    # oracle success is 0.1-0.5, the final 0.6-1.0, every seed gains at least 0.4 and the
    # median gain of each group is 0.55 or more
    initial = np.array([r.episodes[0].oracle_success_rate for r in runs_over_seeds.values()])
    final = np.array([r.episodes[-1].oracle_success_rate for r in runs_over_seeds.values()])
    for result in runs_over_seeds.values():
        assert [e.episode for e in result.episodes] == list(range(SMALL.n_episodes + 1))
        # the learned push keyframe moved into the success region
        assert result.action_model.mean_keyframes()[-1, 0] > SUCCESS_X
    assert np.median(initial) <= 0.4
    assert np.median(final) >= 0.8
    assert np.median(final - initial) >= 0.4
    assert np.all(final - initial >= 0.3)


def test_algorithm_bookkeeping(runs_over_seeds):
    result = runs_over_seeds[0]
    # line 2: G starts with window entries, half 0s and half 1s
    assert_array_equal(result.G[: SMALL.window], [0, 1] * (SMALL.window // 2))
    its = result.iterations
    assert len(its) == SMALL.n_episodes * SMALL.n_iterations
    assert_array_equal(result.G[SMALL.window :], [it["g"] for it in its])
    # line 5: r is the mean of the last w entries of G before each iteration
    for j, it in enumerate(its):
        assert it["r"] == pytest.approx(np.mean(result.G[: SMALL.window + j][-SMALL.window :]))
        assert it["lambda"] == pytest.approx(step_size(it["r"], SMALL.h, SMALL.alpha))
    # the training set (sigma) grows only on success; after forgetting it holds only successes
    successes = [np.array(it["sample"]) for it in its if it["g"] == 1]
    assert result.episodes[-1].forgotten
    assert len(result.examples) == len(successes)
    for s, t in zip(result.examples, successes, strict=True):
        assert_array_equal(s, t)
    # forgetting happens in the first episode whose end sees k successes
    n_succ = np.cumsum([it["g"] for it in its]).reshape(SMALL.n_episodes, -1)[:, -1]
    first = int(np.argmax(n_succ >= SMALL.k)) + 1
    forgotten = [e.forgotten for e in result.episodes[1:]]
    assert forgotten == [e >= first for e in range(1, SMALL.n_episodes + 1)]
    # before forgetting, accepted_samples counts the samples added to the training set so far
    for e in result.episodes[1:first]:
        assert e.accepted_samples == n_succ[e.episode - 1]


def test_non_adaptive_samples_at_lambda_one(goal_model, bad_demos):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "adaptive": False, "n_episodes": 2})
    result = run(goal_model, bad_demos, config=cfg)
    assert all(it["lambda"] == 1.0 for it in result.iterations)


def test_same_seed_same_run(goal_model, bad_demos):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 2})
    a = run(goal_model, bad_demos, config=cfg, seed=3)
    b = run(goal_model, bad_demos, config=cfg, seed=3)
    assert [e.to_dict() for e in a.episodes] == [e.to_dict() for e in b.episodes]


def test_relearning_uses_the_configured_convergence_rule(goal_model, bad_demos):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 1, "tol_per_observation": 1e-3})
    result = run(goal_model, bad_demos, config=cfg)
    assert result.action_model.hmm.tol_per_observation == 1e-3
    default = run(goal_model, bad_demos, config=SMALL).action_model.hmm.tol_per_observation
    assert default == SMALL.tol_per_observation == TOL_PER_OBSERVATION
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 1, "tol_per_observation": None})
    assert run(goal_model, bad_demos, config=cfg).action_model.hmm.tol_per_observation is None
    with pytest.raises(ValueError, match="tol_per_observation"):
        ImproveConfig(tol_per_observation=0.0)


@pytest.mark.parametrize("topology", ["ergodic", "left-right"])
def test_relearning_keeps_the_models_topology(goal_model, bad_demos, topology):
    """Line 18 relearns the same kind of model: a left-right model (Meta-World's) stays
    left-right, its transitions upper triangular, through every episode."""
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=2, topology=topology)
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 2})
    progress = bounded_progress(cfg)
    result = self_improve(goal_model, action, bad_demos, PushEnv(), cfg, rng=0, progress=progress)
    hmm = result.action_model.hmm
    assert hmm.topology == topology
    if topology == "left-right":
        assert_array_equal(np.tril(hmm.transmat_, -1), 0.0)
        assert np.all(np.diff(result.action_model.path()) >= 0)


def test_stopping_condition(goal_model, bad_demos):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 20, "stop_acceptance_rate": 0.8})
    result = run(goal_model, bad_demos, config=cfg)
    assert result.stopped_early
    assert result.episodes[-1].goal_acceptance_rate >= 0.8
    assert all(e.goal_acceptance_rate < 0.8 for e in result.episodes[1:-1])


def test_run_folder_contents(goal_model, bad_demos, tmp_path):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 2})
    result = run(goal_model, bad_demos, config=cfg, out_dir=tmp_path, metadata={"seed": 0})
    summary = json.loads((tmp_path / "summary.json").read_text())
    # the summary is the result's episode records, value for value
    assert summary["config"] == cfg.to_dict() and summary["seed"] == 0
    assert summary["initial"] == result.episodes[0].to_dict()
    assert summary["episodes"] == [e.to_dict() for e in result.episodes[1:]]
    assert (summary["done"], summary["stopped_early"]) == (True, False)
    config = json.loads((tmp_path / "config.json").read_text())
    env = config.pop("environment")  # what it ran on: keyframe_lfd.provenance
    assert config == {"format_version": 1, "improve": cfg.to_dict(), "seed": 0}
    assert json.loads((tmp_path / "state.json").read_text())["format_version"] == 1
    assert env["packages"]["numpy"] == np.__version__ and env["python"] == platform.python_version()
    # the models: the final one is the result's, each episode's is the one it evaluated
    final = ActionModel.load(tmp_path / "models" / "action_final.json")
    assert_array_equal(final.mean_keyframes(), result.action_model.mean_keyframes())
    for e in result.episodes:
        model = ActionModel.load(tmp_path / "models" / f"action_episode_{e.episode:03d}.json")
        assert model.coverage() == pytest.approx(e.coverage, rel=1e-12)
        assert model.n_states == e.n_states
    initial = ActionModel.load(tmp_path / "models" / "action_initial.json")
    assert initial.coverage() == result.episodes[0].coverage
    goal = GoalModel.load(tmp_path / "models" / "goal.json")
    Q = np.ones((2, GOAL_DIM))
    assert goal.log_likelihood(Q) == goal_model.log_likelihood(Q)
    # the log: the iteration records, each episode's record after its iterations
    log = read_log(tmp_path / "log.jsonl")
    assert [r for r in log if r["type"] == "iteration"] == result.iterations
    expected = [("episode", 0)]
    for e in range(1, cfg.n_episodes + 1):
        expected += [("iteration", e)] * cfg.n_iterations + [("episode", e)]
    assert [(r["type"], r["episode"]) for r in log] == expected
    for r in log:
        if r["type"] == "episode":
            rec = {k: v for k, v in r.items() if k not in ("type", "evaluation")}
            assert rec == result.episodes[r["episode"]].to_dict()
            assert len(r["evaluation"]) == cfg.n_eval
            assert np.mean([a["g"] for a in r["evaluation"]]) == rec["goal_acceptance_rate"]
            assert np.mean([a["oracle"] for a in r["evaluation"]]) == rec["oracle_success_rate"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "config.json",
        "log.jsonl",
        "models",
        "state.json",
        "summary.json",
    ]


class CrashingEnv(PushEnv):
    def execute(self, keyframes_robot):
        if self.calls % 3 == 1:
            self.calls += 1
            raise FloatingPointError("simulated physics blow-up")
        return super().execute(keyframes_robot)


def test_a_crashing_execution_is_a_failure_not_a_crash(goal_model, bad_demos):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 1})
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=2)
    progress = bounded_progress(cfg)
    result = self_improve(
        goal_model, action, bad_demos, CrashingEnv(), cfg, rng=0, progress=progress
    )
    crashed = [it for it in result.iterations if it["reason"].startswith("error")]
    assert len(crashed) >= 1
    assert all(it["g"] == 0 and it["oracle"] is False for it in crashed)
    assert "simulated physics blow-up" in crashed[0]["reason"]
    assert result.episodes[-1].episode == 1


class EmptyObservationEnv(PushEnv):
    def execute(self, keyframes_robot):
        ex = super().execute(keyframes_robot)
        return Execution(np.zeros((0, GOAL_DIM)), ex.trajectory, False, "unreachable")


def test_attempt_draws_sample_then_pose_and_monitors(goal_model, bad_demos):
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=2)
    a = attempt(action, goal_model, PushEnv(), 1.3, np.random.default_rng(5))
    rng = np.random.default_rng(5)  # the same draws, by hand, in the documented order
    sample = action.sample(1.3, rng)
    pose = PushEnv().reset(rng)
    assert_allclose(a.sample, sample)
    assert_allclose(a.object_pose, pose)
    ex = a.execution
    assert a.log_likelihood == goal_model.log_likelihood(ex.observations)
    assert a.g == int(goal_model.log_likelihood(ex.observations) > goal_model.threshold)
    assert a.oracle is ex.success
    rec = a.record()
    assert rec["sample"] == sample.tolist() and rec["g"] == a.g and rec["oracle"] is a.oracle
    unmonitored = attempt(action, None, PushEnv(), 1.3, np.random.default_rng(5))
    assert unmonitored.g is None and unmonitored.log_likelihood is None
    assert unmonitored.oracle is a.oracle
    # an execution that stopped before its first keyframe cannot be scored: a failure, with the
    # environment's own reason kept
    empty = attempt(action, goal_model, EmptyObservationEnv(), 1.0, np.random.default_rng(5))
    assert (empty.g, empty.log_likelihood, empty.reason) == (0, -math.inf, "unreachable")


# ------------------------------------------------------------------------------------ resume
def _child(out_dir, goal_path, demos_path):
    goal = GoalModel.load(goal_path)
    demos = list(np.load(demos_path))
    action = ActionModel.learn(demos, random_state=0, n_restarts=2)

    class SlowEnv(PushEnv):
        def execute(self, keyframes_robot):
            time.sleep(0.02)
            return super().execute(keyframes_robot)

    self_improve(goal, action, demos, SlowEnv(), SMALL, rng=7, out_dir=out_dir)


def test_kill_and_resume_gives_the_uninterrupted_result(goal_model, bad_demos, tmp_path):
    goal_path, demos_path = tmp_path / "goal.json", tmp_path / "demos.npy"
    goal_model.save(goal_path)
    np.save(demos_path, np.stack(bad_demos))
    reference = tmp_path / "reference"
    run(goal_model, bad_demos, seed=7, out_dir=reference)

    killed = tmp_path / "killed"
    ctx = mp.get_context("spawn")
    proc = ctx.Process(target=_child, args=(killed, goal_path, demos_path))
    proc.start()
    deadline = time.time() + 120
    while time.time() < deadline:  # kill -9 once the run is under way, mid-episode
        log = killed / "log.jsonl"
        if log.exists() and sum(1 for _ in open(log)) >= 12:
            break
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    assert not json.loads((killed / "state.json").read_text())["done"]

    action = ActionModel.load(killed / "models" / "action_initial.json")
    run_result = self_improve(goal_model, action, bad_demos, PushEnv(), out_dir=killed, resume=True)
    ref_log = read_log(reference / "log.jsonl")
    assert read_log(killed / "log.jsonl") == ref_log
    assert json.loads((killed / "summary.json").read_text()) == json.loads(
        (reference / "summary.json").read_text()
    )
    assert len(run_result.iterations) == SMALL.n_episodes * SMALL.n_iterations


# --------------------------------------------------------------------- a crash at every write
class Crash(BaseException):
    """A simulated kill -9: not an ``Exception``, so nothing on the way up catches it."""


#: Every binding through which a run writes a file: the run folder's io functions and the
#: models'.
WRITERS = [
    (runfolder, "write_json"),
    (runfolder, "write_jsonl"),
    (runfolder, "append_jsonl"),
    (runfolder, "truncate_jsonl"),
    (models, "write_json"),
]

CRASH_CONFIG = ImproveConfig(
    n_episodes=2, n_iterations=3, window=4, k=2, n_eval=2, stop_acceptance_rate=None, n_restarts=1
)


class WriteFaults:
    """Counts the file writes of a run and makes the ``crash_at``-th one crash.

    ``mode`` says when, for that write: ``"torn"`` in the middle (whatever file the writer
    opens gets its first 64 bytes, or half of a shorter write, and then the crash: an append
    leaves a torn line, a writer that is not atomic a torn file), ``"after"`` once the write is
    complete, before the writer returns.
    """

    def __init__(self, monkeypatch, crash_at=None, mode="torn"):
        self.monkeypatch, self.crash_at, self.mode = monkeypatch, crash_at, mode
        self.n, self.paths = 0, []
        for module, name in WRITERS:
            monkeypatch.setattr(module, name, self._wrap(getattr(module, name), name))

    def _wrap(self, real, name):
        def writer(path, *args, **kwargs):
            self.n += 1
            self.paths.append(Path(path))
            if self.n != self.crash_at:
                return real(path, *args, **kwargs)
            what = f"write {self.n} ({name} {Path(path).name}), {self.mode}"
            if self.mode == "after":
                real(path, *args, **kwargs)
                raise Crash(what)
            with self.monkeypatch.context() as m:
                m.setattr(builtins, "open", _tearing_open(what))
                real(path, *args, **kwargs)
            raise Crash(f"{what}: too short to tear, crashed after it")  # the empty log

        return writer


def _tearing_open(what, budget=64):
    """``open`` whose files, opened for writing, crash once ``budget`` bytes are written."""
    real_open = builtins.open

    class Tearing:
        def __init__(self, f):
            self._f, self._left = f, budget

        def write(self, text):
            if len(text) < self._left:
                self._left -= len(text)
                return self._f.write(text)
            self._f.write(text[: min(self._left, max(1, len(text) // 2))])
            self._f.flush()
            raise Crash(what)

        def writelines(self, lines):
            for line in lines:
                self.write(line)

        def __getattr__(self, name):
            return getattr(self._f, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

    def open_(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        return Tearing(f) if any(c in mode for c in "wa+") else f

    return open_


@pytest.fixture()
def cached_learning(monkeypatch):
    """ActionModel.learn memoised: it is deterministic, and relearning dominates a run here."""
    real, cache = ActionModel.learn.__func__, {}

    def learn(cls, examples, random_state=0, n_restarts=10, **kw):
        key = (tuple(np.asarray(x).tobytes() for x in examples), random_state, n_restarts)
        if kw or key not in cache:
            cache[key] = real(cls, examples, random_state=random_state, n_restarts=n_restarts)
        return cache[key]

    monkeypatch.setattr(ActionModel, "learn", classmethod(learn))


def _start_or_resume(goal_model, bad_demos, out, config=CRASH_CONFIG, seed=4):
    """What ``make run`` does: resume the run in ``out`` if it saved a state, else start it."""
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    progress = bounded_progress(config)
    if (out / "state.json").exists():
        return self_improve(
            goal_model, action, None, PushEnv(), out_dir=out, resume=True, progress=progress
        )
    return self_improve(
        goal_model, action, bad_demos, PushEnv(), config, rng=seed, out_dir=out, progress=progress
    )


def _files(folder):
    """Every file under ``folder`` (temporary ones too) -> its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _reference(goal_model, bad_demos, out, monkeypatch, config=CRASH_CONFIG, seed=4):
    with monkeypatch.context() as m:
        counter = WriteFaults(m)
        result = _start_or_resume(goal_model, bad_demos, out, config, seed)
    return _files(out), result, counter.n, set(counter.paths)


@pytest.fixture()
def reference_run(goal_model, bad_demos, tmp_path, monkeypatch, cached_learning):
    """The uninterrupted run: its files, its result and how many writes it made."""
    return _reference(goal_model, bad_demos, tmp_path / "reference", monkeypatch)


def test_every_file_of_a_run_is_written_through_the_counted_writers(reference_run, tmp_path):
    files, result, n_writes, paths = reference_run
    cfg = CRASH_CONFIG
    # config, empty log, initial and goal models; per evaluated episode: its log line, model,
    # state and summary; per iteration: its log line and the state; the final model
    per_episode = 4 + 2 * cfg.n_iterations
    assert n_writes == 4 + 4 + cfg.n_episodes * per_episode + 1
    assert {str(p.relative_to(tmp_path / "reference")) for p in paths} == set(files)
    # config, log, state, summary; goal, initial, final and one model per evaluated episode
    assert len(files) == 4 + 3 + cfg.n_episodes + 1
    # the run goes through forgetting the user's demonstrations (lines 15-16)
    assert [e.forgotten for e in result.episodes] == [False, True, True]


@pytest.mark.parametrize("use_failures", [False, True], ids=["alg1", "use_failures"])
@pytest.mark.parametrize("mode", ["torn", "after"])
def test_a_crash_at_every_write_resumes_to_the_uninterrupted_run(
    goal_model, bad_demos, tmp_path, monkeypatch, cached_learning, mode, use_failures
):
    # Algorithm 1, and its failure-aware variant (whose state also holds every sample; seed 2
    # makes its failure model reject samples within these 6 iterations)
    config = dataclasses.replace(CRASH_CONFIG, use_failures=use_failures)
    seed = 2 if use_failures else 4
    reference = _reference(goal_model, bad_demos, tmp_path / "reference", monkeypatch, config, seed)
    files, result, n_writes, _ = reference
    if use_failures:  # the failure model did reject samples: its state matters to the resume
        assert sum(it["rejected"] for it in result.iterations) > 0
    differ = {}  # crash at write n -> the files that ended differently
    for n in range(1, n_writes + 1):
        out = tmp_path / f"{mode}-{n}"
        with monkeypatch.context() as m:
            WriteFaults(m, crash_at=n, mode=mode)
            with pytest.raises(Crash):
                _start_or_resume(goal_model, bad_demos, out, config, seed)
        try:
            resumed = _start_or_resume(goal_model, bad_demos, out, config, seed)
        except ValueError as exc:  # e.g. a torn file that was not written atomically
            differ[n] = [f"resume refused: {exc}"]
            continue
        got = _files(out)  # temporary files too: none may be left
        wrong = sorted(k for k in set(got) | set(files) if got.get(k) != files.get(k))
        if wrong or resumed.iterations != result.iterations or resumed.G != result.G:
            differ[n] = wrong or ["the returned result"]
    assert not differ, f"{len(differ)} of {n_writes} crashes resumed differently: {differ}"


def test_crashing_again_and_again_still_ends_as_the_uninterrupted_run(
    goal_model, bad_demos, tmp_path, monkeypatch, reference_run
):
    # every attempt, the resumed ones included, is killed at its 8th write (torn) until one ends:
    # a fresh start saves its first state at write 7, a resumed run gets 3 iterations further
    files, _, n_writes, _ = reference_run
    out = tmp_path / "again"
    attempts, finished = 0, False
    while not finished:
        attempts += 1
        assert attempts < 4 * n_writes, "the run never finished"
        with monkeypatch.context() as m:
            WriteFaults(m, crash_at=8, mode="torn")
            try:
                _start_or_resume(goal_model, bad_demos, out)
                finished = True
            except Crash:
                pass
    assert attempts > n_writes // 8
    assert _files(out) == files


def _crashed_run(goal_model, bad_demos, out, monkeypatch, crash_at, mode="torn"):
    with monkeypatch.context() as m:
        WriteFaults(m, crash_at=crash_at, mode=mode)
        with pytest.raises(Crash):
            _start_or_resume(goal_model, bad_demos, out)


def test_a_torn_last_line_is_read_around_and_cut_on_resume(
    goal_model, bad_demos, tmp_path, monkeypatch, reference_run
):
    files, *_ = reference_run
    out = tmp_path / "torn"
    _crashed_run(goal_model, bad_demos, out, monkeypatch, crash_at=11)  # an iteration's append
    text = (out / "log.jsonl").read_text()
    assert not text.endswith("\n") and text.count("\n") == 2  # episode 0, iteration 1, torn 2
    reference_log = [json.loads(line) for line in files["log.jsonl"].decode().splitlines()]
    assert read_log(out / "log.jsonl") == reference_log[:2]
    _start_or_resume(goal_model, bad_demos, out)
    assert _files(out) == files


def test_resume_with_another_config_is_refused_and_changes_nothing(
    goal_model, bad_demos, tmp_path, monkeypatch, cached_learning
):
    out = tmp_path / "run"
    _crashed_run(goal_model, bad_demos, out, monkeypatch, crash_at=15)
    before = _files(out)
    other = ImproveConfig(**{**CRASH_CONFIG.to_dict(), "n_episodes": 5, "alpha": 1.0})
    with pytest.raises(ValueError) as exc:
        self_improve(goal_model, None, None, PushEnv(), other, out_dir=out, resume=True)
    assert str(exc.value) == (
        f"resume: the run in {out} was started with n_episodes=2 (not 5), alpha=0.5 (not 1.0)"
    )
    assert _files(out) == before
    # the saved config itself is accepted
    progress = bounded_progress(CRASH_CONFIG)
    self_improve(
        goal_model, None, None, PushEnv(), CRASH_CONFIG, out_dir=out, resume=True, progress=progress
    )
    assert json.loads((out / "summary.json").read_text())["done"]


@pytest.mark.parametrize(
    "state, message",
    [
        (None, "resume: no run to resume in {out} (no state.json)"),
        ("", "{out}/state.json: expected JSON, got nothing"),
        (
            '{"rng": ',
            "{out}/state.json: expected JSON, got invalid JSON at column 9 (Expecting value)",
        ),
        ("[1, 2]", "{out}/state.json: expected the state of a run, got a JSON array"),
        (
            '{"config": {}}',
            "{out}/state.json: expected the state of a run, got field 'rng' missing",
        ),
    ],
)
def test_resume_of_a_bad_state_names_the_file(goal_model, tmp_path, state, message):
    out = tmp_path / "run"
    out.mkdir()
    if state is not None:
        (out / "state.json").write_text(state)
    with pytest.raises(ValueError) as exc:
        self_improve(goal_model, None, None, PushEnv(), out_dir=out, resume=True)
    assert str(exc.value) == message.format(out=out)
    with pytest.raises(ValueError, match="needs the out_dir"):
        self_improve(goal_model, None, None, PushEnv(), resume=True)


def test_resume_of_a_log_that_lost_records_is_refused(
    goal_model, bad_demos, tmp_path, monkeypatch, cached_learning
):
    out = tmp_path / "run"
    _crashed_run(goal_model, bad_demos, out, monkeypatch, crash_at=17, mode="after")
    n = json.loads((out / "state.json").read_text())["n_log_lines"]
    lines = (out / "log.jsonl").read_text().splitlines(keepends=True)
    (out / "log.jsonl").write_text("".join(lines[: n - 2]))
    with pytest.raises(ValueError) as exc:
        _start_or_resume(goal_model, bad_demos, out)
    assert str(exc.value) == f"{out}/log.jsonl: expected at least {n} complete lines, got {n - 2}"


# ------------------------------------------------------------------ learning from failures
def two_keyframe_model(push_x=0.0, spread=0.01, z_var=None):
    """An action model with two keyframes whose second one's x is N(push_x, spread^2) (and its
    z of variance ``z_var``, if given)."""
    from keyframe_lfd.hmm import GaussianHMM

    means = np.array(
        [[-0.1, 0.0, 0.1, 0.0, 1.0, 0.0, 0.0], [push_x, 0.0, 0.05, 0.0, 1.0, 0.0, 0.0]]
    )
    var = np.full((2, 7), spread**2)
    var[:, 3:] = 1e-6
    if z_var is not None:
        var[1, 2] = z_var
    hmm = GaussianHMM.from_params(
        startprob=np.array([1.0, 0.0]),
        transmat=np.array([[0.0, 1.0], [0.0, 1.0]]),
        endprob=np.array([0.0, 1.0]),
        means=means,
        covars=var,
    )
    return ActionModel(hmm=hmm, min_path_length=2)


def in_failed_region(samples):
    """The known failed region: the second keyframe short of x = 0 (object frame)."""
    return np.asarray(samples)[..., 1, 0] < 0.0


class DrawCounter:
    """An action model's ``sample``, counted: a draw beyond ``limit`` fails the test (the
    documented bound, ``1 + max_redraws`` draws, instead of an endless redrawing loop)."""

    def __init__(self, action, limit):
        self.action, self.limit, self.n = action, limit, 0

    def sample(self, lam, rng):
        self.n += 1
        assert self.n <= self.limit, f"more than {self.limit} draws"
        return self.action.sample(lam, rng)


def test_failure_model_rejects_samples_in_a_known_failed_region():
    from keyframe_lfd.improve import FailureModel, sample_avoiding_failures

    action = two_keyframe_model()
    rng = np.random.default_rng(0)
    executed = [action.sample(1.0, rng) for _ in range(40)]
    verdicts = [int(not in_failed_region(x)) for x in executed]
    assert 10 < sum(verdicts) < 30
    failures = FailureModel.fit(executed, verdicts, action.mean_keyframes()[:, 3:])
    assert (failures.n_failed, failures.n_executed) == (40 - sum(verdicts), 40)
    # the failed region is rejected, its mirror image accepted
    probe = action.mean_keyframes()
    for dx, rejected in [(-0.02, True), (-0.01, True), (0.01, False), (0.02, False)]:
        x = probe.copy()
        x[1, 0] = dx
        assert failures.rejects(x) is rejected, dx
    # sampling: a third of the plain samples fall in the failed region, almost none of the kept
    plain = np.stack([action.sample(1.0, np.random.default_rng(s)) for s in range(400)])
    draws = [
        sample_avoiding_failures(
            DrawCounter(action, 11), 1.0, np.random.default_rng(s), failures, 10
        )
        for s in range(400)
    ]
    kept, rejected = [x for x, _ in draws], [n for _, n in draws]
    assert 0.4 < in_failed_region(plain).mean() < 0.6
    assert in_failed_region(np.stack(kept)).mean() < 0.05
    assert np.mean(rejected) > 0.5
    # every draw comes from the generator: the first draw is the plain sample when it is kept
    for s, x in enumerate(kept):
        if rejected[s] == 0:
            assert_array_equal(x, plain[s])
    # with a quaternion sign flipped, a sample is the same rotation and scores the same
    flipped = probe.copy()
    flipped[:, 3:] *= -1
    assert failures.log_ratio(flipped) == pytest.approx(failures.log_ratio(probe))


def test_failure_model_needs_failures_and_a_success_of_the_current_length():
    from keyframe_lfd.improve import FailureModel, sample_avoiding_failures

    action = two_keyframe_model()
    ref = action.mean_keyframes()[:, 3:]
    rng = np.random.default_rng(1)
    xs = [action.sample(1.0, rng) for _ in range(10)]
    assert FailureModel.fit(xs, [0] * 10, ref) is None  # failures alone say nothing
    assert FailureModel.fit(xs, [1] * 9 + [0], ref) is None  # one failure: no spread
    longer = [np.vstack([x, x[-1:]]) for x in xs]  # another path length: left out
    assert FailureModel.fit(longer, [0, 1] * 5, ref) is None
    assert FailureModel.fit(xs + longer, [0, 1] * 10, ref).n_executed == 10
    with pytest.raises(ValueError, match="one verdict per sample"):
        FailureModel.fit(xs, [0, 1], ref)
    # a class needs at least one sample to have a mean: a minimum below 1 is refused
    assert FailureModel.fit(xs, [0, 1] * 5, ref, min_failures=1, min_successes=1) is not None
    for name, bad in (("min_failures", 0), ("min_successes", 0), ("min_failures", 1.5)):
        with pytest.raises(ValueError) as exc:
            FailureModel.fit(xs, [0] * 10, ref, **{name: bad})
        assert str(exc.value) == f"{name}: expected an integer >= 1, got {bad!r}"
    x, n = sample_avoiding_failures(action, 1.0, np.random.default_rng(2), None)
    assert n == 0
    assert_array_equal(x, action.sample(1.0, np.random.default_rng(2)))
    with pytest.raises(ValueError, match="max_redraws"):
        ImproveConfig(max_redraws=-1)


def test_when_every_draw_is_rejected_the_least_failure_like_is_kept():
    from keyframe_lfd.improve import FailureModel, sample_avoiding_failures

    action = two_keyframe_model(push_x=-0.05)  # every sample deep in the failed region
    rng = np.random.default_rng(3)
    xs = [two_keyframe_model().sample(1.0, rng) for _ in range(40)]
    verdicts = [int(not in_failed_region(x)) for x in xs]
    failures = FailureModel.fit(xs, verdicts, action.mean_keyframes()[:, 3:])
    counted = DrawCounter(action, 4)
    x, n = sample_avoiding_failures(counted, 1.0, np.random.default_rng(4), failures, 3)
    assert n == 4 and counted.n == 4  # the first draw and 3 redraws, all rejected
    same = np.random.default_rng(4)
    draws = [action.sample(1.0, same) for _ in range(4)]
    scores = [failures.log_ratio(d) for d in draws]
    assert all(sc > 0 for sc in scores)
    assert_array_equal(x, draws[int(np.argmin(scores))])


FAILURE_AWARE = ImproveConfig(**{**SMALL.to_dict(), "use_failures": True})


def test_failure_aware_samples_succeed_more_often(goal_model, bad_demos):
    """On the push task the failure-aware variant's samples succeed more often (seeds 0-3)."""
    plain, aware = [], []
    for seed in range(4):
        a = run(goal_model, bad_demos, seed=seed)
        b = run(goal_model, bad_demos, config=FAILURE_AWARE, seed=seed)
        plain.append(np.mean([it["oracle"] for it in a.iterations]))
        aware.append(np.mean([it["oracle"] for it in b.iterations]))
        assert all("rejected" not in it for it in a.iterations)  # the paper's records, unchanged
        assert sum(it["rejected"] for it in b.iterations) > 0
        # before the first accepted sample nothing steers: the plain run's draws, exactly
        first = next(i for i, it in enumerate(a.iterations) if it["g"] == 1)
        for x, y in zip(a.iterations[: first + 1], b.iterations[: first + 1], strict=True):
            assert x["sample"] == y["sample"] and y["rejected"] == 0
    assert np.mean(aware) >= np.mean(plain) + 0.15, (plain, aware)
    assert b.episodes[-1].oracle_success_rate >= 0.8


MAP = ImproveConfig(**{**SMALL.to_dict(), "update": "map"})


def test_the_map_variant_learns_the_posterior_at_each_accepted_sample(goal_model, bad_demos):
    result = run(goal_model, bad_demos, config=MAP, seed=0)
    prior = ActionModel.learn(bad_demos, random_state=0, n_restarts=2)
    its = result.iterations
    accepted = [np.array(it["sample"]) for it in its if it["g"] == 1]
    assert accepted, "the push task's bad model has successes to learn from"
    # sigma keeps the demonstrations (nothing is forgotten) and gains exactly the accepted ones
    assert len(result.examples) == len(bad_demos) + len(accepted)
    assert not any(e.forgotten for e in result.episodes)
    assert [e.accepted_samples for e in result.episodes[1:]] == list(
        np.cumsum([it["g"] for it in its]).reshape(MAP.n_episodes, -1)[:, -1]
    )
    # the final model is the posterior of the initial one, recomputed here by hand per state
    kappa, nu = MAP.prior_mean_strength, MAP.prior_cov_strength
    X = np.stack(accepted)
    path = prior.path()
    assert result.action_model.n_states == prior.n_states and result.action_model.path() == path
    for j, state in enumerate(path):
        x = X[:, j]
        n, mu0 = len(x), prior.hmm.means_[state]
        xbar = x.mean(axis=0)
        expect = (kappa * mu0 + n * xbar) / (kappa + n)
        got = result.action_model.hmm.means_[state]
        assert_allclose(got[:3], expect[:3], atol=1e-12)
        var = (
            nu * np.diag(prior.hmm.covars_[state])
            + ((x - xbar) ** 2).sum(axis=0)
            + kappa * n / (kappa + n) * (xbar - mu0) ** 2
        ) / (nu + n)
        assert_allclose(np.diag(result.action_model.hmm.covars_[state]), var, rtol=1e-9)
    # the update is at once: the sample after the first accepted one comes from a moved model
    first = next(i for i, it in enumerate(its) if it["g"] == 1)
    assert its[first]["coverage"] == pytest.approx(prior.coverage(), rel=1e-9, abs=0)
    assert its[first + 1]["coverage"] != pytest.approx(prior.coverage(), rel=1e-3, abs=0)
    assert result.episodes[-1].oracle_success_rate >= 0.8


def test_the_map_variant_moves_the_mean_path_sooner_than_algorithm_1(goal_model, bad_demos):
    # the deployed mean path: on seeds 0-3, after the first episode, Algorithm 1 still keeps its
    # ten demonstrations and its push keyframe has moved a fraction of the way; the posterior
    # with kappa = 0.25 has moved most of it
    cfg = {**SMALL.to_dict(), "n_episodes": 1, "evaluation": "mean"}
    plain, ours = [], []
    for seed in range(4):
        a = run(goal_model, bad_demos, config=ImproveConfig(**cfg), seed=seed)
        b = run(goal_model, bad_demos, config=ImproveConfig(**{**cfg, "update": "map"}), seed=seed)
        plain.append(a.action_model.mean_keyframes()[-1, 0])
        ours.append(b.action_model.mean_keyframes()[-1, 0])
    assert np.median(ours) > SUCCESS_X > np.median(plain), (plain, ours)


def test_lambda_doubles_with_each_run_of_rejections_and_resets_on_acceptance(goal_model, bad_demos):
    cfg = ImproveConfig(**{**MAP.to_dict(), "n_episodes": 4, "lambda_doubling": 3})
    its = run(goal_model, bad_demos, config=cfg, seed=1).iterations
    streak = 0  # counted here from the verdicts, not with rejected_in_a_row
    for it in its:
        expected = step_size(it["r"], cfg.h, cfg.alpha) * 2.0 ** min(streak / 3, 4)
        assert it["lambda"] == pytest.approx(expected, rel=1e-12)
        streak = 0 if it["g"] == 1 else streak + 1
    assert max(it["lambda"] for it in its) > 1 + cfg.alpha  # beyond Eq. 1's range


def test_lambda_grows_at_most_sixteen_times():
    # every sample rejected: a goal model whose threshold nothing reaches
    goal = push_goal_model().with_threshold(1e9)
    cfg = ImproveConfig(**{**MAP.to_dict(), "n_episodes": 5, "lambda_doubling": 2})
    rng = np.random.default_rng(1)
    demos = [demo(rng, push_x=0.02) for _ in range(10)]
    action = ActionModel.learn(demos, random_state=0, n_restarts=2)
    its = self_improve(goal, action, demos, PushEnv(), cfg, rng=0).iterations
    assert [it["g"] for it in its] == [0] * 25
    eq1 = np.array([step_size(it["r"], cfg.h, cfg.alpha) for it in its])
    lams = np.array([it["lambda"] for it in its])
    assert_allclose(lams / eq1, [2.0 ** min(j / 2, 4) for j in range(25)])
    assert_allclose(lams[-10:], 1.5 * 16)  # r = 0 (Eq. 1: 1.5) times the bound
    assert rejected_in_a_row([1, 0, None, 0]) == 3 and rejected_in_a_row([0, 1]) == 0
    assert rejected_in_a_row([]) == 0


def test_map_and_use_failures_are_refused_together():
    with pytest.raises(ValueError) as excinfo:
        ImproveConfig(update="map", use_failures=True)
    assert str(excinfo.value) == "update='map' and use_failures: expected one of them, got both"


def test_the_map_update_takes_the_configs_prior_strengths():
    """Line 18 of the MAP variant with kappa 2 and nu 1 (not the defaults): each state's mean and
    variance are the posterior's, computed here by hand from the accepted samples."""
    action = two_keyframe_model()
    kappa, nu = 2.0, 1.0
    cfg = ImproveConfig(update="map", prior_mean_strength=kappa, prior_cov_strength=nu)
    state = RunState.start(action, _int_demos(), cfg, 0, None)
    assert state.prior is action
    mean = action.mean_keyframes()
    accepted = [mean + [[dx, 0.01, 0, 0, 0, 0, 0]] * 2 for dx in (0.02, 0.05, 0.03)]
    state.examples += accepted
    got = _map(state)
    X = np.stack(accepted)
    for j in range(2):
        x, mu0 = X[:, j, :3], action.hmm.means_[j, :3]
        n, xbar = len(x), x.mean(axis=0)
        assert_allclose(got.hmm.means_[j, :3], (kappa * mu0 + n * xbar) / (kappa + n), atol=1e-12)
        var = (
            nu * np.diag(action.hmm.covars_[j])[:3]
            + ((x - xbar) ** 2).sum(axis=0)
            + kappa * n / (kappa + n) * (xbar - mu0) ** 2
        ) / (nu + n)
        assert_allclose(np.diag(got.hmm.covars_[j])[:3], var, rtol=1e-9)


def test_only_the_map_variant_keeps_a_prior():
    state = RunState.start(two_keyframe_model(), _int_demos(), ImproveConfig(), 0, None)
    assert state.prior is None  # Algorithm 1 relearns from the training set alone
    with pytest.raises(ValueError) as excinfo:
        _map(state)
    assert str(excinfo.value) == "update='map': the run state holds no prior model"


class Interrupt(Exception):
    pass


@pytest.mark.parametrize("variant", ["failure-aware", "map"])
def test_a_variants_run_resumes_exactly(variant, goal_model, bad_demos, tmp_path):
    base = FAILURE_AWARE if variant == "failure-aware" else MAP
    cfg = ImproveConfig(**{**base.to_dict(), "n_episodes": 3})
    run(goal_model, bad_demos, config=cfg, seed=5, out_dir=tmp_path / "reference")

    def stop_after_12(kind, rec):
        if kind == "iteration" and rec["episode"] == 3 and rec["iteration"] == 2:
            raise Interrupt

    with pytest.raises(Interrupt):
        run(
            goal_model,
            bad_demos,
            config=cfg,
            seed=5,
            out_dir=tmp_path / "cut",
            progress=stop_after_12,
        )
    state = json.loads((tmp_path / "cut" / "state.json").read_text())
    assert not state["done"]
    if variant == "failure-aware":
        assert len(state["samples"]) == 12  # the failures are in the state
    else:
        assert state["prior"] is not None  # the prior of every update
    action = ActionModel.load(tmp_path / "cut" / "models" / "action_initial.json")
    self_improve(goal_model, action, None, PushEnv(), out_dir=tmp_path / "cut", resume=True)
    assert read_log(tmp_path / "cut" / "log.jsonl") == read_log(
        tmp_path / "reference" / "log.jsonl"
    )


def test_mean_evaluation_executes_the_mean_path(goal_model, bad_demos, tmp_path):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 1, "evaluation": "mean"})
    run(goal_model, bad_demos, config=cfg, out_dir=tmp_path)
    log = read_log(tmp_path / "log.jsonl")
    episodes = [r for r in log if r["type"] == "episode"]
    initial = ActionModel.load(tmp_path / "models" / "action_initial.json")
    after = ActionModel.load(tmp_path / "models" / "action_episode_001.json")
    for rec, model in zip(episodes, (initial, after), strict=True):
        assert len(rec["evaluation"]) == cfg.n_eval
        for ev in rec["evaluation"]:  # every evaluation executes the model's optimalPath
            assert_allclose(ev["sample"], model.mean_keyframes())
        poses = {tuple(ev["object_pose"]) for ev in rec["evaluation"]}
        assert len(poses) == cfg.n_eval  # ... at new object poses
    with pytest.raises(
        ValueError, match=r"evaluation: expected one of \('sample', 'mean', 'both'\)"
    ):
        ImproveConfig(evaluation="best")


def test_both_evaluations_run_samples_then_the_mean_path(goal_model, bad_demos, tmp_path):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 2, "evaluation": "both"})
    result = run(goal_model, bad_demos, config=cfg, out_dir=tmp_path, eval_rng=7)
    episodes = [r for r in read_log(tmp_path / "log.jsonl") if r["type"] == "episode"]
    models = ["action_initial", "action_episode_001", "action_episode_002"]
    for rec, name, kept in zip(episodes, models, result.episodes, strict=True):
        model = ActionModel.load(tmp_path / "models" / f"{name}.json")
        samples, means = rec["evaluation"], rec["mean_evaluation"]
        assert len(samples) == len(means) == cfg.n_eval
        for ev in means:  # the mean path, at new object poses
            assert_allclose(ev["sample"], model.mean_keyframes())
        assert len({tuple(ev["object_pose"]) for ev in means}) == cfg.n_eval
        # the samples are draws, not the mean path
        assert all(not np.allclose(ev["sample"], model.mean_keyframes()) for ev in samples)
        # each rate is the share of its own executions, counted here from the log
        for key, evs in (("sample", samples), ("mean", means)):
            oracle = sum(bool(ev["oracle"]) for ev in evs) / len(evs)
            goal = sum(int(ev["g"]) for ev in evs) / len(evs)
            assert rec[f"{key}_oracle_success_rate"] == pytest.approx(oracle)
            assert rec[f"{key}_goal_acceptance_rate"] == pytest.approx(goal)
        # the configured rate is the paper's, the samples'
        assert rec["oracle_success_rate"] == rec["sample_oracle_success_rate"]
        assert kept.mean_oracle_success_rate == rec["mean_oracle_success_rate"]


def test_an_evaluation_rng_keeps_the_run_the_same_whatever_its_evaluation(
    goal_model, bad_demos, tmp_path
):
    def iterations(evaluation, n_eval, eval_rng, name):
        cfg = ImproveConfig(
            **{**SMALL.to_dict(), "n_episodes": 2, "evaluation": evaluation, "n_eval": n_eval}
        )
        run(goal_model, bad_demos, config=cfg, out_dir=tmp_path / name, eval_rng=eval_rng)
        log = read_log(tmp_path / name / "log.jsonl")
        return [(r["sample"], r["object_pose"], r["g"]) for r in log if r["type"] == "iteration"]

    reference = iterations("sample", 10, 3, "a")
    assert iterations("both", 4, 3, "b") == reference  # the evaluations draw from their own
    # without it the evaluations' draws move the run's (so the comparison above can fail)
    assert iterations("sample", 10, None, "c") != iterations("both", 4, None, "d")


def test_a_run_with_an_evaluation_rng_resumes_to_the_uninterrupted_run(
    goal_model, bad_demos, tmp_path
):
    cfg = ImproveConfig(**{**SMALL.to_dict(), "n_episodes": 3, "evaluation": "both"})
    run(goal_model, bad_demos, config=cfg, seed=2, out_dir=tmp_path / "reference", eval_rng=9)

    class Interrupt(Exception):
        pass

    def stop(kind, rec):
        if kind == "iteration" and rec["episode"] == 2 and rec["iteration"] == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        run(
            goal_model, bad_demos, config=cfg, seed=2, out_dir=tmp_path / "cut", eval_rng=9,
            progress=stop,
        )  # fmt: skip
    action = ActionModel.load(tmp_path / "cut" / "models" / "action_initial.json")
    self_improve(goal_model, action, None, PushEnv(), out_dir=tmp_path / "cut", resume=True)
    assert read_log(tmp_path / "cut" / "log.jsonl") == read_log(
        tmp_path / "reference" / "log.jsonl"
    )


# ------------------------------------------------------ keyframes of another layout (two frames)
GRIPPER = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))


class GripperPushEnv:
    """The push task in positions, a goal frame and a gripper command (no orientation): the
    object and the goal are placed independently; the skill grasps at the object (gripper
    closed, > 0) and pushes: it succeeds iff its last keyframe, robot frame, is more than
    SUCCESS_X beyond the *goal* in x and its first keyframe's gripper is closed."""

    layout = GRIPPER

    def reset(self, rng):
        obj = rng.uniform([0.4, -0.1, 0.0], [0.6, 0.1, 0.0])
        goal = rng.uniform([0.7, -0.2, 0.0], [0.9, 0.2, 0.1])
        self.frames = np.array([[*obj, 1, 0, 0, 0], [*goal, 1, 0, 0, 0]])
        return self.frames

    def execute(self, keyframes_robot):
        kr = np.asarray(keyframes_robot)
        assert kr.shape[1] == 5  # the layout's columns reach the environment
        success = bool(kr[-1, 0] - self.frames[1, 0] > SUCCESS_X and kr[0, 4] > 0)
        rng = np.random.default_rng(zlib.crc32(np.round(kr, 9).tobytes()))
        Q = 0.1 * rng.standard_normal((len(kr), GOAL_DIM))
        Q[-1] += 1.0 if success else -1.0
        return Execution(Q, kr[:, :4], success, "reached" if success else "short")


def gripper_demo(rng, push_x):
    """Grasp 10 cm above the object (weight 0, closed), push to push_x beyond the goal
    (weight 1)."""
    return np.array(
        [
            [0.01 * rng.standard_normal(), 0.0, 0.1, 0.0, 1.0 + 0.1 * rng.standard_normal()],
            [push_x + 0.02 * rng.standard_normal(), 0.0, 0.05, 1.0, 1.0],
        ]
    )


@pytest.fixture(scope="module")
def gripper_bad_demos():
    rng = np.random.default_rng(1)
    return [gripper_demo(rng, push_x=0.02) for _ in range(10)]


def run_gripper(goal_model, demos, config=SMALL, seed=0):
    action = ActionModel.learn(demos, random_state=0, n_restarts=2, layout=GRIPPER)
    return self_improve(goal_model, action, demos, GripperPushEnv(), config, rng=seed)


@pytest.mark.parametrize("config", [SMALL, FAILURE_AWARE], ids=["alg1", "failure-aware"])
def test_self_improvement_fixes_a_bad_model_of_another_layout(
    goal_model, gripper_bad_demos, config
):
    """Algorithm 1 (and its failure-aware variant) on keyframes of positions, a goal weight and
    a gripper command: the same claim over seeds as on the 7-D push task."""
    initial, final = [], []
    for seed in SEEDS:
        result = run_gripper(goal_model, gripper_bad_demos, config, seed)
        initial.append(result.episodes[0].oracle_success_rate)
        final.append(result.episodes[-1].oracle_success_rate)
        mk = result.action_model.mean_keyframes()
        assert result.action_model.layout == GRIPPER and mk.shape == (2, 5)
        assert mk[-1, 0] > SUCCESS_X  # the push keyframe moved into the success region
        assert mk[-1, 3] == pytest.approx(1.0, abs=0.01)  # and still follows the goal
        assert all(np.shape(x) == (2, 5) for x in result.examples)
        if config.use_failures:
            assert sum(it["rejected"] for it in result.iterations) > 0
    assert np.median(initial) <= 0.4 and np.median(final) >= 0.8, (initial, final)


def test_failure_model_of_another_layout_has_no_quaternions(gripper_bad_demos):
    action = ActionModel.learn(gripper_bad_demos, random_state=0, n_restarts=2, layout=GRIPPER)
    rng = np.random.default_rng(0)
    xs = [action.sample(1.0, rng) for _ in range(40)]
    verdicts = [int(x[1, 0] > 0.02) for x in xs]
    ref = GRIPPER.quaternions(action.mean_keyframes())
    assert ref.shape == (2, 0)
    fm = FailureModel.fit(xs, verdicts, ref, layout=GRIPPER, shrinkage=0.0)
    assert fm.var.shape == (2, 5)
    # no alignment: the class means are the plain means of the samples (shrinkage 0)
    X = np.stack(xs)
    failed = ~np.array(verdicts, dtype=bool)
    assert_allclose(fm.fail_mean, X[failed].mean(axis=0))
    probe = action.mean_keyframes()
    probe[1, 0] = 0.0
    assert fm.rejects(probe)
    probe[1, 0] = 0.04
    assert not fm.rejects(probe)
    with pytest.raises(ValueError, match=r"reference: expected shape \(m, 0\)"):
        FailureModel.fit(xs, verdicts, np.zeros((2, 4)), layout=GRIPPER)


# ---------------------------------------------------------------- Eq. 1: defaults and contract
def test_step_size_defaults_are_the_papers_h_and_alpha():
    """h = 1.75 and alpha = 0.5 (Sec. V-A), by hand with math."""
    want = 1 + 0.5 * (1 - math.exp(-(math.log(0.7 / 0.3) ** 2) / 1.75))
    assert step_size(0.3) == pytest.approx(want, rel=1e-12)
    assert step_size(0.0) == 1.5 and step_size(1.0) == 1.5


def test_step_size_is_a_float_for_a_ratio_and_an_array_of_its_shape_for_an_array():
    assert type(step_size(0.3)) is float and type(step_size(np.float64(0.0))) is float
    r = np.array([[0.0, 0.25], [0.5, 1.0]])
    f = step_size(r, 1.2, 0.7)
    assert isinstance(f, np.ndarray) and f.shape == (2, 2)
    g = 1 + 0.7 * (1 - math.exp(-(math.log(3.0) ** 2) / 1.2))
    assert_allclose(f, [[1.7, g], [1.0, 1.7]], rtol=1e-12)
    assert step_size(Fraction(1, 4), 1.2, 0.7) == pytest.approx(g, rel=1e-12)  # any real r
    assert_allclose(step_size([0, 1], 1.2, 0.7), [1.7, 1.7])  # integers


def test_step_size_accepts_the_edges_of_its_domain():
    """r = 0 and 1 (the limit 1 + alpha, without a divide-by-zero warning), alpha = 0 (always
    1) and any h > 0, narrow or wide."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert_allclose(step_size([0.0, 1.0], 1.75, 0.5), [1.5, 1.5])
        assert_allclose(step_size([0.0, 0.25, 1.0], 0.5, 0.0), [1.0, 1.0, 1.0])
    for h in (1e-3, 0.5, 1.0, 40.0):
        want = 1 + 0.5 * (1 - math.exp(-(math.log(3.0) ** 2) / h))
        assert step_size(0.25, h, 0.5) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"r": 1.5}, "r: expected success ratios in [0, 1], got 1.5"),
        ({"r": -0.1}, "r: expected success ratios in [0, 1], got -0.1"),
        ({"r": math.nan}, "r: expected success ratios in [0, 1], got nan"),
        ({"r": [0.5, math.inf]}, "r: expected success ratios in [0, 1], got [0.5, inf]"),
        ({"r": 0.5, "h": 0.0}, "h: expected a finite value > 0, got 0.0"),
        ({"r": 0.5, "h": -1.0}, "h: expected a finite value > 0, got -1.0"),
        ({"r": 0.5, "h": math.inf}, "h: expected a finite value > 0, got inf"),
        ({"r": 0.5, "h": math.nan}, "h: expected a finite value > 0, got nan"),
        ({"r": 0.5, "alpha": -0.5}, "alpha: expected a finite value >= 0, got -0.5"),
        ({"r": 0.5, "alpha": math.inf}, "alpha: expected a finite value >= 0, got inf"),
        ({"r": 0.5, "alpha": math.nan}, "alpha: expected a finite value >= 0, got nan"),
    ],
)
def test_step_size_names_what_it_expected_and_got(kwargs, message):
    with pytest.raises(ValueError) as excinfo:
        step_size(**kwargs)
    assert str(excinfo.value) == message


def test_forget_user_data_skips_exactly_the_initial_entries():
    assert forget_user_data([1, 1, 1, 0, 1], k=1, n_initial=4)
    assert not forget_user_data([1, 1, 1, 1, 0], k=1, n_initial=4)
    assert forget_user_data([1, 1, 0, 1, 1], k=2, n_initial=3)
    assert not forget_user_data([1, 1, 1, 0, 1], k=2, n_initial=3)
    assert forget_user_data([0, 1], k=0, n_initial=2)  # nothing to wait for


# ------------------------------------------------------------------------------ configuration
def test_config_defaults_are_the_papers_robot_experiments():
    assert ImproveConfig().to_dict() == {
        "n_episodes": 10,
        "n_iterations": 5,
        "adaptive": True,
        "alpha": 0.5,
        "h": 1.75,
        "window": 10,
        "k": 10,
        "n_eval": 10,
        "stop_acceptance_rate": None,
        "n_restarts": 10,
        "use_failures": False,
        "max_redraws": 10,
        "evaluation": "sample",
        "tol_per_observation": TOL_PER_OBSERVATION,
        "update": "relearn",
        "prior_mean_strength": 0.25,
        "prior_cov_strength": 5.0,
        "lambda_doubling": None,
    }


@pytest.mark.parametrize("name", ["n_episodes", "n_iterations", "window", "k", "n_restarts"])
def test_config_counts_are_positive_integers(name):
    assert getattr(ImproveConfig(**{name: 1}), name) == 1
    for bad in (0, -2, 1.5):
        with pytest.raises(ValueError) as excinfo:
            ImproveConfig(**{name: bad})
        assert str(excinfo.value) == f"{name}: expected a positive integer, got {bad!r}"


@pytest.mark.parametrize(
    "field, good, bad, message",
    [
        ("n_eval", [0, 3], [-1, 2.5], "n_eval: expected an integer >= 0, got {!r}"),
        ("max_redraws", [0, 4], [-1, 0.5], "max_redraws: expected an integer >= 0, got {!r}"),
        (
            "evaluation",
            ["sample", "mean"],
            ["best", "Mean", ""],
            "evaluation: expected one of ('sample', 'mean', 'both'), got {!r}",
        ),
        (
            "tol_per_observation",
            [None, 1e-9, 2.0],
            [0.0, -1e-3],
            "tol_per_observation: expected > 0 or None, got {!r}",
        ),
        ("h", [1e-3, 3.0], [0.0, -1.0], "h: expected a finite value > 0, got {!r}"),
        ("alpha", [0.0, 2.0], [-0.1, math.inf], "alpha: expected a finite value >= 0, got {!r}"),
        (
            "lambda_doubling",
            [None, 1, 10],
            [0, -3, 2.5, True],
            "lambda_doubling: expected a positive integer or None, got {!r}",
        ),
        (
            "update",
            ["relearn", "map"],
            ["MAP", "bic", ""],
            "update: expected one of ('relearn', 'map'), got {!r}",
        ),
        (
            "prior_mean_strength",
            [0.5, 3],
            [0.0, -1.0, math.nan],
            "mean_strength: expected a finite value > 0, got {!r}",
        ),
        (
            "prior_cov_strength",
            [0.5, 10],
            [0.0, math.inf],
            "cov_strength: expected a finite value > 0, got {!r}",
        ),
        (
            "stop_acceptance_rate",
            [None, 0.0, 0.5, 1.0],
            [-0.1, 1.5],
            "stop_acceptance_rate: expected in [0, 1], got {}",
        ),
    ],
)
def test_config_settings_name_what_they_expected_and_got(field, good, bad, message):
    for value in good:
        assert getattr(ImproveConfig(**{field: value}), field) == value
    for value in bad:
        with pytest.raises(ValueError) as excinfo:
            ImproveConfig(**{field: value})
        assert str(excinfo.value) == message.format(value)


def test_an_episode_record_is_its_fields():
    rec = EpisodeRecord(2, 0.5, None, 1e-9, 3, True, 4, 0.25, 1.2)
    assert rec.to_dict() == {
        "episode": 2,
        "oracle_success_rate": 0.5,
        "goal_acceptance_rate": None,
        "coverage": 1e-9,
        "accepted_samples": 3,
        "forgotten": True,
        "n_states": 4,
        "sample_acceptance_rate": 0.25,
        "mean_lambda": 1.2,
        "sample_oracle_success_rate": None,
        "sample_goal_acceptance_rate": None,
        "mean_oracle_success_rate": None,
        "mean_goal_acceptance_rate": None,
    }


# -------------------------------------------------------------------------------- run state
def _int_demos():
    """Two user demonstrations written as integers (a JSON file may hold them so)."""
    return [
        [[0, 0, 0, 1, 0, 0, 0], [1, 0, 0, 1, 0, 0, 0]],
        [[0, 1, 0, 1, 0, 0, 0], [1, 1, 0, 1, 0, 0, 0]],
    ]


def test_a_run_starts_from_the_users_demonstrations_and_an_alternating_g():
    """Alg. 1, lines 1-2: sigma = D_A (as floats), G = 0, 1, 0, 1, 0 for w = 5; the run draws
    from a copy of the caller's generator, which is not advanced."""
    action = two_keyframe_model()
    cfg = ImproveConfig(window=5)
    meta = {"skill": "push"}
    gen = np.random.default_rng(9)
    before = gen.bit_generator.state
    state = RunState.start(action, _int_demos(), cfg, gen, meta)
    assert state.G == [0, 1, 0, 1, 0]
    assert len(state.examples) == 2 and state.n_user == 2
    for x, d in zip(state.examples, _int_demos(), strict=True):
        assert x.dtype == np.float64
        assert_array_equal(x, d)
    assert (state.forgotten, state.episode, state.iteration) == (False, 0, 0)
    assert state.action is action and state.config is cfg
    assert state.metadata == meta and state.metadata is not meta
    assert (state.episodes, state.n_log_lines, state.lambdas, state.samples) == ([], 0, [], [])
    assert (state.done, state.stopped_early) == (False, False)
    assert gen.bit_generator.state == before and state.rng is not gen
    assert state.rng.random() == np.random.default_rng(9).random()
    seeded = RunState.start(action, _int_demos(), cfg, 9, None)
    assert seeded.metadata == {}
    assert seeded.rng.random() == np.random.default_rng(9).random()
    assert RunState.start(action, _int_demos(), ImproveConfig(window=2), 0, None).G == [0, 1]


@pytest.mark.parametrize("demos", [None, []])
def test_a_run_needs_a_user_demonstration(demos):
    with pytest.raises(ValueError) as excinfo:
        RunState.start(two_keyframe_model(), demos, ImproveConfig(), 0, None)
    assert str(excinfo.value) == "user_demos: expected at least one demonstration, got none"


def _attempt(g, oracle):
    return Attempt(np.zeros((2, 7)), np.zeros(7), g, 0.0 if g else -1.0, oracle, "done")


def test_an_episode_record_counts_the_episodes_own_samples_by_hand():
    """window 4, 3 iterations an episode: episode 2's samples are G[7:10] and lambdas[3:6]."""
    action = two_keyframe_model()
    cfg = ImproveConfig(window=4, n_iterations=3)
    state = RunState.start(action, _int_demos(), cfg, 0, None)
    assert state.episode_record([_attempt(1, True), _attempt(0, False)]) == {
        "episode": 0,
        "oracle_success_rate": 0.5,
        "goal_acceptance_rate": 0.5,
        "coverage": action.coverage(),
        "accepted_samples": 0,
        "forgotten": False,
        "n_states": 2,
        "sample_acceptance_rate": None,
        "mean_lambda": None,
        "sample_oracle_success_rate": 0.5,
        "sample_goal_acceptance_rate": 0.5,
        "mean_oracle_success_rate": None,
        "mean_goal_acceptance_rate": None,
    }
    state.G += [1, 0, 0]
    state.lambdas += [1.1, 1.2, 1.3]
    state.examples.append(np.ones((2, 7)))
    state.episode = 1
    rec = state.episode_record([_attempt(1, True), _attempt(1, False), _attempt(0, False)])
    assert rec["oracle_success_rate"] == pytest.approx(1 / 3)
    assert rec["goal_acceptance_rate"] == pytest.approx(2 / 3)
    assert rec["sample_acceptance_rate"] == pytest.approx(1 / 3)
    assert rec["mean_lambda"] == pytest.approx(1.2)
    assert rec["accepted_samples"] == 1
    state.G += [1, 1, 0]
    state.lambdas += [1.4, 1.5, 1.9]
    state.examples = state.examples[2:] + [np.ones((2, 7))] * 2
    state.forgotten, state.episode = True, 2
    rec = state.episode_record([_attempt(1, None), _attempt(1, True)])  # an oracle unknown
    assert (rec["episode"], rec["forgotten"], rec["accepted_samples"]) == (2, True, 3)
    assert rec["sample_acceptance_rate"] == pytest.approx(2 / 3)
    assert rec["mean_lambda"] == pytest.approx(1.6)
    assert (rec["oracle_success_rate"], rec["goal_acceptance_rate"]) == (None, 1.0)
    rec = state.episode_record([])  # n_eval = 0: no evaluation
    assert (rec["oracle_success_rate"], rec["goal_acceptance_rate"]) == (None, None)
    assert [e["episode"] for e in state.episodes] == [0, 1, 2, 2]


@pytest.mark.parametrize("evaluation", ["sample", "mean", "both"])
def test_an_episode_records_rates_are_those_of_its_evaluation(evaluation):
    """The record's rates are the mean path's with ``evaluation="mean"``, else the samples'; each
    evaluation's own rates are kept beside them."""
    cfg = ImproveConfig(evaluation=evaluation)
    state = RunState.start(two_keyframe_model(), _int_demos(), cfg, 0, None)
    samples = [_attempt(1, True), _attempt(0, False)]  # 1/2 succeed, 1/2 accepted; means 2/4, 3/4
    means = [_attempt(1, True), _attempt(1, False), _attempt(1, True), _attempt(0, False)]
    rec = state.episode_record(samples, means)
    primary = (0.75, 0.5) if evaluation == "mean" else (0.5, 0.5)
    assert (rec["goal_acceptance_rate"], rec["oracle_success_rate"]) == primary
    assert (rec["sample_oracle_success_rate"], rec["sample_goal_acceptance_rate"]) == (0.5, 0.5)
    assert (rec["mean_oracle_success_rate"], rec["mean_goal_acceptance_rate"]) == (0.5, 0.75)


def test_the_run_state_survives_json_exactly():
    action = two_keyframe_model()
    state = RunState.start(action, _int_demos(), ImproveConfig(window=4, k=3), 5, {"seed": 5})
    state.G += [1, 0]
    state.lambdas += [1.25, 1.5]
    state.samples += [np.full((2, 7), 0.5), np.full((2, 7), 0.25)]
    state.rng.random(3)
    state.episode, state.iteration, state.n_log_lines = 1, 2, 3
    d = json.loads(json.dumps(state.to_json()))
    assert d["config"] == state.config.to_dict() and d["rng"] == state.rng.bit_generator.state
    assert d["examples"] == _int_demos() and d["samples"][1] == np.full((2, 7), 0.25).tolist()
    back = RunState.from_json(d)
    assert back.config == state.config
    assert back.rng.random() == state.rng.random()  # the generator continues where it was
    for name in ("G", "n_user", "forgotten", "episode", "iteration", "episodes", "n_log_lines"):
        assert getattr(back, name) == getattr(state, name), name
    assert (back.lambdas, back.metadata, back.done) == ([1.25, 1.5], {"seed": 5}, False)
    for got, want in [(back.examples, state.examples), (back.samples, state.samples)]:
        assert len(got) == len(want)
        for x, y in zip(got, want, strict=True):
            assert x.dtype == np.float64
            assert_array_equal(x, y)
    assert_array_equal(back.action.mean_keyframes(), action.mean_keyframes())
    assert back.action.coverage() == action.coverage()
    # a state saved before ``samples`` existed has none; integers are read as floats
    del d["samples"]
    assert RunState.from_json(d).samples == []
    ints = RunState.from_json({**d, "examples": _int_demos(), "samples": _int_demos()})
    assert all(x.dtype == np.float64 for x in ints.examples + ints.samples)


# ------------------------------------------------------------------ the failure model by hand
XYZG = KeyframeLayout(orientation=False, extra=("gripper",))  # x, y, z, gripper: no alignment


def _shrunken_by_hand(X, failed, shrinkage):
    """Tibshirani et al.'s shrunken centroids, coordinate by coordinate with math."""
    n, n_f = len(X), sum(failed)
    out = {"fail": np.zeros(X.shape[1:]), "success": np.zeros(X.shape[1:])}
    var = np.zeros(X.shape[1:])
    for idx in np.ndindex(*X.shape[1:]):
        xs = [float(x[idx]) for x in X]
        f = [v for v, bad in zip(xs, failed, strict=True) if bad]
        s = [v for v, bad in zip(xs, failed, strict=True) if not bad]
        overall, mf, ms = sum(xs) / n, sum(f) / len(f), sum(s) / len(s)
        within = sum((v - mf) ** 2 for v in f) + sum((v - ms) ** 2 for v in s)
        var[idx] = max(within / max(n - 2, 1), 1e-6)
        for key, m, n_k in (("fail", mf, n_f), ("success", ms, n - n_f)):
            se = math.sqrt(var[idx] * (1 / n_k - 1 / n))
            t = (m - overall) / se
            out[key][idx] = overall + se * math.copysign(max(abs(t) - shrinkage, 0.0), t)
    return out["fail"], out["success"], var


def _xyzg_samples():
    rng = np.random.default_rng(11)
    X = rng.normal(size=(7, 2, 4))
    X[:3, 1, 0] -= 2.0  # the failures fall short in x
    return X, [0, None, 0, 1, 1, 1, 1]  # None (not monitored) counts as a failure


@pytest.mark.parametrize("shrinkage", [0.0, 0.5, 1.0, 3.0])
def test_failure_model_is_the_shrunken_centroids_by_hand(shrinkage):
    X, verdicts = _xyzg_samples()
    ref = np.zeros((2, 0))
    fm = FailureModel.fit(list(X), verdicts, ref, shrinkage=shrinkage, layout=XYZG)
    failed = [not v for v in verdicts]
    fail_mean, success_mean, var = _shrunken_by_hand(X, failed, shrinkage)
    assert (fm.n_failed, fm.n_executed, fm.layout) == (3, 7, XYZG)
    assert_allclose(fm.var, var, rtol=1e-12)
    assert_allclose(fm.fail_mean, fail_mean, rtol=1e-12, atol=1e-15)
    assert_allclose(fm.success_mean, success_mean, rtol=1e-12, atol=1e-15)
    if shrinkage == 0.0:  # no shrinkage: the plain class means
        assert_allclose(fm.fail_mean, X[:3].mean(axis=0), rtol=1e-12)
        assert_allclose(fm.success_mean, X[3:].mean(axis=0), rtol=1e-12)


def test_a_large_shrinkage_leaves_no_coordinate_to_steer_by():
    X, verdicts = _xyzg_samples()
    fm = FailureModel.fit(list(X), verdicts, np.zeros((2, 0)), shrinkage=1e6, layout=XYZG)
    assert_allclose(fm.fail_mean, X.mean(axis=0), rtol=1e-12)
    assert_allclose(fm.success_mean, X.mean(axis=0), rtol=1e-12)
    assert_array_equal(fm.log_ratio(X), np.zeros(7))
    assert not fm.rejects(X[0])  # a log ratio of 0 is not a rejection
    assert_array_equal(fm.rejects(X), np.zeros(7, dtype=bool))


def test_failure_model_variance_is_pooled_over_n_minus_2_and_floored():
    # three samples of one keyframe: failures at x = 0 and 2, a success at x = 5
    X = np.zeros((3, 1, 4))
    X[:, 0, 0] = [0.0, 2.0, 5.0]
    fm = FailureModel.fit(list(X), [0, 0, 1], np.zeros((1, 0)), layout=XYZG, shrinkage=0.0)
    # within-class: (0 - 1)^2 + (2 - 1)^2 = 2, over n - 2 = 1; constant coordinates: the floor
    assert_allclose(fm.var, [[2.0, 1e-6, 1e-6, 1e-6]], rtol=1e-12)
    assert_allclose(fm.fail_mean, [[1.0, 0, 0, 0]], atol=1e-15)
    assert_allclose(fm.success_mean, [[5.0, 0, 0, 0]], atol=1e-15)
    # two samples (min_failures 1): within-class 0 over max(n - 2, 1) = 1
    two = FailureModel.fit(list(X[1:]), [0, 1], np.zeros((1, 0)), min_failures=1, layout=XYZG)
    assert_allclose(two.var, np.full((1, 4), 1e-6))


def test_failure_model_needs_min_failures_and_min_successes():
    X, _ = _xyzg_samples()
    ref = np.zeros((2, 0))

    def fit(verdicts, **kw):
        return FailureModel.fit(list(X[: len(verdicts)]), verdicts, ref, layout=XYZG, **kw)

    assert fit([0, 0, 1]).n_failed == 2  # the defaults: 2 failures, 1 success
    assert fit([0, 1, 1]) is None
    assert fit([0, 0, 0]) is None
    assert fit([0, 0, 1], min_failures=3) is None
    assert fit([0, 0, 0, 1], min_failures=3).n_failed == 3
    assert fit([0, 0, 1], min_successes=2) is None
    assert fit([0, 0, 1, 1], min_successes=2).n_executed == 4
    # samples of another length or another width are left out; none left: None
    assert FailureModel.fit([np.zeros((2, 7))] * 3, [0, 0, 1], ref, layout=XYZG) is None
    assert FailureModel.fit([], [], ref, layout=XYZG) is None


def test_failure_model_puts_every_quaternion_on_the_references_hemisphere():
    """q and -q are one rotation: flipping samples' quaternions changes nothing, in the 7-D
    pose and in a layout with a quaternion and extra columns (a gripper); the caller's samples
    are left as they were."""
    rng = np.random.default_rng(4)
    for layout in (KeyframeLayout(), KeyframeLayout(extra=("gripper",))):
        D = layout.dim
        X = rng.normal(0.0, 0.05, size=(8, 2, D))
        X[:, :, 3:7] = [0.9, 0.1, -0.3, 0.3]
        X[:4, :, 3:7] = [0.8, 0.3, -0.3, 0.3]  # the failures also turned a little
        X[:, :, 3:7] /= np.linalg.norm(X[:, :, 3:7], axis=-1, keepdims=True)
        X[:4, 1, 0] += 0.2
        verdicts = [0, 0, 0, 0, 1, 1, 1, 1]
        ref = np.tile([0.9, 0.1, -0.3, 0.3], (2, 1))
        plain = FailureModel.fit(list(X), verdicts, ref, layout=layout, shrinkage=0.0)
        flipped = X.copy()
        flipped[::2, :, 3:7] *= -1
        copy = flipped.copy()
        fm = FailureModel.fit(list(flipped), verdicts, ref, layout=layout, shrinkage=0.0)
        assert_array_equal(flipped, copy)
        assert_allclose(fm.fail_mean, plain.fail_mean, atol=1e-12)
        assert_allclose(fm.success_mean, plain.success_mean, atol=1e-12)
        assert_allclose(fm.var, plain.var, rtol=1e-9)
        probe = flipped[0].copy()
        assert fm.log_ratio(probe) == pytest.approx(plain.log_ratio(X[0]))
        # the columns after the quaternion are not flipped
        if D == 8:
            assert_allclose(fm.fail_mean[:, 7], X[:4, :, 7].mean(axis=0), atol=1e-12)


@pytest.mark.parametrize(
    "args, kw, message",
    [
        ((np.zeros((2, 3)),), {}, "reference: expected shape (m, 4), got (2, 3)"),
        ((np.zeros(4),), {}, "reference: expected shape (m, 4), got (4,)"),
        ((np.zeros((2, 4)),), {"layout": XYZG}, "reference: expected shape (m, 0), got (2, 4)"),
        (
            (np.zeros((2, 4)),),
            {"shrinkage": -1.0},
            "shrinkage: expected a finite value >= 0, got -1.0",
        ),
        (
            (np.zeros((2, 4)),),
            {"shrinkage": math.inf},
            "shrinkage: expected a finite value >= 0, got inf",
        ),
        (
            (np.zeros((2, 4)),),
            {"shrinkage": math.nan},
            "shrinkage: expected a finite value >= 0, got nan",
        ),
    ],
)
def test_failure_model_fit_names_what_it_expected_and_got(args, kw, message):
    samples = [np.zeros((2, 7))] * 3
    with pytest.raises(ValueError) as excinfo:
        FailureModel.fit(samples, [0, 0, 1], *args, **kw)
    assert str(excinfo.value) == message


def test_failure_model_wants_one_verdict_per_sample():
    with pytest.raises(ValueError) as excinfo:
        FailureModel.fit([np.zeros((2, 7))] * 3, [0, 1], np.zeros((2, 4)))
    assert str(excinfo.value) == (
        "samples and verdicts: expected one verdict per sample, got 3 samples and 2 verdicts"
    )


def _toy_failure_model(fail_x=-1.0, success_x=1.0, var=0.5):
    """A hand-made model of one keyframe (x, y, z, gripper): failures at x = fail_x."""
    fail, success = np.zeros((1, 4)), np.zeros((1, 4))
    fail[0, 0], success[0, 0] = fail_x, success_x
    fail[0, 3], success[0, 3] = 0.2, -0.1
    return FailureModel(
        reference=np.zeros((1, 0)),
        fail_mean=fail,
        success_mean=success,
        var=np.array([[var, 1.0, 1.0, 2.0]]),
        n_failed=3,
        n_executed=6,
        layout=XYZG,
    )


def test_log_ratio_is_the_difference_of_the_two_gaussians_log_densities():
    from scipy.stats import norm

    fm = _toy_failure_model()
    X = np.random.default_rng(2).normal(size=(5, 1, 4))
    sd = np.sqrt(fm.var)
    want = [
        norm.logpdf(x, fm.fail_mean, sd).sum() - norm.logpdf(x, fm.success_mean, sd).sum()
        for x in X
    ]
    got = fm.log_ratio(X)
    assert isinstance(got, np.ndarray) and got.shape == (5,)
    assert_allclose(got, want, rtol=1e-10)
    one = fm.log_ratio(X[0])
    assert type(one) is float and one == pytest.approx(want[0], rel=1e-10)
    assert_array_equal(fm.rejects(X), np.array(want) > 0)
    assert fm.rejects(X[0]) is bool(want[0] > 0)
    assert fm.rejects(np.array([[-1.0, 0, 0, 0]])) is True
    # a log ratio of 0.5 (by hand: -4 x + 0.15 (gripper - 0.05)) is a rejection, alone or not
    slight = np.array([[-0.125, 0.0, 0.0, 0.05]])
    assert fm.log_ratio(slight) == pytest.approx(0.5, rel=1e-12)
    assert fm.rejects(slight) is True
    assert_array_equal(fm.rejects(np.stack([slight, -slight])), [True, False])
    assert fm.rejects(np.array([[1.0, 0, 0, 0]])) is False
    assert fm.log_ratio([[0.0, 5.0, 5.0, 0.05]]) == pytest.approx(0.0, abs=1e-12)  # midway
    with pytest.raises(ValueError) as excinfo:
        fm.log_ratio(np.zeros((2, 4)))
    assert str(excinfo.value) == "x: expected shape (..., 1, 4), got (2, 4)"


def test_sample_avoiding_failures_draws_again_while_rejected():
    """Replayed by hand with the same generator: the draws up to the first one with a log
    ratio <= 0; all rejected: 1 + max_redraws draws (10 by default), the least failure-like
    kept; a log ratio of exactly 0 is kept."""
    action = two_keyframe_model(push_x=0.0, spread=0.05)
    fail = np.array([[-0.1, 0.0, 0.1, 0.0, 1.0, 0.0, 0.0], [-0.02, 0.0, 0.05, 0.0, 1.0, 0, 0]])
    success = fail.copy()
    success[1, 0] = 0.02
    var = np.full((2, 7), 1e-3)
    fm = FailureModel(np.tile([0.0, 1.0, 0.0, 0.0], (2, 1)), fail, success, var, 5, 10)
    for seed in range(30):
        counted = DrawCounter(action, 4)
        x, n = sample_avoiding_failures(counted, 1.0, np.random.default_rng(seed), fm, 3)
        assert counted.n == min(n + 1, 4)
        replay = np.random.default_rng(seed)
        draws = [action.sample(1.0, replay) for _ in range(4)]
        lrs = [fm.log_ratio(d) for d in draws]
        want = next((i for i, lr in enumerate(lrs) if lr <= 0), None)
        if want is None:
            assert n == 4
            assert_array_equal(x, draws[int(np.argmin(lrs))])
        else:
            assert n == want
            assert_array_equal(x, draws[want])
    shifted = fail.copy()
    shifted[1, 0] += 1.0  # failures 1 m beyond x = -0.02: every x > 0.48 is rejected
    always = FailureModel(fm.reference, shifted, fail, var, 5, 10)
    far = two_keyframe_model(push_x=5.0)
    counted = DrawCounter(far, 11)
    x, n = sample_avoiding_failures(counted, 1.0, np.random.default_rng(0), always)
    assert n == 11 and counted.n == 11
    replay = np.random.default_rng(0)
    draws = [far.sample(1.0, replay) for _ in range(11)]
    assert_array_equal(x, draws[int(np.argmin([always.log_ratio(d) for d in draws]))])
    x, n = sample_avoiding_failures(DrawCounter(far, 1), 1.0, np.random.default_rng(0), always, 0)
    assert n == 1
    assert_array_equal(x, far.sample(1.0, np.random.default_rng(0)))
    tie = FailureModel(fm.reference, fail, fail, var, 5, 10)  # log ratio 0 everywhere
    x, n = sample_avoiding_failures(far, 1.0, np.random.default_rng(0), tie)
    assert n == 0
    assert_array_equal(x, far.sample(1.0, np.random.default_rng(0)))


def test_read_log_takes_the_log_or_its_run_folder(tmp_path):
    records = [{"type": "episode", "episode": 0}, {"type": "iteration", "episode": 1}]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    assert read_log(tmp_path / "log.jsonl") == records
    assert read_log(str(tmp_path)) == records
    assert read_log(tmp_path) == records


# ------------------------------------------------------ Algorithm 1, step by step, on a tiny run
TINY = ImproveConfig(
    n_episodes=3,
    n_iterations=3,
    window=4,
    k=2,
    n_eval=3,
    n_restarts=1,
    alpha=0.7,
    h=1.2,
    tol_per_observation=1e-3,
)


class BoundedPushEnv(PushEnv):
    """PushEnv that a run may reset at most ``limit`` times: one more is a :class:`Crash` (a
    BaseException, which no attempt catches), so a run that does not end fails its test."""

    def __init__(self, limit):
        super().__init__()
        self.limit, self.resets = limit, 0

    def reset(self, rng):
        self.resets += 1
        if self.resets > self.limit:
            raise Crash(f"more than {self.limit} resets: the run does not end")
        return super().reset(rng)


def _resets(cfg):
    """The object placements of a whole run: n_eval for the initial model, then per episode
    n_iterations samples and n_eval evaluations."""
    return cfg.n_eval + cfg.n_episodes * (cfg.n_iterations + cfg.n_eval)


class SeedSpyEnv(BoundedPushEnv):
    """BoundedPushEnv that notes the run generator's state after every reset."""

    def __init__(self, limit):
        super().__init__(limit)
        self.states = []

    def reset(self, rng):
        pose = super().reset(rng)
        self.states.append(rng.bit_generator.state)
        return pose


def _spy_learning(monkeypatch):
    """ActionModel.learn, recording each call's examples, keywords and model."""
    real, calls = ActionModel.learn.__func__, []

    def learn(cls, examples, **kw):
        model = real(cls, examples, **kw)
        calls.append(([np.array(x) for x in examples], kw, model))
        return model

    monkeypatch.setattr(ActionModel, "learn", classmethod(learn))
    return calls


def _eq1(r, h, alpha):
    if r in (0.0, 1.0):
        return 1 + alpha
    return 1 + alpha * (1 - math.exp(-(math.log((1 - r) / r) ** 2) / h))


def test_algorithm_1_step_by_step_on_a_tiny_run(goal_model, bad_demos, tmp_path, monkeypatch):
    """Every line of Algorithm 1 recomputed from the run's own records: r over the last w
    entries of G (line 5), lambda by Eq. 1 with this run's h and alpha (6), G and sigma (10-13),
    forgetting after the episode that sees k successes (15-16), relearning sigma with the run's
    settings and a seed drawn from the run's generator (18), the episode records."""
    cfg = TINY
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1, topology="left-right")
    calls = _spy_learning(monkeypatch)
    env, seen = SeedSpyEnv(_resets(cfg)), []
    result = self_improve(
        goal_model,
        action,
        bad_demos,
        env,
        cfg,
        rng=1,
        out_dir=tmp_path,
        progress=lambda kind, rec: seen.append((kind, rec)),
    )
    kinds = [(k, r["episode"]) for k, r in seen]
    want = [("episode", 0)]
    for e in range(1, cfg.n_episodes + 1):
        want += [("iteration", e)] * cfg.n_iterations + [("episode", e)]
    assert kinds == want
    its = [r for k, r in seen if k == "iteration"]
    eps = [r for k, r in seen if k == "episode"]
    assert result.iterations == its
    models = [action] + [m for _, _, m in calls]
    assert len(calls) == cfg.n_episodes
    G = [0, 1, 0, 1]
    sigma = [np.asarray(d) for d in bad_demos]
    n_user, forgotten, accepted = len(bad_demos), False, 0
    for e in range(1, cfg.n_episodes + 1):
        episode_its = its[(e - 1) * cfg.n_iterations : e * cfg.n_iterations]
        assert [it["iteration"] for it in episode_its] == [1, 2, 3]
        for it in episode_its:
            assert it["type"] == "iteration" and "rejected" not in it
            r = sum(G[-4:]) / 4
            assert it["r"] == pytest.approx(r, abs=1e-15)
            assert it["lambda"] == pytest.approx(_eq1(r, 1.2, 0.7), rel=1e-12)
            assert it["coverage"] == models[e - 1].coverage()
            G.append(it["g"])
            if it["g"] == 1:
                sigma.append(np.array(it["sample"]))
                accepted += 1
        if not forgotten and accepted >= cfg.k:
            sigma, forgotten = sigma[n_user:], True
        examples, kw, model = calls[e - 1]
        assert len(examples) == len(sigma)
        for x, y in zip(examples, sigma, strict=True):
            assert_array_equal(x, y)
        # the seed: the run generator's next draw after the episode's last reset
        last_reset = cfg.n_eval + (e - 1) * (cfg.n_iterations + cfg.n_eval) + cfg.n_iterations
        gen = np.random.default_rng()
        gen.bit_generator.state = env.states[last_reset - 1]
        assert kw == {
            "random_state": int(gen.integers(2**31 - 1)),
            "n_restarts": 1,
            "tol_per_observation": 1e-3,
            "layout": action.layout,
            "topology": "left-right",
        }
        rec = eps[e]
        assert (rec["episode"], rec["forgotten"]) == (e, forgotten)
        assert rec["accepted_samples"] == (len(sigma) if forgotten else len(sigma) - n_user)
        gs = [it["g"] for it in episode_its]
        assert rec["sample_acceptance_rate"] == pytest.approx(sum(gs) / 3)
        lams = [it["lambda"] for it in episode_its]
        assert rec["mean_lambda"] == pytest.approx(sum(lams) / 3)
        assert (rec["coverage"], rec["n_states"]) == (model.coverage(), model.n_states)
    assert 1 <= sum(G[4:]) and any(e["forgotten"] for e in eps) and not eps[1]["forgotten"]
    assert result.G == G
    assert len(result.examples) == len(sigma)
    for x, y in zip(result.examples, sigma, strict=True):
        assert_array_equal(x, y)
    assert result.action_model is calls[-1][2]
    assert [e.to_dict() for e in result.episodes] == eps
    assert (eps[0]["episode"], eps[0]["sample_acceptance_rate"], eps[0]["mean_lambda"]) == (
        0,
        None,
        None,
    )
    assert eps[0]["coverage"] == action.coverage() and not result.stopped_early
    # each episode's evaluation: n_eval fresh samples at lambda = 1 (not the mean path)
    log = read_log(tmp_path)
    for rec in (r for r in log if r["type"] == "episode"):
        ev = rec["evaluation"]
        assert len(ev) == cfg.n_eval
        assert rec["goal_acceptance_rate"] == pytest.approx(np.mean([a["g"] for a in ev]))
        assert rec["oracle_success_rate"] == pytest.approx(np.mean([a["oracle"] for a in ev]))
        mean = models[rec["episode"]].mean_keyframes()
        assert all(not np.allclose(a["sample"], mean) for a in ev)
    state = json.loads((tmp_path / "state.json").read_text())
    assert (state["done"], state["episode"], state["iteration"]) == (True, 4, 0)
    assert state["samples"] == [] and state["G"] == G
    # the draws replayed from the generator: each iteration's sample at its lambda, each
    # evaluation's at lambda 1, from the model in force (states after the previous reset)
    evals = {r["episode"]: r["evaluation"] for r in log if r["type"] == "episode"}

    def replay(state_index, model, lam, then_seed=False):
        gen = np.random.default_rng(1) if state_index < 0 else np.random.default_rng()
        if state_index >= 0:
            gen.bit_generator.state = env.states[state_index]
        if then_seed:  # the relearning seed is drawn first
            gen.integers(2**31 - 1)
        return model.sample(lam, gen)

    n_it, n_ev = cfg.n_iterations, cfg.n_eval
    for j, ev in enumerate(evals[0]):
        assert_allclose(ev["sample"], replay(j - 1, action, 1.0), rtol=1e-12)
    for e in range(1, cfg.n_episodes + 1):
        base = n_ev + (e - 1) * (n_it + n_ev)
        for j in range(n_it):
            it = its[(e - 1) * n_it + j]
            want = replay(base + j - 1, models[e - 1], it["lambda"])
            assert_allclose(it["sample"], want, rtol=1e-12)
        for j, ev in enumerate(evals[e]):
            want = replay(base + n_it + j - 1, models[e], 1.0, then_seed=j == 0)
            assert_allclose(ev["sample"], want, rtol=1e-12)


def test_a_run_stops_after_the_first_episode_whose_evaluation_reaches_the_rate(
    goal_model, bad_demos, tmp_path
):
    """stop_acceptance_rate 0: every evaluation reaches it (>=), but the initial model's
    (episode 0) does not stop the run; the final model is saved."""
    cfg = dataclasses.replace(TINY, stop_acceptance_rate=0.0)
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    rejecting = goal_model.with_threshold(math.inf)  # accepts nothing: a rate of exactly 0
    env = BoundedPushEnv(_resets(cfg))
    result = self_improve(rejecting, action, bad_demos, env, cfg, rng=0, out_dir=tmp_path)
    assert result.stopped_early and result.episodes[-1].goal_acceptance_rate == 0.0
    assert [e.episode for e in result.episodes] == [0, 1]
    assert len(result.iterations) == cfg.n_iterations
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (summary["done"], summary["stopped_early"]) == (True, True)
    final = ActionModel.load(tmp_path / "models" / "action_final.json")
    assert_array_equal(final.mean_keyframes(), result.action_model.mean_keyframes())
    # without an evaluation (n_eval 0) there is no acceptance rate to stop at
    cfg = dataclasses.replace(cfg, n_eval=0, n_episodes=2)
    result = self_improve(goal_model, action, bad_demos, BoundedPushEnv(_resets(cfg)), cfg, rng=0)
    assert not result.stopped_early
    assert [e.episode for e in result.episodes] == [0, 1, 2]
    for e in result.episodes:
        assert (e.goal_acceptance_rate, e.oracle_success_rate) == (None, None)


def test_a_run_that_is_not_done_has_no_final_model(goal_model, bad_demos, tmp_path):
    class Stop(Exception):
        pass

    def stop_in_episode_2(kind, rec):
        if kind == "iteration" and rec["episode"] == 2:
            raise Stop

    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    with pytest.raises(Stop):
        self_improve(
            goal_model,
            action,
            bad_demos,
            BoundedPushEnv(_resets(TINY)),
            TINY,
            0,
            tmp_path,
            progress=stop_in_episode_2,
        )
    names = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert names == [
        "action_episode_000.json",
        "action_episode_001.json",
        "action_initial.json",
        "goal.json",
    ]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["done"] is False
    state = resume_state(tmp_path, TINY)  # the folder's state, its config checked
    assert (state.episode, state.iteration, state.done) == (2, 1, False)
    (tmp_path / "summary.json").unlink()
    state = resume_state(runfolder.RunWriter(tmp_path), None)  # rewrites the summary
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    with pytest.raises(ValueError) as excinfo:
        resume_state(tmp_path, dataclasses.replace(TINY, k=3))
    assert str(excinfo.value) == f"resume: the run in {tmp_path} was started with k=2 (not 3)"


def test_the_mean_evaluation_executes_the_mean_path_n_eval_times(goal_model, bad_demos, tmp_path):
    cfg = dataclasses.replace(TINY, n_episodes=1, n_eval=4, evaluation="mean")
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    env = BoundedPushEnv(_resets(cfg))
    self_improve(goal_model, action, bad_demos, env, cfg, rng=0, out_dir=tmp_path)
    episodes = [r for r in read_log(tmp_path) if r["type"] == "episode"]
    assert [len(r["evaluation"]) for r in episodes] == [4, 4]
    for ev in episodes[0]["evaluation"]:
        assert_allclose(ev["sample"], action.mean_keyframes())


def test_a_failure_aware_run_steers_by_every_executed_sample(
    goal_model, bad_demos, tmp_path, monkeypatch
):
    """Lines 7-9 with use_failures: the failure model is fit to every sample executed so far
    (G[w:] their verdicts, the current model's mean quaternions the reference, its layout), the
    sample drawn with the run's max_redraws, and every sample kept in the state."""
    from keyframe_lfd import improve

    cfg = dataclasses.replace(TINY, use_failures=True, max_redraws=2, n_episodes=2)
    fits, draws = [], []
    real_fit, real_draw = FailureModel.fit.__func__, improve.sample_avoiding_failures

    def fit(cls, samples, verdicts, reference, **kw):
        fits.append(([np.array(s) for s in samples], list(verdicts), np.array(reference), kw))
        return real_fit(cls, samples, verdicts, reference, **kw)

    def draw(action, lam, rng, failures, max_redraws=10):
        out = real_draw(action, lam, rng, failures, max_redraws)
        draws.append((action, lam, max_redraws, out[1]))
        return out

    monkeypatch.setattr(FailureModel, "fit", classmethod(fit))
    monkeypatch.setattr(improve, "sample_avoiding_failures", draw)
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    env = BoundedPushEnv(_resets(cfg))
    result = self_improve(goal_model, action, bad_demos, env, cfg, rng=2, out_dir=tmp_path)
    its = result.iterations
    assert len(fits) == len(draws) == len(its) == 6
    for j, it in enumerate(its):
        samples, verdicts, reference, kw = fits[j]
        assert len(samples) == j
        for s, prev in zip(samples, its[:j], strict=True):
            assert_array_equal(s, prev["sample"])
        assert verdicts == [prev["g"] for prev in its[:j]]
        model, lam, max_redraws, rejected = draws[j]
        assert (model is action) is (it["episode"] == 1)  # the current model draws
        assert_allclose(reference, model.mean_keyframes()[:, 3:], atol=1e-15)
        assert kw == {"layout": action.layout}
        assert (lam, max_redraws) == (it["lambda"], 2)
        assert it["rejected"] == rejected and 0 <= rejected <= 3
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["samples"] == [it["sample"] for it in its]
    assert state["G"][cfg.window :] == [it["g"] for it in its]


def test_a_run_without_a_config_is_the_papers(goal_model, bad_demos, monkeypatch):
    """config None: ImproveConfig()'s 10 episodes of 5 samples, 10 evaluations, 10 restarts
    (relearning stubbed out: it would dominate)."""
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)
    restarts = []

    def learn(cls, examples, **kw):
        restarts.append(kw["n_restarts"])
        return action

    monkeypatch.setattr(ActionModel, "learn", classmethod(learn))
    env = BoundedPushEnv(_resets(ImproveConfig()))
    result = self_improve(goal_model, action, bad_demos, env, None, rng=0)
    assert len(result.iterations) == 50 and restarts == [10] * 10
    assert [e.episode for e in result.episodes] == list(range(11))
    assert result.G[:10] == [0, 1] * 5


def test_failure_model_shrinks_by_one_standard_error_by_default_and_keeps_a_float_reference():
    X, verdicts = _xyzg_samples()
    fm = FailureModel.fit(list(X), verdicts, np.zeros((2, 0), dtype=int), layout=XYZG)
    fail_mean, success_mean, _ = _shrunken_by_hand(X, [not v for v in verdicts], 1.0)
    assert_allclose(fm.fail_mean, fail_mean, rtol=1e-12, atol=1e-15)
    assert_allclose(fm.success_mean, success_mean, rtol=1e-12, atol=1e-15)
    assert fm.reference.dtype == np.float64
    pose = [np.zeros((1, 7)) + [0, 0, 0, 1, 0, 0, 0]] * 3
    fm = FailureModel.fit(pose, [0, 0, 1], np.array([[1, 0, 0, 0]]))
    assert fm.reference.dtype == np.float64
    assert_array_equal(fm.reference, [[1.0, 0.0, 0.0, 0.0]])


def test_among_equally_failure_like_draws_the_first_is_kept():
    """Every draw rejected with one log ratio (the only steering coordinate, z of the second
    keyframe, has no spread): the earliest of the least failure-like draws, as argmin."""
    action = two_keyframe_model(push_x=0.3, z_var=1e-300)  # z = 0.05 exactly in every draw
    means = action.mean_keyframes()
    fail, success = means.copy(), means.copy()
    fail[1, 2], success[1, 2] = 0.06, 0.0  # z = 0.05 is nearer the failures
    fm = FailureModel(np.tile([0.0, 1.0, 0.0, 0.0], (2, 1)), fail, success, np.ones((2, 7)), 3, 6)
    x, n = sample_avoiding_failures(DrawCounter(action, 4), 1.0, np.random.default_rng(8), fm, 3)
    replay = np.random.default_rng(8)
    draws = [action.sample(1.0, replay) for _ in range(4)]
    lrs = [fm.log_ratio(d) for d in draws]
    assert n == 4 and lrs[0] > 0 and len(set(lrs)) == 1
    assert not np.array_equal(draws[0], draws[-1])
    assert_array_equal(x, draws[0])


def test_failure_model_takes_samples_of_any_real_numbers():
    """Samples as exact fractions (an object array) are fit as the floats they equal."""
    X, verdicts = _xyzg_samples()
    exact = [np.array([[Fraction(v) for v in row] for row in x], dtype=object) for x in X]
    got = FailureModel.fit(exact, verdicts, np.zeros((2, 0)), layout=XYZG)
    want = FailureModel.fit(list(X), verdicts, np.zeros((2, 0)), layout=XYZG)
    for name in ("fail_mean", "success_mean", "var"):
        assert getattr(got, name).dtype == np.float64, name
        assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-12)


def test_a_run_is_seeded_with_0_by_default(goal_model, bad_demos):
    cfg = dataclasses.replace(TINY, n_episodes=1)
    action = ActionModel.learn(bad_demos, random_state=0, n_restarts=1)

    def samples(**kw):
        env = BoundedPushEnv(_resets(cfg))
        result = self_improve(goal_model, action, bad_demos, env, cfg, **kw)
        return [it["sample"] for it in result.iterations]

    default = samples()
    assert default == samples(rng=0)
    assert default != samples(rng=1)
