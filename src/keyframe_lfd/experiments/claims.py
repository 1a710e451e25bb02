"""The paper's claims, and ours, as tested statements over seeds (issue 43).

:func:`claims_table` reads the summaries of ``fig7``, ``fig8`` and ``baselines`` (what
``keyframe-lfd experiment`` writes; any of them may be missing) and gives one row per claim:
what the paper says, what we measured, the test behind the verdict, and the verdict, *held*,
*not held* or *undecided*; a claim whose experiment is missing is *not measured*.

Two kinds of claims, two kinds of test:

- **Rates** (a share of seeds, or the goal model's accuracy over executions) are judged by their
  95% Wilson interval against the claim's level: *held* if the whole interval is at or above it,
  *not held* if the whole interval is below it, *undecided* if it holds the level. (With 20
  seeds, 20 of 20 is held against 80%, 19 of 20 undecided, 12 of 20 or fewer not held.)
- **Comparisons** of two lines run on the same seeds are paired over the seeds: Wilcoxon's
  signed-rank test (two-sided; :func:`keyframe_lfd.metrics.paired_test`) of the per-seed values,
  with the rank-biserial correlation as the effect size and the bootstrap interval of the median
  paired difference. Holm's correction runs across the table's comparisons
  (:func:`keyframe_lfd.metrics.holm`): *held* if the adjusted p < 0.05 in the claim's direction,
  *not held* if in the other, *undecided* otherwise.

Every claim about the paper's figures is judged on the paper's evaluation, samples of each
episode's model at lambda = 1 (the runs' ``oracle_success_rate``); the deployed model's (its mean
path) is given beside it where the runs have it. "Reached 80%" is the first episode whose
evaluation is >= 80% (:func:`keyframe_lfd.metrics.episodes_to_reach`); a run that never got
there counts as one episode beyond its budget. The comparison of Algorithm 1 with the searches
counts executions until the mean path's evaluation holds >= 80%, as the baselines experiment
does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from keyframe_lfd.metrics import (
    SUCCESS_LEVEL,
    bootstrap_median,
    holm,
    paired_test,
    rank_biserial,
    wilson_interval,
)
from keyframe_lfd.paper import PAPER

__all__ = ["ALPHA", "CLAIMS", "Claim", "claims_table"]

#: The family-wise level of the table's comparisons (Holm).
ALPHA = 0.05

Summaries = Mapping[str, Mapping[str, Any]]


@dataclass(frozen=True)
class Claim:
    """One row of the table.

    Attributes
    ----------
    key : str
        A stable name.
    source : str
        ``"paper"`` (with where it says so) or ``"ours"``.
    text : str
        The claim, in the paper's words where it has them.
    needs : tuple of str
        The experiments whose summaries it rests on.
    measure : callable
        ``measure(summaries=...) -> dict``, the row's figures (a ``_measure_*`` function with
        its claim's arguments bound).
    """

    key: str
    source: str
    text: str
    needs: tuple[str, ...]
    measure: Callable[[Summaries], dict[str, Any]]


# ------------------------------------------------------------------------------ per-seed values
def _runs(summaries: Summaries, experiment: str, variant: str) -> dict[int, Mapping[str, Any]]:
    variants = summaries[experiment].get("variants", {})
    if variant not in variants:
        raise KeyError(f"{experiment}: no variant {variant!r}")
    return {int(r["seed"]): r for r in variants[variant]["runs"]}


def _budget(run: Mapping[str, Any]) -> int:
    return len(run["oracle_success_rate"]) - 1


def _first(run: Mapping[str, Any]) -> float:
    """The first episode at >= 80% (the paper's evaluation); never: the budget + 1."""
    f = run.get("episode_first_80_oracle")
    return float(_budget(run) + 1 if f is None else f)


def _reached(run: Mapping[str, Any], episodes: int) -> bool:
    """80% first reached at an episode <= ``episodes``."""
    f = run.get("episode_first_80_oracle")
    return f is not None and f <= episodes


def _held(run: Mapping[str, Any], episodes: int) -> bool:
    """80% held from an episode <= ``episodes`` on."""
    h = run.get("episode_held_80_oracle")
    return h is not None and h <= episodes


def _reached_within(episodes: int) -> Callable[[Mapping[str, Any]], bool]:
    return partial(_reached, episodes=episodes)


def _held_within(episodes: int) -> Callable[[Mapping[str, Any]], bool]:
    return partial(_held, episodes=episodes)


def _never_below(run: Mapping[str, Any]) -> bool:
    """Every evaluation of the run (the initial one included) at >= 80%."""
    return all(x is not None and x >= SUCCESS_LEVEL for x in run["oracle_success_rate"])


def _initial(run: Mapping[str, Any]) -> float:
    return float(run["oracle_success_rate"][0])


def _log_cov(run: Mapping[str, Any], index: int) -> float:
    c = run["coverage"][index]
    return math.log10(c) if c and c > 0 else -math.inf


def _log_coverage(index: int) -> Callable[[Mapping[str, Any]], float]:
    return partial(_log_cov, index=index)


def _mean_path_first(run: Mapping[str, Any]) -> float | None:
    mean = run.get("evaluations", {}).get("mean")
    if not mean:
        return None
    f = mean.get("episode_first_80_oracle")
    return float(_budget(run) + 1 if f is None else f)


# -------------------------------------------------------------------------------------- rates
def _measure_rate(
    experiment: str,
    variants: Sequence[str],
    event: Callable[[Mapping[str, Any]], bool],
    level: float,
    what: str,
    paper: str,
    *,
    summaries: Summaries,
) -> dict[str, Any]:
    """A share of seeds on which ``event`` holds for every one of ``variants``, against
    ``level``."""
    per_variant = [_runs(summaries, experiment, v) for v in variants]
    seeds = sorted(set.intersection(*(set(r) for r in per_variant)))
    k = sum(all(event(runs[s]) for runs in per_variant) for s in seeds)
    row = _rate_row(k, len(seeds), level, f"{what}: {k} of {len(seeds)} seeds", paper)
    held = sum(all(_held(runs[s], 10) for runs in per_variant) for s in seeds)
    row["held_within_10"] = held  # beside it: from an episode <= 10 on, >= 80% to the end
    return row


def _rate_row(k: int, n: int, level: float, measured: str, paper: str) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n) if n else (0.0, 1.0)
    verdict = "held" if n and lo >= level else "not held" if n and hi < level else "undecided"
    return {
        "kind": "rate",
        "measured": f"{measured} ({100 * k / n:.0f}%, 95% CI {100 * lo:.0f}-{100 * hi:.0f}%)"
        if n
        else measured,
        "paper": paper,
        "test": f"Wilson interval against {100 * level:.0f}%",
        "n": n,
        "estimate": k / n if n else None,
        "interval": [lo, hi],
        "level": level,
        "p": None,
        "verdict": verdict,
    }


def _measure_recognition(skill: str, *, summaries: Summaries) -> dict[str, Any]:
    paper = PAPER["recognition"][skill]
    t = summaries["fig8"].get("recognition", {}).get(skill)
    if not t or not t.get("n"):
        raise KeyError(f"fig8: no recognition table for {skill}")
    k, n = t["tp"] + t["tn"], t["n"]
    measured = f"goal model's verdict = oracle's on {k} of {n} monitored executions"
    return _rate_row(k, n, paper, measured, f"{100 * paper:.0f}%")


# -------------------------------------------------------------------------------- comparisons
def _measure_comparison(
    a: tuple[str, str],
    b: tuple[str, str],
    value: Callable[[Mapping[str, Any]], float],
    direction: str,
    what: str,
    paper: str,
    mean_path: Callable[[Mapping[str, Any]], float | None] | None = None,
    *,
    summaries: Summaries,
) -> dict[str, Any]:
    """``value`` of line ``a`` against line ``b`` (``(experiment, variant)``), paired over the
    seeds both ran; the claim: ``a`` is lower (``direction="lower"``) or higher."""
    ra, rb = _runs(summaries, *a), _runs(summaries, *b)
    seeds = sorted(set(ra) & set(rb))
    x = [value(ra[s]) for s in seeds]
    y = [value(rb[s]) for s in seeds]
    row = _paired_row(x, y, direction, what, paper)
    if mean_path is not None:
        xm = [mean_path(ra[s]) for s in seeds]
        ym = [mean_path(rb[s]) for s in seeds]
        if seeds and None not in xm and None not in ym:
            row["mean_path"] = f"mean path: median {_num(np.median(xm))} vs {_num(np.median(ym))}"
    return row


def _paired_row(
    x: Sequence[float], y: Sequence[float], direction: str, what: str, paper: str
) -> dict[str, Any]:
    n = len(x)
    test = paired_test(x, y) if n else {"n": 0, "wins": 0, "losses": 0, "ties": 0, "p": None}
    effect = rank_biserial(x, y) if n else None  # > 0: a lower
    diff = [a - b for a, b in zip(x, y, strict=True) if math.isfinite(a - b)]
    ci = bootstrap_median(diff) if len(diff) >= 2 else None
    lower = test["wins"] > test["losses"] if effect is None else effect > 0
    on_side = lower if direction == "lower" else not lower
    measured = (
        f"{what}: median {_num(np.median(x) if n else None)} vs {_num(np.median(y) if n else None)}"
        f" over {n} seeds; {test['wins']} lower, {test['losses']} higher, {test['ties']} tied"
    )
    return {
        "kind": "comparison",
        "measured": measured,
        "paper": paper,
        "test": "Wilcoxon signed-rank, paired over seeds; Holm across the table",
        "n": n,
        "estimate": None if effect is None else effect,
        "median_difference_ci": None if ci is None else list(ci),
        "wins": test["wins"],
        "losses": test["losses"],
        "ties": test["ties"],
        "p": test["p"],
        "on_claims_side": bool(on_side),
    }


def _num(x: Any) -> str:
    if x is None:
        return "-"
    x = float(x)
    return f"{x:.3g}" if math.isfinite(x) else "never"


# ------------------------------------------------------------------------------------- claims
_POUR = PAPER["fig8"]["pour_episodes_to_success"]
_FIG7_BAD = ("bad a=0.5 w=5", "bad a=0.5 w=10", "bad a=1 w=5", "bad a=1 w=10", "bad non-adaptive")
_FIG7_GOOD = tuple(v.replace("bad", "good", 1) for v in _FIG7_BAD)


def _measure_search(setting: str, method: str, *, summaries: Summaries) -> dict[str, Any]:
    """Algorithm 1 against a search: executions until the mean path holds >= 80% (the
    baselines' table), paired over seeds; never: beyond the budget (inf)."""
    rows = {r["method"]: r for r in summaries["baselines"].get("baselines", [])
            if r["setting"] == setting}  # fmt: skip
    if "alg1" not in rows or method not in rows:
        raise KeyError(f"baselines: no {setting} rows for alg1 and {method}")
    a, b = rows["alg1"]["executions_held_80"], rows[method]["executions_held_80"]
    seeds = sorted(set(a) & set(b), key=int)
    x = [math.inf if a[s] is None else float(a[s]) for s in seeds]
    y = [math.inf if b[s] is None else float(b[s]) for s in seeds]
    what = "executions until the mean path holds >= 80%"
    return _paired_row(x, y, "lower", what, "-")


def _make_claims() -> tuple[Claim, ...]:
    """The table's claims, in the order it lists them (made anew for every table, so that
    nothing of a table is fixed when the module is imported)."""
    return (
        Claim(
            "fig7-within-10",
            "paper, Sec. V-A",
            "every instance (the five settings) reaches >= 80% within 10 episodes from the bad "
            "model",
            ("fig7",),
            partial(
                _measure_rate,
                "fig7",
                _FIG7_BAD,
                _reached_within(10),
                0.8,
                "every setting >= 80% within 10 episodes",
                "all instances",
            ),  # fmt: skip
        ),
        Claim(
            "fig7-good-stays",
            "paper, Sec. V-A",
            "the good model stays at 100%",
            ("fig7",),
            partial(
                _measure_rate,
                "fig7",
                _FIG7_GOOD,
                _never_below,
                0.8,
                "no evaluation below 80% in any setting",
                "all 100%",
            ),  # fmt: skip
        ),
        *(
            Claim(
                f"fig8-{skill}-{label}-within-10",
                "paper, Sec. V-B",
                f"{skill} ({label}) reaches a successful model within 10 episodes from the bad one",
                ("fig8",),
                partial(
                    _measure_rate,
                    "fig8",
                    (f"{skill} {label}",),
                    _reached_within(10),
                    0.8,
                    ">= 80% within 10 episodes",
                    "successful",
                ),  # fmt: skip
            )
            for skill in ("close-box", "pour")
            for label in ("adaptive", "non-adaptive")
        ),
        *(
            Claim(
                f"fig8-pour-{label}-episodes",
                "paper, Sec. V-B",
                f"pour ({label}) is successful after {_POUR[label]} episodes (on at least half the "
                "seeds: the median run)",
                ("fig8",),
                partial(
                    _measure_rate,
                    "fig8",
                    (f"pour {label}",),
                    _reached_within(_POUR[label]),
                    0.5,
                    f">= 80% within {_POUR[label]} episodes",
                    f"{_POUR[label]} episodes",
                ),  # fmt: skip
            )
            for label in ("adaptive", "non-adaptive")
        ),
        *(
            Claim(
                f"recognition-{skill}",
                "paper, Sec. V-B",
                f"the goal model recognises {skill}'s outcome "
                f"{100 * PAPER['recognition'][skill]:.0f}% of the time (or better)",
                ("fig8",),
                partial(_measure_recognition, skill),
            )
            for skill in ("close-box", "pour")
        ),
        *(
            Claim(
                f"fig8-{skill}-adaptive-faster",
                "paper, Sec. V-B",
                "adaptive sampling reaches success sooner than normal sampling on the robot "
                f"({skill})",
                ("fig8",),
                partial(
                    _measure_comparison,
                    ("fig8", f"{skill} adaptive"),
                    ("fig8", f"{skill} non-adaptive"),
                    _first,
                    "lower",
                    "first episode >= 80%",
                    "adaptive faster",
                    _mean_path_first,
                ),  # fmt: skip
            )
            for skill in ("close-box", "pour")
        ),
        Claim(
            "robot-sooner",
            "paper, Sec. V-B",
            "the robot's close the box reaches success sooner than the simulation's",
            ("fig7", "fig8"),
            partial(
                _measure_comparison,
                ("fig8", "close-box adaptive"),
                ("fig7", "bad a=0.5 w=10"),
                _first,
                "lower",
                "first episode >= 80% (robot vs simulation, alpha 0.5, w 10)",
                "sooner",
                _mean_path_first,
            ),  # fmt: skip
        ),
        Claim(
            "robot-worse-start",
            "paper, Sec. V-B",
            "... despite a worse start (robot 0%, simulation 40%)",
            ("fig7", "fig8"),
            partial(
                _measure_comparison,
                ("fig8", "close-box adaptive"),
                ("fig7", "bad a=0.5 w=10"),
                _initial,
                "lower",
                "initial success (robot vs simulation)",
                "0% vs 40%",
            ),  # fmt: skip
        ),
        Claim(
            "reason-covariance",
            "paper, Sec. V-B",
            "reason 1: the robot's action models have a higher covariance (coverage of the initial "
            "model, robot vs simulation)",
            ("fig7", "fig8"),
            partial(
                _measure_comparison,
                ("fig8", "close-box adaptive"),
                ("fig7", "bad a=0.5 w=10"),
                _log_coverage(0),
                "higher",
                "log10 coverage of the initial model",
                "higher",
            ),  # fmt: skip
        ),
        Claim(
            "reason-compliance",
            "paper, Sec. V-B",
            "reason 2: compliance (a compliant arm with soft fingers closes the box sooner than a "
            "stiff one)",
            ("fig8",),
            partial(
                _measure_comparison,
                ("fig8", "close-box adaptive"),
                ("fig8", "close-box adaptive, stiff arm"),
                _first,
                "lower",
                "first episode >= 80% (compliant vs stiff)",
                "easier with compliance",
                _mean_path_first,
            ),  # fmt: skip
        ),
        *(
            Claim(
                f"fig7-coverage-{kind}",
                "paper, Sec. V-A, Fig. 7(b, c)",
                f"adaptive sampling increases the coverage faster ({kind} model; final coverage, "
                "alpha 0.5, w 10, against normal sampling)",
                ("fig7",),
                partial(
                    _measure_comparison,
                    ("fig7", f"{kind} a=0.5 w=10"),
                    ("fig7", f"{kind} non-adaptive"),
                    _log_coverage(-1),
                    "higher",
                    "log10 coverage of the final model",
                    "adaptive higher",
                ),  # fmt: skip
            )
            for kind in ("bad", "good")
        ),
        *(
            Claim(
                f"alg1-vs-{method}-{setting.replace(' ', '-')}",
                "ours",
                f"Algorithm 1 needs fewer executions than {method} ({setting})",
                ("baselines",),
                partial(_measure_search, setting, method),
            )
            for setting in ("fig7 close-box", "fig8 close-box", "fig8 pour")
            for method in ("cma-es", "power")
        ),
    )


#: The table's claims, in the order it lists them (:func:`claims_table` makes them anew).
CLAIMS: tuple[Claim, ...] = _make_claims()


def claims_table(summaries: Summaries, alpha: float = ALPHA) -> list[dict[str, Any]]:
    """One row per claim of :data:`CLAIMS` whose experiments are in ``summaries``
    (experiment name -> its ``summary.json``); the others are rows that say so.

    Each row: ``key``, ``source``, ``claim``, ``measured``, ``paper``, ``test``, ``n``, ``p``
    (comparisons), ``p_holm`` (Holm across the table's comparisons), ``verdict`` (``held``,
    ``not held``, ``undecided``, ``not measured``) and the test's figures.
    """
    rows: list[dict[str, Any]] = []
    for c in _make_claims():
        row: dict[str, Any] = {"key": c.key, "source": c.source, "claim": c.text}
        missing = [e for e in c.needs if e not in summaries]
        if missing:
            rows.append(
                {**row, "verdict": "not measured", "measured": f"needs {', '.join(missing)}"}
            )
            continue
        try:
            row.update(c.measure(summaries=summaries))
        except KeyError as exc:
            rows.append({**row, "verdict": "not measured", "measured": str(exc.args[0])})
            continue
        rows.append(row)
    adjusted = holm([r.get("p") if r.get("kind") == "comparison" else None for r in rows])
    for r, p in zip(rows, adjusted, strict=True):
        if r.get("kind") != "comparison":
            continue
        r["p_holm"] = p
        if p is None or p >= alpha:
            r["verdict"] = "undecided"
        else:
            r["verdict"] = "held" if r["on_claims_side"] else "not held"
    return rows
