"""``metaworld``: Meta-World v3 tasks (``--tasks``, default :data:`METAWORLD_TASKS`),
demonstrated by their scripted experts: per task the good model's success, the bad model under
Algorithm 1 (fig8's settings) and the searches beside it, and the goal model's recognition;
``summary.json``'s ``tasks`` is keyed by Meta-World's names, a task's skill is
``"metaworld:" + task``."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from keyframe_lfd.backends import metaworld as mw_backend
from keyframe_lfd.backends import split_skill
from keyframe_lfd.experiments.analysis import Logs, ok_runs, recognition_table
from keyframe_lfd.experiments.definition import (
    ROBOT_RUN,
    Experiment,
    Variant,
    refuse_alg1_only,
)
from keyframe_lfd.metrics import episode_held, median
from keyframe_lfd.report import pct
from keyframe_lfd.runfolder import monitored_executions

__all__ = [
    "EXPERIMENT",
    "METAWORLD_EVALUATIONS",
    "METAWORLD_SEARCHES",
    "METAWORLD_TASKS",
    "SAMPLE_COUNTS",
]


#: The Meta-World tasks ``experiment metaworld`` reports by default (docs/decisions/metaworld.md,
#: "Meta-World: the tasks reported"): MT10's tasks whose good model is >= 90% and bad model
#: <= 40% on development seed 50, box-close (the paper's skill), then tasks in MT50's order
#: that meet the same two conditions, to nine. Any task with a scripted policy runs by name.
METAWORLD_TASKS = (
    "drawer-open-v3",
    "window-open-v3",
    "box-close-v3",
    "basketball-v3",
    "button-press-topdown-wall-v3",
    "dial-turn-v3",
    "door-unlock-v3",
    "faucet-open-v3",
    "faucet-close-v3",
)


def _skill(task: str) -> str:
    """The skill of a Meta-World task: ``"metaworld:box-close-v3"``."""
    return "metaworld:" + task


#: The searches run beside Algorithm 1 on each Meta-World task, with its budget.
METAWORLD_SEARCHES = ("cma-es", "pi-bb", "power")


#: Executions that evaluate each episode's model: 5, as the paper's robot experiments (Sec. V-B).
METAWORLD_EVALUATIONS = 5


def variants(
    over: Mapping[str, Any],
    tasks: Sequence[str] = METAWORLD_TASKS,
    settings: Mapping[str, Any] | None = None,
) -> list[Variant]:
    """Per task: the good model (its evaluation and one episode), the bad model under
    Algorithm 1 with fig8's settings (each episode evaluated with 5 executions, as the paper's
    robot experiments), and the searches of ``baselines`` with its budget.

    ``over``: ImproveConfig overrides; for the searches ``n_episodes``, ``n_iterations`` and
    ``n_eval`` become ``n_updates``, ``n_rollouts`` and ``n_eval``. ``settings``: the
    :class:`~keyframe_lfd.backends.metaworld.MetaWorldConfig` fields changed in every run.
    """
    # checked before anything runs
    mw = mw_backend.MetaWorldConfig.from_settings(settings).changed()

    try:
        known = set(mw_backend.task_names())
    except ImportError as exc:
        raise ValueError(
            f"the metaworld experiment needs Meta-World (pip install 'keyframe_lfd[metaworld]', "
            f"or make check-metaworld): {exc}"
        ) from None
    unknown = [t for t in tasks if t not in known]
    if unknown or not tasks:
        raise ValueError(
            f"tasks: expected Meta-World v3 tasks with a scripted policy, got {list(tasks)}; "
            f"unknown: {unknown}; the tasks: {', '.join(sorted(known))}"
        )
    alg1 = {**ROBOT_RUN, "n_eval": METAWORLD_EVALUATIONS, **over}
    budget = {
        "n_updates": alg1["n_episodes"],
        "n_rollouts": alg1["n_iterations"],
        "n_eval": alg1["n_eval"],
        "evaluation": "both" if alg1.get("evaluation") == "both" else "mean",
    }
    out = []
    for task in tasks:
        skill = _skill(task)
        good = {**alg1, "n_episodes": 1}
        out.append(Variant(f"{task}, good", skill, "good", good, settings=mw))
        out.append(Variant(f"{task}, alg1", skill, "bad", alg1, figure="alg1", settings=mw))
        out.append(
            Variant(f"{task}, map", skill, "bad", alg1, figure="map", method="map", settings=mw)
        )
        out += [
            Variant(
                f"{task}, {m}",
                skill,
                "bad",
                {"reward": "binary", **budget},
                figure=m,
                method=m,
                settings=mw,
            )
            for m in METAWORLD_SEARCHES
        ]
    return out


def metaworld_summary(
    summary: Mapping[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> dict[str, Any]:
    """The ``tasks`` table (keyed by Meta-World's names): the good model's success, the bad
    model's initial and final success under Algorithm 1 and the searches, the episodes of the
    first >= 80% and from which it held, and the goal model's recognition over every monitored
    execution of the task's runs; and how many tasks meet each of issue 27's criteria."""
    agg = summary["variants"]
    recognition = recognition_table(results, logs)
    tasks: dict[str, Any] = {}
    for task in dict.fromkeys(split_skill(v.skill)[1] for v in variants):
        row: dict[str, Any] = {}
        good = agg.get(f"{task}, good", {}).get("runs", [])
        row["good_success"] = median([r["oracle_success_rate"][0] for r in good])
        row["good_success_per_seed"] = {str(r["seed"]): r["oracle_success_rate"][0] for r in good}
        for method in ("alg1", "map", *METAWORLD_SEARCHES):
            v = agg.get(f"{task}, {method}")
            if v is None:
                continue
            runs = v["runs"]
            held = [episode_held(r["oracle_success_rate"]) for r in runs]
            row[method] = {
                "initial": v["median_initial_oracle"],
                "final": v["median_final_oracle"],
                "episode_first_80": _finite(v["median_episode_first_80_oracle"]),
                "seeds_80_within_10": v["seeds_reaching_80_within_10"],
                "episode_held": _finite(
                    float(np.median([math.inf if h is None else h for h in held]))
                )
                if runs
                else None,
                "seeds": len(runs),
                "curves": {str(r["seed"]): r["oracle_success_rate"] for r in runs},
            }
        row["recognition"] = recognition.get(_skill(task))
        row["alg1_samples"] = sampled_iterations(results, logs, f"{task}, alg1")
        row["criteria"] = criteria(row)
        row["why"] = why(row)
        tasks[task] = row
    met = {
        name: sum(1 for row in tasks.values() if row["criteria"].get(name))
        for name in (
            "good >= 90%",
            "bad initial <= 40%",
            "alg1 >= 80% within 10",
            "map >= 80% within 10",
            "recognition >= 90%",
        )
    }
    return {"tasks": tasks, "criteria_met": {"n_tasks": len(tasks), **met}}


#: What :func:`sampled_iterations` counts in each run's sampled iterations.
SAMPLE_COUNTS = ("samples", "succeeded", "accepted", "accepted_failures", "rejected_successes")


def sampled_iterations(
    results: list[dict[str, Any]], logs: Logs, variant: str
) -> dict[str, Any] | None:
    """What Algorithm 1 had to learn from, per seed of a variant: its sampled iterations
    (lines 7-9), those the oracle judged a success, those the goal model accepted (the samples
    it learns from), the failures among them and the successes it rejected; the medians over
    seeds; and Algorithm 1's ``k`` (the accepted samples after which it forgets the user data).
    None if the variant has no run."""
    per_seed: dict[str, dict[str, int]] = {}
    ks = []
    for r in ok_runs(results, {variant}):
        its = [
            it
            for it in monitored_executions(logs[r["spec"]["name"]])
            if it.get("type") == "iteration"
        ]
        ok = [bool(it["oracle"]) for it in its]
        g = [bool(it["g"]) for it in its]
        per_seed[str(r["seed"])] = {
            "samples": len(its),
            "succeeded": sum(ok),
            "accepted": sum(g),
            "accepted_failures": sum(a and not o for a, o in zip(g, ok, strict=True)),
            "rejected_successes": sum(o and not a for a, o in zip(g, ok, strict=True)),
        }
        ks.append((r.get("config") or {}).get("k"))
    if not per_seed:
        return None
    medians = {c: median([row[c] for row in per_seed.values()]) for c in SAMPLE_COUNTS}
    return {"per_seed": per_seed, "median": medians, "k": ks[0] if len(set(ks)) == 1 else None}


def why(row: Mapping[str, Any]) -> dict[str, str]:
    """Why each of a task's unmet criteria is unmet, in the runs' own measurements (criterion ->
    sentence).

    - The good model: its evaluations per seed (its demonstrations each succeeded when they
      were made, so what fails is the model at new placements).
    - The bad model's start: beside the good model's (a bias the task tolerates).
    - Algorithm 1: what it had to learn from (:func:`sampled_iterations`): fewer successful
      samples per seed than the ``k`` accepted ones it needs to forget the user data; else a goal
      model that accepted at least as many failures as successes; else the counts, and that the
      evaluations reached 80% late.
    - The MAP method: its first >= 80% and final success.
    - Recognition: the false acceptances and the false rejections, and what the best
      threshold of each seed's goal model, chosen with the oracle, would have given: at
      90% or more the threshold rule fails, below it the model's log-likelihood.
    """
    crit = row.get("criteria") or {}
    alg1 = row.get("alg1") or {}
    why: dict[str, str] = {}
    if crit.get("good >= 90%") is False:
        per = row.get("good_success_per_seed") or {}
        seeds = ", ".join(f"seed {k} {pct(v)}" for k, v in per.items())
        why["good >= 90%"] = (
            f"the good model succeeds {pct(row.get('good_success'))} (median; {seeds}) although "
            "each of its demonstrations succeeded when it was made: the model fails at new "
            "placements"
        )
    if crit.get("bad initial <= 40%") is False:
        why["bad initial <= 40%"] = (
            f"the bad model starts at {pct(alg1.get('initial'))} (median), the good model at "
            f"{pct(row.get('good_success'))}: the task tolerates much of the bias"
        )
    samples = row.get("alg1_samples")
    if crit.get("alg1 >= 80% within 10") is False and samples:
        m, k = samples["median"], samples.get("k")
        counts = (
            f"a median {m['succeeded']:g} of {m['samples']:g} samples per seed succeeded, the "
            f"goal model accepted {m['accepted']:g}, {m['accepted_failures']:g} of them failures"
        )
        first = alg1.get("episode_first_80")
        if k is not None and m["succeeded"] < k:
            why["alg1 >= 80% within 10"] = (
                f"too few successes to learn from: {counts}; Algorithm 1 forgets the "
                f"demonstrations after k = {k} accepted samples"
            )
        elif m["accepted_failures"] >= m["accepted"] - m["accepted_failures"]:
            why["alg1 >= 80% within 10"] = (
                f"the goal model accepts as many failures as successes, which Algorithm 1 then "
                f"learns from: {counts}"
            )
        else:
            reached = "never" if first is None else f"at episode {first:g}"
            why["alg1 >= 80% within 10"] = f"{counts}; the median first >= 80% is {reached}"
    if crit.get("map >= 80% within 10") is False:
        m = row.get("map") or {}
        first = m.get("episode_first_80")
        reached = "never" if first is None else f"at episode {first:g}"
        why["map >= 80% within 10"] = (
            f"the MAP method's median first >= 80% is {reached} (final {pct(m.get('final'))}, "
            f"{m.get('seeds_80_within_10', 0)} of {m.get('seeds', 0)} seeds within 10)"
        )
    rec = row.get("recognition") or {}
    if crit.get("recognition >= 90%") is False:
        why["recognition >= 90%"] = (
            f"of {rec.get('n', 0)} monitored executions the goal model accepted "
            f"{rec.get('fp', 0)} failures and rejected {rec.get('fn', 0)} successes (precision "
            f"{pct(rec.get('precision'))}, recall {pct(rec.get('recall'))})"
        )
        best = rec.get("best_threshold_accuracy")
        if best is not None:
            why["recognition >= 90%"] += (
                f"; the best threshold for each seed's goal model, chosen with the oracle, "
                f"would give {pct(best)}: "
                + (
                    "the threshold rule is what fails, not the model's log-likelihood"
                    if best >= 0.9
                    else "the model's log-likelihood does not separate them, whatever its threshold"
                )
            )
    return why


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def criteria(row: Mapping[str, Any]) -> dict[str, bool | None]:
    """Issue 27's acceptance criteria, and issue 41's for the MAP method, per task (None: not
    measured)."""
    alg1 = row.get("alg1") or {}
    rec = row.get("recognition") or {}

    def at_least(x: float | None, level: float) -> bool | None:
        return None if x is None else x >= level

    def within_10(method: str) -> bool | None:
        m = row.get(method) or {}
        first = m.get("episode_first_80")
        return None if not m else first is not None and first <= 10

    return {
        "good >= 90%": at_least(row.get("good_success"), 0.9),
        "bad initial <= 40%": None if alg1.get("initial") is None else alg1["initial"] <= 0.4,
        "alg1 >= 80% within 10": within_10("alg1"),
        "map >= 80% within 10": within_10("map"),
        "recognition >= 90%": at_least(rec.get("accuracy"), 0.9),
    }


def setup(
    summary: dict[str, Any], overrides: Mapping[str, Any], options: Mapping[str, Any]
) -> list[Variant]:
    """The variants, with the tasks and the Meta-World settings recorded in ``summary``."""
    summary["tasks_run"] = list(options.get("tasks") or METAWORLD_TASKS)
    summary["metaworld"] = mw_backend.MetaWorldConfig.from_settings(
        options.get("metaworld")
    ).changed()
    return variants(overrides, summary["tasks_run"], summary["metaworld"])


def check(overrides: Mapping[str, Any], conditions: Mapping[str, Any] | None) -> None:
    """Refuses robot conditions (Meta-World's Sawyer has none) and Algorithm 1's own options."""
    if conditions:
        raise ValueError("conditions: Meta-World's Sawyer has no robot conditions to change")
    refuse_alg1_only("metaworld", overrides)


def analyse(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> None:
    """The ``tasks`` table and ``criteria_met`` (in ``summary``), instead of the shared tables."""
    summary.update(metaworld_summary(summary, variants, results, logs))


EXPERIMENT = Experiment(
    variants,
    setup=setup,
    options=frozenset({"tasks", "metaworld"}),
    check=check,
    analyse=analyse,
)
