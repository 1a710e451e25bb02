"""Tests of keyframe_lfd.metrics: curves, first and held episodes, intervals, paired tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq
from scipy.stats import bootstrap, norm, wilcoxon

from keyframe_lfd.metrics import (
    best_threshold_correct,
    bootstrap_median,
    curve,
    episode_held,
    episodes_to_reach,
    paired_test,
    wilson_interval,
)


def test_the_held_episode_is_not_a_lucky_evaluation():
    rates = [0.1, 0.8, 0.0, 0.8, 0.9]  # episode 0 is the initial model
    assert episodes_to_reach(rates) == 1
    assert episode_held(rates) == 3
    assert episode_held([0.9, 0.9, 0.95]) == 1  # the initial model does not count
    assert episode_held([0.0, 0.8, 0.9, 0.7]) is None  # fell back at the end
    assert episode_held([0.0, 0.9, None, 0.9]) == 3  # a missing evaluation breaks the hold
    assert episode_held([0.2]) is None


def test_curve_puts_the_initial_model_first():
    summary = {"initial": {"x": 1}, "episodes": [{"x": 2}, {}]}
    assert curve(summary, "x") == [1, 2, None]


@pytest.mark.parametrize("k, n", [(8, 10), (0, 10), (10, 10), (3, 7), (1, 1), (50, 100)])
def test_wilson_inverts_the_score_test(k, n):
    """The interval is every p whose score test does not reject k/n: |k/n - p| <= z sd(p)."""
    z = norm.ppf(0.975)
    p_hat = k / n

    def score(p):
        return abs(p_hat - p) - z * math.sqrt(p * (1 - p) / n)

    lo, hi = wilson_interval(k, n)
    eps = 1e-12
    want_lo = 0.0 if k == 0 else brentq(score, eps, max(eps, p_hat - eps))
    want_hi = 1.0 if k == n else brentq(score, min(1 - eps, p_hat + eps), 1 - eps)
    assert_allclose([lo, hi], [want_lo, want_hi], atol=1e-9)


def test_wilson_of_eight_in_ten_is_about_49_to_94_percent():
    lo, hi = wilson_interval(8, 10)
    assert (round(100 * lo), round(100 * hi)) == (49, 94)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(11, 10)


def test_bootstrap_median_is_scipys_percentile_bootstrap():
    v = [3.0, 5.0, 5.0, 8.0, 10.0]
    want = bootstrap(
        (np.array(v),),
        np.median,
        n_resamples=9999,
        method="percentile",
        random_state=np.random.default_rng(0),
    ).confidence_interval
    lo, hi = bootstrap_median(v)
    assert (lo, hi) == (want.low, want.high)
    assert lo <= np.median(v) <= hi and lo in v and hi in v
    assert bootstrap_median([None, None, 4.0, None, 5.0])[1] == math.inf  # "never" is inf
    assert bootstrap_median([6.0, 6.0, 6.0]) == (6.0, 6.0)
    assert bootstrap_median([1.0]) is None


def test_paired_test_is_wilcoxon_on_the_seeds_differences():
    a = [5.0, 10.0, 15.0, 5.0, 20.0]
    b = [25.0, 30.0, 10.0, 45.0, 50.0]
    out = paired_test(a, b)
    assert (out["wins"], out["losses"], out["ties"], out["n"]) == (4, 1, 0, 5)
    assert out["p"] == pytest.approx(wilcoxon(np.subtract(a, b)).pvalue)
    never = paired_test([5.0, math.inf], [math.inf, math.inf])
    assert (never["wins"], never["ties"]) == (1, 1)
    assert paired_test([1.0, 2.0], [1.0, 2.0])["p"] is None


def _brute_best(ll: np.ndarray, o: np.ndarray) -> int:
    """Every threshold: below all, at each value (accepts what is above it), above all."""
    taus = np.r_[-np.inf, ll[np.isfinite(ll)], np.inf]
    return max(int(((ll > t) == o).sum()) for t in taus)


def test_best_threshold_matches_trying_every_threshold():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        ll = rng.integers(-3, 4, n).astype(float)  # ties on purpose
        ll[rng.random(n) < 0.2] = -np.inf
        o = rng.random(n) < 0.5
        assert best_threshold_correct(ll, o) == _brute_best(ll, o)


def test_best_threshold_by_hand():
    # separable: every verdict right
    assert best_threshold_correct([-5.0, -4.0, 1.0, 2.0], [False, False, True, True]) == 4
    # a success below a failure: one wrong at best
    assert best_threshold_correct([-5.0, 1.0, 0.0, 2.0], [False, False, True, True]) == 3
    # tied scores share a verdict; -inf can never be accepted
    assert best_threshold_correct([0.0, 0.0], [True, False]) == 1
    assert best_threshold_correct([-np.inf, -np.inf], [True, True]) == 0
    assert best_threshold_correct([], []) == 0
    with pytest.raises(ValueError, match="one length"):
        best_threshold_correct([1.0], [True, False])
    with pytest.raises(ValueError, match="NaN"):
        best_threshold_correct([np.nan], [True])
