"""``fig5``: Eq. 1 (the paper's Fig. 5), lambda against r for the paper's alpha and h; no runs."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from keyframe_lfd.experiments.analysis import Figures
from keyframe_lfd.experiments.definition import Experiment, Variant
from keyframe_lfd.improve import step_size

__all__ = ["EXPERIMENT"]


def variants(over: Mapping[str, Any]) -> list[Variant]:
    """None: fig5 is drawn from Eq. 1 alone."""
    return []


def values_and_figure(summary: dict[str, Any], figures: Figures) -> None:
    """Eq. 1 (the paper's Fig. 5): lambda against r for the paper's alpha and h."""
    from keyframe_lfd import plots

    figures.save(plots.plot_step_size(), "fig5.png")
    r = np.linspace(0, 1, 11)
    summary["values"] = {
        f"alpha={a:g},h={h:g}": step_size(r, h, a).tolist()
        for a, h in ((0.5, 1.75), (1.0, 1.75), (0.5, 1.0), (1.0, 3.0))
    }
    summary["r"] = r.tolist()


EXPERIMENT = Experiment(variants, without_runs=values_and_figure)
