"""``fig8``: close the box from the robot-style bad model and pour from its bad model, alpha =
0.5, w = 10, h = 1.75, k = 10, n_e = 10, n_r = 5, adaptive vs not; and the ablations: each
robot condition switched off in turn (adaptive sampling, the first 10 seeds), in the
``ablation`` table."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from keyframe_lfd.experiments.analysis import Logs, recognition_table, seed_subset
from keyframe_lfd.experiments.definition import ROBOT_RUN, Experiment, Variant, ablations
from keyframe_lfd.paper import PAPER
from keyframe_lfd.run import ROBOT

__all__ = ["EXPERIMENT", "SKILLS"]

#: fig8's skills and the kind of their bad demonstrations, in the order of its lines.
SKILLS = (("close-box", "bad-robot"), ("pour", "bad"))
#: Algorithm 1 adaptive, and not: the two lines per skill.
LABELS = ("adaptive", "non-adaptive")
# pour: "improved the action model ... after 3 and 4 episodes respectively"
_POUR = PAPER["fig8"]["pour_episodes_to_success"]
#: What the paper reports for each skill's lines (the report's text, the figure's points).
PAPERS: dict[str, dict[str, tuple[str, dict[int, float]]]] = {
    "close-box": {
        label: ("initial 0%, successful (adaptive faster)", {0: 0.0}) for label in LABELS
    },
    "pour": {
        label: (
            f"initial 0%, successful after {_POUR[label]} episodes",
            {0: 0.0, _POUR[label]: 0.8},
        )
        for label in LABELS
    },
}


def variants(over: Mapping[str, Any]) -> list[Variant]:
    """Per skill (:data:`SKILLS`) adaptive and not, then each skill's ablations."""
    base = {**ROBOT_RUN, **over}
    out = []
    for skill, kind in SKILLS:
        for label in LABELS:
            paper, points = PAPERS[skill][label]
            cfg = {**base, "adaptive": label == "adaptive"}
            out.append(
                Variant(f"{skill} {label}", skill, kind, cfg, paper, points, ROBOT, figure=skill)
            )
    # each robot condition changed in turn (adaptive sampling, the first ABLATION_SEEDS seeds)
    for skill, kind in SKILLS:
        out += ablations(skill, kind, {**base, "adaptive": True}, ROBOT)
    return out


def ablation_table(
    variants: dict[str, Any], defs: Sequence[Variant], recognition: dict[str, Any]
) -> list[dict[str, Any]]:
    """Per skill: the adaptive fig8 variant with every condition, then with each switched off,
    on the seeds the ablations ran."""
    rows = []
    for d in defs:
        if d.group != "ablation" or d.name not in variants:
            continue
        v = variants[d.name]
        seeds = [r["seed"] for r in v["runs"]]
        full = f"{d.skill} adaptive"
        if not any(r["skill"] == d.skill and r["condition"] == "all" for r in rows):
            if full in variants:
                rows.append(_ablation_row(d.skill, "all", seed_subset(variants[full], seeds)))
        condition = d.name.split(", ", 1)[1]
        rows.append(_ablation_row(d.skill, condition, v, recognition.get(d.name)))
    return rows


def _ablation_row(
    skill: str, condition: str, v: dict[str, Any], rec: dict[str, Any] | None = None
) -> dict[str, Any]:
    return {
        "skill": skill,
        "condition": condition,
        "seeds": len(v["runs"]),
        "median_initial_oracle": v["median_initial_oracle"],
        "median_final_oracle": v["median_final_oracle"],
        "median_episode_first_80_oracle": v["median_episode_first_80_oracle"],
        "seeds_reaching_80_within_10": v["seeds_reaching_80_within_10"],
        "median_episode_held_80_oracle": v.get("median_episode_held_80_oracle"),
        "seeds_holding_80": v.get("seeds_holding_80"),
        "median_sample_oracle_successes": v.get("median_sample_oracle_successes"),
        "median_sample_goal_accepted": v.get("median_sample_goal_accepted"),
        "recall": None if rec is None else rec.get("recall"),
        "precision": None if rec is None else rec.get("precision"),
    }


def summarise(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> None:
    """The ``ablation`` table (in ``summary``), with each ablation's recognition."""
    if any(v.group == "ablation" for v in variants):
        rec = {
            v.name: recognition_table(results, logs, {v.name}).get(v.skill)
            for v in variants
            if v.group == "ablation"
        }
        summary["ablation"] = ablation_table(summary["variants"], variants, rec)


EXPERIMENT = Experiment(variants, summarise=summarise)
