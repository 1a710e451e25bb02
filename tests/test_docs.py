"""The documentation site (mkdocs.yml, docs/site/, docs/hooks.py): it builds in strict mode with
no warning, every tutorial's Python runs as written, and Chromium shows its pages. The README, the
front page, is held to the same: its Python runs as written and every link it has resolves.

A tutorial runs in this venv unless its front matter names another (``venv: .venv-metaworld``:
Meta-World pins its own MuJoCo); such a page runs in that venv's Python, in a subprocess, and is
skipped where that venv has not been made (``make check-metaworld`` makes it).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from browser import open_page

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((ROOT / "docs" / "site" / "tutorials").glob("*.md"))
README = ROOT / "README.md"
REPORTS = sorted((ROOT / "docs" / "results").glob("*/report.md"))
_PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)
_VENV = re.compile(r"\A---\n(?:(?!---).*\n)*?venv: *(\S+)\n")  # in the page's front matter
_LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![alt](target)


def python_blocks(page: Path) -> list[str]:
    """The fenced ```python blocks of a Markdown page, in order."""
    return _PYTHON_BLOCK.findall(page.read_text(encoding="utf-8"))


def page_venv(page: Path) -> str | None:
    """The venv the page's front matter says its Python runs in (None: this one)."""
    m = _VENV.match(page.read_text(encoding="utf-8"))
    return m[1] if m else None


def simulates(page: Path) -> bool:
    """The page runs the MuJoCo simulation (it sets MUJOCO_GL first): an end-to-end test."""
    return any("MUJOCO_GL" in block for block in python_blocks(page))


IN_THIS_VENV = [
    pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if simulates(p) else [])
    for p in [*TUTORIALS, README]
    if page_venv(p) is None
]
ELSEWHERE = [p for p in TUTORIALS if page_venv(p) is not None]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """The site built as `make docs` builds it, into a temporary folder."""
    out = tmp_path_factory.mktemp("site")
    build = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=os.environ | {"NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
    )
    return out, build


@pytest.mark.slow
def test_the_site_builds_in_strict_mode_with_no_warning(site):
    out, build = site
    assert build.returncode == 0, build.stderr
    assert "WARNING" not in build.stderr, build.stderr
    assert (out / "index.html").is_file()
    assert not (out / "results" / "fig7" / "runs").exists()  # the runs stay out of the site


@pytest.mark.slow
@pytest.mark.parametrize("report", REPORTS, ids=lambda p: p.parent.name)
def test_each_committed_report_is_a_page_with_its_figures(site, report):
    out, build = site
    assert build.returncode == 0, build.stderr
    page = out / "results" / report.parent.name / "index.html"
    html = page.read_text(encoding="utf-8")
    first_row = next(line for line in report.read_text().splitlines() if line.startswith("| "))
    assert first_row.split("|")[1].strip() in html
    for image in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", report.read_text()):
        assert (page.parent / image).is_file(), image


def test_every_tutorial_has_python_to_run():
    assert TUTORIALS
    for page in TUTORIALS:
        assert python_blocks(page), f"{page.name}: no ```python block"


@pytest.mark.parametrize("page", IN_THIS_VENV)
def test_a_tutorials_python_runs_as_written(page, tmp_path, monkeypatch):
    """Its blocks run in order in one namespace, as a reader pasting them would run them, in a
    fresh working folder (a tutorial writes files where it runs)."""
    from keyframe_lfd.sim import SKILLS

    monkeypatch.chdir(tmp_path)
    registered = dict(SKILLS)
    namespace: dict = {"__name__": "__tutorial__"}
    try:
        for i, block in enumerate(python_blocks(page), 1):
            exec(compile(block, f"{page.name}, python block {i}", "exec"), namespace)
    finally:  # a skill a tutorial registers stays out of the other tests
        SKILLS.clear()
        SKILLS.update(registered)


@pytest.mark.slow
@pytest.mark.parametrize("page", ELSEWHERE, ids=lambda p: p.stem)
def test_a_tutorial_of_another_venv_runs_there(page, tmp_path):
    """Its blocks, one script, run by the Python of the venv its front matter names."""
    python = ROOT / page_venv(page) / "bin" / "python"
    if not python.is_file():
        if os.environ.get("KEYFRAME_LFD_REQUIRE_METAWORLD"):  # CI makes it (.ci/run)
            pytest.fail(f"{page_venv(page)} not made, and KEYFRAME_LFD_REQUIRE_METAWORLD is set")
        pytest.skip(f"{page_venv(page)} not made (make check-metaworld)")
    script = tmp_path / f"tutorial-{page.stem}.py"  # not importable: shadows no package
    script.write_text("\n".join(python_blocks(page)), encoding="utf-8")
    run = subprocess.run(
        [str(python), str(script)],
        cwd=tmp_path,
        env=os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr


def headings_slugs(page: Path) -> set[str]:
    """The anchors of a Markdown page's headings, as GitHub (and the site: mkdocs.yml) slug them."""
    from pymdownx.slugs import slugify

    slug = slugify(case="lower")
    text = re.sub(r"^```.*?^```$", "", page.read_text(encoding="utf-8"), flags=re.M | re.S)
    return {slug(m[1], "-") for m in re.finditer(r"^#+ +(.+?) *$", text, re.M)}


def test_the_readme_is_a_front_page_whose_links_resolve():
    """About 150 lines at most; each relative link is a file of the repository (as GitHub shows
    it), and each anchor a heading of that file."""
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 150
    links = [t for t in _LINK.findall(text) if "://" not in t]
    assert any(t.startswith("docs/site/") for t in links)
    for target in links:
        path, _, anchor = target.partition("#")
        assert (ROOT / path).exists(), target
        if anchor:
            assert anchor in headings_slugs(ROOT / path), target


def test_the_readme_leads_with_the_claims_table_of_the_committed_runs():
    """The README's claims table is what scripts/results_tables.py --claims --short prints from
    docs/results now: a rerun that changes a verdict cannot leave the front page behind."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "results_tables", ROOT / "scripts" / "results_tables.py"
    )
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    text = README.read_text(encoding="utf-8")
    start, end = "<!-- claims: scripts/results_tables.py --claims --short -->\n", "<!-- /claims -->"
    assert start in text and end in text
    quoted = text.split(start, 1)[1].split(end, 1)[0].strip()
    assert quoted == tables.claims_page(ROOT / "docs" / "results", short=True).strip()
    assert text.index(start) < text.index("## Two commands")  # it leads


def test_the_published_results_stay_light():
    """docs/results holds every published run and stays under 40 MB (issue 43): the bytes of its
    files, what a clone carries before compression."""
    size = sum(p.stat().st_size for p in (ROOT / "docs" / "results").rglob("*") if p.is_file())
    assert 1e6 < size < 40e6


def test_the_venv_front_matter_is_read():
    assert page_venv(ROOT / "docs" / "site" / "index.md") is None
    assert [p.stem for p in ELSEWHERE] == ["metaworld"]


@pytest.mark.slow
def test_the_site_in_chromium(browser_page, site):
    out, build = site
    assert build.returncode == 0, build.stderr

    page, seen = open_page(browser_page, out / "index.html")
    assert page.locator("h1").first.inner_text().rstrip("¶") == "keyframe_lfd"
    assert "make run" in page.locator("article").inner_text()
    figure = page.locator("article img").first
    assert figure.evaluate("i => i.complete && i.naturalWidth > 0")
    assert seen["errors"] == []

    page, seen = open_page(browser_page, out / "tutorials" / "your-own-robot" / "index.html")
    assert page.locator("h1").first.inner_text().rstrip("¶") == "Your own robot"
    assert "class ButtonRobot" in page.locator("article").inner_text()
    assert seen["errors"] == []

    page, seen = open_page(browser_page, out / "api" / "hmm" / "index.html")
    entry = page.locator('[id="keyframe_lfd.hmm.GaussianHMM"]')
    assert entry.count() == 1 and entry.is_visible()
    text = page.locator("article").inner_text()
    assert "covariance_type" in text and "select_by_bic" in text
    assert "array, shape (n, D, D)" in text  # covars_, its shape as the docstring gives it
    assert seen["errors"] == []
