"""keyframe_lfd.provenance: what a run ran on."""

from __future__ import annotations

import json
import platform
import re
import sys
from pathlib import Path

import mujoco
import numpy as np
import scipy

from keyframe_lfd import __version__, provenance
from keyframe_lfd.provenance import cpu_model, environment, package_versions


def test_versions_are_the_ones_the_modules_report():
    v = package_versions()
    assert v["numpy"] == np.__version__
    assert v["scipy"] == scipy.__version__
    assert v["mujoco"] == mujoco.__version__
    assert v["keyframe_lfd"] == __version__


def test_a_package_that_is_not_installed_is_none():
    assert package_versions(("numpy", "no-such-distribution-xyz")) == {
        "numpy": np.__version__,
        "no-such-distribution-xyz": None,
    }


def test_environment_is_json_and_names_the_machine():
    env = environment()
    assert json.loads(json.dumps(env)) == env
    assert env["python"] == platform.python_version()
    assert env["cpu"] == cpu_model() and env["cpu"]
    assert 1 <= env["cpus"]


def test_cpu_model_is_the_first_model_name_of_proc_cpuinfo():
    # an independent reading: on Linux /proc/cpuinfo must be there, and its first "model name"
    # is the answer (a CPU whose cpuinfo has none gets the documented fallback)
    if not sys.platform.startswith("linux"):
        assert cpu_model() == (platform.processor() or "unknown")
        return
    text = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    names = re.findall(r"^model name\s*:\s*(.*?)\s*$", text, flags=re.M)
    assert cpu_model() == (names[0] if names else platform.processor() or "unknown")
    assert environment()["cpu"] == cpu_model()


def test_without_proc_cpuinfo_the_cpu_is_platform_processor_else_unknown(monkeypatch):
    def no_cpuinfo(path, *args, **kwargs):
        raise FileNotFoundError(2, "No such file or directory", str(path))

    monkeypatch.setattr(provenance, "open", no_cpuinfo, raising=False)
    monkeypatch.setattr(platform, "processor", lambda: "Some CPU 3000")
    assert cpu_model() == "Some CPU 3000" == environment()["cpu"]
    monkeypatch.setattr(platform, "processor", lambda: "")
    assert cpu_model() == "unknown"
