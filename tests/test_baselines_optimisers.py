"""Tests of keyframe_lfd.baselines.optimisers: CMA-ES, PI^BB and PoWER on synthetic success
regions, their update rules piece by piece, and the ask/tell protocol's checks."""

from __future__ import annotations

import cma
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.baselines import (
    CMAES,
    METHODS,
    PIBB,
    Optimizer,
    PoWER,
    goal_reward,
    make_optimizer,
)
from synthetic_search import ROLLOUTS, UPDATES, SuccessRegion, run_search
from test_baselines_parametrisation import whitened

# Claims about the optimisers are medians over seeds. A run with a binary reward either finds the
# success region or does not (per seed, 76 % to 100 % of the runs end with a successful mean,
# depending on the optimiser), so a median over 4 seeds would hold or fail by luck: the binary
# claims use 12 seeds. Over 240 seeds the binary claim holds in 18 of 20 disjoint groups of 12
# for CMA-ES and in all 20 for PI^BB and PoWER; the clipped claim holds in all of 16 groups of 4
# for each (measured with a throwaway loop over the same functions; see also
# benchmarks/baselines_synthetic.py).
SEEDS = (0, 1, 2, 3)
SEEDS_BINARY = tuple(range(12))


def keyframe_stds(m, pos=0.01, rot=0.05):
    """Per-parameter exploration stds of m keyframes: 1 cm and 0.05 rad."""
    return np.tile([pos, pos, pos, rot, rot, rot], m)


# ---------------------------------------------------------------------------------------------
# the optimisers on synthetic success regions
# ---------------------------------------------------------------------------------------------


def problem(d, seed, **region):
    rng = np.random.default_rng(1000 + seed)
    stds = keyframe_stds(d // 6)
    start = 0.1 * rng.normal(size=d)
    return start, np.diag(stds**2), SuccessRegion.around(start, stds, rng, **region)


def success_rate_at_start(start, cov, region):
    rng = np.random.default_rng(99)
    return float(region.success(rng.multivariate_normal(start, cov, size=100_000)).mean())


def search(method, d, seed, reward_kind, n_updates, **region):
    start, cov, reg = problem(d, seed, **region)
    opts = {"reward_transform": "exp"} if (method, reward_kind) == ("power", "clipped") else {}
    opt = make_optimizer(method, start, cov, ROLLOUTS, **opts)

    def reward(X):
        return goal_reward(reg.log_likelihood(X), reg.threshold, reward_kind)

    hist = run_search(opt, reward, n_updates, np.random.default_rng(seed))
    succ = reg.success(hist.candidates.reshape(-1, d)).reshape(n_updates, -1)
    return reg, start, cov, hist, succ


# binary verdict: one keyframe (6-D), the optimum 3 exploration stds away, success region of
# radius 2.8 stds: the start mean fails and 14 % of its samples succeed.
BINARY = dict(d=6, offset=3.0, tight_radius=2.8)
# clipped log-likelihood: four keyframes (24-D), only the first keyframe's position matters
# (radius 2.5 stds, the optimum 3 stds away); the other 21 coordinates must stay within 8 stds.
# The start mean fails and 9 % of its samples succeed.
CLIPPED = dict(d=24, offset=3.0, n_tight=3, tight_radius=2.5, loose_radius=8.0)


@pytest.mark.parametrize("method", METHODS)
def test_binary_reward_concentrates_rollouts_on_the_success_region(method):
    n = UPDATES["fig8"]  # 10 updates of 5
    runs = [
        search(method, reward_kind="binary", n_updates=n, seed=s, **BINARY) for s in SEEDS_BINARY
    ]
    reg, start, cov, _, _ = runs[0]
    p0 = success_rate_at_start(start, cov, reg)
    assert 0.1 < p0 < 0.2 and not reg.success(start)[0]
    last = [float(succ[-5:].mean()) for *_, succ in runs]  # the last 25 rollouts of each run
    assert np.median(last) >= 3 * p0, (last, p0)
    final_q = [reg.q(hist.means[-1])[0] for reg, _, _, hist, _ in runs]
    assert np.median(final_q) < 1.0, final_q  # the final mean succeeds


@pytest.mark.parametrize("method", METHODS)
def test_clipped_reward_finds_the_success_region_in_24d(method):
    n = UPDATES["fig7"]  # 20 updates of 5
    runs = [search(method, reward_kind="clipped", n_updates=n, seed=s, **CLIPPED) for s in SEEDS]
    reg, start, cov, _, _ = runs[0]
    p0 = success_rate_at_start(start, cov, reg)
    q0 = reg.q(start)[0]
    assert 0.05 < p0 < 0.15 and q0 > 1.0
    final_q = [reg.q(hist.means[-1])[0] for reg, _, _, hist, _ in runs]
    assert np.median(final_q) < 1.0, final_q  # the final mean succeeds
    last = [float(succ[-5:].mean()) for *_, succ in runs]
    assert np.median(last) >= 3 * p0, (last, p0)


@pytest.mark.parametrize("method", METHODS)
def test_runs_are_reproduced_by_the_generator_alone(method):
    a = search(method, reward_kind="binary", n_updates=4, seed=7, **BINARY)[3]
    saved = np.random.get_state()  # noqa: NPY002 - the legacy generator is what is checked
    np.random.seed(123)  # noqa: NPY002 - the global generator plays no part
    b = search(method, reward_kind="binary", n_updates=4, seed=7, **BINARY)[3]
    np.random.set_state(saved)  # noqa: NPY002
    assert_array_equal(a.candidates, b.candidates)
    assert_array_equal(a.means, b.means)


# ---------------------------------------------------------------------------------------------
# the optimisers, piece by piece
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_protocol_shapes(method):
    d = 12
    cov = np.diag(keyframe_stds(2) ** 2)
    opt = make_optimizer(method, np.zeros(d), cov, n_rollouts=5)
    assert isinstance(opt, Optimizer)
    assert opt.n_rollouts == 5 and opt.dim == d
    X = opt.ask(np.random.default_rng(0))
    assert X.shape == (5, d)
    assert_allclose(opt.mean, np.zeros(d))
    assert_allclose(opt.covariance, cov, rtol=1e-3)
    opt.tell(X, np.arange(5.0))
    assert opt.mean.shape == (d,) and opt.covariance.shape == (d, d)
    assert not np.allclose(opt.mean, 0.0)


def test_cmaes_is_pycma_with_the_documented_start():
    stds = keyframe_stds(2)
    opt = CMAES(np.ones(12), np.diag(stds**2), n_rollouts=5)
    assert isinstance(opt.es, cma.CMAEvolutionStrategy)
    assert opt.es.popsize == 5
    assert opt.sigma == 1.0  # sigma0 = 1 in units of the model's stds
    # the initial distribution is N(x0, diag(stds^2)): 1 cm and 0.05 rad
    assert_allclose(np.sqrt(np.diag(opt.covariance)), stds, rtol=1e-4)
    state = np.random.get_state()[1].copy()  # noqa: NPY002 - pycma's default generator
    X = opt.ask(np.random.default_rng(0))
    opt.tell(X, np.array([0.0, 3.0, 1.0, 2.0, 4.0]))
    assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002 - untouched
    # pycma minimises -rewards: the new mean recombines the two highest rewards, X[4] and X[1]
    w = np.asarray(opt.es.sp.weights)[:2]
    assert_allclose(opt.mean, w[0] * X[4] + w[1] * X[1])
    with pytest.raises(ValueError, match="popsize"):
        CMAES(np.ones(12), np.diag(stds**2), options={"popsize": 8})
    with pytest.raises(ValueError, match="n_rollouts"):
        CMAES(np.ones(12), np.diag(stds**2), n_rollouts=1)


def test_cmaes_covariance_is_what_it_samples():
    rng = np.random.default_rng(5)
    # no mirrors: a repeated ask then draws independent samples of one distribution
    cov0 = np.diag([1e-4, 4e-4, 1e-2, 4e-2])
    opt = CMAES(np.zeros(4), cov0, n_rollouts=5, options={"CMA_mirrors": 0})
    for _ in range(6):
        X = opt.ask(rng)
        opt.tell(X, -np.sum(X**2 / np.diag(cov0) * [1, 2, 3, 4], axis=1))
    assert not np.allclose(opt.covariance, cov0, rtol=0.1)  # it has adapted
    draws = np.concatenate([opt.ask(rng) for _ in range(2000)])
    z = (draws.mean(axis=0) - opt.mean) / np.sqrt(np.diag(opt.covariance) / len(draws))
    assert np.all(np.abs(z) < 4), z
    # 10^4 draws: whitened entries have standard errors of ~0.01-0.014
    assert_allclose(whitened(np.cov(draws, rowvar=False), opt.covariance), np.eye(4), atol=0.06)


def test_pibb_update_rules():
    cov0 = np.diag([1.0, 4.0])
    opt = PIBB(np.zeros(2), cov0, n_rollouts=3, eliteness=10.0, min_std_ratio=0.1)
    X = opt.ask(np.random.default_rng(0))
    r = np.array([0.0, 1.0, 0.5])
    opt.tell(X, r)
    w = np.exp(-10.0 * (1.0 - r))
    w /= w.sum()
    assert_allclose(opt.last_weights, w)
    assert_allclose(opt.mean, w @ X)
    var = np.maximum(w @ X**2, 0.01 * np.diag(cov0))  # about the OLD mean 0, floored
    assert_allclose(opt.covariance, np.diag(var))
    # equal rewards: uniform weights
    X = opt.ask(np.random.default_rng(1))
    old = opt.mean
    opt.tell(X, np.zeros(3))
    assert_allclose(opt.last_weights, np.full(3, 1 / 3))
    assert_allclose(opt.mean, X.mean(axis=0))
    assert_allclose(np.diag(opt.covariance), np.maximum(((X - old) ** 2).mean(0), [0.01, 0.04]))


def test_pibb_floor_keeps_the_covariance_from_collapsing():
    cov0 = np.diag([1.0, 4.0, 9.0])
    for update in ("diagonal", "full"):
        opt = PIBB(np.zeros(3), cov0, n_rollouts=5, covariance_update=update, min_std_ratio=0.2)
        rng = np.random.default_rng(2)
        for _ in range(30):  # one winner per batch: the weights sit on a single sample
            X = opt.ask(rng)
            opt.tell(X, np.eye(5)[0])
        w = whitened(opt.covariance, cov0)
        assert np.linalg.eigvalsh(w).min() >= 0.2**2 - 1e-12
    opt = PIBB(np.zeros(3), cov0, covariance_update="none")
    X = opt.ask(np.random.default_rng(0))
    opt.tell(X, np.arange(5.0))
    assert_array_equal(opt.covariance, cov0)


def test_power_keeps_the_best_rollouts_and_averages_them():
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3, n_best=4)
    rng = np.random.default_rng(3)
    X1 = opt.ask(rng)
    opt.tell(X1, np.zeros(3))  # no success yet: the mean stays
    assert_array_equal(opt.mean, np.zeros(2))
    X2 = opt.ask(rng)
    opt.tell(X2, np.array([1.0, 0.0, 2.0]))
    mem_x, mem_r = opt.memory
    # the best four of six; the tie at 0 goes to the most recent rollout (X2[1])
    assert_array_equal(mem_r, [2.0, 1.0, 0.0, 0.0])
    assert_array_equal(mem_x[:3], X2[[2, 0, 1]])
    assert_allclose(opt.mean, (2 * X2[2] + X2[0]) / 3)  # sum R theta / sum R
    assert_array_equal(opt.covariance, np.eye(2))  # fixed exploration
    X3 = opt.ask(rng)
    opt.tell(X3, np.array([0.5, 0.0, 0.0]))
    mem_x, mem_r = opt.memory
    assert_array_equal(mem_r, [2.0, 1.0, 0.5, 0.0])
    assert_allclose(opt.mean, (2 * X2[2] + X2[0] + 0.5 * X3[0]) / 3.5)


def test_power_rewards_of_any_sign_need_the_exp_transform():
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3)
    X = opt.ask(np.random.default_rng(0))
    with pytest.raises(ValueError, match="rewards.*>= 0.*-2.*index 1"):
        opt.tell(X, np.array([0.0, -2.0, 1.0]))
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3, reward_transform="exp", eliteness=10.0)
    X = opt.ask(np.random.default_rng(0))
    r = np.array([-30.0, -2.0, -10.0])
    opt.tell(X, r)
    R = np.exp(-10.0 * (-2.0 - r) / 28.0)
    assert_allclose(opt.mean, R @ X / R.sum())


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def test_unknown_method_is_named():
    with pytest.raises(ValueError, match="unknown method 'reinforce'"):
        make_optimizer("reinforce", np.zeros(3), np.eye(3))
    assert isinstance(make_optimizer("CMA-ES", np.zeros(3), np.eye(3)), CMAES)


@pytest.mark.parametrize("method", METHODS)
def test_nan_reward_is_named(method):
    opt = make_optimizer(method, np.zeros(3), np.eye(3))
    X = opt.ask(np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"rewards.*NaN.*index 2"):
        opt.tell(X, np.array([1.0, 0.0, np.nan, 0.0, 1.0]))
    with pytest.raises(ValueError, match=r"rewards.*inf"):
        opt.tell(X, np.array([1.0, 0.0, np.inf, 0.0, 1.0]))
    with pytest.raises(ValueError, match="rewards: expected shape"):
        opt.tell(X, np.zeros(4))
    with pytest.raises(ValueError, match="candidates"):
        opt.tell(X + 1.0, np.zeros(5))
    opt.tell(X, np.zeros(5))  # the refused tells changed nothing; this one is accepted
    with pytest.raises(ValueError, match="ask"):
        opt.tell(X, np.zeros(5))  # nothing pending


@pytest.mark.parametrize(
    ("mean", "cov", "match"),
    [
        (np.zeros(3), np.eye(2), "covariance"),
        (np.zeros(3), -np.eye(3), "positive definite"),
        (np.zeros(3), np.triu(np.ones((3, 3))), "symmetric"),
        (np.array([0.0, np.nan, 0.0]), np.eye(3), "mean"),
    ],
)
def test_bad_start_is_refused(mean, cov, match):
    for method in METHODS:
        with pytest.raises(ValueError, match=match):
            make_optimizer(method, mean, cov)
