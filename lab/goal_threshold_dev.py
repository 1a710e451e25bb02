"""Compare the goal-threshold rules on development data of the simulation.

The default of :meth:`keyframe_lfd.models.GoalModel.calibrate_threshold` (``rule="contrast"``)
was chosen with this script, on teacher seeds that no reported experiment uses (50, 51, 52; the
experiments use 0-4). For each skill and seed: 10 good demonstrations teach the goal model, as in
the experiments; for each kind of initial demonstrations (good and the bad kinds) an action model
is learned and ``--n`` of its samples are executed at random object poses, at step sizes lambda
cycling through 1, 1.25 and 1.5 (the range adaptive sampling explores with alpha = 0.5). Every
execution is judged by the goal model under each rule and by the oracle; the script prints
accuracy, precision and recall per skill and rule, and the accuracy per seed.

Measured (2026-12-12, ``--n 30``): close the box 0.95 (contrast) vs 0.87 (fence), pour 0.95 vs
0.94. Backs docs/decisions/goal-model.md, "Goal threshold: the contrast rule".

Usage::

    .venv/bin/python lab/goal_threshold_dev.py [--seeds 50,51,52] [--n 30]
"""

from __future__ import annotations

import argparse
import os
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seeds  # noqa: E402

from keyframe_lfd.environment import attempt  # noqa: E402
from keyframe_lfd.models import CALIBRATION_RULES, ActionModel, GoalModel  # noqa: E402
from keyframe_lfd.perception import N_FEATURES  # noqa: E402
from keyframe_lfd.sim import get_skill, make_env  # noqa: E402
from keyframe_lfd.sim.teacher import generate_demos  # noqa: E402

LAMBDAS = (1.0, 1.25, 1.5)


def collect(
    skill: str, seed: int, n: int
) -> tuple[list[np.ndarray], list[tuple[np.ndarray, bool]]]:
    """Goal demonstrations and (observations, oracle success) of sampled executions."""
    env = make_env(skill)
    goal_demos: list[np.ndarray] | None = None
    executions = []
    for kind in get_skill(skill).kinds:
        demos = generate_demos(skill, kind, 10, rng=seed, env=env)
        if goal_demos is None:  # every kind shares the good executions' goal keyframes
            goal_demos = [d.goal_keyframes for d in demos]
        action = ActionModel.learn([d.action_keyframes for d in demos], random_state=seed)
        rng = np.random.default_rng(seed + 7)
        for i in range(n):
            a = attempt(action, None, env, LAMBDAS[i % len(LAMBDAS)], rng)
            Q = np.zeros((0, N_FEATURES)) if a.execution is None else a.execution.observations
            executions.append((Q, bool(a.oracle)))
    assert goal_demos is not None
    return goal_demos, executions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--seeds", type=development_seeds, default="50,51,52", help="teacher seeds: 50,51 or 50-52"
    )
    parser.add_argument("--n", type=int, default=30, help="executions per kind and seed")
    args = parser.parse_args()
    seeds = args.seeds
    for skill in ("close-box", "pour"):
        counts: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(4, dtype=int))
        per_seed: dict[str, list[str]] = defaultdict(list)
        for seed in seeds:
            goal_demos, executions = collect(skill, seed, args.n)
            y = np.array([ok for _, ok in executions])
            for rule in CALIBRATION_RULES:
                goal = GoalModel.learn(goal_demos, random_state=seed, rule=rule)
                p = np.array([len(Q) > 0 and goal.monitor(Q) for Q, _ in executions])
                counts[rule] += [(p & y).sum(), (p & ~y).sum(), (~p & y).sum(), (~p & ~y).sum()]
                per_seed[rule].append(f"{seed}: {(p == y).mean():.2f}")
            print(f"{skill} seed {seed}: {len(y)} executions, {y.mean():.0%} succeeded", flush=True)
        for rule in CALIBRATION_RULES:
            tp, fp, fn, tn = counts[rule]
            print(
                f"{skill:9s} {rule:8s} accuracy {(tp + tn) / (tp + fp + fn + tn):.3f}  "
                f"precision {tp / max(tp + fp, 1):.2f}  recall {tp / max(tp + fn, 1):.2f}  "
                f"per seed {', '.join(per_seed[rule])}"
            )


if __name__ == "__main__":
    main()
