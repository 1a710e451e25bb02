"""An experiment run whole: its checks, ``config.json``, its runs (:func:`run_specs`, reusing the
runs an earlier invocation finished), the shared analysis and its own parts, ``summary.json``,
its figures and ``report.md``."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from keyframe_lfd.experiments.analysis import Figures, aggregate, analyse, draw_success, read_logs
from keyframe_lfd.experiments.catalogue import CATALOGUE
from keyframe_lfd.experiments.claims import claims_table
from keyframe_lfd.experiments.definition import Experiment, Variant, select, specs
from keyframe_lfd.experiments.workers import run_specs
from keyframe_lfd.io import write_json
from keyframe_lfd.provenance import environment
from keyframe_lfd.report import write_report
from keyframe_lfd.run import SIMULATION
from keyframe_lfd.runfolder import CONFIG, SUMMARY

__all__ = ["run_experiment"]

#: The options only some experiments take, and the error of the others.
_OPTION_ERRORS = {
    "clipped": "clipped: only the baselines experiment has it, not {name!r}",
    "tasks": "tasks: only the metaworld experiment has them, not {name!r}",
    "metaworld": "metaworld: only the metaworld experiment has its settings, not {name!r}",
}


def run_experiment(
    name: str,
    out_dir: str | os.PathLike,
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    workers: int | None = None,
    ray_address: str | None = None,
    show_progress: bool = True,
    only: str | None = None,
    conditions: Mapping[str, Any] | None = None,
    clipped: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
    metaworld: Mapping[str, Any] | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Run one of :data:`~keyframe_lfd.experiments.EXPERIMENTS`; write ``summary.json``,
    figures and ``report.md``.

    Parameters
    ----------
    name : str
        ``fig5``, ``fig7``, ``fig8``, ``recognition``, ``teacher-variance``, ``baselines`` or
        ``metaworld``.
    out_dir : path
    seeds : sequence of int
    workers, ray_address
        See :func:`run_specs`.
    only : str, optional
        Run only the variants whose name matches this regular expression (``re.search``).
    conditions : mapping, optional
        :class:`~keyframe_lfd.run.Conditions` fields changed in every variant that runs under
        robot conditions (e.g. ``{"robot": "stiff"}``); the ablations still switch one
        condition off each.
    clipped : sequence of str, optional
        ``baselines`` only: the black-box methods that also run with the clipped
        log-likelihood reward (default
        :data:`~keyframe_lfd.experiments.baselines.CLIPPED_DEFAULT`; ``()`` for none).
    tasks : sequence of str, optional
        ``metaworld`` only: Meta-World's names of the tasks (default
        :data:`~keyframe_lfd.experiments.metaworld.METAWORLD_TASKS`).
    metaworld : mapping, optional
        ``metaworld`` only: :class:`~keyframe_lfd.backends.metaworld.MetaWorldConfig` fields
        changed in every run (e.g. ``{"frame_rule": "contact"}``), recorded in ``summary.json``
        and the report's settings.
    **overrides
        :class:`~keyframe_lfd.improve.ImproveConfig` fields applied to every run (e.g.
        ``n_episodes=2`` for a smoke test); in ``baselines``, ``n_episodes``,
        ``n_iterations`` and ``n_eval`` also set the black-box runs' updates, rollouts per
        update and evaluations.
    """
    options = {"clipped": clipped, "tasks": tasks, "metaworld": metaworld}
    experiment = _checked(name, options, conditions, overrides)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary: dict[str, Any] = {"experiment": name, "seeds": list(seeds), "overrides": overrides}
    if experiment.setup is not None:
        made = experiment.setup(summary, overrides, options)
    else:
        made = experiment.variants(overrides)
    variants = select(made, only, conditions)
    summary["papers"] = {v.name: v.paper for v in variants if v.paper}
    figures = Figures(out)
    if experiment.without_runs is not None:
        experiment.without_runs(summary, figures)
    else:
        runs = specs(name, variants, seeds)
        _write_config(out, name, seeds, overrides, summary, runs)
        before = _earlier_summary(out)  # of the invocation whose done runs this one reuses
        results = run_specs(runs, out / "runs", workers, ray_address, show_progress)
        _recall_wall_times(results, before)
        _summarise(name, experiment, out, summary, variants, results, before, figures)
    summary["figures"] = figures.names
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / SUMMARY, summary)
    write_report(out)
    return summary


def _checked(
    name: str,
    options: Mapping[str, Any],
    conditions: Mapping[str, Any] | None,
    overrides: Mapping[str, Any],
) -> Experiment:
    """Experiment ``name``, once the options given are its own and its checks pass."""
    if name not in CATALOGUE:
        raise ValueError(f"expected an experiment in {sorted(CATALOGUE)}, got {name!r}")
    experiment = CATALOGUE[name]
    for option, error in _OPTION_ERRORS.items():
        value = options[option]
        given = bool(value) if option == "metaworld" else value is not None
        if given and option not in experiment.options:
            raise ValueError(error.format(name=name))
    if experiment.check is not None:
        experiment.check(overrides, conditions)
    return experiment


def _write_config(
    out: Path,
    name: str,
    seeds: Sequence[int],
    overrides: Mapping[str, Any],
    summary: Mapping[str, Any],
    runs: Sequence[Any],
) -> None:
    """The experiment's ``config.json``: its settings and every run's spec."""
    write_json(
        out / CONFIG,
        {
            "experiment": name,
            "seeds": list(seeds),
            "overrides": overrides,
            **({"metaworld": summary["metaworld"]} if "metaworld" in summary else {}),
            "runs": [s.to_dict() for s in runs],
            "environment": environment(),
        },
    )


def _summarise(
    name: str,
    experiment: Experiment,
    out: Path,
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    before: Mapping[str, Any],
    figures: Figures,
) -> None:
    """The runs' aggregates, the shared analysis (or the experiment's own) and the
    experiment's tables, into ``summary``; the figures."""
    logs = read_logs(out / "runs", results)
    summary["variants"] = aggregate(results, logs)
    summary.update(_reuse(results, before))
    summary["errors"] = [r for r in results if r["status"] != "ok"]
    # which runs lost their worker and were restarted (resumed) in another, and why
    summary["restarts"] = [
        {"run": r["spec"]["name"], **x} for r in results for x in r.get("restarts", [])
    ]
    summary["conditions"] = {
        v.name: v.conditions.describe() for v in variants if v.conditions != SIMULATION
    }
    (experiment.analyse or analyse)(summary, variants, results, logs)
    if experiment.summarise is not None:
        experiment.summarise(summary, variants, results, logs)
    # the claims that rest on this experiment alone (Holm across them; the table across the
    # experiments: scripts/results_tables.py --claims)
    claims = [r for r in claims_table({name: summary}) if r["verdict"] != "not measured"]
    if claims:
        summary["claims"] = claims
    draw_success(name, summary, variants, figures)
    if experiment.draw is not None:
        experiment.draw(summary, variants, results, logs, figures)


def _earlier_summary(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return {}


def _reuse(results: list[dict[str, Any]], before: Mapping[str, Any]) -> dict[str, Any]:
    """How many runs an earlier invocation had done, their own wall times and the earlier
    invocations' (each summary carries the sum of those before it)."""
    reused = [r for r in results if r.get("reused")]
    out: dict[str, Any] = {"reused_runs": len(reused), "n_runs": len(results)}
    if reused:
        recorded = [r["wall_time_s"] for r in results if r.get("wall_time_s") is not None]
        out["runs_wall_time_s"] = float(sum(recorded)) if recorded else None
        times = [before.get("earlier_wall_time_s"), before.get("wall_time_s")]
        times = [t for t in times if isinstance(t, int | float)]
        out["earlier_wall_time_s"] = float(sum(times)) if times else None
    return out


def _recall_wall_times(results: list[dict[str, Any]], before: Mapping[str, Any]) -> None:
    """Give a reused run that does not carry its wall time (runs made before it was kept with
    the run) the one the earlier invocation's summary recorded for it, if any."""
    recorded = {
        (name, r.get("seed")): r.get("wall_time_s")
        for name, v in (before.get("variants") or {}).items()
        for r in v.get("runs", [])
    }
    for r in results:
        if r.get("reused") and r.get("wall_time_s") is None:
            r["wall_time_s"] = recorded.get((r["spec"]["variant"], r["spec"]["seed"]))
