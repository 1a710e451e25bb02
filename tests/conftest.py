"""The test suite is an entry point: it sets the process-wide state the package never sets on
import, before any test module imports mujoco or matplotlib."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # as the command line sets it (keyframe_lfd.cli)

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")

from hypothesis import HealthCheck, settings  # noqa: E402

# property tests: no per-example deadline and no "too slow" verdict on a loaded 2-core machine
# (each test sets its own max_examples); `--hypothesis-show-statistics` shows what they ran
settings.register_profile(
    "keyframe_lfd", deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True
)
settings.load_profile("keyframe_lfd")


@pytest.fixture(scope="module")
def browser_page(tmp_path_factory):
    """Headless Chromium, one per test module (tests/browser.py)."""
    from browser import chromium

    yield from chromium(tmp_path_factory)
