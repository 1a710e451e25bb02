"""What an experiment is: its lines (:class:`Variant`), its own parts (:class:`Experiment`),
and the runs it makes of them over seeds (:func:`specs`).

Each experiment is a list of :class:`Variant` records (a skill, a kind of initial
demonstrations, the Algorithm 1 settings and what the paper reports for it), run over seeds. A
variant's run folder is named by the slug of its name (:func:`keyframe_lfd.slug.slug`), unique
within the experiment.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from keyframe_lfd.run import ROBOT, SIMULATION, Conditions, RunSpec, method_config
from keyframe_lfd.slug import slug

__all__ = [
    "ABLATION_SEEDS",
    "ROBOT_RUN",
    "Experiment",
    "Variant",
    "ablations",
    "refuse_alg1_only",
    "select",
    "specs",
]


@dataclass(frozen=True)
class Variant:
    """One line of an experiment: a skill and initial model, Algorithm 1's settings, the paper.

    Attributes
    ----------
    name : str
        Its display name (summaries, tables, ``config.json``); its run folders are named by
        :attr:`slug`.
    skill, kind : str
        The skill and the kind of the teacher's initial demonstrations.
    config : mapping
        :class:`~keyframe_lfd.improve.ImproveConfig` fields.
    paper : str
        What the paper reports for it (the report's last column).
    paper_points : mapping of int to float
        The paper's success rates by episode, drawn as markers on the experiment's figure.
    conditions : Conditions
        The robot's conditions.
    figure : str or None
        Which success figure the variant is drawn on (None: a table only).
    group : str
        ``""`` for the experiment's own variants; otherwise the name of the comparison it
        belongs to (``"ablation"``, ``"teacher variance"``): kept out of the recognition table.
    max_seeds : int or None
        Runs on only the first this many seeds (the ablations: 3).
    method : str
        One of :data:`keyframe_lfd.run.METHODS`; ``config`` holds its settings
        (:func:`keyframe_lfd.run.method_config`).
    settings : mapping
        The skill's backend's settings (:attr:`keyframe_lfd.run.RunSpec.settings`).
    """

    name: str
    skill: str
    kind: str
    config: Mapping[str, Any]
    paper: str = ""
    paper_points: Mapping[int, float] = field(default_factory=dict)
    conditions: Conditions = SIMULATION
    figure: str | None = None
    group: str = ""
    max_seeds: int | None = None
    method: str = "alg1"
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def slug(self) -> str:
        """Its run folders' name (``runs/<slug>/seed_NNN``): :func:`keyframe_lfd.slug.slug`."""
        return slug(self.name)


#: Algorithm 1's settings of the paper's robot experiments (fig8): alpha 0.5, w 10, h 1.75.
#: Every episode is evaluated both ways (``evaluation="both"``): the paper's samples at lambda =
#: 1, and the mean path a user deploys.
ROBOT_RUN = {
    "n_episodes": 10,
    "n_iterations": 5,
    "alpha": 0.5,
    "window": 10,
    "h": 1.75,
    "k": 10,
    "evaluation": "both",
}


#: The seeds a comparison beside an experiment's own lines runs on (the first ones): the
#: ablations, and in the baselines PI^BB and the clipped reward (issue 43: 10 of the 20).
ABLATION_SEEDS = 10


def ablations(skill: str, kind: str, config: Mapping[str, Any], base: Conditions) -> list[Variant]:
    """A skill's ``"<skill> adaptive, <change>"`` lines: each of ``base``'s conditions changed in
    turn (:meth:`Conditions.changes`), on :data:`ABLATION_SEEDS` seeds, in the ``ablation``
    group."""
    return [
        Variant(
            f"{skill} adaptive, {change}",
            skill,
            kind,
            config,
            conditions=c,
            group="ablation",
            max_seeds=ABLATION_SEEDS,
        )
        for change, c in base.changes().items()
    ]


def specs(name: str, variants: Sequence[Variant], seeds: Sequence[int]) -> list[RunSpec]:
    """The runs of experiment ``name``: each variant on its seeds (the first ``max_seeds``).

    Raises
    ------
    ValueError
        Two variants whose names have the same slug (they would share run folders).
    """
    by_slug: dict[str, str] = {}
    for v in variants:
        other = by_slug.setdefault(v.slug, v.name)
        if other != v.name:
            raise ValueError(
                f"variants {other!r} and {v.name!r} of {name} have one run folder name, {v.slug!r}"
            )
    return [
        RunSpec(
            v.skill,
            v.kind,
            seed,
            method_config(v.method, **v.config),
            v.conditions,
            experiment=name,
            variant=v.name,
            settings=v.settings,
        )
        for v in variants
        for seed in list(seeds)[: v.max_seeds]
    ]


def select(
    variants: list[Variant], only: str | None, conditions: Mapping[str, Any] | None
) -> list[Variant]:
    """The variants under changed robot ``conditions`` (:class:`Conditions` fields; the
    ablations switch off each condition of the new base), those whose name matches ``only``."""
    if conditions:
        base = ROBOT.replace(**conditions)
        changed, ablated = [], set()
        for v in variants:
            if v.conditions == SIMULATION:
                changed.append(v)
            elif v.group == "ablation":  # the changes of the new base, once per skill
                if v.skill not in ablated:
                    ablated.add(v.skill)
                    changed += ablations(v.skill, v.kind, v.config, base)
            elif v.group == "teacher variance":
                scale = v.conditions.teacher_scale
                changed.append(
                    dataclasses.replace(
                        v, conditions=dataclasses.replace(base, teacher_scale=scale)
                    )
                )
            else:
                changed.append(dataclasses.replace(v, conditions=base))
        variants = changed
    if only is not None:
        variants = [v for v in variants if re.search(only, v.name)]
        if not variants:
            raise ValueError(f"only: no variant of this experiment matches {only!r}")
    return variants


#: What an experiment's own part does: (summary, its variants, the runs' results, their logs).
Part = Callable[[dict[str, Any], Sequence[Variant], list[dict[str, Any]], dict[str, Any]], None]


@dataclass(frozen=True)
class Experiment:
    """One experiment: how it makes its variants, and its own parts beside the shared runner and
    analysis (:func:`keyframe_lfd.experiments.run_experiment` calls them in this order).

    Attributes
    ----------
    variants : callable
        ImproveConfig overrides -> the variants (:data:`keyframe_lfd.experiments.EXPERIMENTS`).
    setup : callable, optional
        ``(summary, overrides, options) -> variants`` instead of ``variants``, for an experiment
        with options of its own (``options``), which it records in the summary.
    options : frozenset of str
        The options of :func:`~keyframe_lfd.experiments.run_experiment` only it takes
        (``clipped``, ``tasks``, ``metaworld``).
    check : callable, optional
        ``(overrides, conditions)``: raises ValueError for what the experiment refuses.
    without_runs : callable, optional
        ``(summary, figures)``: an experiment that runs nothing (fig5) writes its values.
    analyse : callable, optional
        Replaces the shared tables (:func:`keyframe_lfd.experiments.analysis.analyse`).
    summarise : callable, optional
        The experiment's own tables, after the shared ones.
    draw : callable, optional
        ``(summary, variants, results, logs, figures)``: its own figures, after the success ones.
    """

    variants: Callable[..., list[Variant]]
    setup: Callable[..., list[Variant]] | None = None
    options: frozenset[str] = frozenset()
    check: Callable[[Mapping[str, Any], Mapping[str, Any] | None], None] | None = None
    without_runs: Callable[..., None] | None = None
    analyse: Part | None = None
    summarise: Part | None = None
    draw: Callable[..., None] | None = None


def refuse_alg1_only(name: str, overrides: Mapping[str, Any]) -> None:
    """Refuses ``tol_per_observation`` in an experiment whose searches learn their own models,
    and ``evaluation="sample"`` there: a search is evaluated by its mean (``mean`` or ``both``)."""
    if overrides.get("evaluation") == "sample":
        raise ValueError(
            f"evaluation: the searches' runs of {name} evaluate their mean path; expected "
            "'mean' or 'both', got 'sample'"
        )
    if overrides.get("tol_per_observation") is not None:
        raise ValueError(
            "tol_per_observation: an option of the Algorithm 1 experiments (fig7, fig8, "
            f"teacher-variance); the searches' runs of {name} would learn their initial models "
            "with the default"
        )
