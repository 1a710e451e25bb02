"""The documentation site (mkdocs.yml, docs/site/, docs/hooks.py): it builds in strict mode with
no warning, every tutorial's Python runs as written, and Chromium shows its pages."""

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
REPORTS = sorted((ROOT / "docs" / "results").glob("*/report.md"))
_PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)


def python_blocks(page: Path) -> list[str]:
    """The fenced ```python blocks of a Markdown page, in order."""
    return _PYTHON_BLOCK.findall(page.read_text(encoding="utf-8"))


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


@pytest.mark.parametrize("page", TUTORIALS, ids=lambda p: p.stem)
def test_a_tutorials_python_runs_as_written(page, tmp_path, monkeypatch):
    """Its blocks run in order in one namespace, as a reader pasting them would run them, in a
    fresh working folder (a tutorial writes files where it runs)."""
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__tutorial__"}
    for i, block in enumerate(python_blocks(page), 1):
        exec(compile(block, f"{page.name}, python block {i}", "exec"), namespace)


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
