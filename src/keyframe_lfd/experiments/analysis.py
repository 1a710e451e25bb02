"""The analysis every experiment shares: its runs' logs, the aggregates over seeds per variant,
the goal model's recognition against the oracle, the pose errors, and the success figures."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from keyframe_lfd.backends import backend_of
from keyframe_lfd.metrics import (
    best_threshold_correct,
    bootstrap_median,
    curve,
    episode_held,
    episodes_to_reach,
    median,
    wilson_interval,
)
from keyframe_lfd.run import RunFolder
from keyframe_lfd.runfolder import monitored_executions

if TYPE_CHECKING:  # pragma: no cover
    from keyframe_lfd.experiments.definition import Variant
    from keyframe_lfd.sim.skills import OutcomeBins

__all__ = [
    "Figures",
    "Logs",
    "aggregate",
    "aggregate_runs",
    "analyse",
    "draw_success",
    "ok_runs",
    "pose_errors",
    "read_logs",
    "recognition_table",
    "seed_subset",
    "success_figures",
    "verdicts_by_outcome",
]

Logs = dict[str, list[dict[str, Any]]]


def read_logs(out_root: Path, results: list[dict[str, Any]]) -> Logs:
    """The ``log.jsonl`` records of every successful run, by run name: read once, used by the
    aggregation, the recognition table and the coverage curves."""
    return {
        r["spec"]["name"]: RunFolder(out_root / r["spec"]["name"]).log()
        for r in results
        if r["status"] == "ok"
    }


def _sample_counts(records: list[dict[str, Any]]) -> dict[str, int]:
    """How many samples a run executed (Alg. 1, lines 7-9), and how many of them succeeded by
    the oracle and by the goal model (line 10): the goal model's count is what decides when the
    user data is forgotten (line 15)."""
    its = [x for x in records if x["type"] == "iteration"]
    return {
        "n": len(its),
        "oracle_successes": sum(1 for x in its if x.get("oracle")),
        "goal_accepted": sum(1 for x in its if x.get("g")),
    }


def aggregate(results: list[dict[str, Any]], logs: Logs | None = None) -> dict[str, Any]:
    """Per variant: each run's curves, and medians over seeds. With ``logs``
    (:func:`read_logs`), also each run's sample counts (:func:`_sample_counts`)."""
    variants: dict[str, dict[str, Any]] = {}
    for r in results:
        v = variants.setdefault(r["spec"]["variant"], {"runs": [], "errors": []})
        if r["status"] != "ok":
            v["errors"].append({"seed": r["spec"]["seed"], "error": r["error"]})
            continue
        oracle = curve(r, "oracle_success_rate")
        goal = curve(r, "goal_acceptance_rate")
        by_evaluation = {}
        for ev in EVALUATIONS:
            rates = curve(r, f"{ev}_oracle_success_rate")
            if any(x is not None for x in rates):
                by_evaluation[ev] = {
                    "oracle_success_rate": rates,
                    "goal_acceptance_rate": curve(r, f"{ev}_goal_acceptance_rate"),
                    "episode_first_80_oracle": episodes_to_reach(rates),
                    "episode_held_80_oracle": episode_held(rates),
                }
        v["runs"].append(
            {
                "seed": r["spec"]["seed"],
                "skill": r["spec"]["skill"],
                "kind": r["spec"]["kind"],
                "oracle_success_rate": oracle,
                "goal_acceptance_rate": goal,
                "coverage": [e["coverage"] for e in r["episodes"]],
                "initial_coverage": (r.get("initial") or {}).get("coverage"),
                "forgotten_at": next((e["episode"] for e in r["episodes"] if e["forgotten"]), None),
                "episode_first_80_oracle": episodes_to_reach(oracle),
                "episode_held_80_oracle": episode_held(oracle),
                "episode_first_80_goal": episodes_to_reach(goal),
                "wall_time_s": r.get("wall_time_s"),
                "k": r.get("config", {}).get("k"),
                "n_eval": r.get("config", {}).get("n_eval"),
                "evaluations": by_evaluation,
            }
        )
        if logs is not None:
            v["runs"][-1]["samples"] = _sample_counts(logs[r["spec"]["name"]])
    for v in variants.values():
        aggregate_runs(v)
    return variants


def _pooled(rates: Sequence[tuple[float | None, int | None]]) -> dict[str, Any] | None:
    """Successes and executions of the seeds' final evaluations together, with the Wilson
    interval of the pooled rate; None if a run's evaluation count is unknown."""
    if not rates or any(x is None or n is None or n < 1 for x, n in rates):
        return None
    k = sum(round(x * n) for x, n in rates)
    n = sum(n for _, n in rates)
    return {"k": int(k), "n": int(n), "rate": k / n, "ci": wilson_interval(k, n)}


#: The evaluations a run may record by name (:class:`keyframe_lfd.improve.EpisodeRecord`):
#: samples at lambda = 1 (the paper's) and the mean path (the deployed model's).
EVALUATIONS = ("sample", "mean")


def aggregate_runs(v: dict[str, Any]) -> dict[str, Any]:
    """A variant's medians over its runs (in place); the variant.

    The medians of the runs' configured evaluation (``oracle_success_rate``), and under
    ``evaluations[name]`` the same medians of each evaluation every run recorded by name
    (:data:`EVALUATIONS`)."""
    runs = v["runs"]
    v.update(_medians(runs))
    v["evaluations"] = {
        ev: _medians([{**r, **r["evaluations"][ev]} for r in runs])
        for ev in EVALUATIONS
        if runs and all(ev in r.get("evaluations", {}) for r in runs)
    }
    forgot = [r["forgotten_at"] for r in runs if r["forgotten_at"] is not None]
    v["seeds_forgetting_user_data"] = len(forgot)
    v["median_episode_forgotten"] = float(np.median(forgot)) if forgot else None
    if runs and all("samples" in r for r in runs):
        for key in ("oracle_successes", "goal_accepted"):
            v[f"median_sample_{key}"] = median([r["samples"][key] for r in runs])
        v["median_samples"] = median([r["samples"]["n"] for r in runs])
    return v


def _medians(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The medians over seeds of runs' success curves (``oracle_success_rate``, with
    ``episode_first_80_oracle``, ``episode_held_80_oracle``, ``n_eval``)."""
    v: dict[str, Any] = {}
    firsts = [r["episode_first_80_oracle"] for r in runs]
    helds = [r.get("episode_held_80_oracle") for r in runs]
    for key, values in (("first", firsts), ("held", helds)):
        v[f"median_episode_{key}_80_oracle"] = (
            float(np.median([math.inf if f is None else f for f in values])) if runs else None
        )
        v[f"median_episode_{key}_80_oracle_ci"] = bootstrap_median(values)
    v["seeds_reaching_80_within_10"] = sum(1 for f in firsts if f is not None and f <= 10)
    v["seeds_holding_80"] = sum(1 for f in helds if f is not None)
    for key, index in (("initial", 0), ("final", -1)):
        rates = [r["oracle_success_rate"][index] for r in runs]
        v[f"median_{key}_oracle"] = median(rates)
        v[f"median_{key}_oracle_ci"] = bootstrap_median([x for x in rates if x is not None])
    v["final_oracle_pooled"] = _pooled(
        [(r["oracle_success_rate"][-1], r.get("n_eval")) for r in runs]
    )
    v["min_oracle_after_start"] = min(
        (x for r in runs for x in r["oracle_success_rate"][1:] if x is not None), default=None
    )
    return v


def ok_runs(results: list[dict[str, Any]], names: set[str] | None) -> list[dict[str, Any]]:
    return [
        r
        for r in results
        if r["status"] == "ok" and (names is None or r["spec"]["variant"] in names)
    ]


def recognition_table(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None = None
) -> dict[str, Any]:
    """Per skill: the goal model's verdicts against the oracle over every monitored execution
    of the runs (of ``variants``, if given).

    ``best_threshold_accuracy``: the accuracy had each seed's goal model had the best
    threshold for all of that seed's monitored executions
    (:func:`keyframe_lfd.metrics.best_threshold_correct`), an upper bound on any threshold rule.
    A seed's runs share one goal model: it is learned from the same goal demonstrations (the bad
    demonstrations keep the good ones' goal keyframes) with the seed as its ``random_state``.
    None unless every execution logged its log-likelihood.
    """
    table: dict[str, Any] = {}
    scored: dict[tuple[str, Any], list[dict[str, Any]]] = {}  # per (skill, seed): one goal model
    unscored: set[str] = set()  # skills with an execution that logged no log-likelihood
    for r in ok_runs(results, variants):
        skill = r["spec"]["skill"]
        t = table.setdefault(skill, {"tp": 0, "tn": 0, "fp": 0, "fn": 0})
        items = monitored_executions(logs[r["spec"]["name"]])
        for it in items:
            key = ("t" if bool(it["g"]) == it["oracle"] else "f") + ("p" if it["g"] else "n")
            t[key] += 1
        if not all("log_likelihood" in it for it in items):
            unscored.add(skill)
        scored.setdefault((skill, r["spec"].get("seed")), []).extend(items)
    best: dict[str, int] = {}
    for (skill, _), items in scored.items():
        if skill in unscored:
            continue
        ll = [it.get("log_likelihood") for it in items]
        ll = [-math.inf if x is None else x for x in ll]  # refused: rejected by any threshold
        correct = best_threshold_correct(ll, [bool(it["oracle"]) for it in items])
        best[skill] = best.get(skill, 0) + correct
    for skill, t in table.items():
        n = t["tp"] + t["tn"] + t["fp"] + t["fn"]
        t["n"] = n
        t["accuracy"] = (t["tp"] + t["tn"]) / n if n else None
        t["precision"] = t["tp"] / (t["tp"] + t["fp"]) if t["tp"] + t["fp"] else None
        t["recall"] = t["tp"] / (t["tp"] + t["fn"]) if t["tp"] + t["fn"] else None
        t["best_threshold_accuracy"] = best[skill] / n if n and skill in best else None
    return table


def verdicts_by_outcome(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None, outcome: OutcomeBins
) -> list[dict[str, Any]]:
    """The goal model's verdicts by how far the executions got (a skill's
    :class:`~keyframe_lfd.sim.skills.OutcomeBins`): per bin of the oracle's measurement, the
    executions, those the goal model accepted and those the oracle judged a success."""
    rows = [{"bin": label, "n": 0, "accepted": 0, "oracle": 0} for label, _, _ in outcome.bins]
    for r in ok_runs(results, variants):
        for it in monitored_executions(logs[r["spec"]["name"]]):
            value = it.get("measured", {}).get(outcome.measure)
            k = None if value is None else outcome.row(float(value))
            if k is None:
                continue
            rows[k]["n"] += 1
            rows[k]["accepted"] += int(bool(it["g"]))
            rows[k]["oracle"] += int(bool(it["oracle"]))
    return [r for r in rows if r["n"]]


def pose_errors(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None = None
) -> dict[str, Any]:
    """Per skill: the perceived object frame's error against the truth over every execution
    (mean and standard deviation; mm horizontally, degrees of yaw)."""
    errs: dict[str, dict[str, list[float]]] = {}
    for r in ok_runs(results, variants):
        e = errs.setdefault(r["spec"]["skill"], {"mm": [], "deg": []})
        for it in monitored_executions(logs[r["spec"]["name"]]):
            m = it.get("measured", {})
            if m.get("pose_error_mm") is not None:
                e["mm"].append(m["pose_error_mm"])
            if m.get("pose_error_deg") is not None:
                e["deg"].append(m["pose_error_deg"])
    return {
        skill: {
            f"{unit}_{stat}": (float(f(v)) if v else None)
            for unit, v in e.items()
            for stat, f in (("mean", np.mean), ("std", np.std), ("max", np.max))
        }
        | {"n": len(e["mm"])}
        for skill, e in errs.items()
        if e["mm"]
    }


def seed_subset(v: dict[str, Any], seeds: Sequence[int]) -> dict[str, Any]:
    """A variant's runs restricted to some seeds, with its medians recomputed."""
    runs = [r for r in v["runs"] if r["seed"] in set(seeds)]
    return aggregate_runs({"runs": runs, "errors": []})


def analyse(
    summary: dict[str, Any], variants: Sequence[Variant], results: list[dict[str, Any]], logs: Logs
) -> None:
    """The shared tables beyond the per-variant one (in ``summary``): the goal model's
    recognition, its verdicts by outcome, the perceived frame's errors. An experiment's own
    tables follow (:attr:`~keyframe_lfd.experiments.definition.Experiment.summarise`)."""
    own = {v.name for v in variants if not v.group}
    # every monitored execution of the experiment's own variants: the goal model's verdict
    # against the oracle
    summary["recognition"] = recognition_table(results, logs, own or None)
    by_outcome = {}
    for skill in dict.fromkeys(v.skill for v in variants):
        outcome = backend_of(skill).outcome_bins(skill)
        names = {v.name for v in variants if v.skill == skill and (not v.group or not own)}
        if outcome is not None and names:
            by_outcome[skill] = {
                "label": outcome.label,
                "note": outcome.note,
                "rows": verdicts_by_outcome(results, logs, names, outcome),
            }
    summary["verdicts_by_outcome"] = by_outcome
    if any(v.conditions.perceived_frame for v in variants):
        seen = {v.name for v in variants if v.conditions.perceived_frame and not v.group}
        summary["pose_error"] = pose_errors(results, logs, seen or None)


def success_figures(
    summary: dict[str, Any], variants: Sequence[Variant], evaluation: str | None = None
) -> list[tuple[str, dict[str, list], dict[str, dict[int, float]]]]:
    """(figure name, curves per variant, the paper's points) of each success figure: of the
    runs' configured evaluation, or of ``evaluation`` by name (a figure whose runs all have
    it; the paper's points with the samples' only)."""
    figs: dict[str, tuple[dict[str, list], dict[str, dict[int, float]]]] = {}
    for v in variants:
        if v.figure is None or v.name not in summary["variants"]:
            continue
        runs = summary["variants"][v.name]["runs"]
        if evaluation is not None:
            if not runs or not all(evaluation in r.get("evaluations", {}) for r in runs):
                continue
            runs = [r["evaluations"][evaluation] for r in runs]
        curves, paper = figs.setdefault(v.figure, ({}, {}))
        curves[v.name] = [r["oracle_success_rate"] for r in runs]
        paper[v.name] = dict(v.paper_points) if evaluation in (None, "sample") else {}
    return [(k, c, p) for k, (c, p) in figs.items()]


class Figures:
    """Saves an experiment's figures into its folder and keeps their names, in order."""

    def __init__(self, out: Path) -> None:
        self.out, self.names = out, []

    def save(self, fig: Any, name: str) -> None:
        fig.savefig(self.out / name, dpi=120)
        self.names.append(name)


def draw_success(
    name: str, summary: dict[str, Any], variants: Sequence[Variant], figures: Figures
) -> None:
    """Experiment ``name``'s success figures: success across seeds per figure of its variants,
    of the configured evaluation, then of the mean path where the runs also have it."""
    from keyframe_lfd import plots

    for fig_name, curves, paper in success_figures(summary, variants):
        fig = plots.plot_success_across_seeds(curves, title=f"{name}: {fig_name}", paper=paper)
        figures.save(fig, f"{name}_{fig_name}_success.png")
    primary = {k: c for k, c, _ in success_figures(summary, variants)}
    for fig_name, curves, _ in success_figures(summary, variants, "mean"):
        if curves == primary.get(fig_name):  # evaluated by the mean path alone: drawn already
            continue
        title = f"{name}: {fig_name}, mean path (deployed model)"
        fig = plots.plot_success_across_seeds(curves, title=title)
        figures.save(fig, f"{name}_{fig_name}_success_mean.png")
