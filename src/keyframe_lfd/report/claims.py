"""The claims table (:func:`keyframe_lfd.experiments.claims.claims_table`) as report blocks."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from keyframe_lfd.report.document import Block, Document, Table, Text, to_markdown

__all__ = ["CLAIM_COLUMNS", "claims_blocks", "claims_markdown", "claims_summary_table"]

#: The columns of a claims table.
CLAIM_COLUMNS = ("claim", "source", "paper", "measured", "test", "verdict")

_RULE = (
    "Rates are judged by their 95% Wilson interval against the claim's level (held: the whole "
    "interval at or above it; not held: below it; undecided: it holds the level); comparisons "
    "are paired over seeds (Wilcoxon signed-rank, two-sided; the effect size is the "
    "rank-biserial correlation, > 0 when the first line is lower) with Holm's correction "
    "across {scope} (held or not held: adjusted p < 0.05, on the claim's side or the other). "
    "The paper's figures are judged on its evaluation, samples at lambda = 1."
)


def _test(r: Mapping[str, Any]) -> str:
    if r.get("kind") != "comparison":
        return str(r.get("test", "-"))
    p, ph = r.get("p"), r.get("p_holm")
    effect = r.get("estimate")
    parts = [f"Wilcoxon p = {p:.3g}" if p is not None else "Wilcoxon: every pair tied"]
    if ph is not None:
        parts.append(f"Holm {ph:.3g}")
    if effect is not None:
        parts.append(f"effect {effect:+.2f}")
    ci = r.get("median_difference_ci")
    if ci is not None:
        parts.append(f"median difference 95% CI {ci[0]:.3g} to {ci[1]:.3g}")
    return "; ".join(parts)


def _measured(r: Mapping[str, Any]) -> str:
    measured = str(r.get("measured", "-"))
    if r.get("held_within_10") is not None and r.get("n"):
        measured += f"; held >= 80% from an episode <= 10 on {r['held_within_10']} of {r['n']}"
    return measured


def _rows(rows: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    out = []
    for r in rows:
        measured = _measured(r)
        if r.get("mean_path"):
            measured += f" ({r['mean_path']})"
        out.append(
            [str(r["claim"]), str(r["source"]), str(r.get("paper", "-")), measured, _test(r),
             str(r["verdict"])]
        )  # fmt: skip
    return out


def claims_blocks(rows: Sequence[Mapping[str, Any]], scope: str = "this table") -> list[Block]:
    """The rule, then the table of the measured rows (none measured: nothing)."""
    measured = [r for r in rows if r["verdict"] != "not measured"]
    if not measured:
        return []
    return [Text(_RULE.format(scope=scope)), Table(list(CLAIM_COLUMNS), _rows(measured))]


def claims_summary_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The short table (claim, verdict, what we measured, the paper's figure) a front page
    leads with, Markdown, every row included."""
    lines = ["| claim | verdict | measured | paper |", "|---|---|---|---|"]
    for r in rows:
        measured = _measured(r)
        if r.get("kind") == "comparison" and r.get("p_holm") is not None:
            measured += f" (Holm p = {r['p_holm']:.2g})"
        cells = [str(r["claim"]), f"**{r['verdict']}**", measured, str(r.get("paper", "-"))]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def claims_markdown(rows: Sequence[Mapping[str, Any]], title: str = "The paper's claims") -> str:
    """A Markdown page of every row, those not measured included."""
    blocks: list[Block] = [
        Text(_RULE.format(scope="the table")),
        Table(list(CLAIM_COLUMNS), _rows(rows)),
    ]
    return to_markdown(Document(title, [("Claims", blocks)]))
