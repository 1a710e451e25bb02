"""The reports' formatting of numbers, rates and their intervals, public so that the scripts
and the command line write them as the reports do."""

from __future__ import annotations

import math
from collections.abc import Sequence

from keyframe_lfd.metrics import wilson_interval

__all__ = ["num", "num_ci", "pct", "pct_ci", "rate"]


def pct(x: float | None) -> str:
    """A rate as a whole percentage, ``0.8`` -> ``"80%"``; None or NaN -> ``"-"``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.0f}%"


def num(x: float | None, fmt: str = "g") -> str:
    """A number in ``fmt``; None -> ``"-"``, +inf -> ``"never"`` (beyond the budget)."""
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "never" if x > 0 else "-inf"
    return format(x, fmt)


def pct_ci(x: float | None, ci: Sequence[float] | None) -> str:
    """A rate with its 95% interval, e.g. ``80% (49-94%)``."""
    out = pct(x)
    if ci is not None and pct(ci[0]) != pct(ci[1]):
        out += f" ({pct(ci[0])[:-1]}-{pct(ci[1])})"
    return out


def num_ci(x: float | None, ci: Sequence[float | None] | None) -> str:
    """A median with its bootstrap interval over the seeds, e.g. ``6 (4-never)``: an interval's
    missing end is "never" (beyond the budget, stored as null)."""
    out = num(x)
    if ci is not None:
        lo, hi = ("never" if v is None else num(v) for v in ci)
        if lo != hi:
            out += f" ({lo}-{hi})"
    return out


def rate(k: int, n: int) -> str:
    """``k`` of ``n`` as a rate with its Wilson interval (``metrics.wilson_interval``)."""
    return pct_ci(k / n, wilson_interval(k, n)) + f", {k}/{n}" if n else "-"
