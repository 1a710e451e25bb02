"""One report of a run folder or of an experiment folder, written as report.md and report.html.

A report is one :class:`Document` (:mod:`~keyframe_lfd.report.document`, which renders it as
Markdown and as one self-contained HTML page), built by :func:`run_document`
(:mod:`~keyframe_lfd.report.run`) or :func:`experiment_document`
(:mod:`~keyframe_lfd.report.experiment`), with the formatting of
:mod:`~keyframe_lfd.report.format` and the recognition tables of
:mod:`~keyframe_lfd.report.recognition`. :func:`write_report` tells which folder it is given
(:func:`detect`) and writes both files.
"""

from __future__ import annotations

import os
from pathlib import Path

from keyframe_lfd.io import atomic_path, read_json
from keyframe_lfd.report.document import (
    Cell,
    Document,
    Media,
    Raw,
    Row,
    Table,
    Text,
    to_html,
    to_markdown,
)
from keyframe_lfd.report.experiment import experiment_document
from keyframe_lfd.report.format import num, num_ci, pct, pct_ci, rate
from keyframe_lfd.report.run import run_document
from keyframe_lfd.runfolder import SUMMARY, RunFolder

__all__ = [
    "Cell",
    "Document",
    "Media",
    "Raw",
    "Row",
    "Table",
    "Text",
    "detect",
    "experiment_document",
    "num",
    "num_ci",
    "pct",
    "pct_ci",
    "rate",
    "run_document",
    "to_html",
    "to_markdown",
    "write_report",
]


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
    if RunFolder(path).is_run():  # its summary and log, in their files or a published one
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
