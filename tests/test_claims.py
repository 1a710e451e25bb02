"""Tests of keyframe_lfd.experiments.claims: the claims table on made-up summaries whose verdicts
are known, its figures recomputed here by scipy and closed forms, not by the module."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import wilcoxon

from keyframe_lfd.experiments.claims import CLAIMS, claims_table

FIG7_BAD = ("bad a=0.5 w=5", "bad a=0.5 w=10", "bad a=1 w=5", "bad a=1 w=10", "bad non-adaptive")


def run(seed, first, n_episodes=10, initial=0.4, coverage=(1e-27, 1e-26)):
    """A run record as the aggregation writes it: reaching 80% at ``first`` (None: never)."""
    rates = [initial] + [
        0.9 if first is not None and e >= first else 0.5 for e in range(1, n_episodes + 1)
    ]
    return {
        "seed": seed,
        "oracle_success_rate": rates,
        "episode_first_80_oracle": first,
        "episode_held_80_oracle": first,  # the rates stay at 90% from there
        "coverage": list(coverage),
    }


def variant(runs):
    return {"runs": runs}


def wilson(k, n, z=1.959963984540054):
    """The Wilson score interval, written out."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def rows_by_key(summaries):
    return {r["key"]: r for r in claims_table(summaries)}


@pytest.mark.parametrize(
    ("k", "verdict"), [(20, "held"), (19, "undecided"), (13, "undecided"), (12, "not held")]
)
def test_a_rate_is_judged_by_its_wilson_interval_against_the_level(k, verdict):
    runs = [run(s, 5 if s < k else None) for s in range(20)]
    fig7 = {"variants": {v: variant(runs) for v in FIG7_BAD}}
    row = rows_by_key({"fig7": fig7})["fig7-within-10"]
    lo, hi = wilson(k, 20)
    assert row["interval"] == pytest.approx([lo, hi])
    assert row["estimate"] == k / 20 and row["n"] == 20
    assert row["verdict"] == verdict
    # the closed form agrees with the verdict: held iff lo >= 0.8, not held iff hi < 0.8
    assert (lo >= 0.8) == (verdict == "held") and (hi < 0.8) == (verdict == "not held")


def test_every_instance_means_every_setting_on_that_seed():
    # each setting fails on another seed: every setting reaches 80% on 15 of 20 seeds, but all
    # five together on 15 - 4 = ... counted here by hand
    fig7 = {"variants": {}}
    failing = {v: {i, i + 5} for i, v in enumerate(FIG7_BAD)}  # setting i fails on i and i + 5
    for v in FIG7_BAD:
        fig7["variants"][v] = variant([run(s, None if s in failing[v] else 3) for s in range(20)])
    row = rows_by_key({"fig7": fig7})["fig7-within-10"]
    assert row["estimate"] == (20 - 10) / 20  # seeds 0-9 each fail one setting


def test_a_comparison_is_wilcoxons_over_the_seeds_with_holms_correction():
    rng = np.random.default_rng(0)
    adaptive = rng.integers(1, 5, 20)  # sooner
    normal = adaptive + rng.integers(1, 4, 20)
    fig8 = {
        "variants": {
            "close-box adaptive": variant([run(s, int(a)) for s, a in enumerate(adaptive)]),
            "close-box non-adaptive": variant([run(s, int(b)) for s, b in enumerate(normal)]),
            "pour adaptive": variant([run(s, 9) for s in range(20)]),
            "pour non-adaptive": variant([run(s, None) for s in range(20)]),  # never: 11
        },
        "recognition": {},
    }
    rows = claims_table({"fig8": fig8})
    by = {r["key"]: r for r in rows}
    cb, pour = by["fig8-close-box-adaptive-faster"], by["fig8-pour-adaptive-faster"]
    assert cb["p"] == pytest.approx(wilcoxon(adaptive - normal).pvalue)
    assert pour["p"] == pytest.approx(wilcoxon(np.full(20, 9.0) - 11.0).pvalue)
    # Holm over the table's two tested comparisons (the others here have no data)
    tested = sorted(p for p in (cb["p"], pour["p"]))
    expected = {tested[0]: 2 * tested[0], tested[1]: max(2 * tested[0], tested[1])}
    for r in (cb, pour):
        assert r["p_holm"] == pytest.approx(min(1.0, expected[r["p"]]))
        assert r["verdict"] == ("held" if r["p_holm"] < 0.05 else "undecided")
    assert cb["wins"] == 20 and cb["losses"] == 0 and cb["estimate"] == 1.0
    assert cb["verdict"] == "held"
    # the same data the other way round: significant, on the other side
    fig8["variants"]["close-box adaptive"], fig8["variants"]["close-box non-adaptive"] = (
        fig8["variants"]["close-box non-adaptive"],
        fig8["variants"]["close-box adaptive"],
    )
    flipped = rows_by_key({"fig8": fig8})["fig8-close-box-adaptive-faster"]
    assert flipped["verdict"] == "not held" and flipped["estimate"] == -1.0


def test_a_claim_without_its_experiments_is_not_measured():
    rows = claims_table({})
    assert len(rows) == len(CLAIMS)
    assert all(r["verdict"] == "not measured" and r["measured"].startswith("needs") for r in rows)
    fig8 = {
        "variants": {},
        "recognition": {"close-box": {"tp": 90, "tn": 5, "fp": 3, "fn": 2, "n": 100}},
    }
    by = rows_by_key({"fig8": fig8})
    assert by["robot-sooner"]["measured"] == "needs fig7"
    assert by["fig8-close-box-adaptive-faster"]["verdict"] == "not measured"  # no such variant
    rec = by["recognition-close-box"]  # 95 of 100 against the paper's 93%
    assert rec["estimate"] == 0.95 and rec["interval"] == pytest.approx(list(wilson(95, 100)))
    assert rec["verdict"] == "undecided"  # the interval holds 93%


def test_algorithm_1_against_a_search_counts_the_baselines_held_executions():
    held_alg1 = {str(s): 5 * (s % 4 + 2) for s in range(20)}
    held_cma = {str(s): (None if s < 3 else 5) for s in range(20)}  # never on 3 seeds
    baselines = {
        "baselines": [
            {"setting": "fig8 pour", "method": "alg1", "executions_held_80": held_alg1},
            {"setting": "fig8 pour", "method": "cma-es", "executions_held_80": held_cma},
        ]
    }
    row = rows_by_key({"baselines": baselines})["alg1-vs-cma-es-fig8-pour"]
    x = np.array([held_alg1[str(s)] for s in range(20)], dtype=float)
    y = np.array([math.inf if held_cma[str(s)] is None else held_cma[str(s)] for s in range(20)])
    assert (row["wins"], row["losses"], row["ties"]) == (3, 17, 0)
    # paired_test ranks "never" beyond every finite difference: here by hand
    d = np.where(np.isinf(y), -(np.abs(x - 5).max() + 1), x - y)
    assert row["p"] == pytest.approx(wilcoxon(d).pvalue)
    assert row["verdict"] == ("not held" if row["p_holm"] < 0.05 else "undecided")


def test_the_short_table_has_one_line_per_claim_and_says_the_verdict():
    from keyframe_lfd.report.claims import claims_markdown, claims_summary_table

    runs = [run(s, 5) for s in range(20)]
    fig7 = {"variants": {v: variant(runs) for v in FIG7_BAD}}
    rows = claims_table({"fig7": fig7})
    lines = claims_summary_table(rows).splitlines()
    assert lines[0] == "| claim | verdict | measured | paper |"
    assert len(lines) == 2 + len(CLAIMS)  # the header, the rule, one line per claim
    within = next(ln for ln in lines if ln.startswith("| every instance"))
    assert "**held**" in within and "20 of 20 seeds" in within
    assert "held >= 80% from an episode <= 10 on 20 of 20" in within
    assert all(ln.count(" | ") == 3 for ln in lines[2:])  # no cell broke the table
    page = claims_markdown(rows)
    assert "Holm's correction" in page and "not measured" in page
