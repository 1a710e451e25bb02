"""The report of a run folder (``keyframe-lfd improve``, any method).

It holds: the settings (with what the skill's backend recorded of its own), what the paper
reports for the skill beside this run, the figures, the before/after videos, the per-episode
table, the goal model's recognition (its verdict against the oracle, a confusion table) and
every execution's sample, verdict, oracle, log-likelihood and lambda, in a table that can be
filtered.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from keyframe_lfd.backends import backend_of
from keyframe_lfd.metrics import episode_held, episodes_to_reach
from keyframe_lfd.paper import PAPER, RUNS
from keyframe_lfd.report.document import (
    FILTER_SCRIPT,
    Block,
    Cell,
    Document,
    Media,
    Raw,
    Row,
    Table,
    Text,
    escape,
    figures,
    filter_controls,
)
from keyframe_lfd.report.format import num, pct, rate
from keyframe_lfd.report.recognition import confusion, confusion_table
from keyframe_lfd.runfolder import CONFIG, RunFolder, monitored_executions

__all__ = ["paper_for_run", "run_document"]

_EPISODE_COLUMNS = (
    "episode",
    "oracle success (95% Wilson)",
    "goal acceptance",
    "samples accepted",
    "mean lambda",
    "coverage",
    "accepted samples (total)",
    "states",
    "user data forgotten",
)
_ITERATION_COLUMNS = (
    "episode",
    "iteration",
    "r",
    "lambda",
    "goal model",
    "oracle",
    "log-likelihood",
    "reason",
    "sample (object frame)",
)


def run_document(folder: Path) -> Document:
    """The report of a run folder."""
    run = RunFolder(folder)
    summary = run.summary()
    config = run.config() if run.has(CONFIG) else {}
    log = run.log()
    episodes = run.episodes()
    skill = summary.get("skill", config.get("skill", "?"))
    kind = summary.get("kind", config.get("kind", "?"))
    cfg = summary.get("config", config.get("improve", config.get("baseline", {})))
    title = f"Self-improvement run: {skill}, {kind} demonstrations, seed {summary.get('seed', '?')}"
    n_eval = {r["episode"]: len(r.get("evaluation", [])) for r in log if r.get("type") == "episode"}
    rec = confusion((it.get("g"), it.get("oracle")) for it in monitored_executions(log))
    paper = _paper_table(skill, kind, bool(cfg.get("adaptive", True)), episodes, n_eval, rec)
    iterations = [r for r in log if r.get("type") == "iteration"]
    sections: list[tuple[str, Sequence[Block]]] = [
        (
            "Settings",
            [Table(["setting", "value"], _settings(summary, config, cfg, skill, kind), cls="text")],
        ),
        ("The paper and this run", [paper]),
        ("Figures", [Media(figures(folder, ["success.png", "coverage.png"]))]),
        (
            "Before and after",
            [Media(_videos(folder), "no before/after videos (run with videos on)")],
        ),
        (
            "Episodes",
            [
                Text(
                    "Episode 0 is the initial model. Success and acceptance are of the "
                    "evaluation executions after the episode; samples and lambda of the "
                    "episode's sampled executions.",
                    muted=True,
                ),
                _episodes_table(episodes, n_eval),
            ],
        ),
        ("Recognition", [confusion_table({skill: rec})]),
        (
            "Iterations",
            [
                Raw(filter_controls(sorted({int(it["episode"]) for it in iterations}))),
                _iterations_table(iterations),
            ],
        ),
    ]
    return Document(title, sections, FILTER_SCRIPT)


def _settings(
    summary: Mapping[str, Any],
    config: Mapping[str, Any],
    cfg: Mapping[str, Any],
    skill: str,
    kind: str,
) -> list[list[str]]:
    """The run's settings: its method's (``cfg``), and what its backend recorded."""
    return [
        ["skill", skill],
        ["method", str(summary.get("method", "alg1"))],
        ["initial demonstrations", str(summary.get("demos", kind))],
        ["seed", str(summary.get("seed", "-"))],
        *([k, json.dumps(v) if isinstance(v, dict) else str(v)] for k, v in cfg.items()),
        *_backend_settings(skill, config),
        ["finished", "yes" if summary.get("done") else "no (still running, or stopped)"],
        ["stopped early", "yes" if summary.get("stopped_early") else "no"],
    ]


def _backend_settings(skill: str, config: Mapping[str, Any]) -> list[list[str]]:
    """The settings rows of what the skill's backend recorded in the run's ``config.json``
    (:meth:`~keyframe_lfd.backends.Backend.record_rows`); none without a skill."""
    if not isinstance(skill, str) or not skill:
        return []
    return [list(row) for row in backend_of(skill).record_rows(config)]


def paper_for_run(skill: str, kind: str, adaptive: bool) -> list[tuple[str, str]]:
    """What the paper reports for a run of this skill and initial model, (what, value): the rows
    of :data:`keyframe_lfd.paper.RUNS` for its kind, then the goal model's recognition."""
    by_kind = RUNS.get(skill, {})
    variant = "adaptive" if adaptive else "non-adaptive"
    out = []
    for what, value in by_kind.get(kind, by_kind.get("*", ())):
        if isinstance(value, Mapping):
            value = value[variant]
        out.append(
            (what.format(variant=variant), pct(value) if isinstance(value, float) else str(value))
        )
    rec = PAPER["recognition"].get(skill)
    if rec is not None:
        out.append(("goal-model recognition accuracy", pct(rec)))
    return out


def _evaluated(
    e: Mapping[str, Any], n_eval: Mapping[int, int], key: str = "oracle_success_rate"
) -> str:
    """An episode's rate with the Wilson interval of its evaluation's executions."""
    x, n = e.get(key), n_eval.get(e["episode"], 0)
    if x is None or not n or abs(x * n - round(x * n)) > 1e-9:  # not k of the n logged
        return pct(x)
    return rate(round(x * n), n)


def _paper_table(
    skill: str,
    kind: str,
    adaptive: bool,
    episodes: Sequence[Mapping[str, Any]],
    n_eval: Mapping[int, int],
    rec: Mapping[str, Any],
) -> Table:
    """The paper's values for the run (:func:`paper_for_run`) beside the run's own."""
    oracle = [e.get("oracle_success_rate") for e in episodes]
    first, held = episodes_to_reach(oracle), episode_held(oracle)
    final = _evaluated(episodes[-1], n_eval) if episodes else "-"
    never = "never"
    rows = []
    for what, value in paper_for_run(skill, kind, adaptive):
        if what.startswith("initial"):
            mine = _evaluated(episodes[0], n_eval) if episodes else "-"
        elif what.startswith("goal-model"):
            mine = f"{rate(rec['tp'] + rec['tn'], rec['n'])} monitored executions"
        else:
            mine = (
                f"held >= 80% from episode {never if held is None else held}; first >= 80%: "
                f"{never if first is None else first}; final {final}"
            )
        rows.append([what, value, mine])
    rows = rows or [["-", "the paper has no experiment on this skill", final]]
    return Table(["", "paper", "this run"], rows, cls="text")


def _videos(folder: Path) -> list[tuple[str, str]]:
    """The run's before/after films: (file name, caption)."""
    return [
        (p.name, f"{p.stem}: the {'initial' if p.stem == 'before' else 'final'} model's keyframes")
        for name in ("before", "after")
        for p in sorted(folder.glob(f"{name}.*"))
        if p.suffix.lower() in (".gif", ".mp4", ".webm")
    ]


def _episodes_table(episodes: Sequence[Mapping[str, Any]], n_eval: Mapping[int, int]) -> Table:
    rows = [
        [
            str(e["episode"]),
            _evaluated(e, n_eval),
            _evaluated(e, n_eval, "goal_acceptance_rate"),
            pct(e.get("sample_acceptance_rate")),
            num(e.get("mean_lambda"), ".2f"),
            num(e.get("coverage"), ".3e"),
            str(e.get("accepted_samples", "-")),
            str(e.get("n_states", "-")),
            "yes" if e.get("forgotten") else "no",
        ]
        for e in episodes
    ]
    return Table(_EPISODE_COLUMNS, rows)


def _yes_no(x: bool | None, yes: str, no: str) -> Cell:
    if x is None:
        return Cell("-")
    return Cell(yes, "ok") if x else Cell(no, "bad")


def _sample_cell(sample: Sequence[Sequence[float]]) -> Cell:
    lines = "\n".join(
        f"{i + 1}: "
        + " ".join(f"{v: .3f}" for v in kf[:3])
        + " | "
        + " ".join(f"{v: .3f}" for v in kf[3:])
        for i, kf in enumerate(sample)
    )
    markup = (
        f"<details><summary>{len(sample)} keyframes</summary>"
        f'<pre title="x y z | qw qx qy qz, object frame">{escape(lines)}</pre></details>'
    )
    return Cell(f"{len(sample)} keyframes", html=markup)


def _iterations_table(iterations: Sequence[Mapping[str, Any]]) -> Table:
    rows = []
    for it in iterations:
        g, oracle = it.get("g"), it.get("oracle")
        verdict = _yes_no(None if g is None else bool(g), "accepted", "rejected")
        ll = it.get("log_likelihood")
        cells = [
            str(it["episode"]),
            str(it["iteration"]),
            num(it.get("r"), ".2f"),
            num(it.get("lambda"), ".3f"),
            Cell(verdict.text, f"g {verdict.cls}".strip()),
            _yes_no(oracle, "success", "failure"),
            "-inf" if ll is None and g is not None else num(ll, ".1f"),
            Cell(str(it.get("reason", "")), "text"),
            _sample_cell(it.get("sample", [])),
        ]
        attrs = {
            "class": "" if g is None else ("accepted" if g else "rejected"),
            "data-g": "" if g is None else str(int(g)),
            "data-oracle": "unknown" if oracle is None else str(int(bool(oracle))),
            "data-episode": str(it["episode"]),
        }
        rows.append(Row(cells, attrs))
    return Table(_ITERATION_COLUMNS, rows, id="iterations")
