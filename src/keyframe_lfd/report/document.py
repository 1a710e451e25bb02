"""The document model of a report, rendered as Markdown and as one self-contained HTML page.

A report is built once, as a :class:`Document` (titled sections of text, tables and figures),
and rendered twice: :func:`to_markdown` for ``report.md`` (figures linked) and :func:`to_html`
for ``report.html``, one self-contained file (figures and videos as base64 ``data:`` URIs, the
styles, and a small script that filters a table's rows, :data:`FILTER_SCRIPT`; nothing is
fetched, so it can be mailed or opened offline).
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "FILTER_SCRIPT",
    "Block",
    "Cell",
    "Document",
    "Media",
    "Raw",
    "Row",
    "Table",
    "Text",
    "escape",
    "figures",
    "filter_controls",
    "to_html",
    "to_markdown",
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


def escape(x: object) -> str:
    """``x`` as HTML text (quotes escaped too)."""
    return html.escape(str(x), quote=True)


def _cell_html(c: str | Cell) -> str:
    if not isinstance(c, Cell):
        return f"<td>{escape(c)}</td>"
    cls = f' class="{c.cls}"' if c.cls else ""
    return f"<td{cls}>{c.html if c.html is not None else escape(c.text)}</td>"


def _table_html(t: Table) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in t.header)
    rows = []
    for r in t.rows:
        cells, attrs = (r.cells, r.attrs) if isinstance(r, Row) else (r, {})
        a = "".join(f' {k}="{escape(v)}"' for k, v in attrs.items())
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
        el = f'<img src="{uri}" alt="{escape(caption)}">'
    return f"<figure>{el}<figcaption>{escape(caption)}</figcaption></figure>"


def to_html(doc: Document, folder: Path) -> str:
    """The document as one self-contained HTML page (the figures read from ``folder``)."""
    parts = []
    for i, (title, blocks) in enumerate(doc.sections):
        body = []
        for b in blocks:
            if isinstance(b, Text):
                body.append(
                    f'<p class="muted">{escape(b.text)}</p>'
                    if b.muted
                    else f"<p>{escape(b.text)}</p>"
                )
            elif isinstance(b, Table):
                body.append(_table_html(b))
            elif isinstance(b, Media):
                figs = [_media_html(folder, n, c) for n, c in b.items]
                body.append("".join(figs) or f'<p class="muted">{escape(b.empty)}</p>')
            else:
                body.append(b.html)
        parts.append(
            f'<section id="s{i}"><h2>{escape(title)}</h2>\n' + "\n".join(body) + "\n</section>"
        )
    nav = " · ".join(f'<a href="#s{i}">{escape(h)}</a>' for i, (h, _) in enumerate(doc.sections))
    script = f"<script>{doc.script}</script>" if doc.script else ""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{escape(doc.title)}</title>
<style>{_CSS}</style>
</head>
<body>
<header><h1>{escape(doc.title)}</h1><nav>{nav}</nav></header>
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

#: The page's script: filters the rows of the table ``id="iterations"`` by the controls of
#: :func:`filter_controls` (a row's text and its ``data-g``, ``data-oracle``, ``data-episode``).
FILTER_SCRIPT = """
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


def figures(folder: Path, first: Sequence[str] = ()) -> list[tuple[str, str]]:
    """The folder's PNG figures, ``first`` first."""
    order = {n: i for i, n in enumerate(first)}
    found = sorted(folder.glob("*.png"), key=lambda p: (order.get(p.name, len(order)), p.name))
    return [(p.name, p.stem) for p in found]


def filter_controls(episodes: Iterable[int]) -> str:
    """The controls of :data:`FILTER_SCRIPT` over the table ``id="iterations"``: a text, the
    goal model's verdict, the oracle and one of ``episodes``."""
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
