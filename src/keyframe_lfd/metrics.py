"""The figures read off a run's episodes: its curves, the first and the held episode at a
level, medians over seeds, and how uncertain each is.

A run's curve of a quantity is the value of each episode's evaluation, episode 0 (the initial
model) first, as ``summary.json`` lists them (``initial``, then ``episodes``). Every report,
plot and experiment table reads them through these functions, so each figure is defined once.

Uncertainty: a success rate of ``k`` in ``n`` executions carries its Wilson score interval
(:func:`wilson_interval`, good at small ``n`` and at 0 or 1, where the normal interval is not);
a median over seeds carries a percentile bootstrap interval over the seeds
(:func:`bootstrap_median`, ``scipy.stats.bootstrap``, seeded so that a report is reproducible);
two methods run on the same seeds are compared by a paired test over the seeds
(:func:`paired_test`, Wilcoxon's signed-rank test, with :func:`rank_biserial` its effect
size); a table of such tests is corrected for its number by :func:`holm`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "SUCCESS_LEVEL",
    "best_threshold_correct",
    "bootstrap_median",
    "curve",
    "episode_held",
    "episodes",
    "episodes_to_reach",
    "holm",
    "median",
    "paired_test",
    "rank_biserial",
    "wilson_interval",
]

#: The level the paper calls a successful model ("a successful (>= 80%) state", Sec. V-A).
SUCCESS_LEVEL = 0.8


def episodes(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The episode records of a run summary, episode 0 (the initial model) first."""
    initial = summary.get("initial")
    return ([dict(initial)] if initial else []) + [dict(e) for e in summary.get("episodes", [])]


def curve(summary: Mapping[str, Any], key: str) -> list[Any]:
    """One quantity per episode (e.g. ``"oracle_success_rate"``), episode 0 first; None where
    an episode does not have it."""
    return [e.get(key) for e in episodes(summary)]


def episodes_to_reach(rates: Sequence[float | None], level: float = SUCCESS_LEVEL) -> int | None:
    """The first episode (1-based; index 0 is the initial model) whose rate is >= ``level``;
    None if none is."""
    for e, r in enumerate(rates):
        if e >= 1 and r is not None and r >= level:
            return e
    return None


def median(values: Sequence[float | None]) -> float | None:
    """The median of the values that are not None; None if there are none."""
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def episode_held(rates: Sequence[float | None], level: float = SUCCESS_LEVEL) -> int | None:
    """The first episode (>= 1) from which every later evaluation stays >= ``level``; None if
    the last one is below it (or missing). A run that reaches the level once, by a lucky
    evaluation, and falls back is not held there: 0.8, 0.0, 0.8, 0.9 (episodes 1-4) holds from
    episode 3."""
    held = None
    for e in range(len(rates) - 1, 0, -1):
        r = rates[e]
        if r is None or r < level:
            break
        held = e
    return held


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``k / n``.

    ``(p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)``, ``z`` the normal
    quantile of ``(1 + confidence) / 2``.

    Raises
    ------
    ValueError
        ``n < 1`` or ``k`` outside ``[0, n]``.
    """
    if int(n) != n or n < 1 or int(k) != k or not 0 <= k <= n:
        raise ValueError(f"expected 0 <= k <= n and n >= 1 (integers), got k={k}, n={n}")
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + confidence / 2))
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    denom = 1 + z * z / n
    return float(max(0.0, (centre - half) / denom)), float(min(1.0, (centre + half) / denom))


def bootstrap_median(
    values: Sequence[float | None],
    confidence: float = 0.95,
    n_resamples: int = 9999,
    random_state: int = 0,
) -> tuple[float, float] | None:
    """A percentile bootstrap interval of the median over seeds (``scipy.stats.bootstrap``).

    ``None`` values stand for "never" (beyond the budget) and count as ``inf``, so an interval
    may reach ``inf``. None if fewer than two values.
    """
    v = np.array([np.inf if x is None else x for x in values], dtype=float)
    if v.size < 2:
        return None
    if np.all(v == v[0]):
        return float(v[0]), float(v[0])
    with np.errstate(invalid="ignore"):  # "never" (inf) in a resample: scipy's spread is NaN
        res = _bootstrap(v, confidence, n_resamples, random_state)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _bootstrap(v: np.ndarray, confidence: float, n_resamples: int, random_state: int) -> Any:
    from scipy.stats import bootstrap

    return bootstrap(
        (v,),
        np.median,
        confidence_level=confidence,
        n_resamples=n_resamples,
        method="percentile",
        random_state=np.random.default_rng(random_state),
        vectorized=True,
    )


def paired_test(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Compare two methods run on the same seeds (``a[i]`` and ``b[i]`` of seed ``i``):
    Wilcoxon's signed-rank test (two-sided, exact for few seeds) on the differences.

    Returns
    -------
    dict
        ``n`` (seeds), ``wins`` / ``losses`` / ``ties`` of ``a`` against ``b`` (``a < b`` is a
        win: fewer executions), ``p`` (None when every pair ties).
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"expected two sequences of one length, got {x.shape} and {y.shape}")
    if np.isnan(x).any() or np.isnan(y).any():  # else NaN - y would count as a win
        raise ValueError("expected numbers (inf: never got there), got NaN")
    with np.errstate(invalid="ignore"):  # inf - inf: both never got there, a tie (below)
        d = x - y
    finite = np.isfinite(d)
    # a run that never got there against one that did: a loss or a win by more than any other
    big = np.nanmax(np.abs(d[finite])) + 1 if finite.any() else 1.0
    d = np.where(finite, d, np.where(np.isinf(x) & ~np.isinf(y), big, -big))
    d = np.where(np.isinf(x) & np.isinf(y), 0.0, d)
    out: dict[str, Any] = {
        "n": int(d.size),
        "wins": int((d < 0).sum()),
        "losses": int((d > 0).sum()),
        "ties": int((d == 0).sum()),
        "p": None,
    }
    if (d != 0).any():
        from scipy.stats import wilcoxon

        out["p"] = float(wilcoxon(d[d != 0]).pvalue)
    return out


def best_threshold_correct(log_likelihoods: Sequence[float], oracle: Sequence[bool]) -> int:
    """How many verdicts the best single threshold on these log-likelihoods gets right.

    The verdict of a threshold ``tau`` is ``log_likelihood > tau``, as the goal model's
    ``monitor``; over every ``tau`` (below all, between any two, above all), the most verdicts
    that agree with the oracle. An upper bound on what any threshold rule could do with one goal
    model: when it is low, the model's log-likelihood does not separate the successes from the
    failures, whatever its threshold.

    Parameters
    ----------
    log_likelihoods : sequence of float, shape (n,)
        ``-inf`` (an execution the model cannot score) is rejected by every threshold.
    oracle : sequence of bool, shape (n,)

    Returns
    -------
    int
        In [max(successes, failures), n].
    """
    ll = np.asarray(log_likelihoods, dtype=float)
    o = np.asarray(oracle, dtype=bool)
    if ll.shape != o.shape or ll.ndim != 1:
        raise ValueError(f"expected two sequences of one length, got {ll.shape} and {o.shape}")
    if np.isnan(ll).any():
        raise ValueError("log_likelihoods: expected numbers or -inf, got NaN")
    order = np.argsort(ll, kind="stable")
    ll, o = ll[order], o[order]
    # a threshold just below the i-th distinct value rejects everything before it
    cut = np.r_[0, np.flatnonzero(ll[1:] > ll[:-1]) + 1, ll.size]  # no inf - inf
    failures_below = np.r_[0, np.cumsum(~o)][cut]
    successes_above = int(o.sum()) - np.r_[0, np.cumsum(o)][cut]
    correct = failures_below + successes_above
    if ll.size and ll[0] == -np.inf:  # -inf is rejected by every threshold: never "above"
        correct = correct[1:]
    return int(correct.max())


def rank_biserial(a: Sequence[float], b: Sequence[float]) -> float | None:
    """The matched-pairs rank-biserial correlation of ``a`` against ``b`` (Kerby, "The simple
    difference formula", Comprehensive Psychology 3, 2014): the share of the signed-rank sum of
    the nonzero differences ``a - b`` that is negative (``a`` lower: fewer executions, an
    earlier episode) minus the share that is positive, in [-1, 1]; None when every pair ties.
    ``inf`` (never got there) ranks beyond every finite difference, as in :func:`paired_test`."""
    from scipy.stats import rankdata

    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"expected two sequences of one length, got {x.shape} and {y.shape}")
    with np.errstate(invalid="ignore"):
        d = x - y
    both = np.isinf(x) & np.isinf(y)
    finite = np.isfinite(d)
    big = np.nanmax(np.abs(d[finite])) + 1 if finite.any() else 1.0
    d = np.where(finite, d, np.where(np.isinf(x), big, -big))
    d = np.where(both, 0.0, d)
    d = d[d != 0]
    if d.size == 0:
        return None
    r = rankdata(np.abs(d))
    return float((r[d < 0].sum() - r[d > 0].sum()) / r.sum())


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment of a family of p-values (None: no test, left out of the
    family and returned as None): the i-th smallest of ``m`` is multiplied by ``m - i + 1``, made
    monotone, capped at 1. A hypothesis is rejected at level ``alpha`` when its adjusted p-value
    is below ``alpha``; the family-wise error rate stays at ``alpha``."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    order = sorted(idx, key=lambda i: pvalues[i])
    m = len(order)
    out: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * float(pvalues[i])))
        out[i] = running
    return out
