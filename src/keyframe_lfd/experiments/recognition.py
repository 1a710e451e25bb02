"""``recognition``: the goal model's verdict against the oracle over every monitored execution of
fig8-style runs (sampled iterations and evaluations), per skill (the shared analysis's
``recognition`` table)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from keyframe_lfd.experiments.definition import ROBOT_RUN, Experiment, Variant
from keyframe_lfd.run import ROBOT

__all__ = ["EXPERIMENT"]


def variants(over: Mapping[str, Any]) -> list[Variant]:
    base = {**ROBOT_RUN, **over}
    return [
        Variant("close-box", "close-box", "bad-robot", base, conditions=ROBOT),
        Variant("pour", "pour", "bad", base, conditions=ROBOT),
    ]


EXPERIMENT = Experiment(variants)
