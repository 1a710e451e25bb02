"""What the documentation site's build does beyond mkdocs.yml (an MkDocs hook, see
docs/decisions/docs.md, "The site: MkDocs, Material, mkdocstrings, one hook").

- :func:`on_files` adds pages that live elsewhere in the repository, read from there at every
  build, so the site never holds a copy that could fall behind: every topic file of
  ``docs/decisions/``, and each experiment's committed ``docs/results/<experiment>/report.md``
  (the text the report code wrote) with only the figures it shows. The rest of
  ``docs/results/`` (its runs, 88 MB) stays out of the site.
- :func:`on_config` appends the Results and Decisions sections to the navigation, in the order
  of ``docs/decisions/README.md``'s index.
- The Results section's first page is ``docs/site/results/index.md``, the overview written for
  the site (what each experiment shows); :func:`on_files` appends to it the list of the reports,
  so a new experiment is listed with no page to edit.
- :class:`SphinxRoles` (a griffe extension, named in mkdocs.yml) turns the docstrings' Sphinx
  roles (``:class:`~keyframe_lfd.hmm.GaussianHMM```) into cross-references: a link where the
  target has an API entry, code text where it has none.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import griffe
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
DECISIONS = ROOT / "docs" / "decisions"
RESULTS = ROOT / "docs" / "results"

log = logging.getLogger("mkdocs.hooks.keyframe_lfd")

_INDEX_ENTRY = re.compile(r"^## \[[^\]]+\]\(([^)#]+\.md)\)", re.MULTILINE)
_IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")


def decision_topics() -> list[Path]:
    """The topic files of docs/decisions/, in the order of its index (README.md)."""
    listed = _INDEX_ENTRY.findall((DECISIONS / "README.md").read_text(encoding="utf-8"))
    topics = [DECISIONS / name for name in listed]
    for path in sorted(DECISIONS.glob("*.md")):
        if path.name != "README.md" and path not in topics:
            log.warning("docs/decisions/%s is not listed in docs/decisions/README.md", path.name)
            topics.append(path)
    return topics


def experiments() -> list[Path]:
    """The experiment folders of docs/results/ that hold a report."""
    return sorted(p.parent for p in RESULTS.glob("*/report.md"))


def on_config(config):
    config.nav = [
        *(config.nav or []),
        {"Results": ["results/index.md"] + [f"results/{e.name}/index.md" for e in experiments()]},
        {"Decisions": ["decisions/README.md"] + [f"decisions/{p.name}" for p in decision_topics()]},
    ]
    return config


def on_files(files: Files, config) -> Files:
    for path in [DECISIONS / "README.md", *decision_topics()]:
        files.append(File.generated(config, f"decisions/{path.name}", abs_src_path=str(path)))
    listing = []
    for folder in experiments():
        report = folder / "report.md"
        files.append(
            File.generated(config, f"results/{folder.name}/index.md", abs_src_path=str(report))
        )
        for name in dict.fromkeys(_IMAGE.findall(report.read_text(encoding="utf-8"))):
            if (folder / name).is_file():  # a missing one is left to the build's link check
                files.append(
                    File.generated(
                        config, f"results/{folder.name}/{name}", abs_src_path=str(folder / name)
                    )
                )
        listing.append(f"- [{folder.name}]({folder.name}/index.md)")
    overview = files.get_file_from_path("results/index.md")  # docs/site/results/index.md
    files.remove(overview)
    text = Path(overview.abs_src_path).read_text(encoding="utf-8").rstrip("\n")
    files.append(
        File.generated(
            config,
            "results/index.md",
            content=f"{text}\n\n{REPORTS_HEADING}\n\n" + "\n".join(listing) + "\n",
        )
    )
    return files


REPORTS_HEADING = "## The reports"


# -------------------------------------------------------------------------------- docstrings
_LITERAL = re.compile(r"(\S?)::[ \t]*$", re.MULTILINE)
_BORDER = re.compile(r"^([ \t]*)=+( +=+)+[ \t]*$")
_ROLE = re.compile(
    r":(?:py:)?(?:class|meth|func|mod|data|attr|exc|obj|const):`(~?)([^`<]+?)(?:\(\))?`"
)


class SphinxRoles(griffe.Extension):
    """Make the numpydoc docstrings read as written in Markdown.

    - Each Sphinx role, which Markdown does not know, becomes an optional cross-reference
      (mkdocs-autorefs) resolved in the docstring's scope: a name with an API entry links to it,
      any other renders as code.
    - A type written ``array, shape (m, D)`` is shown as written: griffe reads it as a Python
      tuple and would print ``(array, shape(m, D))``.
    - reStructuredText's simple tables become Markdown tables, and a literal block's ``::``
      becomes the ``:`` Sphinx shows (the indented block after it is code in Markdown too).
    """

    def on_object(self, *, obj: griffe.Object, **kwargs) -> None:
        d = obj.docstring
        if d is not None:
            value = _ROLE.sub(lambda m: _reference(obj, m[2], short=bool(m[1])), d.value)
            value = _LITERAL.sub(lambda m: m[1] + ":" if m[1] else "", _simple_tables(value))
            obj.docstring = _WrittenTypes(
                value,
                lineno=d.lineno,
                endlineno=d.endlineno,
                parent=d.parent,
                parser=d.parser,
                parser_options=d.parser_options,
            )


def _reference(obj: griffe.Object, name: str, short: bool) -> str:
    name = name.lstrip(".")  # ":mod:`.segment`": relative to the package
    head, _, rest = name.partition(".")
    try:
        target = obj.resolve(head) + (f".{rest}" if rest else "")
    except griffe.NameResolutionError:
        target = name
    title = name.rpartition(".")[2] if short else name
    return f'<autoref identifier="{target}" optional><code>{title}</code></autoref>'


class _WrittenTypes(griffe.Docstring):
    """A docstring whose tuple-looking types (``array, shape (m, D)``) stay the text written."""

    def parse(self, parser=None, **options):
        sections = super().parse(parser, **options)
        for section in sections:
            for item in section.value if isinstance(section.value, list) else ():
                if isinstance(getattr(item, "annotation", None), griffe.ExprTuple):
                    item.annotation = _written_type(self.value, getattr(item, "name", "")) or (
                        ", ".join(map(str, item.annotation.elements))
                    )
        return sections


def _written_type(docstring: str, name: str) -> str | None:
    """The type text after ``name :`` in a numpydoc section line, if there is one."""
    if not name:
        return None
    m = re.search(rf"^\s*(?:\w+,\s*)*{re.escape(name)}(?:,\s*\w+)*\s+:\s*(.+)$", docstring, re.M)
    return m[1].strip() if m else None


def _simple_tables(text: str) -> str:
    """reStructuredText's simple tables (``===  ===`` borders, no header) as Markdown tables;
    a row whose first column is blank continues the row above."""
    lines, out, i = text.split("\n"), [], 0
    while i < len(lines):
        m = _BORDER.match(lines[i])
        end = next((j for j in range(i + 1, len(lines)) if _BORDER.match(lines[j])), None)
        if m is None or end is None:
            out.append(lines[i])
            i += 1
            continue
        starts = [c.start() for c in re.finditer(r"=+", lines[i])]
        rows: list[list[str]] = []
        for line in lines[i + 1 : end]:
            cells = [line[a:b].strip() for a, b in zip(starts, [*starts[1:], None], strict=True)]
            if rows and not cells[0]:
                rows[-1] = [
                    f"{old} {new}".strip() for old, new in zip(rows[-1], cells, strict=True)
                ]
            elif any(cells):
                rows.append(cells)
        indent = m[1]
        out += [""] if out and out[-1].strip() else []
        out += [indent + "|" + " |" * len(starts), indent + "|" + " --- |" * len(starts)]
        out += [
            indent + "| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows
        ]
        i = end + 1
    return "\n".join(out)
