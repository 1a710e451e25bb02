"""One self-contained ``report.html`` of a run folder or of an experiment folder.

Everything is in the one file: the figures (PNG) and the before/after videos (GIF, or MP4/WebM)
as base64 ``data:`` URIs, the styles, and a small script that filters the iterations table;
nothing is fetched, so the file can be mailed or opened offline.

A **run folder** (``keyframe-lfd improve``) gets: the settings, what the paper reports for the
skill beside our numbers, the figures, the before/after videos, the per-episode table, the goal
model's recognition (its verdict against the oracle, as a confusion table) and every iteration's
sample, verdict, oracle, log-likelihood and lambda in a table that can be filtered.

An **experiment folder** (``keyframe-lfd experiment``) gets: the variants beside the paper, the
sampling and forgetting counts, the recognition confusion table per skill, the figures, the
median success rate per episode of every variant, and one line per run.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from keyframe_lfd.io import atomic_path, read_json, read_jsonl
from keyframe_lfd.paper import PAPER

#: The columns of an experiment's table of variants (here and in its report.md).
VARIANT_COLUMNS = (
    "variant",
    "seeds ok",
    "initial oracle (median)",
    "final oracle (median)",
    "median episode first >= 80%",
    "seeds >= 80% within 10",
    "paper",
)
#: The columns of an experiment's table of sampling and forgetting (Alg. 1), in both reports.
SAMPLING_COLUMNS = (
    "variant",
    "k",
    "samples (median)",
    "succeeded, oracle (median)",
    "accepted, goal model (median)",
    "seeds that forgot the user data",
    "median episode forgotten",
)

__all__ = ["detect", "write_report"]

_MIME = {
    ".png": "image/png",
    ".gif": "image/gif",
    ".jpg": "image/jpeg",
    ".mp4": "video/mp4",
    ".webm": "video/webm",
}


def detect(folder: str | os.PathLike) -> str:
    """``"run"`` or ``"experiment"``: what kind of folder ``folder`` is.

    Raises
    ------
    ValueError
        A folder that is neither (the message says what each needs).
    """
    path = Path(folder)
    summary = path / "summary.json"
    if summary.is_file():
        try:
            s = read_json(summary)
        except ValueError as exc:
            raise ValueError(f"{summary}: expected JSON, got {exc}") from None
        if isinstance(s, dict) and "experiment" in s and "episodes" not in s:
            return "experiment"
        if isinstance(s, dict) and "episodes" in s and (path / "log.jsonl").is_file():
            return "run"
    raise ValueError(
        f"{path}: not a run folder (summary.json and log.jsonl of keyframe-lfd improve) nor an "
        f"experiment folder (summary.json of keyframe-lfd experiment)"
    )


def write_report(folder: str | os.PathLike) -> Path:
    """Write ``folder/report.html`` (atomically) for a run or an experiment folder.

    Parameters
    ----------
    folder : path

    Returns
    -------
    Path
        The report.

    Raises
    ------
    ValueError
        ``folder`` is neither a run nor an experiment folder.
    """
    path = Path(folder)
    kind = detect(path)
    body = _run_page(path) if kind == "run" else _experiment_page(path)
    out = path / "report.html"
    with atomic_path(out) as tmp:
        tmp.write_text(body, encoding="utf-8")
    return out


# ------------------------------------------------------------------------------------ helpers
def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _pct(x: float | None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.0f}%"


def _num(x: float | None, fmt: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "never" if x > 0 else "-inf"
    return format(x, fmt)


def _table(header: Sequence[str], rows: Iterable[Sequence[str]], attrs: str = "") -> str:
    """An HTML table; cells are given as HTML (escape text with :func:`_e`)."""
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table {attrs}><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>"


def _data_uri(path: Path) -> str:
    mime = _MIME[path.suffix.lower()]
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _media(path: Path, caption: str) -> str:
    """A figure, GIF or video file, inline."""
    uri = _data_uri(path)
    if _MIME[path.suffix.lower()].startswith("video/"):
        el = f'<video src="{uri}" controls muted loop autoplay playsinline></video>'
    else:
        el = f'<img src="{uri}" alt="{_e(caption)}">'
    return f"<figure>{el}<figcaption>{_e(caption)}</figcaption></figure>"


def _figures(folder: Path, names: Sequence[str] | None = None) -> list[Path]:
    found = sorted(folder.glob("*.png"))
    if names is not None:
        order = {n: i for i, n in enumerate(names)}
        found.sort(key=lambda p: order.get(p.name, len(order)))
    return found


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


def _confusion_table(tables: Mapping[str, Mapping[str, Any]], paper: Mapping[str, float]) -> str:
    rows = []
    for skill, t in tables.items():
        rows.append(
            [
                _e(skill),
                str(t["n"]),
                str(t["tp"]),
                str(t["fp"]),
                str(t["fn"]),
                str(t["tn"]),
                _pct(t["accuracy"]),
                _pct(t["precision"]),
                _pct(t["recall"]),
                _pct(paper.get(skill)),
            ]
        )
    header = [
        "skill",
        "executions",
        "accepted & succeeded (TP)",
        "accepted, failed (FP)",
        "rejected, succeeded (FN)",
        "rejected & failed (TN)",
        "accuracy",
        "precision",
        "recall",
        "paper (accuracy)",
    ]
    return _table(header, rows, 'class="confusion"')


def _page(title: str, sections: Sequence[tuple[str, str]], script: str = "") -> str:
    nav = " · ".join(f'<a href="#s{i}">{_e(h)}</a>' for i, (h, _) in enumerate(sections))
    parts = "\n".join(
        f'<section id="s{i}"><h2>{_e(h)}</h2>\n{content}\n</section>'
        for i, (h, content) in enumerate(sections)
    )
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<header><h1>{_e(title)}</h1><nav>{nav}</nav></header>
{parts}
<footer>Written by keyframe_lfd.report; self-contained, nothing is fetched.</footer>
{f"<script>{script}</script>" if script else ""}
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


# ---------------------------------------------------------------------------------------- runs
def _yes_no(x: bool | None, yes: str, no: str) -> tuple[str, str]:
    """(text, css class) of a truth value that may be unknown."""
    if x is None:
        return "-", ""
    return (yes, "ok") if x else (no, "bad")


def _sample_cell(sample: Sequence[Sequence[float]]) -> str:
    lines = "\n".join(
        f"{i + 1}: "
        + " ".join(f"{v: .3f}" for v in kf[:3])
        + " | "
        + " ".join(f"{v: .3f}" for v in kf[3:])
        for i, kf in enumerate(sample)
    )
    return (
        f"<details><summary>{len(sample)} keyframes</summary>"
        f'<pre title="x y z | qw qx qy qz, object frame">{_e(lines)}</pre></details>'
    )


def _paper_for_run(skill: str, kind: str, adaptive: bool) -> list[tuple[str, str]]:
    """What the paper reports for a run of this skill and initial model: (what, value)."""

    out: list[tuple[str, str]] = []
    if skill == "close-box":
        f7, f8 = PAPER["fig7"], PAPER["fig8"]
        if kind == "bad-robot":
            out.append(("initial success (robot, bad model, Fig. 8)", _pct(f8["initial"])))
            out.append(("outcome (Fig. 8)", f8["claim"]))
        else:
            initial = f7["initial_good"] if kind == "good" else f7["initial_bad"]
            out.append((f"initial success ({kind} model, Fig. 7)", _pct(initial)))
            out.append(("outcome (Fig. 7)", f7["claim"]))
    elif skill == "pour":
        f8 = PAPER["fig8"]
        label = "adaptive" if adaptive else "non-adaptive"
        out.append(("initial success (bad model, Fig. 8)", _pct(f8["initial"])))
        eps = f8["pour_episodes_to_success"][label]
        out.append((f"episodes to a successful model ({label}, Fig. 8)", str(eps)))
    rec = PAPER["recognition"].get(skill)
    if rec is not None:
        out.append(("goal-model recognition accuracy", _pct(rec)))
    return out


def _first_at(rates: Sequence[float | None], level: float = 0.8) -> int | None:
    return next((e for e, r in enumerate(rates) if e >= 1 and r is not None and r >= level), None)


def _run_page(folder: Path) -> str:
    summary = read_json(folder / "summary.json")
    config = read_json(folder / "config.json") if (folder / "config.json").is_file() else {}
    log = read_jsonl(folder / "log.jsonl")
    iterations = [r for r in log if r.get("type") == "iteration"]
    episodes = ([summary["initial"]] if summary.get("initial") else []) + summary.get(
        "episodes", []
    )
    skill = summary.get("skill", config.get("skill", "?"))
    kind = summary.get("kind", config.get("kind", "?"))
    cfg = summary.get("config", config.get("improve", {}))
    title = f"Self-improvement run: {skill}, {kind} demonstrations, seed {summary.get('seed', '?')}"
    sections: list[tuple[str, str]] = []

    settings = [
        ["skill", _e(skill)],
        ["initial demonstrations", _e(summary.get("demos", kind))],
        ["seed", _e(summary.get("seed", "-"))],
        *([[_e(k), _e(v)] for k, v in cfg.items()]),
        ["finished", "yes" if summary.get("done") else "no (still running, or stopped)"],
        ["stopped early", "yes" if summary.get("stopped_early") else "no"],
    ]
    sections.append(("Settings", _table(["setting", "value"], settings, 'class="text"')))

    oracle = [e.get("oracle_success_rate") for e in episodes]
    rec = _confusion(
        (it.get("g"), it.get("oracle"))
        for r in log
        for it in ([r] if r.get("type") == "iteration" else r.get("evaluation", []))
    )
    first = _first_at(oracle)
    ours = {
        "initial": _pct(oracle[0]) if oracle else "-",
        "final": _pct(oracle[-1]) if oracle else "-",
        "first": "never" if first is None else f"episode {first}",
        "rec": f"{_pct(rec['accuracy'])} of {rec['n']} monitored executions",
    }
    paper = _paper_for_run(skill, kind, bool(cfg.get("adaptive", True)))
    rows = []
    for what, value in paper:
        if what.startswith("initial"):
            mine = ours["initial"]
        elif what.startswith("goal-model"):
            mine = ours["rec"]
        else:
            mine = f"final {ours['final']}; first >= 80%: {ours['first']}"
        rows.append([_e(what), _e(value), _e(mine)])
    if not rows:
        rows.append(["-", "the paper has no experiment on this skill", _e(ours["final"])])
    sections.append(
        ("The paper and this run", _table(["", "paper", "this run"], rows, 'class="text"'))
    )

    figs = [_media(p, p.stem) for p in _figures(folder, ["success.png", "coverage.png"])]
    sections.append(("Figures", "".join(figs) or '<p class="muted">no figures in the folder</p>'))
    vids = [
        _media(
            p,
            f"{p.stem}: the {'initial' if p.stem == 'before' else 'final'} model's mean keyframes",
        )
        if p.stem in ("before", "after")
        else _media(p, p.stem)
        for name in ("before", "after")
        for p in sorted(folder.glob(f"{name}.*"))
        if p.suffix.lower() in (".gif", ".mp4", ".webm")
    ]
    sections.append(
        (
            "Before and after",
            "".join(vids) or '<p class="muted">no before/after videos (run with videos on)</p>',
        )
    )

    ep_rows = []
    for e in episodes:
        ep_rows.append(
            [
                str(e["episode"]),
                _pct(e.get("oracle_success_rate")),
                _pct(e.get("goal_acceptance_rate")),
                _pct(e.get("sample_acceptance_rate")),
                _num(e.get("mean_lambda"), ".2f"),
                _num(e.get("coverage"), ".3e"),
                str(e.get("accepted_samples", "-")),
                str(e.get("n_states", "-")),
                "yes" if e.get("forgotten") else "no",
            ]
        )
    sections.append(
        (
            "Episodes",
            '<p class="muted">Episode 0 is the initial model. Success and acceptance are of the '
            "evaluation executions after the episode; samples and lambda of the episode's "
            "sampled executions.</p>"
            + _table(
                [
                    "episode",
                    "oracle success",
                    "goal acceptance",
                    "samples accepted",
                    "mean lambda",
                    "coverage",
                    "accepted samples (total)",
                    "states",
                    "user data forgotten",
                ],
                ep_rows,
            ),
        )
    )
    sections.append(("Recognition", _confusion_table({skill: rec}, _paper_recognition())))
    sections.append(("Iterations", _iterations_table(iterations)))
    return _page(title, sections, _FILTER_SCRIPT)


def _paper_recognition() -> dict[str, float]:

    return dict(PAPER["recognition"])


def _iterations_table(iterations: Sequence[Mapping[str, Any]]) -> str:
    rows = []
    for it in iterations:
        g, oracle = it.get("g"), it.get("oracle")
        gt, gc = _yes_no(None if g is None else bool(g), "accepted", "rejected")
        ot, oc = _yes_no(oracle, "success", "failure")
        ll = it.get("log_likelihood")
        cells = [
            str(it["episode"]),
            str(it["iteration"]),
            _num(it.get("r"), ".2f"),
            _num(it.get("lambda"), ".3f"),
            gt,
            ot,
            "-inf" if ll is None and g is not None else _num(ll, ".1f"),
            _e(it.get("reason", "")),
            _sample_cell(it.get("sample", [])),
        ]
        state = "" if g is None else ("accepted" if g else "rejected")
        rows.append((cells, state, gc, oc, g, oracle, it["episode"]))
    body = []
    for cells, state, gc, oc, g, oracle, ep in rows:
        data = (
            f'data-g="{"" if g is None else int(g)}" '
            f'data-oracle="{"unknown" if oracle is None else int(bool(oracle))}" '
            f'data-episode="{ep}"'
        )
        tds = [f"<td>{c}</td>" for c in cells]
        tds[4] = f'<td class="g {gc}">{cells[4]}</td>'
        tds[5] = f'<td class="{oc}">{cells[5]}</td>'
        tds[7] = f'<td class="text">{cells[7]}</td>'
        body.append(f'<tr class="{state}" {data}>{"".join(tds)}</tr>')
    episodes = sorted({int(it["episode"]) for it in iterations})
    options = "".join(f'<option value="{e}">episode {e}</option>' for e in episodes)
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
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    return f"""
<div class="filters">
<label>contains <input id="filter-text" type="search" placeholder="e.g. lid open"></label>
<label>goal model <select id="filter-verdict"><option value="">any</option>
<option value="1">accepted</option><option value="0">rejected</option></select></label>
<label>oracle <select id="filter-oracle"><option value="">any</option>
<option value="1">success</option><option value="0">failure</option>
<option value="unknown">unknown</option></select></label>
<label>episode <select id="filter-episode"><option value="">any</option>{options}</select></label>
<span id="filter-count" class="muted"></span>
</div>
<table id="iterations"><thead><tr>{head}</tr></thead><tbody>
{chr(10).join(body)}
</tbody></table>"""


# ---------------------------------------------------------------------------------- experiments
def _experiment_page(folder: Path) -> str:
    summary = read_json(folder / "summary.json")
    name = summary["experiment"]
    papers = summary.get("papers", {})
    overrides = summary.get("overrides", {})
    variants = summary.get("variants", {})
    title = f"Experiment {name}"
    sections: list[tuple[str, str]] = []
    about = [
        ["experiment", _e(name)],
        ["seeds", _e(summary.get("seeds"))],
        ["settings changed from the paper's", _e(json.dumps(overrides) if overrides else "none")],
        ["wall time", f"{summary.get('wall_time_s', 0):.0f} s"],
        ["failed runs", str(len(summary.get("errors", [])))],
    ]
    sections.append(("Settings", _table(["setting", "value"], about, 'class="text"')))
    if variants:
        rows = [
            [
                _e(vname),
                f"{len(v['runs'])} (errors {len(v['errors'])})",
                _pct(v.get("median_initial_oracle")),
                _pct(v.get("median_final_oracle")),
                _num(v.get("median_episode_first_80_oracle"), "g"),
                f"{v.get('seeds_reaching_80_within_10', 0)}/{len(v['runs'])}",
                _e(papers.get(vname, "")),
            ]
            for vname, v in variants.items()
        ]
        sections.append(("Variants and the paper", _table(VARIANT_COLUMNS, rows)))
        if all("median_samples" in v for v in variants.values()):
            rows = [
                [
                    _e(vname),
                    _e(", ".join(str(k) for k in sorted({r.get("k") for r in v["runs"]} - {None}))),
                    _num(v.get("median_samples"), "g"),
                    _num(v.get("median_sample_oracle_successes"), "g"),
                    _num(v.get("median_sample_goal_accepted"), "g"),
                    f"{v.get('seeds_forgetting_user_data', 0)}/{len(v['runs'])}",
                    _num(v.get("median_episode_forgotten"), "g"),
                ]
                for vname, v in variants.items()
            ]
            sections.append(("Sampling and forgetting", _table(SAMPLING_COLUMNS, rows)))
    if summary.get("recognition"):
        sections.append(
            ("Recognition", _confusion_table(summary["recognition"], PAPER["recognition"]))
        )
    figs = [_media(p, p.stem) for p in _figures(folder)]
    videos = [
        _media(p, p.stem)
        for p in sorted(folder.glob("*"))
        if p.suffix.lower() in (".gif", ".mp4", ".webm")
    ]
    sections.append(("Figures", "".join(figs + videos) or '<p class="muted">no figures</p>'))
    if variants:
        sections.append(("Episodes (median over seeds)", _episode_medians(variants)))
        sections.append(("Runs", _runs_table(variants)))
    if "values" in summary:  # fig5: Eq. 1
        r = summary.get("r", [])
        rows = [[_e(k)] + [_num(x, ".3f") for x in vals] for k, vals in summary["values"].items()]
        sections.append(
            ("Eq. 1: lambda against r", _table(["r ="] + [_num(x, ".1f") for x in r], rows))
        )
    return _page(title, sections)


def _median(values: Sequence[float]) -> float | None:
    v = sorted(values)
    if not v:
        return None
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else (v[mid - 1] + v[mid]) / 2


def _episode_medians(variants: Mapping[str, Any]) -> str:
    n = max(
        (len(r["oracle_success_rate"]) for v in variants.values() for r in v["runs"]), default=0
    )
    rows = []
    for e in range(n):
        cells = [str(e)]
        for v in variants.values():
            vals = [
                r["oracle_success_rate"][e]
                for r in v["runs"]
                if e < len(r["oracle_success_rate"]) and r["oracle_success_rate"][e] is not None
            ]
            cells.append(_pct(_median(vals)))
        rows.append(cells)
    return (
        '<p class="muted">Oracle success rate of each episode\'s model (episode 0: the initial '
        "model), median over the seeds.</p>" + _table(["episode", *variants], rows)
    )


def _runs_table(variants: Mapping[str, Any]) -> str:
    rows = []
    for vname, v in variants.items():
        for r in v["runs"]:
            samples = r.get("samples", {})
            rows.append(
                [
                    _e(vname),
                    str(r["seed"]),
                    _e(" ".join(_pct(x) for x in r["oracle_success_rate"])),
                    _num(r.get("episode_first_80_oracle"), "g"),
                    _num(r.get("forgotten_at"), "g"),
                    _e(f"{samples.get('oracle_successes', '-')}/{samples.get('n', '-')}"),
                    _num(r.get("wall_time_s"), ".0f"),
                ]
            )
        for err in v.get("errors", []):
            rows.append([_e(vname), str(err["seed"]), _e(err["error"]), "", "", "", ""])
    header = [
        "variant",
        "seed",
        "oracle success by episode",
        "first >= 80%",
        "user data forgotten at",
        "samples succeeded (oracle)",
        "wall time (s)",
    ]
    return _table(header, rows)
