"""What a run ran on: the software and the machine, written beside its results.

A run is reproducible from its seed and config *on the same software and CPU*; across them it
may not be, value for value (BLAS kernels and physics releases round differently, and a
self-improvement run is chaotic). So every ``config.json`` carries :func:`environment`, and a
result can be traced to what made it (docs/decisions/runs.md, "Every run records its software and
machine").
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from typing import Any

#: The distributions whose versions can change what a run computes.
PACKAGES = ("keyframe_lfd", "numpy", "scipy", "mujoco", "h5py", "gymnasium-robotics")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else :func:`platform.processor`."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_versions(packages: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """The installed version of each distribution (None: not installed)."""
    out: dict[str, str | None] = {}
    for name in packages:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def environment() -> dict[str, Any]:
    """The software and machine of this process, as JSON-able values.

    Returns
    -------
    dict
        ``python`` (version), ``platform`` (:func:`platform.platform`), ``cpu`` (model name),
        ``cpus`` (usable cores), ``packages`` (:func:`package_versions`) and ``mujoco_gl``
        (the rendering back end asked for, or None).
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        cpus = os.cpu_count() or 1
    return {
        "python": platform.python_version(),
        "implementation": sys.implementation.name,
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpus": cpus,
        "packages": package_versions(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
    }
