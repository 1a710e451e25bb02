"""keyframe_lfd.provenance: what a run ran on."""

from __future__ import annotations

import json
import platform

import mujoco
import numpy as np
import scipy

from keyframe_lfd import __version__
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


def test_cpu_model_reads_proc_cpuinfo_where_there_is_one():
    try:
        text = open("/proc/cpuinfo", encoding="utf-8").read()
    except OSError:
        return
    names = [ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")]
    if names:
        assert cpu_model() == names[0]
