"""Does a simulation option change outcomes? Side by side on development seeds (not a test).

Compares a variant of the simulation (``--set FIELD=VALUE`` of
:class:`keyframe_lfd.sim.env.SimConfig`, e.g. ``settle_tolerance=0.01``: end each settle once the
scene is at rest; ``timestep=0.005``; ``solver_tolerance=1e-6``) against the default on the same
executions: for each skill, teacher seed and kind of teacher,
10 demonstrations are recorded in each simulation (the same teacher draws), one action model is
learned from the default's demonstrations (so both simulations execute the very same samples at
the very same object poses), and each simulation's goal model from its own demonstrations.
``--n`` samples (lambda uniform in [1, 1.5], as self-improvement draws them) are executed in
both. Prints, per skill, the agreement of the oracle's verdicts and of the goal model's
verdicts between the two simulations, each one's monitoring accuracy against its own oracle,
and the CPU and wall time per execution.

Development seeds only (50 and up): no reported experiment uses them.

Backs the measurements in :class:`keyframe_lfd.sim.env.SimConfig`'s docstring
(``settle_tolerance``, ``solver``, ``solver_tolerance``: options left off by default) and
docs/decisions/speed.md, "Speed: the figures short of their targets, and where their time goes".

Usage::

    .venv/bin/python lab/sim_option_dev.py --set settle_tolerance=0.01 --seeds 50 51 52
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seed  # noqa: E402

from keyframe_lfd.models import ActionModel, GoalModel  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.teacher import generate_demos  # noqa: E402


def compare(skill: str, seeds: list[int], n: int, variant: dict, kinds: list[str]) -> dict:
    envs = {"default": make_env(skill), "variant": make_env(skill, **variant)}
    rows = []
    for seed in seeds:
        for kind in kinds:
            demos = {k: generate_demos(skill, kind, 10, rng=seed, env=e) for k, e in envs.items()}
            action = ActionModel.learn([d.action_keyframes for d in demos["default"]], seed)
            goals = {
                k: GoalModel.learn([d.goal_keyframes for d in v], random_state=seed)
                for k, v in demos.items()
            }
            rng = np.random.default_rng(seed + 1000)
            for _ in range(n):
                lam = float(rng.uniform(1.0, 1.5))
                sample = action.sample(lam, rng)
                pose_state = rng.bit_generator.state
                row = {"seed": seed, "kind": kind, "lambda": lam}
                for k, env in envs.items():
                    pose_rng = np.random.default_rng()
                    pose_rng.bit_generator.state = pose_state
                    obj = env.reset(pose_rng)
                    c0, w0 = time.process_time(), time.perf_counter()
                    ex = env.execute(action.to_robot_frame(sample, obj))
                    row[f"{k}_cpu"] = time.process_time() - c0
                    row[f"{k}_wall"] = time.perf_counter() - w0
                    row[f"{k}_oracle"] = bool(ex.success)
                    row[f"{k}_goal"] = bool(goals[k].monitor(ex.observations, ex.hidden))
                    row[f"{k}_sim"] = ex.info["timing"].get("sim_time", 0.0)
                rng.bit_generator.state = pose_rng.bit_generator.state  # as one reset drew
                rows.append(row)
    for e in envs.values():
        e.close()
    return summarise(skill, rows)


def summarise(skill: str, rows: list[dict]) -> dict:
    col = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    out = {
        "skill": skill,
        "executions": len(rows),
        "oracle_agreement": float(np.mean(col("default_oracle") == col("variant_oracle"))),
        "goal_agreement": float(np.mean(col("default_goal") == col("variant_goal"))),
    }
    for k in ("default", "variant"):
        out[f"{k}_oracle_rate"] = float(np.mean(col(f"{k}_oracle")))
        out[f"{k}_goal_rate"] = float(np.mean(col(f"{k}_goal")))
        out[f"{k}_accuracy"] = float(np.mean(col(f"{k}_goal") == col(f"{k}_oracle")))
        out[f"{k}_cpu_s"] = float(np.median(col(f"{k}_cpu")))
        out[f"{k}_wall_s"] = float(np.median(col(f"{k}_wall")))
        out[f"{k}_sim_s"] = float(np.median(col(f"{k}_sim")))
    out["cpu_speedup"] = out["default_cpu_s"] / out["variant_cpu_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a SimConfig override"
    )
    ap.add_argument("--seeds", type=development_seed, nargs="+", default=[50, 51, 52])
    ap.add_argument("--n", type=int, default=20, help="executions per seed and kind")
    ap.add_argument("--skills", nargs="+", default=["close-box", "pour"])
    ap.add_argument("--kinds", nargs="+", default=["good", "bad"])
    ap.add_argument("--json", help="also write the summaries here")
    args = ap.parse_args()
    variant = {}
    for item in args.set:
        key, _, value = item.partition("=")
        try:
            variant[key] = json.loads(value)
        except json.JSONDecodeError:
            variant[key] = value
    if not variant:
        ap.error("give at least one --set FIELD=VALUE")
    print(f"variant {variant} against the default; seeds {args.seeds}, {args.n} per seed and kind")
    results = []
    for skill in args.skills:
        r = compare(skill, args.seeds, args.n, variant, args.kinds)
        results.append(r)
        print(
            f"{skill:9s} {r['executions']} executions: oracle verdicts agree "
            f"{r['oracle_agreement']:.1%}, goal verdicts agree {r['goal_agreement']:.1%}\n"
            f"{'':9s} oracle success {r['default_oracle_rate']:.1%} -> "
            f"{r['variant_oracle_rate']:.1%}, goal acceptance {r['default_goal_rate']:.1%} -> "
            f"{r['variant_goal_rate']:.1%}, monitoring accuracy {r['default_accuracy']:.1%} -> "
            f"{r['variant_accuracy']:.1%}\n"
            f"{'':9s} per execution: CPU {r['default_cpu_s']:.3f} -> {r['variant_cpu_s']:.3f} s "
            f"({r['cpu_speedup']:.2f}x), wall {r['default_wall_s']:.3f} -> "
            f"{r['variant_wall_s']:.3f} s, simulated {r['default_sim_s']:.2f} -> "
            f"{r['variant_sim_s']:.2f} s",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"variant": variant, "seeds": args.seeds, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
