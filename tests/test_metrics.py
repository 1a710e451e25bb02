"""Tests of keyframe_lfd.metrics: curves, first and held episodes, intervals, paired tests."""

from __future__ import annotations

import math
import warnings
from fractions import Fraction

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
    episodes,
    episodes_to_reach,
    median,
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


def test_episodes_of_a_summary_missing_the_initial_model_or_the_episodes():
    """A run cut short has no ``episodes`` yet; one resumed from a log may lack ``initial``."""
    assert episodes({"initial": {"x": 1}}) == [{"x": 1}]
    assert episodes({"episodes": [{"x": 2}, {"x": 3}]}) == [{"x": 2}, {"x": 3}]
    assert episodes({"initial": None, "episodes": []}) == []
    assert curve({"episodes": [{"x": 2}]}, "x") == [2]


def test_the_initial_model_and_a_missing_evaluation_never_reach_the_level():
    assert episodes_to_reach([0.9, 0.5, 0.85]) == 2  # episode 0 at 0.9 does not count
    assert episodes_to_reach([0.1, None, 0.9]) == 2  # a missing evaluation is skipped
    assert episodes_to_reach([0.1, 0.79, 0.8], level=0.8) == 2  # >= the level
    assert episodes_to_reach([0.1, 0.5, None]) is None


def test_median_skips_the_missing_values():
    assert median([None, 3, 1, None, 2]) == 2.0
    m = median([4, None, 1])  # an even count: the mean of the middle two
    assert m == 2.5 and type(m) is float
    assert median([None, None]) is None
    assert median([]) is None


def test_wilson_rejects_zero_executions_with_its_message():
    for k, n in [(0, 0), (11, 10), (-1, 5), (1.5, 3), (1, 2.5)]:
        with pytest.raises(ValueError) as excinfo:
            wilson_interval(k, n)
        assert str(excinfo.value) == (
            f"expected 0 <= k <= n and n >= 1 (integers), got k={k}, n={n}"
        )


def test_wilson_stays_inside_zero_to_one_at_every_count():
    """All successes give an upper end of 1 and all failures a lower end of 0, up to rounding
    and never beyond: the formula rounds to 1.0000000000000002 at some counts (n = 11)."""
    for n in range(1, 61):
        hi = wilson_interval(n, n)[1]
        assert 1.0 - 1e-15 < hi <= 1.0
        lo = wilson_interval(0, n)[0]
        assert 0.0 <= lo < 1e-15
    assert wilson_interval(11, 11)[1] == 1.0


# eight seeds whose medians' bootstrap interval depends on the seed and on the resample count
_SEEDS = [13.0, 12.0, 79.0, 49.0, 59.0, 60.0, 71.0, 2.0]


def _scipy_interval(v, confidence, n_resamples, seed):
    ci = bootstrap(
        (np.array(v),),
        np.median,
        confidence_level=confidence,
        n_resamples=n_resamples,
        method="percentile",
        random_state=np.random.default_rng(seed),
    ).confidence_interval
    return ci.low, ci.high


def test_bootstrap_median_defaults_are_9999_resamples_seed_0_and_95_percent():
    assert_allclose(bootstrap_median(_SEEDS), _scipy_interval(_SEEDS, 0.95, 9999, 0), rtol=1e-12)
    # the data tell the defaults apart: 10000 resamples or seed 1 give another interval
    want = _scipy_interval(_SEEDS, 0.95, 9999, 0)
    assert not np.allclose(want, _scipy_interval(_SEEDS, 0.95, 10000, 0), rtol=1e-12)
    assert not np.allclose(want, _scipy_interval(_SEEDS, 0.95, 9999, 1), rtol=1e-12)


def test_bootstrap_median_passes_its_confidence_resamples_and_seed_to_scipy():
    got = bootstrap_median(_SEEDS, confidence=0.8, n_resamples=499, random_state=7)
    assert_allclose(got, _scipy_interval(_SEEDS, 0.8, 499, 7), rtol=1e-12)
    assert_allclose(got, (13.0, 65.5))  # not the 95% (12, 71) nor the 9999-resample (13, 60)


def test_bootstrap_median_of_two_values_is_an_interval():
    assert bootstrap_median([1.0, 3.0]) == _scipy_interval([1.0, 3.0], 0.95, 9999, 0)
    assert bootstrap_median([3.0, 1.0, 2.0]) == _scipy_interval([3.0, 1.0, 2.0], 0.95, 9999, 0)


def test_the_interval_of_identical_values_is_that_value_exactly():
    """No resampling: the median of four values 1e308 would overflow to inf (the mean of the
    middle two), and both ends are the first value itself, signed zero included."""
    assert bootstrap_median([1e308] * 4) == (1e308, 1e308)
    lo, hi = bootstrap_median([-0.0, 0.0, 0.0])
    assert math.copysign(1.0, lo) == math.copysign(1.0, hi) == -1.0
    assert bootstrap_median([None, None]) == (math.inf, math.inf)


def test_never_and_never_warn_of_nothing():
    """inf - inf is a tie, not an invalid value: no RuntimeWarning reaches the caller."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bootstrap_median([None, 4.0, None, 5.0, 6.0])[1] == math.inf
        out = paired_test([math.inf, 1.0, 3.0], [math.inf, 2.0, 1.0])
    assert (out["wins"], out["losses"], out["ties"]) == (1, 1, 1)


def test_metrics_take_any_real_numbers():
    """Fractions (or any numbers float() takes) are converted, not kept as Python objects."""
    third = [Fraction(1), Fraction(3), Fraction(4)]
    assert bootstrap_median(third) == bootstrap_median([1.0, 3.0, 4.0])
    want = paired_test([5.0, 10.0, 4.0], [7.0, 3.0, 1.0])
    assert paired_test([Fraction(5), Fraction(10), Fraction(4)], [7.0, 3.0, 1.0]) == want
    assert paired_test([5.0, 10.0, 4.0], [Fraction(7), Fraction(3), Fraction(1)]) == want
    assert best_threshold_correct([Fraction(-1), Fraction(2)], [False, True]) == 2
    assert best_threshold_correct(["-1.5", "2"], [False, True]) == 2


def test_a_run_that_never_got_there_loses_by_more_than_any_other():
    """The never-vs-reached seed takes the largest rank: Wilcoxon sees -1, -2, -3, +4."""
    out = paired_test([1.0, 2.0, 3.0, math.inf], [10.0, 20.0, 30.0, 4.0])
    assert (out["wins"], out["losses"], out["ties"], out["n"]) == (3, 1, 0, 4)
    assert out["p"] == pytest.approx(wilcoxon([-1.0, -2.0, -3.0, 4.0]).pvalue)
    assert out["p"] != pytest.approx(wilcoxon([-2.0, -3.0, -4.0, 1.0]).pvalue)  # it matters
    flipped = paired_test([10.0, 20.0, 30.0, 4.0], [1.0, 2.0, 3.0, math.inf])
    assert (flipped["wins"], flipped["losses"]) == (1, 3)
    assert flipped["p"] == pytest.approx(out["p"])


def test_a_loss_by_one_execution_is_a_loss_and_a_tie_is_not():
    out = paired_test([2.0, 5.0, 3.0, 1.0, 1.0, 1.0, 1.0], [1.0, 5.0, 1.0, 4.0, 5.0, 6.0, 7.0])
    assert (out["wins"], out["losses"], out["ties"]) == (4, 2, 1)
    assert out["p"] == pytest.approx(wilcoxon([1.0, 2.0, -3.0, -4.0, -5.0, -6.0]).pvalue)


def test_paired_test_rejects_sequences_of_other_lengths_or_shapes():
    with pytest.raises(ValueError) as excinfo:
        paired_test([1.0, 2.0], [1.0])
    assert str(excinfo.value) == "expected two sequences of one length, got (2,) and (1,)"
    with pytest.raises(ValueError) as excinfo:
        paired_test([[1.0, 2.0]], [[1.0, 2.0]])
    assert str(excinfo.value) == "expected two sequences of one length, got (1, 2) and (1, 2)"


@pytest.mark.parametrize("a, b", [([1.0, np.nan], [2.0, 3.0]), ([1.0, 2.0], [np.inf, np.nan])])
def test_paired_test_refuses_nan_rather_than_count_it(a, b):
    with pytest.raises(ValueError) as excinfo:
        paired_test(a, b)
    assert str(excinfo.value) == "expected numbers (inf: never got there), got NaN"


def test_best_threshold_rejects_nan_with_its_message():
    with pytest.raises(ValueError) as excinfo:
        best_threshold_correct([0.0, np.nan], [True, False])
    assert str(excinfo.value) == "log_likelihoods: expected numbers or -inf, got NaN"
    with pytest.raises(ValueError) as excinfo:
        best_threshold_correct([0.0, 1.0], [[True, False]])
    assert str(excinfo.value) == "expected two sequences of one length, got (2,) and (1, 2)"


# ------------------------------------------------------------------------------ holm, effect size
def _holm_rejects(p, alpha):
    """Holm's step-down procedure as written: reject the smallest p-values while the k-th
    smallest (k from 0) is <= alpha / (m - k)."""
    order = np.argsort(p, kind="stable")
    rejected = set()
    for k, i in enumerate(order):
        if p[i] > alpha / (len(p) - k):
            break
        rejected.add(int(i))
    return rejected


def test_holms_adjusted_p_values_reject_what_the_step_down_procedure_rejects():
    from keyframe_lfd.metrics import holm

    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.uniform(0, 0.1, rng.integers(1, 12))
        adjusted = holm(list(p))
        assert all(a >= x for a, x in zip(adjusted, p, strict=True))  # never below the raw p
        for alpha in (0.01, 0.025, 0.05):
            assert {i for i, a in enumerate(adjusted) if a <= alpha} == _holm_rejects(p, alpha)
    assert holm([0.01, None, 0.04]) == [0.02, None, 0.04]  # None: not in the family
    assert holm([0.9, 0.8]) == [1.0, 1.0]  # capped at 1


def test_the_rank_biserial_correlation_is_kerbys_simple_difference():
    from keyframe_lfd.metrics import rank_biserial

    # differences -1, -2, +3 (a - b): ranks 1, 2, 3; favourable (a lower) 1 + 2, unfavourable 3
    assert rank_biserial([1, 2, 6], [2, 4, 3]) == pytest.approx((3 - 3) / 6)
    assert rank_biserial([1, 1, 1], [2, 3, 4]) == 1.0  # a lower on every seed
    assert rank_biserial([5, 5], [5, 5]) is None  # every pair tied
    # never (inf) against a finite value: the largest rank, against a
    assert rank_biserial([math.inf, 1.0], [3.0, 2.0]) == pytest.approx((1 - 2) / 3)
    assert rank_biserial([math.inf], [math.inf]) is None
    with pytest.raises(ValueError, match="one length"):
        rank_biserial([1, 2], [1])
