"""The report of an experiment folder (``keyframe-lfd experiment``), from its ``summary.json``.

It holds: the variants beside the paper (fig7, fig8), the sampling and forgetting counts, the
searches' executions to 80% (baselines), the Meta-World tasks, the recognition per skill, the
goal model's verdicts by outcome, the perceived frame's error, the ablation and the
teacher-variance tables, the figures, the median success per episode and one line per run.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from keyframe_lfd.io import read_json
from keyframe_lfd.metrics import median
from keyframe_lfd.report.claims import claims_blocks
from keyframe_lfd.report.document import Block, Cell, Document, Media, Table, Text, figures
from keyframe_lfd.report.format import num, num_ci, pct, pct_ci, rate
from keyframe_lfd.report.recognition import confusion_table
from keyframe_lfd.runfolder import SUMMARY

__all__ = ["SAMPLING_COLUMNS", "TASK_COLUMNS", "VARIANT_COLUMNS", "experiment_document"]

#: The columns of an experiment's table of variants: the held figure first.
VARIANT_COLUMNS = (
    "variant",
    "seeds ok",
    "held >= 80% from episode (median, 95% CI)",
    "seeds holding >= 80%",
    "first >= 80% at episode (median, 95% CI)",
    "seeds >= 80% within 10",
    "initial oracle (median)",
    "final oracle (median, 95% CI)",
    "final, all seeds' evaluations (95% Wilson)",
    "paper",
)
#: The columns of an experiment's table of sampling and forgetting (Alg. 1).
SAMPLING_COLUMNS = (
    "variant",
    "k",
    "samples (median)",
    "succeeded, oracle (median)",
    "accepted, goal model (median)",
    "seeds that forgot the user data",
    "median episode forgotten",
)


def experiment_document(folder: Path) -> Document:
    """The report of an experiment folder (its ``summary.json`` and figures)."""
    summary = read_json(folder / SUMMARY)
    name = summary["experiment"]
    variants = summary.get("variants", {})
    sections: list[tuple[str, Sequence[Block]]] = [("Settings", _about(summary))]
    if variants:
        sections.append(("Variants and the paper", _variants_tables(summary)))
        if all("median_samples" in v for v in variants.values()):
            sections.append(("Sampling and forgetting", _sampling(variants)))
    if summary.get("baselines"):
        sections.append(("Executions to fix the bad model", _baselines(summary)))
    if summary.get("tasks"):
        sections.append(("Meta-World tasks", _tasks(summary)))
    if summary.get("claims"):
        scope = (
            "this experiment's comparisons (the claims that rest on several experiments: the "
            "Results page)"
        )
        sections.append(("The paper's claims", claims_blocks(summary["claims"], scope)))
    if summary.get("recognition"):
        text = (
            "The goal model's verdict against the oracle, over every monitored execution "
            "(sampled and evaluation) of the experiment's own variants."
        )
        sections.append(("Recognition", [Text(text), confusion_table(summary["recognition"])]))
    by_outcome = [
        _by_outcome(skill, t)
        for skill, t in summary.get("verdicts_by_outcome", {}).items()
        if t["rows"]
    ]
    if by_outcome:
        sections.append(("Verdicts by outcome", [b for pair in by_outcome for b in pair]))
    if summary.get("pose_error"):
        sections.append(("The perceived object frame", _pose_error(summary["pose_error"])))
    if summary.get("ablation"):
        sections.append(("Ablation", _ablation(summary["ablation"])))
    if summary.get("teacher_variance"):
        sections.append(("Teacher variance", [_variance(summary["teacher_variance"])]))
    sections.append(("Figures", [Media(figures(folder, summary.get("figures", [])))]))
    if variants:
        sections.append(("Episodes (median over seeds)", _episode_medians(variants)))
        sections.append(("Runs", [_runs_table(variants)]))
    if "values" in summary:  # fig5: Eq. 1
        r = summary.get("r", [])
        rows = [[k] + [num(x, ".3f") for x in vals] for k, vals in summary["values"].items()]
        sections.append(
            ("Eq. 1: lambda against r", [Table(["r ="] + [num(x, ".1f") for x in r], rows)])
        )
    return Document(f"Experiment {name}", sections)


def _about(summary: Mapping[str, Any]) -> list[Block]:
    overrides = summary.get("overrides", {})
    rows = [
        ["experiment", str(summary["experiment"])],
        ["seeds", str(summary.get("seeds"))],
        ["settings changed from the paper's", json.dumps(overrides) if overrides else "none"],
    ]
    if "metaworld" in summary:  # the MetaWorldConfig fields changed in every run
        mw = summary["metaworld"]
        rows.append(["Meta-World settings changed", json.dumps(mw) if mw else "none"])
    rows += [
        ["wall time", f"{summary.get('wall_time_s', 0):.0f} s"],
        ["failed runs", str(len(summary.get("errors", [])))],
    ]
    restarts = summary.get("restarts") or []
    rows.append(["restarted runs", str(len({r["run"] for r in restarts})) if restarts else "none"])
    rows += [[f"conditions: {v}", c] for v, c in (summary.get("conditions") or {}).items()]
    blocks: list[Block] = [Table(["setting", "value"], rows, cls="text")]
    if restarts:
        blocks.append(
            Text(
                "A run whose worker process died was restarted in a new worker, resuming from "
                "its last saved state:"
            )
        )
        blocks.append(
            Table(
                ["run", "attempt", "why"],
                [[r["run"], str(r["attempt"]), r["why"]] for r in restarts],
                cls="text",
            )
        )
    if summary.get("reused_runs"):
        spent, earlier = summary.get("runs_wall_time_s"), summary.get("earlier_wall_time_s")
        blocks.append(
            Text(
                f"{summary['reused_runs']} of {summary.get('n_runs')} runs were done already (an "
                "earlier invocation into this folder) and were reused, not rerun"
                + (f"; the earlier invocations took {earlier:.0f} s in all" if earlier else "")
                + (f"; the runs' own wall times sum to {spent:.0f} s" if spent else "")
                + "."
            )
        )
    return blocks


#: What each evaluation of :data:`keyframe_lfd.experiments.analysis.EVALUATIONS` is, in the
#: report's words.
EVALUATION_TEXT = {
    "sample": "samples of each episode's model at lambda = 1, at new object poses (the paper's "
    '"average success over 5 executions" of a model)',
    "mean": "each episode's mean path (optimalPath: the model a user deploys; a search's "
    "current mean), at new object poses",
}


def _variants_tables(summary: Mapping[str, Any]) -> list[Block]:
    """The variants' table; where every run was evaluated both ways, one table per
    evaluation, each saying which it is (the paper's column beside the samples')."""
    variants = summary["variants"]
    both = [
        ev
        for ev in ("sample", "mean")
        if variants and all(ev in v.get("evaluations", {}) for v in variants.values())
    ]
    if len(both) < 2:
        return [_variants_table(summary)]
    blocks: list[Block] = []
    for ev in both:
        blocks.append(Text(f"Evaluated by {EVALUATION_TEXT[ev]}:"))
        blocks.append(_variants_table(summary, ev, paper=ev == "sample"))
    return blocks


def _variants_table(
    summary: Mapping[str, Any], evaluation: str | None = None, paper: bool = True
) -> Table:
    """One row per variant: its medians over seeds, of the runs' configured evaluation or (by
    name) of ``evaluation``."""
    papers = summary.get("papers", {}) if paper else {}
    rows = []
    for vname, variant in summary["variants"].items():
        v = variant if evaluation is None else variant["evaluations"][evaluation]
        n, pooled = len(variant["runs"]), v.get("final_oracle_pooled")
        rows.append(
            [
                vname,
                f"{n} (errors {len(variant['errors'])})",
                num_ci(
                    v.get("median_episode_held_80_oracle"),
                    v.get("median_episode_held_80_oracle_ci"),
                ),
                f"{v.get('seeds_holding_80', '-')}/{n}",
                num_ci(
                    v.get("median_episode_first_80_oracle"),
                    v.get("median_episode_first_80_oracle_ci"),
                ),
                f"{v.get('seeds_reaching_80_within_10', 0)}/{n}",
                pct_ci(v.get("median_initial_oracle"), v.get("median_initial_oracle_ci")),
                pct_ci(v.get("median_final_oracle"), v.get("median_final_oracle_ci")),
                "-" if not pooled else rate(pooled["k"], pooled["n"]),
                papers.get(vname, ""),
            ]
        )
    return Table(VARIANT_COLUMNS, rows)


def _sampling(variants: Mapping[str, Any]) -> list[Block]:
    rows = [
        [
            vname,
            ", ".join(str(k) for k in sorted({r.get("k") for r in v["runs"]} - {None})) or "-",
            num(v.get("median_samples")),
            num(v.get("median_sample_oracle_successes")),
            num(v.get("median_sample_goal_accepted")),
            f"{v.get('seeds_forgetting_user_data', 0)}/{len(v['runs'])}",
            num(v.get("median_episode_forgotten")),
        ]
        for vname, v in variants.items()
    ]
    text = (
        "The user data is forgotten once the goal model has accepted k samples (Alg. 1); until "
        "then the action model is learned from the demonstrations plus the accepted samples."
    )
    return [Text(text), Table(SAMPLING_COLUMNS, rows)]


def _baselines(summary: Mapping[str, Any]) -> list[Block]:
    """The searches' executions to 80% beside Algorithm 1's, and how they compare."""

    def ex(x: float | None) -> str:
        return "never" if x is None else f"{x:g}"

    n_r = ", ".join(str(n) for n in sorted({r["n_per_update"] for r in summary["baselines"]}))
    both = all("sample" in v.get("evaluations", {}) for v in summary.get("variants", {}).values())
    aside = (
        "every method is also evaluated by samples (Algorithm 1's model at lambda = 1, a "
        "search's distribution), in the tables by evaluation above"
        if both
        else "fig7 and fig8 evaluate Algorithm 1's samples instead"
    )
    blocks: list[Block] = [
        Text(
            "Executions counted as the budget: Algorithm 1's sampled executions, the baselines' "
            f"rollouts ({n_r} per episode or update); the evaluation executions after each "
            "episode or update (judged by the oracle, at new object poses) measure and are not "
            f"counted. A run's executions to 80% = {n_r} x the first episode (update) whose "
            "evaluation reaches 80%; 'never': not within the budget. Every method's evaluation "
            "executes its current mean: Algorithm 1's model's optimalPath, a baseline's search "
            f"mean ({aside}). Every method starts "
            "from the same demonstrations, goal model and seed; the baselines' only reward is "
            "the goal model (binary verdict, or the log-likelihood clipped at tau_s)."
        )
    ]
    rows = []
    for r in summary["baselines"]:
        st = r["executions_first_80_stats"]
        held = r.get("executions_held_80_stats", {})
        rows.append(
            [
                r["setting"],
                r["method"],
                f"{r['seeds']}" + (f" (errors {r['errors']})" if r["errors"] else ""),
                num_ci(held.get("median"), r.get("executions_held_80_ci")),
                f"{r.get('seeds_holding_80', '-')}/{r['seeds']}",
                ex(st["median"]),
                f"{ex(st['q25'])}-{ex(st['q75'])}; {ex(st['min'])}-{ex(st['max'])}",
                f"{r['seeds_reaching_80']}/{r['seeds']} (budget {r['budget_executions']})",
                f"{pct(r['median_initial_oracle'])} -> {pct(r['median_final_oracle'])}",
                _coverage_cell(r),
            ]
        )
    header = [
        "setting",
        "method",
        "seeds",
        "median executions until >= 80% holds (95% CI)",
        "seeds holding >= 80%",
        "median executions to first >= 80%",
        "first: quartiles; min-max",
        "seeds >= 80% within the budget",
        "oracle initial -> final (median)",
        "log10 coverage initial -> final (median; seeds it grew)",
    ]
    blocks.append(Table(header, rows))
    blocks += _comparisons(summary.get("comparisons", []))
    blocks += _ratios(summary.get("ratios", {}))
    blocks += _cma_es_step(summary.get("cma_es_step", {}))
    return blocks


def _coverage_cell(row: Mapping[str, Any]) -> str:
    """A method's coverage, initial -> final; '-' for a search (it keeps no model)."""
    cov = row.get("median_log10_coverage")
    if not cov:
        return "- (no model)"
    return (
        f"{cov['initial']:.1f} -> {cov['final']:.1f}; {row['seeds_coverage_grew']}/{row['seeds']}"
    )


def _comparisons(comparisons: Sequence[Mapping[str, Any]]) -> list[Block]:
    """Algorithm 1 (and the methods of its family) against each search, seed by seed."""
    blocks: list[Block] = []
    if comparisons:
        blocks.append(
            Text(
                "Algorithm 1, its failure-aware variant and the MAP method against each "
                "search, seed by seed, on the executions until the evaluation holds >= 80% "
                "(never: more than the budget): the first method's wins and losses, Wilcoxon's "
                "signed-rank test over the seeds (two-sided p, not corrected for the table's "
                "many comparisons), the rank-biserial effect size (> 0: the first needs fewer), "
                "and whether the bootstrap intervals of the two medians separate."
            )
        )
        rows = [
            [
                c["setting"],
                f"{c['a']} vs {c['b']}",
                f"{c.get('wins', 0)} / {c.get('losses', 0)} / {c.get('ties', 0)}",
                num(c.get("p"), ".2g"),
                "-" if c.get("effect") is None else f"{c['effect']:+.2f}",
                {True: "yes", False: "no", None: "-"}[c.get("intervals_separate")],
            ]
            for c in comparisons
        ]
        header = ["setting", "methods", "wins / losses / ties", "p", "effect", "intervals separate"]
        blocks.append(Table(header, rows))
    return blocks


def _ratios(ratios: Mapping[str, Mapping[str, Any]]) -> list[Block]:
    """The ratio of the median executions to 80%, Algorithm 1 over CMA-ES, per setting."""
    blocks: list[Block] = []
    if ratios:
        names = list(dict.fromkeys(k for v in ratios.values() for k in v))
        blocks.append(
            Text(
                "Ratio of the median executions to 80%, Algorithm 1 over CMA-ES (the aim: "
                "<= 0.5). '< x': CMA-ES did not reach 80% within the budget, so the ratio is "
                "below x."
            )
        )
        rows = [
            [label, *(v[n]["text"] if n in v else "-" for n in names)]
            for label, v in ratios.items()
        ]
        blocks.append(Table(["setting", *names], rows))
    return blocks


def _cma_es_step(step: Mapping[str, Mapping[str, Any]]) -> list[Block]:
    """CMA-ES's step size and the scale of its coordinates, per setting."""
    blocks: list[Block] = []
    if step:
        blocks.append(
            Text(
                "CMA-ES's step size: pycma's documentation of CMAEvolutionStrategy asks for "
                "variables scaled so that the optimum lies within about x0 +- 3 sigma0. The "
                "coordinates are scaled by the action model's standard deviations along the "
                "path (CMA_stds), where the bad model's own samples find the successes, so "
                "sigma0 = 1 (in those units):"
            )
        )
        rows = [
            [
                label,
                ", ".join(f"{x:g}" for x in e["sigma0"]),
                ", ".join(f"{e['position_std_mm'][k]:.2g}" for k in ("min", "median", "max")),
                ", ".join(f"{e['rotation_std_deg'][k]:.2g}" for k in ("min", "median", "max")),
            ]
            for label, e in step.items()
        ]
        header = ["setting", "sigma0", "position std (mm): min, median, max", "rotation std (deg)"]
        blocks.append(Table(header, rows))
    return blocks


#: The columns of the Meta-World tasks table, after the task.
TASK_COLUMNS = (
    "good model",
    "bad: initial",
    "alg1: final",
    "alg1: first >= 80%",
    "alg1: held from",
    "alg1: seeds >= 80% within 10",
    "recognition",
)


def _tasks(summary: Mapping[str, Any]) -> list[Block]:
    """The Meta-World table: one row per task (medians over seeds), the searches beside."""
    tasks = summary["tasks"]
    searches = sorted(
        {m for row in tasks.values() for m in row if m in ("map", "cma-es", "pi-bb", "power")}
    )

    def episode(x: float | None) -> str:
        return "never" if x is None else num(x)

    rows = []
    for task, row in tasks.items():
        alg1 = row.get("alg1") or {}
        rec = row.get("recognition") or {}
        crit = row.get("criteria", {})

        def mark(text: str, key: str, crit: Mapping[str, Any] = crit) -> Cell:
            ok = crit.get(key)
            return Cell(text, "" if ok is None else ("ok" if ok else "bad"))

        cells: list[str | Cell] = [
            task,
            mark(pct(row.get("good_success")), "good >= 90%"),
            mark(pct(alg1.get("initial")), "bad initial <= 40%"),
            pct(alg1.get("final")),
            mark(episode(alg1.get("episode_first_80")), "alg1 >= 80% within 10"),
            episode(alg1.get("episode_held")),
            f"{alg1.get('seeds_80_within_10', 0)}/{alg1.get('seeds', 0)}",
            mark(
                f"{pct(rec.get('accuracy'))} of {rec.get('n', 0)}" if rec else "-",
                "recognition >= 90%",
            ),
        ]
        for m in searches:
            s = row.get(m) or {}
            cells.append(f"{pct(s.get('final'))}; {episode(s.get('episode_first_80'))}")
        rows.append(cells)
    met = summary.get("criteria_met", {})
    text = (
        "Medians over seeds. The good model's success is its evaluation before any episode; "
        "the bad model's initial and final success, the first episode at >= 80% and the "
        "episode from which it held (metrics.episode_held) are of Algorithm 1 (the paper's "
        "sample evaluation); each search's cell is its mean's final success and first episode "
        "at >= 80%, with the same budget (the MAP method's: its samples', as Algorithm 1's). "
        "Recognition: the goal model's verdict against "
        "Meta-World's info['success'] over every monitored execution of the task's runs. "
        f"Criteria met, of {met.get('n_tasks', len(tasks))} tasks: "
        + ", ".join(f"{k}: {v}" for k, v in met.items() if k != "n_tasks")
        + "."
    )
    header = ["task", *TASK_COLUMNS, *(f"{m}: final; first >= 80%" for m in searches)]
    blocks: list[Block] = [Text(text), Table(header, rows)]
    why = [
        [task, crit, reason]
        for task, row in tasks.items()
        for crit, reason in row.get("why", {}).items()
    ]
    if why:
        blocks.append(
            Text(
                "Why a criterion is not met, from the runs' own logs: the good model's "
                "evaluations per seed, what Algorithm 1's sampled iterations gave it to learn "
                "from (successes, the goal model's acceptances), the goal model's errors."
            )
        )
        blocks.append(Table(["task", "criterion", "why (measured)"], why))
    return blocks


def _by_outcome(skill: str, table: Mapping[str, Any]) -> tuple[Text, Table]:
    rows = [
        [
            r["bin"],
            str(r["n"]),
            f"{r['accepted']} ({pct(r['accepted'] / r['n'])})",
            str(r["oracle"]),
        ]
        for r in table["rows"]
    ]
    text = Text(f"{skill}: the goal model's verdicts by the {table['label']} ({table['note']}).")
    return text, Table([table["label"], "executions", "accepted", "oracle successes"], rows)


def _pose_error(pose: Mapping[str, Any]) -> list[Block]:
    rows = [
        [
            skill,
            str(e["n"]),
            ", ".join(num(e[f"mm_{k}"], ".3g") for k in ("mean", "std", "max")),
            ", ".join(num(e[f"deg_{k}"], ".3g") for k in ("mean", "std", "max"))
            if e["deg_mean"] is not None
            else "- (symmetric object: no yaw)",
        ]
        for skill, e in pose.items()
    ]
    text = (
        "The perceived object frame against the simulator's (every execution; the mean is "
        "mostly a constant offset of the frame, the spread is what varies)."
    )
    header = ["skill", "executions", "position (mm): mean, std, max", "yaw (deg): mean, std, max"]
    return [Text(text), Table(header, rows)]


def _ablation(rows_in: Sequence[Mapping[str, Any]]) -> list[Block]:
    rows = [
        [
            r["skill"],
            r["condition"],
            str(r["seeds"]),
            pct(r["median_initial_oracle"]),
            pct(r["median_final_oracle"]),
            num(r.get("median_episode_held_80_oracle")),
            num(r["median_episode_first_80_oracle"]),
            f"{r['seeds_reaching_80_within_10']}/{r['seeds']}",
            f"{num(r['median_sample_oracle_successes'])} / {num(r['median_sample_goal_accepted'])}",
        ]
        for r in rows_in
    ]
    header = [
        "skill",
        "conditions",
        "seeds",
        "initial oracle",
        "final oracle (median)",
        "median episode >= 80% held",
        "median episode first >= 80%",
        "seeds >= 80% within 10",
        "succeeded / accepted samples (median)",
    ]
    text = (
        "The adaptive variant with all robot conditions, then with each switched off in turn, "
        "on the same seeds."
    )
    return [Text(text), Table(header, rows)]


def _variance(rows_in: Sequence[Mapping[str, Any]]) -> Table:
    rows = [
        [
            r["skill"],
            f"x{r['scale']:g}",
            str(r["seeds"]),
            pct(r["median_initial_oracle"]),
            pct(r["sample_success_rate"]),
            pct(r["median_final_oracle"]),
            num(r.get("median_episode_held_80_oracle")),
            num(r["median_episode_first_80_oracle"]),
            f"{r['seeds_reaching_80_within_10']}/{r['seeds']}",
        ]
        for r in rows_in
    ]
    header = [
        "skill",
        "teacher variation",
        "seeds",
        "initial oracle (median)",
        "sample success rate",
        "final oracle (median)",
        "median episode >= 80% held",
        "median episode first >= 80%",
        "seeds >= 80% within 10",
    ]
    return Table(header, rows)


def _episode_medians(variants: Mapping[str, Any]) -> list[Block]:
    n = max(
        (len(r["oracle_success_rate"]) for v in variants.values() for r in v["runs"]), default=0
    )
    rows = [
        [str(e)]
        + [
            pct(
                median(
                    [
                        r["oracle_success_rate"][e]
                        for r in v["runs"]
                        if e < len(r["oracle_success_rate"])
                    ]
                )
            )
            for v in variants.values()
        ]
        for e in range(n)
    ]
    text = (
        "Oracle success rate of each episode's model (episode 0: the initial model), median "
        "over the seeds."
    )
    return [Text(text, muted=True), Table(["episode", *variants], rows)]


def _runs_table(variants: Mapping[str, Any]) -> Table:
    rows = []
    for vname, v in variants.items():
        for r in v["runs"]:
            samples = r.get("samples", {})
            rows.append(
                [
                    vname,
                    str(r["seed"]),
                    " ".join(pct(x) for x in r["oracle_success_rate"]),
                    num(r.get("episode_held_80_oracle")),
                    num(r.get("episode_first_80_oracle")),
                    num(r.get("forgotten_at")),
                    f"{samples.get('oracle_successes', '-')}/{samples.get('n', '-')}",
                    num(r.get("wall_time_s"), ".0f"),
                ]
            )
        rows += [[vname, str(err["seed"]), err["error"], *[""] * 5] for err in v.get("errors", [])]
    header = [
        "variant",
        "seed",
        "oracle success by episode",
        ">= 80% held from",
        "first >= 80%",
        "user data forgotten at",
        "samples succeeded (oracle)",
        "wall time (s)",
    ]
    return Table(header, rows)
