"""k-fold against leave-one-out calibration of the goal threshold, on development seeds.

For each skill, ``--n-demos`` demonstrations of each kind are recorded (teacher seed ``--seed``,
50 and up: no reported experiment uses them; or read from ``--cache``). For each size in
``--sizes``, a goal model is learned from the first that many *good* demonstrations, once with a
leave-one-out threshold (``folds=None``) and once with ``--folds``-fold; both models are the same
HMM (only the threshold differs). Prints both thresholds, their difference, the agreement of
their verdicts on every recorded sequence of the skill (good and bad demonstrations), and both
learning times.

Backs docs/decisions/goal-model.md, "Goal threshold: 10 calibration folds".

Usage::

    .venv/bin/python lab/calibration_dev.py --sizes 10 20 40 --folds 10
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seed  # noqa: E402

from keyframe_lfd.dataset import load_demos, save_demos  # noqa: E402
from keyframe_lfd.models import GoalModel  # noqa: E402


def demos(skill: str, kind: str, n: int, seed: int, cache: Path | None) -> list:
    path = None if cache is None else cache / f"{skill}_{kind}_{n}_seed{seed}.h5"
    if path is not None and path.exists():
        return load_demos(path)
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.teacher import generate_demos

    env = make_env(skill)
    out = generate_demos(skill, kind, n, rng=seed, env=env)
    env.close()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_demos(path, out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skills", nargs="+", default=["close-box", "pour"])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40])
    ap.add_argument("--folds", type=int, default=10)
    ap.add_argument("--n-demos", type=int, default=40)
    ap.add_argument("--seed", type=development_seed, default=50)
    ap.add_argument("--cache", type=Path, default=None, help="folder for recorded demos")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    rows = []
    print(f"{args.folds}-fold against leave-one-out; demonstrations of teacher seed {args.seed}")
    print(
        f"{'skill':9s} {'demos':>5s} {'tau LOO':>10s} {'tau k-fold':>10s} {'diff':>8s} "
        f"{'verdicts agree':>14s} {'LOO s':>7s} {'k-fold s':>8s}"
    )
    for skill in args.skills:
        good = demos(skill, "good", args.n_demos, args.seed, args.cache)
        bad = demos(skill, "bad", args.n_demos, args.seed, args.cache)
        test = [d.goal_keyframes for d in good + bad]
        for size in args.sizes:
            train = [d.goal_keyframes for d in good[:size]]
            t0 = time.process_time()
            loo = GoalModel.learn(train, random_state=0, folds=None)
            t1 = time.process_time()
            kf = GoalModel.learn(train, random_state=0, folds=args.folds)
            t2 = time.process_time()
            v_loo = np.array([loo.monitor(q) for q in test])
            v_kf = np.array([kf.monitor(q) for q in test])
            row = {
                "skill": skill,
                "demos": size,
                "tau_loo": loo.threshold,
                "tau_kfold": kf.threshold,
                "agreement": float(np.mean(v_loo == v_kf)),
                "accepted_loo": int(v_loo.sum()),
                "accepted_kfold": int(v_kf.sum()),
                "n_test": len(test),
                "cpu_loo_s": t1 - t0,
                "cpu_kfold_s": t2 - t1,
            }
            rows.append(row)
            print(
                f"{skill:9s} {size:5d} {loo.threshold:10.1f} {kf.threshold:10.1f} "
                f"{kf.threshold - loo.threshold:8.1f} {row['agreement']:13.1%} "
                f"{t1 - t0:7.2f} {t2 - t1:8.2f}   accepted {row['accepted_loo']} / "
                f"{row['accepted_kfold']} of {len(test)}",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
