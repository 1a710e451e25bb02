"""Where a Meta-World task's good model closes the gripper, in its successes and its failures.

Per development seed, as ``experiment metaworld`` prepares a run (``prepare_skill``, 10 good
demonstrations): the good model's ``--samples`` samples at lambda = 1, and for each the commanded
hand position when the gripper first closes (the grasp), relative to the object's position at the
placement (Meta-World's observation, entries 4-6), split by Meta-World's ``info["success"]``.
Runs in the Meta-World venv::

    .venv-metaworld/bin/python benchmarks/metaworld_grasp_dev.py --seeds 50,51,52
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np


def grasp_offset(commands: np.ndarray, start: np.ndarray) -> np.ndarray | None:
    """(3,) commanded position at the first closed-gripper command, minus the object's start."""
    closed = np.flatnonzero(commands[:, 3] > 0.0)
    return None if len(closed) == 0 else commands[closed[0], :3] - start[4:7]


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    from keyframe_lfd.environment import attempt
    from keyframe_lfd.run import make_skill_env, prepare_skill

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="box-close-v3")
    p.add_argument("--seeds", default="50,51,52", help="development seeds (comma-separated)")
    p.add_argument("--samples", type=int, default=10)
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    if any(s < 50 for s in seeds):
        p.error("--seeds: development seeds only (>= 50); seeds 0-4 are the reported ones")
    skill = "metaworld:" + a.task
    env = make_skill_env(skill)
    rows: dict[str, list[np.ndarray]] = {"success": [], "failure": []}
    try:
        for seed in seeds:
            setup = prepare_skill(skill, "good", 10, seed, env=env)
            rng = np.random.default_rng([seed, 1])
            for _ in range(a.samples):
                out = attempt(setup.action_model, setup.goal_model, env, 1.0, rng)
                if out.execution is None:
                    continue
                off = grasp_offset(out.execution.trajectory, env.start)
                if off is not None:
                    rows["success" if out.oracle else "failure"].append(off)
    finally:
        env.close()
    print(f"{a.task}, seeds {seeds}: grasp position - object position at the placement (mm)")
    for name, offs in rows.items():
        if not offs:
            print(f"  {name:8s}  none")
            continue
        o = 1000 * np.array(offs)
        mean, std = o.mean(axis=0), o.std(axis=0)
        print(
            f"  {name:8s} n={len(o):3d}  x {mean[0]:6.1f} +- {std[0]:4.1f}  "
            f"y {mean[1]:6.1f} +- {std[1]:4.1f}  z {mean[2]:6.1f} +- {std[2]:4.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
