"""Development measurements behind the robot conditions (issue 13), on development seeds only.

For a skill, a kind of initial demonstrations and a set of robot conditions (robot, self-filter,
perceived frame, teacher variance), per teacher seed:

1. record 10 demonstrations (the teacher's good executions give the goal keyframes) and learn the
   action and goal models from them;
2. execute ``--n`` samples of the action model, at step sizes lambda 1, 1.25 and 1.5 in turn (the
   range Algorithm 1 samples in), at new object poses;
3. report how often the samples succeed (oracle), how often the goal model accepts, and its
   recognition (accuracy, precision, recall against the oracle), plus the perception's pose error.

The seeds default to 50, 51, 52 and must be development seeds (50 and up): 0-4 are every
reported experiment's. Backs docs/decisions/goal-model.md, "Goal threshold: contrast = 0.3".

    python lab/robot_conditions_dev.py --skill close-box --kind bad-robot \\
        --robot compliant --self-filter --perceived-frame
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seeds  # noqa: E402

from keyframe_lfd.environment import attempt  # noqa: E402
from keyframe_lfd.models import learn_models  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.teacher import TeacherConfig, generate_demos  # noqa: E402

LAMBDAS = (1.0, 1.25, 1.5)


def measure(args: argparse.Namespace, seed: int) -> dict:
    env = make_env(
        args.skill,
        robot=args.robot,
        stiffness=tuple(args.stiffness),
        self_filter=args.self_filter,
        perceived_frame=args.perceived_frame,
        min_visible_fraction=args.min_visible,
    )
    teacher = TeacherConfig(scale=args.variance)
    t0 = time.perf_counter()
    demos = generate_demos(args.skill, args.kind, 10, rng=seed, env=env, config=teacher)
    action, goal = learn_models(demos, random_state=seed, threshold=None)
    rng = np.random.default_rng(seed + 7)
    rows = []
    for i in range(args.n):
        a = attempt(action, goal, env, LAMBDAS[i % len(LAMBDAS)], rng)
        rows.append((bool(a.oracle), bool(a.g), a.measured, a.log_likelihood))
    env.close()
    y = np.array([r[0] for r in rows])
    g = np.array([r[1] for r in rows])
    tp, fp = int((y & g).sum()), int((~y & g).sum())
    fn, tn = int((y & ~g).sum()), int((~y & ~g).sum())
    err = [r[2].get("pose_error_mm") for r in rows if r[2].get("pose_error_mm") is not None]
    return {
        "seed": seed,
        "success": float(y.mean()),
        "accepted": float(g.mean()),
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
        "hidden_demo_rows": int(sum(np.isnan(d.goal_keyframes).any(axis=1).sum() for d in demos)),
        "pose_error_mm": [float(np.mean(err)), float(np.std(err))] if err else None,
        # for offline threshold studies: each execution, and the calibration's scores
        "executions": [{"oracle": r[0], "g": r[1], "ll": r[3], "measured": r[2]} for r in rows],
        "threshold": goal.threshold,
        "loo": goal.calibration.loo_log_likelihoods.tolist(),
        "null": goal.calibration.null_log_likelihoods.tolist(),
        "seconds": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skill", default="close-box")
    ap.add_argument("--kind", default="bad-robot")
    ap.add_argument("--robot", default="stiff", choices=("stiff", "compliant"))
    ap.add_argument("--stiffness", type=float, nargs=2, default=(150.0, 10.0))
    ap.add_argument("--self-filter", action="store_true")
    ap.add_argument("--perceived-frame", action="store_true")
    ap.add_argument("--min-visible", type=float, default=0.8)
    ap.add_argument("--variance", type=float, default=1.0, help="teacher variation scale")
    ap.add_argument("--seeds", type=development_seeds, default="50,51,52", help="50-52 or 50,51")
    ap.add_argument("--n", type=int, default=30, help="executions per seed")
    ap.add_argument("--json", default=None, help="append the result as a JSON line here")
    args = ap.parse_args()
    seeds = args.seeds
    results = [measure(args, s) for s in seeds]
    tot = {k: sum(r[k] for r in results) for k in ("tp", "fp", "fn", "tn")}
    n = sum(tot.values())
    summary = {
        "config": vars(args),
        "success": (tot["tp"] + tot["fn"]) / n,
        "accepted": (tot["tp"] + tot["fp"]) / n,
        "accuracy": (tot["tp"] + tot["tn"]) / n,
        "precision": tot["tp"] / max(tot["tp"] + tot["fp"], 1),
        "recall": tot["tp"] / max(tot["tp"] + tot["fn"], 1),
        "per_seed": results,
    }
    print(
        f"{args.skill}/{args.kind} robot={args.robot} self_filter={args.self_filter} "
        f"perceived={args.perceived_frame} variance={args.variance}: success "
        f"{summary['success']:.2f}, accepted {summary['accepted']:.2f}, accuracy "
        f"{summary['accuracy']:.2f}, precision {summary['precision']:.2f}, recall "
        f"{summary['recall']:.2f}  (per seed success "
        + ", ".join(f"{r['seed']}: {r['success']:.2f}" for r in results)
        + ")"
    )
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps(summary) + "\n")


if __name__ == "__main__":
    main()
