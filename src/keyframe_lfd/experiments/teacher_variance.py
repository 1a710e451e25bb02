"""``teacher-variance``: fig8's skills from their bad models (adaptive, 3 seeds) with the
teacher's variation scaled (:data:`TEACHER_SCALES`), in the ``teacher_variance`` table."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from keyframe_lfd.experiments.analysis import Figures, Logs
from keyframe_lfd.experiments.definition import ROBOT_RUN, Experiment, Variant
from keyframe_lfd.run import ROBOT

__all__ = ["EXPERIMENT", "SKILLS", "TEACHER_SCALES"]

#: The skills of the sweep and the kind of their bad demonstrations (fig8's).
SKILLS = (("close-box", "bad-robot"), ("pour", "bad"))


#: The teacher variation levels of the variance sweep (multiples of the designed variation).
TEACHER_SCALES = (0.5, 1.0, 2.0, 3.0)


def variants(over: Mapping[str, Any]) -> list[Variant]:
    base = {**ROBOT_RUN, **over, "adaptive": True}
    return [
        Variant(
            f"{skill} x{scale:g}",
            skill,
            kind,
            base,
            conditions=dataclasses.replace(ROBOT, teacher_scale=scale),
            group="teacher variance",
            max_seeds=3,
        )
        for skill, kind in SKILLS
        for scale in TEACHER_SCALES
    ]


def variance_table(
    variants: dict[str, Any], defs: Sequence[Variant], logs: Logs
) -> list[dict[str, Any]]:
    """Per skill and teacher variation level: initial success, sample success, outcome."""
    rows = []
    for d in defs:
        if d.group != "teacher variance" or d.name not in variants:
            continue
        v = variants[d.name]
        samples = sum(r.get("samples", {}).get("n", 0) for r in v["runs"])
        succeeded = sum(r.get("samples", {}).get("oracle_successes", 0) for r in v["runs"])
        rows.append(
            {
                "skill": d.skill,
                "scale": d.conditions.teacher_scale,
                "seeds": len(v["runs"]),
                "median_initial_oracle": v["median_initial_oracle"],
                "sample_success_rate": succeeded / samples if samples else None,
                "median_final_oracle": v["median_final_oracle"],
                "median_episode_first_80_oracle": v["median_episode_first_80_oracle"],
                "seeds_reaching_80_within_10": v["seeds_reaching_80_within_10"],
                "median_episode_held_80_oracle": v.get("median_episode_held_80_oracle"),
                "seeds_holding_80": v.get("seeds_holding_80"),
            }
        )
    return rows


def summarise(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> None:
    """The ``teacher_variance`` table (in ``summary``)."""
    if any(v.group == "teacher variance" for v in variants):
        summary["teacher_variance"] = variance_table(summary["variants"], variants, logs)


def draw(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
    figures: Figures,
) -> None:
    """Success against the teacher's variation."""
    from keyframe_lfd import plots

    if summary.get("teacher_variance"):
        figures.save(
            plots.plot_teacher_variance(summary["teacher_variance"]), "teacher_variance.png"
        )


EXPERIMENT = Experiment(variants, summarise=summarise, draw=draw)
