"""The paper's experiments (Sec. V), reproduced in simulation over many seeds.

Each experiment is a list of runs (:class:`~keyframe_lfd.run.RunSpec`: a skill, a kind of initial
demonstrations, an :class:`~keyframe_lfd.improve.ImproveConfig` and a seed), made from its
:class:`Variant` lines. Runs go to a local process pool by default or to a Ray cluster
(:mod:`.workers`), each writes its own run folder ``runs/<slug of the variant>/seed_NNN``, and
the experiment aggregates them into ``summary.json``, PNG figures and ``report.md`` beside the
paper's numbers (:mod:`.runner`, :mod:`.analysis`).

=====================  ======================================================================
``fig5``               Eq. 1: lambda against r for the paper's alpha and h (no runs).
``fig7``               Close the box from the CLB-sim bad model and from the good model.
``fig8``               Close the box and pour from the robot-style bad models, and ablations.
``recognition``        The goal model's verdict against the oracle, per skill.
``teacher-variance``   fig8's skills with the teacher's variation scaled.
``baselines``          Algorithm 1 against CMA-ES, PI^BB and PoWER on the same bad models.
``metaworld``          Meta-World v3 tasks demonstrated by their scripted experts.
=====================  ======================================================================

One module per experiment holds its variants and its own tables and figures
(:class:`~keyframe_lfd.experiments.definition.Experiment`); :mod:`.catalogue` names them.

Seeds: run seed ``s`` draws its demonstrations with ``SeedSequence(s)`` child 0 and runs
Algorithm 1 with child 1 (:func:`~keyframe_lfd.run.seed_streams`), so variants of one seed start
from the same demonstrations and models; ``keyframe-lfd improve --seed s`` is the same run.
"""

from __future__ import annotations

from typing import Any

from keyframe_lfd.experiments.analysis import Logs
from keyframe_lfd.experiments.baselines import (
    ALG1_VARIANTS,
    BASELINE_SETTINGS,
    CLIPPED_DEFAULT,
    BaselineSetting,
)
from keyframe_lfd.experiments.catalogue import CATALOGUE
from keyframe_lfd.experiments.definition import ROBOT_RUN, Experiment, Variant
from keyframe_lfd.experiments.fig7 import FIG7_VARIED
from keyframe_lfd.experiments.metaworld import (
    METAWORLD_EVALUATIONS,
    METAWORLD_SEARCHES,
    METAWORLD_TASKS,
    SAMPLE_COUNTS,
)
from keyframe_lfd.experiments.runner import run_experiment
from keyframe_lfd.experiments.teacher_variance import TEACHER_SCALES
from keyframe_lfd.experiments.workers import MAX_RESTARTS, run_in_worker, run_specs

__all__ = [
    "ALG1_VARIANTS",
    "BASELINE_SETTINGS",
    "CATALOGUE",
    "CLIPPED_DEFAULT",
    "EXPERIMENTS",
    "FIG7_VARIED",
    "MAX_RESTARTS",
    "METAWORLD_EVALUATIONS",
    "METAWORLD_SEARCHES",
    "METAWORLD_TASKS",
    "ROBOT_RUN",
    "SAMPLE_COUNTS",
    "TEACHER_SCALES",
    "BaselineSetting",
    "Experiment",
    "Logs",
    "Variant",
    "run_experiment",
    "run_in_worker",
    "run_specs",
]

#: The experiments: name -> variants (given ImproveConfig overrides).
EXPERIMENTS: dict[str, Any] = {name: e.variants for name, e in CATALOGUE.items()}
