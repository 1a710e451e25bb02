"""The experiments by name: each one's :class:`~keyframe_lfd.experiments.definition.Experiment`."""

from __future__ import annotations

from keyframe_lfd.experiments import (
    baselines,
    fig5,
    fig7,
    fig8,
    metaworld,
    recognition,
    teacher_variance,
)
from keyframe_lfd.experiments.definition import Experiment

__all__ = ["CATALOGUE"]

#: The experiments: name -> its definition, in the order the command line lists them.
CATALOGUE: dict[str, Experiment] = {
    "fig5": fig5.EXPERIMENT,
    "fig7": fig7.EXPERIMENT,
    "fig8": fig8.EXPERIMENT,
    "recognition": recognition.EXPERIMENT,
    "teacher-variance": teacher_variance.EXPERIMENT,
    "baselines": baselines.EXPERIMENT,
    "metaworld": metaworld.EXPERIMENT,
}
