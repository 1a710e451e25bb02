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


def _full_summaries():
    """fig7, fig8 and baselines summaries with every line the claims read: seeds 0-19,
    made-up but deterministic."""
    rng = np.random.default_rng(7)
    fig7 = {"variants": {}}
    for v in FIG7_BAD + tuple(x.replace("bad", "good", 1) for x in FIG7_BAD):
        adaptive = "non-adaptive" not in v
        fig7["variants"][v] = variant(
            [
                run(s, int(rng.integers(1, 4)) if adaptive else int(rng.integers(3, 7)),
                    n_episodes=20, initial=0.4,
                    coverage=(10.0 ** -rng.uniform(27, 28), 10.0 ** -rng.uniform(24, 26)
                              if adaptive else 10.0 ** -rng.uniform(28, 29)))
                for s in range(20)
            ]
        )  # fmt: skip
    fig8 = {"variants": {}, "recognition": {
        "close-box": {"tp": 900, "tn": 950, "fp": 50, "fn": 100, "n": 2000},
        "pour": {"tp": 500, "tn": 1400, "fp": 60, "fn": 40, "n": 2000}}}  # fmt: skip
    for v, first in (("close-box adaptive", 3), ("close-box non-adaptive", 5),
                     ("close-box adaptive, stiff arm", 4), ("pour adaptive", None),
                     ("pour non-adaptive", None)):  # fmt: skip
        runs = []
        for s in range(20):
            r = run(s, first, initial=0.0, coverage=(1e-26, 1e-25))
            r["evaluations"] = {
                "mean": {"episode_first_80_oracle": None if first is None else first + 1}
            }
            runs.append(r)
        fig8["variants"][v] = variant(runs)
    held = lambda f: {str(s): f(s) for s in range(20)}  # noqa: E731
    methods = (
        ("alg1", lambda s: 25),
        ("cma-es", lambda s: 5),
        ("power", lambda s: None if s % 2 else 25),  # never on odd seeds
    )
    baselines = {"baselines": [
        {"setting": st, "method": m, "executions_held_80": held(f)}
        for st in ("fig7 close-box", "fig8 close-box", "fig8 pour")
        for m, f in methods
    ]}  # fmt: skip
    return {"fig7": fig7, "fig8": fig8, "baselines": baselines}


def test_every_claim_of_the_full_table_is_its_figures_recomputed_here():
    S = _full_summaries()
    rows = claims_table(S)
    by = {r["key"]: r for r in rows}
    assert len(rows) == len(CLAIMS) and not [r for r in rows if r["verdict"] == "not measured"]
    # a rate row, every field
    r = by["fig8-close-box-adaptive-within-10"]
    lo, hi = wilson(20, 20)
    assert r["measured"] == (
        f">= 80% within 10 episodes: 20 of 20 seeds (100%, 95% CI {100 * lo:.0f}-{100 * hi:.0f}%)"
    )
    assert (r["kind"], r["paper"], r["test"], r["n"], r["level"], r["p"]) == (
        "rate", "successful", "Wilson interval against 80%", 20, 0.8, None)  # fmt: skip
    assert r["verdict"] == "held" and r["held_within_10"] == 20
    assert by["fig8-pour-adaptive-within-10"]["verdict"] == "not held"
    assert by["fig8-pour-adaptive-within-10"]["held_within_10"] == 0
    pour3 = by["fig8-pour-adaptive-episodes"]
    assert pour3["level"] == 0.5 and pour3["test"] == "Wilson interval against 50%"
    assert pour3["measured"].startswith(">= 80% within 3 episodes: 0 of 20 seeds")
    assert by["fig8-pour-non-adaptive-episodes"]["measured"].startswith(">= 80% within 4 episodes")
    # recognition: (tp + tn) / n against the paper's
    rec = by["recognition-close-box"]
    assert rec["estimate"] == 1850 / 2000 and rec["paper"] == "93%"
    assert rec["measured"].startswith("goal model's verdict = oracle's on 1850 of 2000 monitored")
    assert (
        by["recognition-pour"]["estimate"] == 1900 / 2000
        and by["recognition-pour"]["paper"] == "91%"
    )
    # a comparison row: adaptive 3 against non-adaptive 5 on every seed
    c = by["fig8-close-box-adaptive-faster"]
    assert c["measured"] == (
        "first episode >= 80%: median 3 vs 5 over 20 seeds; 20 lower, 0 higher, 0 tied"
    )
    assert c["mean_path"] == "mean path: median 4 vs 6"
    assert c["p"] == pytest.approx(wilcoxon(np.full(20, -2.0)).pvalue)
    assert (c["wins"], c["losses"], c["ties"], c["estimate"]) == (20, 0, 0, 1.0)
    assert c["median_difference_ci"] == [-2.0, -2.0] and c["on_claims_side"] is True
    assert c["test"] == "Wilcoxon signed-rank, paired over seeds; Holm across the table"
    # never reached counts one episode beyond the budget: pour 11 against 11, all tied
    assert by["fig8-pour-adaptive-faster"]["measured"].startswith(
        "first episode >= 80%: median 11 vs 11"
    )
    assert by["fig8-pour-adaptive-faster"]["p"] is None
    assert by["fig8-pour-adaptive-faster"]["mean_path"] == "mean path: median 11 vs 11"
    # the robot against the simulation: fig8 3 against fig7's a=0.5 w=10 per seed
    fig7_first = [
        r["episode_first_80_oracle"] for r in S["fig7"]["variants"]["bad a=0.5 w=10"]["runs"]
    ]
    sooner = by["robot-sooner"]
    assert sooner["p"] == pytest.approx(paired(np.full(20, 3.0), np.array(fig7_first, dtype=float)))
    start = by["robot-worse-start"]  # 0% against 40% on every seed: lower, as claimed
    assert start["wins"] == 20 and start["on_claims_side"] is True
    # coverage: log10 of the initial (reason 1) and of the final model (Fig. 7b, c)
    cov = by["reason-covariance"]
    x = np.full(20, -26.0)
    y = np.log10([r["coverage"][0] for r in S["fig7"]["variants"]["bad a=0.5 w=10"]["runs"]])
    assert cov["p"] == pytest.approx(paired(x, y)) and cov["on_claims_side"] is True
    fin = by["fig7-coverage-bad"]
    x = np.log10([r["coverage"][-1] for r in S["fig7"]["variants"]["bad a=0.5 w=10"]["runs"]])
    y = np.log10([r["coverage"][-1] for r in S["fig7"]["variants"]["bad non-adaptive"]["runs"]])
    assert fin["p"] == pytest.approx(paired(x, y)) and fin["on_claims_side"] is True
    assert by["reason-compliance"]["measured"].startswith(
        "first episode >= 80% (compliant vs stiff): median 3 vs 4 over 20 seeds"
    )
    # Algorithm 1 against the searches: 25 against 5 (losses), against 25 / never
    cma = by["alg1-vs-cma-es-fig8-pour"]
    assert (cma["wins"], cma["losses"]) == (0, 20) and cma["verdict"] == "not held"
    pw = by["alg1-vs-power-fig7-close-box"]
    assert (pw["wins"], pw["losses"], pw["ties"]) == (10, 0, 10)
    # Holm across the comparisons, recomputed here
    comps = [r for r in rows if r.get("kind") == "comparison"]
    ps = [r["p"] for r in comps]
    from keyframe_lfd.metrics import holm

    assert [r["p_holm"] for r in comps] == holm(ps)
    for r in comps:
        side = "held" if r["on_claims_side"] else "not held"
        assert r["verdict"] == (
            side if r["p_holm"] is not None and r["p_holm"] < 0.05 else "undecided"
        )
    # a stricter level turns the significant ones undecided
    strict = {r["key"]: r for r in claims_table(S, alpha=1e-12)}
    assert all(strict[r["key"]]["verdict"] == "undecided" for r in comps)


def paired(x, y):
    d = np.asarray(x, dtype=float) - np.asarray(y, dtype=float)
    d = d[d != 0]
    return wilcoxon(d).pvalue if d.size else None


def test_the_good_model_stays_only_if_no_evaluation_drops_below_80_percent():
    runs = [run(s, 1, initial=1.0) for s in range(20)]
    runs[3]["oracle_success_rate"][4] = 0.7  # one evaluation below 80% on one seed
    runs[5]["oracle_success_rate"][2] = 0.8  # exactly 80% is not below
    fig7 = {"variants": {v.replace("bad", "good", 1): variant(runs) for v in FIG7_BAD}}
    fig7["variants"].update({v: variant(runs) for v in FIG7_BAD})
    row = rows_by_key({"fig7": fig7})["fig7-good-stays"]
    assert row["estimate"] == 19 / 20 and row["measured"].startswith(
        "no evaluation below 80% in any setting: 19 of 20 seeds"
    )


def test_a_coverage_of_zero_is_minus_infinity_and_a_missing_mean_path_is_left_out():
    from keyframe_lfd.experiments.claims import _log_cov, _mean_path_first

    assert _log_cov({"coverage": [0.0, 1e-3]}, 0) == -math.inf
    assert _log_cov({"coverage": [0.0, 1e-3]}, -1) == pytest.approx(-3.0)
    r = run(0, None, n_episodes=10)
    assert _mean_path_first(r) is None
    r["evaluations"] = {"mean": {"episode_first_80_oracle": None}}
    assert _mean_path_first(r) == 11.0
    r["evaluations"] = {"mean": {"episode_first_80_oracle": 4}}
    assert _mean_path_first(r) == 4.0
