"""The goal model's recognition: its verdicts against the oracle, counted and tabled."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from keyframe_lfd.paper import PAPER
from keyframe_lfd.report.document import Table
from keyframe_lfd.report.format import pct, rate

__all__ = ["confusion", "confusion_table"]


def confusion(pairs: Iterable[tuple[int | None, bool | None]]) -> dict[str, Any]:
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


def confusion_table(tables: Mapping[str, Mapping[str, Any]]) -> Table:
    """One row per skill of :func:`confusion`'s tables, the paper's accuracy beside."""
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
        return [rate(tp + tn, t["n"]), rate(tp, tp + fp), rate(tp, tp + fn)]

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
