"""One report of a run folder or of an experiment folder, written as report.md and report.html.

A report is built once, as a :class:`Document` (titled sections of text, tables and figures),
and rendered twice: :func:`to_markdown` for ``report.md`` (figures linked) and :func:`to_html`
for ``report.html``, one self-contained file (figures and videos as base64 ``data:`` URIs, the
styles, and a small script that filters the iterations table; nothing is fetched, so it can be
mailed or opened offline).

A **run folder** (``keyframe-lfd improve``, any method) gets: the settings, what the paper
reports for the skill beside this run, the figures, the before/after videos, the per-episode
table, the goal model's recognition (its verdict against the oracle, a confusion table) and
every execution's sample, verdict, oracle, log-likelihood and lambda, in a table that can be
filtered.

An **experiment folder** (``keyframe-lfd experiment``) gets: the variants beside the paper, the
sampling and forgetting counts, the searches' executions to 80% (baselines), the recognition per
skill, the goal model's verdicts by outcome, the perceived frame's error, the ablation and the
teacher-variance tables, the figures, the median success per episode and one line per run.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from keyframe_lfd.io import atomic_path, read_json
from keyframe_lfd.metrics import episode_held, episodes_to_reach, median, wilson_interval
from keyframe_lfd.paper import PAPER
from keyframe_lfd.runfolder import CONFIG, LOG, SUMMARY, RunFolder, monitored_executions

__all__ = [
    "Document",
    "detect",
    "num",
    "num_ci",
    "pct",
    "pct_ci",
    "to_html",
    "to_markdown",
    "write_report",
]

_MIME = {
    ".png": "image/png",
    ".gif": "image/gif",
    ".jpg": "image/jpeg",
    ".mp4": "video/mp4",
    ".webm": "video/webm",
}


# ---------------------------------------------------------------------------------- the document
@dataclass(frozen=True)
class Cell:
    """A table cell: ``text`` (both renderings), a CSS class and, for the HTML only, richer
    markup instead of the escaped text."""

    text: str
    cls: str = ""
    html: str | None = None


@dataclass(frozen=True)
class Row:
    """A table row with HTML attributes (``class``, ``data-*``: the iterations filter)."""

    cells: Sequence[str | Cell]
    attrs: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Table:
    header: Sequence[str]
    rows: Sequence[Sequence[str | Cell] | Row]
    cls: str = ""
    id: str = ""


@dataclass(frozen=True)
class Text:
    text: str
    muted: bool = False


@dataclass(frozen=True)
class Media:
    """Figures and videos of the folder: ``(file name, caption)``; ``empty`` if there are none."""

    items: Sequence[tuple[str, str]]
    empty: str = "no figures"


@dataclass(frozen=True)
class Raw:
    """HTML for the page only (the filter's controls)."""

    html: str


Block = Text | Table | Media | Raw


@dataclass(frozen=True)
class Document:
    """A report: a title and its sections (title, blocks), and the page's script."""

    title: str
    sections: Sequence[tuple[str, Sequence[Block]]]
    script: str = ""


# ------------------------------------------------------------------------------------- entry
def detect(folder: str | os.PathLike) -> str:
    """``"run"`` or ``"experiment"``: what kind of folder ``folder`` is.

    Raises
    ------
    ValueError
        A folder that is neither (the message says what each needs).
    """
    path = Path(folder)
    summary = path / SUMMARY
    if summary.is_file():
        try:
            s = read_json(summary)
        except ValueError as exc:
            raise ValueError(f"{summary}: expected JSON, got {exc}") from None
        if isinstance(s, dict) and "experiment" in s and "episodes" not in s:
            return "experiment"
        if isinstance(s, dict) and "episodes" in s and (path / LOG).is_file():
            return "run"
    raise ValueError(
        f"{path}: not a run folder (summary.json and log.jsonl of keyframe-lfd improve) nor an "
        f"experiment folder (summary.json of keyframe-lfd experiment)"
    )


def write_report(folder: str | os.PathLike) -> Path:
    """Write ``folder/report.md`` and ``folder/report.html`` (atomically) for a run or an
    experiment folder; return the HTML's path.

    Raises
    ------
    ValueError
        ``folder`` is neither a run nor an experiment folder.
    """
    path = Path(folder)
    doc = run_document(path) if detect(path) == "run" else experiment_document(path)
    for name, text in (("report.md", to_markdown(doc)), ("report.html", to_html(doc, path))):
        with atomic_path(path / name) as tmp:
            tmp.write_text(text, encoding="utf-8")
    return path / "report.html"


# ---------------------------------------------------------------------------------- rendering
def _text(c: str | Cell) -> str:
    return c.text if isinstance(c, Cell) else c


def to_markdown(doc: Document) -> str:
    """The document as Markdown; figures and videos are links to the folder's files."""
    out = [f"# {doc.title}", ""]
    for title, blocks in doc.sections:
        out += [f"## {title}", ""]
        for b in blocks:
            if isinstance(b, Text):
                out += [f"*{b.text}*" if b.muted else b.text, ""]
            elif isinstance(b, Table):
                rows = [r.cells if isinstance(r, Row) else r for r in b.rows]
                cell = lambda c: _text(c).replace("|", "\\|").replace("\n", " ")  # noqa: E731
                out.append("| " + " | ".join(map(cell, b.header)) + " |")
                out.append("|" + "---|" * len(b.header))
                out += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
                out.append("")
            elif isinstance(b, Media):
                for name, caption in b.items:
                    video = _MIME.get(Path(name).suffix.lower(), "").startswith("video/")
                    out.append(f"[{caption}]({name})" if video else f"![{caption}]({name})")
                out += ([b.empty] if not b.items else []) + [""]
    return "\n".join(out).rstrip() + "\n"


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _cell_html(c: str | Cell) -> str:
    if not isinstance(c, Cell):
        return f"<td>{_e(c)}</td>"
    cls = f' class="{c.cls}"' if c.cls else ""
    return f"<td{cls}>{c.html if c.html is not None else _e(c.text)}</td>"


def _table_html(t: Table) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in t.header)
    rows = []
    for r in t.rows:
        cells, attrs = (r.cells, r.attrs) if isinstance(r, Row) else (r, {})
        a = "".join(f' {k}="{_e(v)}"' for k, v in attrs.items())
        rows.append(f"<tr{a}>" + "".join(_cell_html(c) for c in cells) + "</tr>")
    cls = f' class="{t.cls}"' if t.cls else ""
    tid = f' id="{t.id}"' if t.id else ""
    return (
        f"<table{cls}{tid}><thead><tr>{head}</tr></thead><tbody>\n"
        + "\n".join(rows)
        + ("\n</tbody></table>")
    )


def _media_html(folder: Path, name: str, caption: str) -> str:
    path = folder / name
    mime = _MIME[path.suffix.lower()]
    uri = f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"
    if mime.startswith("video/"):
        el = f'<video src="{uri}" controls muted loop autoplay playsinline></video>'
    else:
        el = f'<img src="{uri}" alt="{_e(caption)}">'
    return f"<figure>{el}<figcaption>{_e(caption)}</figcaption></figure>"


def to_html(doc: Document, folder: Path) -> str:
    """The document as one self-contained HTML page (the figures read from ``folder``)."""
    parts = []
    for i, (title, blocks) in enumerate(doc.sections):
        body = []
        for b in blocks:
            if isinstance(b, Text):
                body.append(
                    f'<p class="muted">{_e(b.text)}</p>' if b.muted else f"<p>{_e(b.text)}</p>"
                )
            elif isinstance(b, Table):
                body.append(_table_html(b))
            elif isinstance(b, Media):
                figs = [_media_html(folder, n, c) for n, c in b.items]
                body.append("".join(figs) or f'<p class="muted">{_e(b.empty)}</p>')
            else:
                body.append(b.html)
        parts.append(
            f'<section id="s{i}"><h2>{_e(title)}</h2>\n' + "\n".join(body) + "\n</section>"
        )
    nav = " · ".join(f'<a href="#s{i}">{_e(h)}</a>' for i, (h, _) in enumerate(doc.sections))
    script = f"<script>{doc.script}</script>" if doc.script else ""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(doc.title)}</title>
<style>{_CSS}</style>
</head>
<body>
<header><h1>{_e(doc.title)}</h1><nav>{nav}</nav></header>
{chr(10).join(parts)}
<footer>Written by keyframe_lfd.report; self-contained, nothing is fetched.</footer>
{script}
</body>
</html>
"""


_CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 0 auto; max-width: 1200px; padding: 0 16px;
       color: #222; }
header { border-bottom: 1px solid #ccc; margin-bottom: 8px; }
h1 { font-size: 22px; margin: 16px 0 4px; } h2 { font-size: 17px; margin: 22px 0 8px; }
nav a { color: #246; text-decoration: none; } nav { margin-bottom: 8px; }
table { border-collapse: collapse; margin: 6px 0 12px; font-size: 13px; }
th, td { border: 1px solid #ddd; padding: 3px 7px; text-align: right; vertical-align: top; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
table.text td, table.text th, td.text { text-align: left; }
tr.accepted td.g { background: #dfd; } tr.rejected td.g { background: #fdd; }
td.ok { color: #070; } td.bad { color: #a00; }
figure { display: inline-block; margin: 4px 12px 12px 0; vertical-align: top; }
figure img, figure video { max-width: 560px; border: 1px solid #ddd; }
figcaption { font-size: 12px; color: #555; }
pre { margin: 0; font-size: 11px; text-align: left; }
.filters { margin: 6px 0; } .filters label { margin-right: 12px; }
.muted { color: #666; } footer { color: #888; font-size: 12px; margin: 24px 0; }
"""

_FILTER_SCRIPT = """
(function () {
  var table = document.getElementById("iterations");
  if (!table) return;
  var rows = Array.prototype.slice.call(table.tBodies[0].rows);
  var text = document.getElementById("filter-text");
  var verdict = document.getElementById("filter-verdict");
  var oracle = document.getElementById("filter-oracle");
  var episode = document.getElementById("filter-episode");
  var count = document.getElementById("filter-count");
  function apply() {
    var q = text.value.trim().toLowerCase(), shown = 0;
    rows.forEach(function (r) {
      var ok = (!q || r.textContent.toLowerCase().indexOf(q) >= 0) &&
               (!verdict.value || r.dataset.g === verdict.value) &&
               (!oracle.value || r.dataset.oracle === oracle.value) &&
               (!episode.value || r.dataset.episode === episode.value);
      r.hidden = !ok;
      if (ok) shown++;
    });
    count.textContent = shown + " of " + rows.length + " iterations";
  }
  [text, verdict, oracle, episode].forEach(function (el) {
    el.addEventListener("input", apply);
    el.addEventListener("change", apply);
  });
  apply();
})();
"""


# ------------------------------------------------------------------------------------ numbers
def pct(x: float | None) -> str:
    """A rate as a whole percentage, ``0.8`` -> ``"80%"``; None or NaN -> ``"-"``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.0f}%"


def num(x: float | None, fmt: str = "g") -> str:
    """A number in ``fmt``; None -> ``"-"``, +inf -> ``"never"`` (beyond the budget)."""
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "never" if x > 0 else "-inf"
    return format(x, fmt)


def pct_ci(x: float | None, ci: Sequence[float] | None) -> str:
    """A rate with its 95% interval, e.g. ``80% (49-94%)``."""
    out = pct(x)
    if ci is not None and pct(ci[0]) != pct(ci[1]):
        out += f" ({pct(ci[0])[:-1]}-{pct(ci[1])})"
    return out


def num_ci(x: float | None, ci: Sequence[float | None] | None) -> str:
    """A median with its bootstrap interval over the seeds, e.g. ``6 (4-never)``: an interval's
    missing end is "never" (beyond the budget, stored as null)."""
    out = num(x)
    if ci is not None:
        lo, hi = ("never" if v is None else num(v) for v in ci)
        if lo != hi:
            out += f" ({lo}-{hi})"
    return out


def _rate(k: int, n: int) -> str:
    """``k`` of ``n`` as a rate with its Wilson interval (``metrics.wilson_interval``)."""
    return pct_ci(k / n, wilson_interval(k, n)) + f", {k}/{n}" if n else "-"


def _confusion(pairs: Iterable[tuple[int | None, bool | None]]) -> dict[str, Any]:
    """The goal model's verdicts against the oracle: tp, fp, fn, tn and the rates."""
    t = {"tp": 0, "fp": 0, "fn": 0, "tn": 0}
    for g, oracle in pairs:
        if g is None or oracle is None:
            continue
        t[("t" if bool(g) == oracle else "f") + ("p" if g else "n")] += 1
    n = sum(t.values())
    return {
        **t,
        "n": n,
        "accuracy": (t["tp"] + t["tn"]) / n if n else None,
        "precision": t["tp"] / (t["tp"] + t["fp"]) if t["tp"] + t["fp"] else None,
        "recall": t["tp"] / (t["tp"] + t["fn"]) if t["tp"] + t["fn"] else None,
    }


def _confusion_table(tables: Mapping[str, Mapping[str, Any]]) -> Table:
    paper = PAPER["recognition"]
    header = [
        "skill",
        "executions",
        "accepted & succeeded (TP)",
        "accepted, failed (FP)",
        "rejected, succeeded (FN)",
        "rejected & failed (TN)",
        "accuracy (95% Wilson)",
        "precision",
        "recall",
        "paper (accuracy)",
    ]

    def rates(t: Mapping[str, Any]) -> list[str]:
        tp, fp, fn, tn = (t[k] for k in ("tp", "fp", "fn", "tn"))
        return [_rate(tp + tn, t["n"]), _rate(tp, tp + fp), _rate(tp, tp + fn)]

    rows = [
        [
            skill,
            str(t["n"]),
            *(str(t[k]) for k in ("tp", "fp", "fn", "tn")),
            *rates(t),
            pct(paper.get(skill)),
        ]
        for skill, t in tables.items()
    ]
    return Table(header, rows, cls="confusion")


def _figures(folder: Path, first: Sequence[str] = ()) -> list[tuple[str, str]]:
    """The folder's PNG figures, ``first`` first."""
    order = {n: i for i, n in enumerate(first)}
    found = sorted(folder.glob("*.png"), key=lambda p: (order.get(p.name, len(order)), p.name))
    return [(p.name, p.stem) for p in found]


# ---------------------------------------------------------------------------------------- runs
def _paper_for_run(skill: str, kind: str, adaptive: bool) -> list[tuple[str, str]]:
    """What the paper reports for a run of this skill and initial model: (what, value)."""
    out: list[tuple[str, str]] = []
    if skill == "close-box":
        f7, f8 = PAPER["fig7"], PAPER["fig8"]
        if kind == "bad-robot":
            out.append(("initial success (robot, bad model, Fig. 8)", pct(f8["initial"])))
            out.append(("outcome (Fig. 8)", f8["claim"]))
        else:
            initial = f7["initial_good"] if kind == "good" else f7["initial_bad"]
            out.append((f"initial success ({kind} model, Fig. 7)", pct(initial)))
            out.append(("outcome (Fig. 7)", f7["claim"]))
    elif skill == "pour":
        f8 = PAPER["fig8"]
        label = "adaptive" if adaptive else "non-adaptive"
        out.append(("initial success (bad model, Fig. 8)", pct(f8["initial"])))
        eps = f8["pour_episodes_to_success"][label]
        out.append((f"episodes to a successful model ({label}, Fig. 8)", str(eps)))
    rec = PAPER["recognition"].get(skill)
    if rec is not None:
        out.append(("goal-model recognition accuracy", pct(rec)))
    return out


def _metaworld_settings(recorded: Mapping[str, Any] | None) -> list[list[str]]:
    """The Settings rows of a Meta-World task's run: Meta-World's version and the
    :class:`~keyframe_lfd.adapters.metaworld.MetaWorldConfig` fields that differ from the
    defaults (none for the simulation's skills)."""
    if not recorded or not isinstance(recorded.get("config"), Mapping):
        return []
    from keyframe_lfd.adapters.metaworld import MetaWorldConfig

    changed = MetaWorldConfig.recorded_changes(recorded)
    return [
        ["Meta-World", str(recorded.get("version") or "-")],
        ["Meta-World settings changed", json.dumps(changed) if changed else "none"],
    ]


def run_document(folder: Path) -> Document:
    """The report of a run folder."""
    run = RunFolder(folder)
    summary = run.summary()
    config = run.config() if run.file(CONFIG).is_file() else {}
    log = run.log()
    episodes = run.episodes()
    skill = summary.get("skill", config.get("skill", "?"))
    kind = summary.get("kind", config.get("kind", "?"))
    cfg = summary.get("config", config.get("improve", config.get("baseline", {})))
    method = summary.get("method", "alg1")
    title = f"Self-improvement run: {skill}, {kind} demonstrations, seed {summary.get('seed', '?')}"
    settings = [
        ["skill", skill],
        ["method", str(method)],
        ["initial demonstrations", str(summary.get("demos", kind))],
        ["seed", str(summary.get("seed", "-"))],
        *([k, json.dumps(v) if isinstance(v, dict) else str(v)] for k, v in cfg.items()),
        *_metaworld_settings(summary.get("metaworld")),
        ["finished", "yes" if summary.get("done") else "no (still running, or stopped)"],
        ["stopped early", "yes" if summary.get("stopped_early") else "no"],
    ]
    oracle = [e.get("oracle_success_rate") for e in episodes]
    n_eval = {r["episode"]: len(r.get("evaluation", [])) for r in log if r.get("type") == "episode"}
    rec = _confusion((it.get("g"), it.get("oracle")) for it in monitored_executions(log))
    first, held = episodes_to_reach(oracle), episode_held(oracle)

    def evaluated(e: Mapping[str, Any], key: str = "oracle_success_rate") -> str:
        """An episode's rate with the Wilson interval of its evaluation's executions."""
        x, n = e.get(key), n_eval.get(e["episode"], 0)
        if x is None or not n or abs(x * n - round(x * n)) > 1e-9:  # not k of the n logged
            return pct(x)
        return _rate(round(x * n), n)

    final = evaluated(episodes[-1]) if episodes else "-"
    never = "never"
    rows = []
    for what, value in _paper_for_run(skill, kind, bool(cfg.get("adaptive", True))):
        if what.startswith("initial"):
            mine = evaluated(episodes[0]) if episodes else "-"
        elif what.startswith("goal-model"):
            mine = f"{_rate(rec['tp'] + rec['tn'], rec['n'])} monitored executions"
        else:
            mine = (
                f"held >= 80% from episode {never if held is None else held}; first >= 80%: "
                f"{never if first is None else first}; final {final}"
            )
        rows.append([what, value, mine])
    rows = rows or [["-", "the paper has no experiment on this skill", final]]
    videos = [
        (p.name, f"{p.stem}: the {'initial' if p.stem == 'before' else 'final'} model's keyframes")
        for name in ("before", "after")
        for p in sorted(folder.glob(f"{name}.*"))
        if p.suffix.lower() in (".gif", ".mp4", ".webm")
    ]
    ep_header = [
        "episode",
        "oracle success (95% Wilson)",
        "goal acceptance",
        "samples accepted",
        "mean lambda",
        "coverage",
        "accepted samples (total)",
        "states",
        "user data forgotten",
    ]
    ep_rows = [
        [
            str(e["episode"]),
            evaluated(e),
            evaluated(e, "goal_acceptance_rate"),
            pct(e.get("sample_acceptance_rate")),
            num(e.get("mean_lambda"), ".2f"),
            num(e.get("coverage"), ".3e"),
            str(e.get("accepted_samples", "-")),
            str(e.get("n_states", "-")),
            "yes" if e.get("forgotten") else "no",
        ]
        for e in episodes
    ]
    iterations = [r for r in log if r.get("type") == "iteration"]
    sections: list[tuple[str, Sequence[Block]]] = [
        ("Settings", [Table(["setting", "value"], settings, cls="text")]),
        ("The paper and this run", [Table(["", "paper", "this run"], rows, cls="text")]),
        ("Figures", [Media(_figures(folder, ["success.png", "coverage.png"]))]),
        ("Before and after", [Media(videos, "no before/after videos (run with videos on)")]),
        (
            "Episodes",
            [
                Text(
                    "Episode 0 is the initial model. Success and acceptance are of the "
                    "evaluation executions after the episode; samples and lambda of the "
                    "episode's sampled executions.",
                    muted=True,
                ),
                Table(ep_header, ep_rows),
            ],
        ),
        ("Recognition", [_confusion_table({skill: rec})]),
        ("Iterations", [Raw(_filters(iterations)), _iterations_table(iterations)]),
    ]
    return Document(title, sections, _FILTER_SCRIPT)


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
        f'<pre title="x y z | qw qx qy qz, object frame">{_e(lines)}</pre></details>'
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
    header = [
        "episode",
        "iteration",
        "r",
        "lambda",
        "goal model",
        "oracle",
        "log-likelihood",
        "reason",
        "sample (object frame)",
    ]
    return Table(header, rows, id="iterations")


def _filters(iterations: Sequence[Mapping[str, Any]]) -> str:
    episodes = sorted({int(it["episode"]) for it in iterations})
    options = "".join(f'<option value="{e}">episode {e}</option>' for e in episodes)
    return f"""<div class="filters">
<label>contains <input id="filter-text" type="search" placeholder="e.g. lid open"></label>
<label>goal model <select id="filter-verdict"><option value="">any</option>
<option value="1">accepted</option><option value="0">rejected</option></select></label>
<label>oracle <select id="filter-oracle"><option value="">any</option>
<option value="1">success</option><option value="0">failure</option>
<option value="unknown">unknown</option></select></label>
<label>episode <select id="filter-episode"><option value="">any</option>{options}</select></label>
<span id="filter-count" class="muted"></span>
</div>"""


# ---------------------------------------------------------------------------------- experiments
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
        sections.append(("Variants and the paper", [_variants_table(summary)]))
        if all("median_samples" in v for v in variants.values()):
            sections.append(("Sampling and forgetting", _sampling(variants)))
    if summary.get("baselines"):
        sections.append(("Executions to fix the bad model", _baselines(summary)))
    if summary.get("tasks"):
        sections.append(("Meta-World tasks", _tasks(summary)))
    if summary.get("recognition"):
        text = (
            "The goal model's verdict against the oracle, over every monitored execution "
            "(sampled and evaluation) of the experiment's own variants."
        )
        sections.append(("Recognition", [Text(text), _confusion_table(summary["recognition"])]))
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
    sections.append(("Figures", [Media(_figures(folder, summary.get("figures", [])))]))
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


def _variants_table(summary: Mapping[str, Any]) -> Table:
    papers = summary.get("papers", {})
    rows = []
    for vname, v in summary["variants"].items():
        n, pooled = len(v["runs"]), v.get("final_oracle_pooled")
        rows.append(
            [
                vname,
                f"{n} (errors {len(v['errors'])})",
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
                "-" if not pooled else _rate(pooled["k"], pooled["n"]),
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
    def ex(x: float | None) -> str:
        return "never" if x is None else f"{x:g}"

    n_r = ", ".join(str(n) for n in sorted({r["n_per_update"] for r in summary["baselines"]}))
    blocks: list[Block] = [
        Text(
            "Executions counted as the budget: Algorithm 1's sampled executions, the baselines' "
            f"rollouts ({n_r} per episode or update); the evaluation executions after each "
            "episode or update (judged by the oracle, at new object poses) measure and are not "
            f"counted. A run's executions to 80% = {n_r} x the first episode (update) whose "
            "evaluation reaches 80%; 'never': not within the budget. Every method's evaluation "
            "executes its current mean: Algorithm 1's model's optimalPath, a baseline's search "
            "mean (fig7 and fig8 evaluate Algorithm 1's samples instead). Every method starts "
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
    ]
    blocks.append(Table(header, rows))
    comparisons = summary.get("comparisons", [])
    if comparisons:
        blocks.append(
            Text(
                "Algorithm 1 against each search, seed by seed, on the executions until the "
                "evaluation holds >= 80% (never: more than the budget): wins and losses of "
                "Algorithm 1, Wilcoxon's signed-rank test over the seeds (two-sided p), and "
                "whether the bootstrap intervals of the two medians separate."
            )
        )
        rows = [
            [
                c["setting"],
                f"{c['a']} vs {c['b']}",
                f"{c.get('wins', 0)} / {c.get('losses', 0)} / {c.get('ties', 0)}",
                num(c.get("p"), ".2g"),
                {True: "yes", False: "no", None: "-"}[c.get("intervals_separate")],
            ]
            for c in comparisons
        ]
        header = ["setting", "methods", "wins / losses / ties", "p", "intervals separate"]
        blocks.append(Table(header, rows))
    ratios = summary.get("ratios", {})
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
    step = summary.get("cma_es_step", {})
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
        {m for row in tasks.values() for m in row if m in ("cma-es", "pi-bb", "power")}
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
        "at >= 80%, with the same budget. Recognition: the goal model's verdict against "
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
