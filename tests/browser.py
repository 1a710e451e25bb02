"""Headless Chromium for the tests that look at a page as a person would (the reports, the
documentation site): Debian's ``chromium``, driven by playwright with that executable, never a
browser playwright downloads. The fixture ``browser_page`` (tests/conftest.py) opens it once per
test module; without Chromium or playwright those tests skip, unless
``KEYFRAME_LFD_REQUIRE_BROWSER`` is set (CI installs Chromium), when they fail.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
]
INSTALL = "apt-get install -y chromium && pip install playwright (no `playwright install`)"


def chromium(tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """A persistent Chromium context with a fresh profile, closed when the generator ends."""
    required = bool(os.environ.get("KEYFRAME_LFD_REQUIRE_BROWSER"))  # CI installs Chromium
    if not Path(CHROMIUM).exists():
        if required:
            pytest.fail(f"KEYFRAME_LFD_REQUIRE_BROWSER is set but there is no {CHROMIUM}")
        pytest.skip(f"no Chromium at {CHROMIUM}: {INSTALL}")
    if required:
        import playwright.sync_api as sync_api
    else:
        sync_api = pytest.importorskip("playwright.sync_api", reason=f"no playwright: {INSTALL}")
    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1250, "height": 900},
        )
        try:
            yield context
        finally:
            context.close()


def open_page(context, path: Path):
    """Load a file in a new page; the console errors, page errors and requests seen."""
    page = context.new_page()
    seen = {"errors": [], "requests": []}
    page.on("console", lambda m: m.type == "error" and seen["errors"].append(m.text))
    page.on("pageerror", lambda e: seen["errors"].append(str(e)))
    page.on("request", lambda r: seen["requests"].append(r.url))
    page.goto(path.as_uri())
    page.wait_for_load_state("load")
    return page, seen
