"""Shared by the ``bench_*.py`` scripts: report a figure against its target.

Each figure is printed as ``value unit (target T, ratio R)`` (ratio = value / target; <= 1
meets the target) and, when the environment variable ``BENCH_RESULTS`` names a file, appended
to it as one JSON line; ``make bench`` collects the lines into ``benchmarks/results.json``
(``collect_results.py``).
"""

from __future__ import annotations

import json
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable

__all__ = ["command", "median_time", "report"]


def command() -> str:
    """The command line that produced the figures (to rerun one benchmark by hand)."""
    return "python " + " ".join(shlex.quote(a) for a in sys.argv)


def median_time(fn: Callable[[], object], repeats: int, clock=time.perf_counter) -> float:
    """Median seconds of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def report(name: str, value: float, target: float, unit: str, note: str = "") -> float:
    """Print one figure against its target, record it; return the ratio value / target."""
    ratio = value / target
    verdict = "ok" if ratio <= 1.0 else "MISSED"
    extra = f"  [{note}]" if note else ""
    print(
        f"FIGURE {name}: {value:.4g} {unit} "
        f"(target {target:.4g}, ratio {ratio:.2f}, {verdict}){extra}"
    )
    path = os.environ.get("BENCH_RESULTS")
    if path:
        rec = {
            "name": name,
            "value": value,
            "target": target,
            "unit": unit,
            "ratio": ratio,
            "command": command(),
            "note": note,
        }
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return ratio
