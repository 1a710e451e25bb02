"""constraints.txt: the pinned versions `make install` installs (scripts/update_constraints.sh)."""

from __future__ import annotations

import importlib.metadata
import os
import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def pins() -> dict[str, str]:
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line.strip())
        assert m, f"constraints.txt: expected name==version, got {line!r}"
        out[canonicalize_name(m[1])] = m[2]
    return out


def required() -> list[Requirement]:
    """What pyproject asks `make install` for: the dependencies, the test extra and the extras
    it pulls in."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    wanted = [Requirement(r) for r in project["dependencies"] + extras["test"]]
    for r in list(wanted):  # the extras the test extra pulls in (lerobot-export, rerun, docs)
        if canonicalize_name(r.name) == "keyframe-lfd":
            wanted += [Requirement(x) for extra in sorted(r.extras) for x in extras[extra]]
    return wanted


def test_every_dependency_of_the_project_and_its_tests_is_pinned():
    wanted = required()
    pinned = pins()
    missing = sorted({canonicalize_name(r.name) for r in wanted} - set(pinned) - {"keyframe-lfd"})
    assert not missing, f"not in constraints.txt: {missing} (scripts/update_constraints.sh)"
    for r in wanted:
        if canonicalize_name(r.name) in pinned:
            assert r.specifier.contains(pinned[canonicalize_name(r.name)], prereleases=True), (
                f"constraints.txt pins {r.name}=={pinned[canonicalize_name(r.name)]}, "
                f"outside pyproject's {r}"
            )


@pytest.mark.skipif(
    os.environ.get("KEYFRAME_LFD_REQUIRE_PINNED") != "1",
    reason="not installed by `make install` (CI sets KEYFRAME_LFD_REQUIRE_PINNED)",
)
def test_the_installed_versions_are_the_pinned_ones():
    # what pyproject requires (on this platform) must be installed; a dependency of a
    # dependency may be left out by a platform's marker
    direct = {
        canonicalize_name(r.name) for r in required() if r.marker is None or r.marker.evaluate()
    }
    wrong = {}
    for name, version in pins().items():
        try:
            got = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            if name in direct:
                wrong[name] = (version, "not installed")
            continue
        if got != version:
            wrong[name] = (version, got)
    assert not wrong, f"pinned (constraints.txt) vs installed: {wrong}"
