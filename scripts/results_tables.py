"""Print the results tables from the published experiments' summaries (docs/results/).

The Results page of the site (docs/site/results/index.md, linked from the README's headline
table) quotes these figures.

Each figure is read from ``docs/results/<experiment>/summary.json``, which ``keyframe-lfd
experiment`` recomputes from the committed runs' logs (``docs/results/<experiment>/runs/``) when
it is given again; nothing here runs a simulation. The held figure (the first episode from which
every later evaluation stays >= 80%) leads, the first episode at >= 80% beside it; medians over
seeds carry their bootstrap interval, pooled rates their Wilson interval (keyframe_lfd.metrics).

    python scripts/results_tables.py [--results docs/results]
    python scripts/results_tables.py --claims     # the claims table (after the 20-seed rerun)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from keyframe_lfd.experiments.claims import claims_table  # noqa: E402
from keyframe_lfd.metrics import wilson_interval  # noqa: E402
from keyframe_lfd.report.claims import claims_markdown, claims_summary_table  # noqa: E402

# the reports' own formatting, so that the Results page's tables read as the reports do
from keyframe_lfd.report.format import num, num_ci, pct, pct_ci  # noqa: E402


def wall_time(s: dict) -> str:
    """An experiment's wall time, counting the earlier invocations whose runs it reused."""
    wall = s.get("wall_time_s") or 0.0
    earlier = s.get("earlier_wall_time_s")
    if earlier:
        return f"{wall + earlier:.0f} s, {earlier:.0f} s of it earlier invocations"
    if s.get("reused_runs") and s.get("runs_wall_time_s"):
        return (
            f"{wall:.0f} s, and {s['reused_runs']} runs reused from earlier invocations "
            f"({s['runs_wall_time_s']:.0f} s of the runs' own time)"
        )
    return f"{wall:.0f} s"


def rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{pct(k / n)} ({pct(lo)[:-1]}-{pct(hi)}, {k}/{n})"


def variant_row(name: str, v: dict[str, Any]) -> list[str]:
    n = len(v["runs"])
    pooled = v.get("final_oracle_pooled")
    return [
        name,
        pct_ci(v["median_initial_oracle"], v.get("median_initial_oracle_ci")),
        num_ci(v.get("median_episode_held_80_oracle"), v.get("median_episode_held_80_oracle_ci"))
        + f", {v.get('seeds_holding_80')}/{n}",
        f"{num(v['median_episode_first_80_oracle'])}, {v['seeds_reaching_80_within_10']}/{n}",
        f"{pct(v['median_final_oracle'])}"
        + (f"; {rate(pooled['k'], pooled['n'])}" if pooled else ""),
    ]


def table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(out + ["| " + " | ".join(r) + " |" for r in rows])


HEADER = [
    "variant",
    "initial (median)",
    ">= 80% held from episode (median, CI), seeds holding",
    "first >= 80% (median), seeds within 10",
    "final (median; all seeds' evaluations)",
]


def recognition_table(rec: dict[str, Any]) -> str:
    """The goal model's recognition per skill: accuracy, precision and recall."""
    return table(
        ["skill", "executions", "accuracy", "precision", "recall"],
        [
            [
                skill,
                str(t["n"]),
                rate(t["tp"] + t["tn"], t["n"]),
                rate(t["tp"], t["tp"] + t["fp"]) if t["tp"] + t["fp"] else "-",
                rate(t["tp"], t["tp"] + t["fn"]) if t["tp"] + t["fn"] else "-",
            ]
            for skill, t in rec.items()
        ],
    )


def baselines_tables(s: dict[str, Any]) -> list[str]:
    """The ``baselines`` experiment's methods per setting and, if any, their comparisons."""
    rows = []
    for r in s["baselines"]:
        held = r.get("executions_held_80_stats", {})
        first = r["executions_first_80_stats"]
        rows.append(
            [
                r["setting"],
                r["method"],
                f"{num_ci(held.get('median'), r.get('executions_held_80_ci'))}, "
                f"{r.get('seeds_holding_80')}/{r['seeds']}",
                f"{num(first['median'])}, {r['seeds_reaching_80']}/{r['seeds']}",
                f"{pct(r['median_initial_oracle'])} -> {pct(r['median_final_oracle'])}",
            ]
        )
    parts = [
        "",
        table(
            [
                "setting",
                "method",
                "executions until >= 80% holds (median, CI), seeds",
                "to first >= 80% (median), seeds",
                "initial -> final (median)",
            ],
            rows,
        ),
    ]
    comp = s.get("comparisons", [])
    if comp:
        parts += [
            "",
            table(
                ["setting", "methods", "wins / losses / ties", "p (Wilcoxon)", "CIs separate"],
                [
                    [
                        c["setting"],
                        f"{c['a']} vs {c['b']}",
                        f"{c.get('wins', 0)}/{c.get('losses', 0)}/{c.get('ties', 0)}",
                        num(c.get("p")),
                        {True: "yes", False: "no", None: "-"}[c.get("intervals_separate")],
                    ]
                    for c in comp
                ],
            ),
        ]
    return parts


def conditions_table(key: str, rows_in: list[dict[str, Any]]) -> str:
    """The ``ablation`` (per condition) or ``teacher_variance`` (per scale) rows."""
    label = "condition" if key == "ablation" else "scale"
    return table(
        ["skill", label, "seeds", "initial", "final (median)", "held from", "first at"],
        [
            [
                r["skill"],
                str(r.get("condition", r.get("scale"))),
                str(r["seeds"]),
                pct(r["median_initial_oracle"]),
                pct(r["median_final_oracle"]),
                num(r.get("median_episode_held_80_oracle")),
                num(r["median_episode_first_80_oracle"]),
            ]
            for r in rows_in
        ],
    )


def experiment(results: Path, name: str, own_only: bool = True) -> str:
    path = results / name / "summary.json"
    if not path.is_file():
        return f"({name}: no summary at {path})"
    s = json.loads(path.read_text())
    rows = [
        variant_row(vname, v)
        for vname, v in s.get("variants", {}).items()
        if not own_only or ", " not in vname or name == "baselines"
    ]
    parts = [f"### {name} (seeds {s.get('seeds')}, {wall_time(s)})", ""]
    parts.append(table(HEADER, rows))
    rec = s.get("recognition") or {}
    if rec:
        parts += ["", recognition_table(rec)]
    if s.get("baselines"):
        parts += baselines_tables(s)
    if s.get("tasks"):
        parts += ["", metaworld_table(s)]
    for key in ("ablation", "teacher_variance"):
        rows_in = s.get(key) or []
        if rows_in:
            parts += ["", conditions_table(key, rows_in)]
    return "\n".join(parts)


def metaworld_table(s: dict[str, Any]) -> str:
    """The ``metaworld`` experiment's tasks: medians over seeds, per method, and the criteria."""
    methods = [
        m for m in ("alg1", "cma-es", "pi-bb", "power") if any(m in t for t in s["tasks"].values())
    ]
    rows = []
    for task, t in s["tasks"].items():
        a = t.get("alg1") or {}
        rec = t.get("recognition") or {}
        row = [
            task,
            pct(t.get("good_success")),
            f"{pct(a.get('initial'))} -> {pct(a.get('final'))}",
            f"{num(a.get('episode_first_80'))}, {a.get('seeds_80_within_10')}/{a.get('seeds')}",
            num(a.get("episode_held")),
            rate(rec["tp"] + rec["tn"], rec["n"]) if rec.get("n") else "-",
        ]
        for m in methods[1:]:
            b = t.get(m) or {}
            row.append(f"{pct(b.get('initial'))} -> {pct(b.get('final'))}" if b else "-")
        rows.append(row)
    header = [
        "task",
        "good",
        "Alg. 1: initial -> final",
        "first >= 80% (median), seeds within 10",
        "held from",
        "recognition",
        *(f"{m}: initial -> final" for m in methods[1:]),
    ]
    met = s.get("criteria_met") or {}
    counts = ", ".join(f"{k}: {v}/{met.get('n_tasks')}" for k, v in met.items() if k != "n_tasks")
    return table(header, rows) + (f"\n\nTasks meeting each criterion: {counts}." if met else "")


def claims_page(results: Path, short: bool = False) -> str:
    """The claims table (keyframe_lfd.experiments.claims) across the experiments' summaries.

    Refuses summaries of runs made before the 20-seed rerun (no mean-path evaluation): one
    table is never made of old and new runs."""
    summaries = {}
    for name in ("fig7", "fig8", "baselines"):
        path = results / name / "summary.json"
        if not path.is_file():
            continue
        s = json.loads(path.read_text())
        old = [
            v for v, d in s.get("variants", {}).items() if "mean" not in d.get("evaluations", {})
        ]
        if old:
            raise SystemExit(
                f"{path}: {len(old)} variants were not evaluated by their mean path (runs from "
                f"before issue 43's rerun, e.g. {old[0]!r}); rerun {name} before the claims table"
            )
        summaries[name] = s
    rows = claims_table(summaries)
    return claims_summary_table(rows) if short else claims_markdown(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--results", type=Path, default=ROOT / "docs" / "results")
    p.add_argument(
        "experiments", nargs="*", default=["fig7", "fig8", "baselines", "teacher-variance"]
    )
    p.add_argument(
        "--claims",
        action="store_true",
        help="print the claims table across fig7, fig8 and baselines instead (Markdown)",
    )
    p.add_argument(
        "--short",
        action="store_true",
        help="with --claims: the README's short table (claim, verdict, measured, paper)",
    )
    args = p.parse_args(argv)
    if args.claims:
        print(claims_page(args.results, short=args.short))
        return 0
    for name in args.experiments:
        print(experiment(args.results, name, own_only=name != "teacher-variance"))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
