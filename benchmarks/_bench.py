"""Shared by the ``bench_*.py`` scripts: report a figure beside its target.

Every figure is dimensionless: a ratio of two times measured side by side in one process (ours
over the physical limit or a peer doing the same work), or a log-log slope. It is printed as
``FIGURE name: 1.23x (target <= 1.1, MISSED)`` with, in brackets, what it compares and the
absolute seconds of both sides (reported, never a target: they change with the machine and its
load; the ratio should not). When the environment variable ``BENCH_RESULTS`` names a file the
figure is appended to it as one JSON line; ``make bench`` collects the lines into
``benchmarks/results.json`` with the machine they ran on (``collect_results.py``).
"""

from __future__ import annotations

import json
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable

__all__ = ["command", "median_time", "report", "side_by_side"]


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


def side_by_side(
    ours: Callable[[], object], peer: Callable[[], object], rounds: int, clock=time.perf_counter
) -> tuple[float, float, float]:
    """Time ``ours`` and ``peer`` alternately, ``rounds`` times each.

    Returns
    -------
    ratio : float
        The median over rounds of ``time(ours) / time(peer)`` (each round's two calls see the
        same load, so their ratio holds while the machine's speed moves).
    t_ours, t_peer : float
        The median seconds of each (reported beside the ratio).
    """
    t_ours, t_peer, ratios = [], [], []
    for i in range(rounds):
        # alternate which side goes first, so that neither always runs on a warmer cache
        order = (ours, peer) if i % 2 == 0 else (peer, ours)
        times = []
        for fn in order:
            t0 = clock()
            fn()
            times.append(clock() - t0)
        a, b = times if i % 2 == 0 else times[::-1]
        t_ours.append(a)
        t_peer.append(b)
        ratios.append(a / b)
    return statistics.median(ratios), statistics.median(t_ours), statistics.median(t_peer)


def report(
    name: str,
    value: float,
    target: float,
    against: str,
    note: str = "",
    unit: str = "x",
    **seconds: float,
) -> bool:
    """Print one figure beside its target and record it; return whether it meets the target.

    Parameters
    ----------
    name : str
        The figure's name (the key in ``results.json``).
    value : float
        The ratio (or slope).
    target : float
        The largest value that meets the target.
    against : str
        What the figure is measured against (the limit or the peer), in words.
    note : str
        Anything else worth knowing about the measurement.
    unit : str
        ``"x"`` for a ratio, ``""`` for a slope.
    **seconds : float
        Absolute times of the two sides (e.g. ``ours_s=0.2, limit_s=0.15``), reported only.
    """
    ok = value <= target
    verdict = "ok" if ok else "MISSED"
    abs_part = ", ".join(f"{k} {v:.4g}" for k, v in seconds.items())
    extra = "; ".join(p for p in (f"vs {against}", abs_part, note) if p)
    shown = f"{value:.3f}" if unit == "" else f"{value:.3g}"  # a slope: 1.104 is not 1.1
    print(f"FIGURE {name}: {shown}{unit} (target <= {target:g}{unit}, {verdict})  [{extra}]")
    path = os.environ.get("BENCH_RESULTS")
    if path:
        rec = {
            "name": name,
            "value": value,
            "target": target,
            "unit": unit,
            "ok": ok,
            "against": against,
            "seconds": seconds,
            "command": command(),
            "note": note,
        }
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return ok
