"""The figures read off a run's episodes: its curves, the first episode at a level, medians.

A run's curve of a quantity is the value of each episode's evaluation, episode 0 (the initial
model) first, as ``summary.json`` lists them (``initial``, then ``episodes``). Every report,
plot and experiment table reads them through these functions, so each figure is defined once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["SUCCESS_LEVEL", "curve", "episode_held", "episodes", "episodes_to_reach", "median"]

#: The level the paper calls a successful model ("a successful (>= 80%) state", Sec. V-A).
SUCCESS_LEVEL = 0.8


def episodes(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The episode records of a run summary, episode 0 (the initial model) first."""
    initial = summary.get("initial")
    return ([dict(initial)] if initial else []) + [dict(e) for e in summary.get("episodes", [])]


def curve(summary: Mapping[str, Any], key: str) -> list[Any]:
    """One quantity per episode (e.g. ``"oracle_success_rate"``), episode 0 first; None where
    an episode does not have it."""
    return [e.get(key) for e in episodes(summary)]


def episodes_to_reach(rates: Sequence[float | None], level: float = SUCCESS_LEVEL) -> int | None:
    """The first episode (1-based; index 0 is the initial model) whose rate is >= ``level``;
    None if none is."""
    for e, r in enumerate(rates):
        if e >= 1 and r is not None and r >= level:
            return e
    return None


def median(values: Sequence[float | None]) -> float | None:
    """The median of the values that are not None; None if there are none."""
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def episode_held(rates: Sequence[float | None], level: float = SUCCESS_LEVEL) -> int | None:
    """The first episode (>= 1) from which every later evaluation stays >= ``level``; None if
    the last one is below it (or missing). A run that reaches the level once, by a lucky
    evaluation, and falls back is not held there: 0.8, 0.0, 0.8, 0.9 (episodes 1-4) holds from
    episode 3."""
    held = None
    for e in range(len(rates) - 1, 0, -1):
        r = rates[e]
        if r is None or r < level:
            break
        held = e
    return held
