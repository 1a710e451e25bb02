"""The good models' success on each arm: does every skill still work with both robots?

For each skill and arm (stiff, compliant), with the other robot conditions of fig8 (self-filter,
perceived object frame, the teacher's variation, or ``--teacher-scale``): record 10 good
demonstrations (teacher seeds 0, 1, 2, or ``--seeds``), learn the models, execute 20 samples at
lambda 1 and report the oracle's success rate and the goal model's acceptance.

Backs docs/decisions/robot-conditions.md, "The robot conditions" (the teacher's variation x2,
on development seeds 50-52). It tunes nothing, so it also runs on the reported seeds: the
Results page's note on seed 4's good close-the-box model (docs/site/results/index.md, "Where
fig8 still falls short") is ``--robots compliant --seeds 0-4``.

    python lab/good_models_per_robot.py [--teacher-scale 1] [--robots stiff,compliant]
"""

from __future__ import annotations

import argparse
import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from _seeds import seed_list  # noqa: E402

from keyframe_lfd.models import learn_models  # noqa: E402
from keyframe_lfd.run import ROBOT  # noqa: E402
from keyframe_lfd.sim import TeacherConfig, evaluate, generate_demos, make_env  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--teacher-scale", type=float, default=ROBOT.teacher_scale)
    p.add_argument("--robots", default="stiff,compliant")
    p.add_argument("--skills", default="close-box,pour")
    p.add_argument(
        "--seeds", type=seed_list, default="0,1,2", help="teacher seeds (50-52: development)"
    )
    args = p.parse_args()
    print(f"teacher variation x{args.teacher_scale:g}")
    print(f"{'skill':10s} {'arm':10s} {'oracle':>7s} {'goal':>6s}  oracle per seed")
    seeds = args.seeds
    for skill in args.skills.split(","):
        for robot in args.robots.split(","):
            cond = dataclasses.replace(ROBOT, robot=robot, teacher_scale=args.teacher_scale)
            env = make_env(skill, **cond.env())
            rates, goals, per_seed = [], [], []
            for seed in seeds:
                teacher = TeacherConfig(scale=cond.teacher_scale)
                demos = generate_demos(
                    skill, "good", 10, rng=seed, env=env, config=teacher, max_attempts=100
                )
                action, goal = learn_models(demos, random_state=seed)
                ev = evaluate(env, action, goal, n=20, rng=1000 + seed)
                rates.append(ev.oracle_success_rate)
                goals.append(ev.goal_acceptance_rate)
                per_seed.append(f"{ev.oracle_success_rate:.0%}")
            env.close()
            print(
                f"{skill:10s} {robot:10s} {sum(rates) / len(rates):7.0%} "
                f"{sum(goals) / len(goals):6.0%}  {', '.join(per_seed)}"
            )


if __name__ == "__main__":
    main()
