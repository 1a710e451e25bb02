"""Where a Meta-World task's good model closes the gripper, in its successes and its failures.

Per development seed, as ``experiment metaworld`` prepares a run (``prepare_skill``, 10 good
demonstrations): the good model's ``--samples`` samples at lambda = 1, and for each the commanded
hand position when the gripper first closes (the grasp), relative to the object's position at the
placement (Meta-World's observation, entries 4-6), split by Meta-World's ``info["success"]``.
Then the mean path (the paper's ``optimalPath``, no sampling noise) executed at ``--samples`` new
placements, and the grasp it commands against the demonstrations' own: for each demonstration,
the lowest keyframe with the gripper closed and the frame nearer the object (``w < 0.5``),
relative to the object at that demonstration's placement, and the mean path's grasp keyframe
put in the same placements' frames. Runs in the Meta-World venv::

    .venv-metaworld/bin/python lab/metaworld_grasp_dev.py --seeds 50,51,52

``--shift-grasp -8,-4,0,4,8`` measures instead how far the grasp may be off: each
demonstration's own keyframes, executed again at its own placement with its grasp keyframe
(``grasp_index``) moved along the object frame's ``--axis`` by each shift (mm; with
``--approach`` every keyframe before it too, as a model whose approach is off), and the successes
per shift (the demonstrations succeed unshifted, by construction).

Backs docs/decisions/metaworld.md, "Meta-World: box-close's good model (open)" (the mean path's
grasp, and the window the demonstrations grasp at the edge of).
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _seeds import development_seeds


def grasp_offset(commands: np.ndarray, start: np.ndarray) -> np.ndarray | None:
    """(3,) commanded position at the first closed-gripper command, minus the object's start."""
    closed = np.flatnonzero(commands[:, 3] > 0.0)
    return None if len(closed) == 0 else commands[closed[0], :3] - start[4:7]


def grasp_index(keyframes: np.ndarray) -> int | None:
    """The lowest keyframe (m, 5) with the gripper closed and its frame nearer the object."""
    rows = np.flatnonzero((keyframes[:, 4] > 0.75) & (keyframes[:, 3] < 0.5))
    return None if len(rows) == 0 else int(rows[np.argmin(keyframes[rows, 2])])


def _mm(name: str, offs: list[np.ndarray]) -> str:
    o = 1000 * np.array(offs)
    mean, std = o.mean(axis=0), o.std(axis=0)
    return (
        f"  {name:24s} n={len(o):3d}  x {mean[0]:6.1f} +- {std[0]:4.1f}  "
        f"y {mean[1]:6.1f} +- {std[1]:4.1f}  z {mean[2]:6.1f} +- {std[2]:4.1f}"
    )


def mean_path_report(setup, env, seed: int, samples: int) -> None:
    """The mean path's success at new placements and its grasp against the demonstrations'."""
    from keyframe_lfd.environment import execute_keyframes
    from keyframe_lfd.models import ActionModel

    model = setup.action_model
    mean = model.mean_keyframes()
    rng = np.random.default_rng([seed, 2])
    ok = [bool(execute_keyframes(mean, None, env, rng).oracle) for _ in range(samples)]
    g = grasp_index(mean)
    demos, path = [], []
    for d in setup.demos:
        frames = np.asarray(d.object_pose)
        k = grasp_index(np.asarray(d.ee_poses))
        if k is None or g is None:
            continue
        demos.append(np.asarray(d.ee_poses)[k, :3] - frames[0, :3])
        robot = ActionModel.to_robot_frame(mean, frames, model.layout)
        path.append(robot[g, :3] - frames[0, :3])
    print(f"seed {seed}: the mean path succeeds {np.mean(ok):.0%} of {samples} placements")
    if demos:
        print(_mm("demonstrations' grasps", demos))
        print(_mm("mean path's, same frames", path))


def shift_grasp_report(
    setup, env, shifts_mm: list[float], axis: int, approach: bool = False
) -> dict[float, list[bool]]:
    """Each demonstration's keyframes with the grasp moved by each shift along ``axis``,
    executed at the demonstration's own placement: the oracle's verdicts per shift. With
    ``approach``, every keyframe before the grasp moves with it."""
    from keyframe_lfd.models import ActionModel

    out: dict[float, list[bool]] = {s: [] for s in shifts_mm}
    for d in setup.demos:
        keys = np.asarray(d.action_keyframes, dtype=float)
        k = grasp_index(np.asarray(d.ee_poses))
        if k is None:
            continue
        for s in shifts_mm:
            moved = keys.copy()
            moved[k, axis] += s / 1000.0
            if approach:
                moved[:k, axis] += s / 1000.0
            frames = env.place(d.info["placement_seed"])
            robot = ActionModel.to_robot_frame(moved, frames, setup.action_model.layout)
            out[s].append(bool(env.execute(robot).success))
    return out


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    from keyframe_lfd.environment import attempt
    from keyframe_lfd.run import make_skill_env, prepare_skill

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="box-close-v3")
    p.add_argument(
        "--seeds", type=development_seeds, default="50,51,52", help="development seeds: 50-52"
    )
    p.add_argument("--samples", type=int, default=10)
    p.add_argument("--shift-grasp", default="", help="shifts of the grasp keyframe, mm")
    p.add_argument(
        "--approach", action="store_true", help="move the keyframes before the grasp too"
    )
    p.add_argument("--axis", type=int, default=1, choices=(0, 1, 2), help="0 x, 1 y, 2 z")
    a = p.parse_args(argv)
    seeds = a.seeds
    skill = "metaworld:" + a.task
    env = make_skill_env(skill)
    rows: dict[str, list[np.ndarray]] = {"success": [], "failure": []}
    shifts = [float(x) for x in a.shift_grasp.split(",") if x.strip()]
    totals: dict[float, list[bool]] = {s: [] for s in shifts}
    along = "xyz"[a.axis]
    try:
        for seed in seeds:
            setup = prepare_skill(skill, "good", 10, seed, env=env)
            if shifts:  # how far the grasp may be off, instead of where the model grasps
                for s, ok in shift_grasp_report(setup, env, shifts, a.axis, a.approach).items():
                    totals[s] += ok
                    print(
                        f"seed {seed}: grasp {s:+5.1f} mm along {along}: "
                        f"{sum(ok)}/{len(ok)} succeed",
                        flush=True,
                    )
                continue
            mean_path_report(setup, env, seed, a.samples)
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
    if shifts:
        for s, ok in totals.items():
            print(f"{a.task}: grasp {s:+5.1f} mm along {along}: {sum(ok)}/{len(ok)}")
        return 0
    print(f"{a.task}, seeds {seeds}: grasp position - object position at the placement (mm)")
    for name, offs in rows.items():
        print(_mm(name, offs) if offs else f"  {name:24s} none")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
