"""How the goal model recognises Meta-World's outcomes, per way of learning it, on development
seeds only (backs docs/decisions/metaworld.md, "Meta-World: the goal model as for our own
skills": the threshold rule and the variance floor).

Per task and development seed: the 10 demonstrations ``experiment metaworld`` learns from (the
good ones; the goal demonstrations of the bad kind are the same), then ``--samples`` executions
of each of the good and the bad action models at lambda = ``--scale`` (failures and successes
that Algorithm 1 would see), each with Meta-World's ``info["success"]``. Then for each variant
(threshold rule x variance floor) a goal model is learned from the demonstrations and its
verdicts are scored against the oracle: recognition accuracy, false accepts, false rejects.
Runs in the Meta-World venv::

    .venv-metaworld/bin/python lab/metaworld_goal_dev.py --seeds 50 --tasks T1,T2 \\
        --out goal.json

The executions are cached (``--cache``, npz per task and seed), so variants can be added
without executing again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from _seeds import development_seeds

#: (rule, reg_covar, min_std): the default (the perception's) first.
VARIANTS = [
    ("contrast", 3e-2, 1e-2),
    ("fence", 3e-2, 1e-2),
    ("contrast", 1e-3, 1e-3),
    ("fence", 1e-3, 1e-3),
    ("fence", 3e-2, 1e-3),
    ("fence", 1e-3, 1e-2),
]


def executions(task: str, seed: int, samples: int, scale: float, rule: str) -> dict:
    from keyframe_lfd.environment import attempt
    from keyframe_lfd.run import make_skill_env, prepare_skill

    which, bias, jitter = rule.split(":")
    skill = "metaworld:" + task
    env = make_skill_env(skill)
    try:
        env.config = env.config.replace(
            bias_rule=which, bias=float(bias), bias_jitter=float(jitter)
        )
        out: dict = {"Q": [], "oracle": [], "kind": []}
        for kind in ("good", "bad"):
            setup = prepare_skill(skill, kind, 10, seed, env=env)
            if kind == "good":
                out["demos"] = setup.goal_demos
            rng = np.random.default_rng([seed, 2])
            for _ in range(samples):
                a = attempt(setup.action_model, setup.goal_model, env, scale, rng)
                if a.execution is None:
                    continue
                out["Q"].append(np.asarray(a.execution.observations, dtype=float))
                out["oracle"].append(bool(a.oracle))
                out["kind"].append(kind)
        return out
    finally:
        env.close()


def _objects(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    for i, x in enumerate(items):
        out[i] = x
    return out


def score(data: dict, seed: int, variant: tuple[str, float, float]) -> dict:
    from keyframe_lfd.backends.metaworld import TOPOLOGY
    from keyframe_lfd.models import GoalModel

    rule, reg, min_std = variant
    gm = GoalModel.learn(
        data["demos"],
        random_state=seed,
        rule=rule,
        reg_covar=reg,
        min_std=min_std,
        topology=TOPOLOGY,
    )
    g = np.array([gm.monitor(q) for q in data["Q"]])
    o = np.array(data["oracle"])
    return {
        "variant": f"{rule} reg {reg:g} min_std {min_std:g}",
        "accuracy": float(np.mean(g == o)),
        "false_accepts": int(np.sum(g & ~o)),
        "false_rejects": int(np.sum(~g & o)),
        "successes": int(o.sum()),
        "n": len(o),
    }


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    import logging

    logging.disable(logging.WARNING)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--seeds", type=development_seeds, default="50", help="development seeds: 50,51 or 50-52"
    )
    p.add_argument("--tasks", required=True, help="comma-separated Meta-World task names")
    p.add_argument("--samples", type=int, default=10, help="executions per model")
    p.add_argument("--scale", type=float, default=1.5, help="lambda of the executions")
    p.add_argument("--rule", default="nearest:0.05:1", help="the bad rule, which:bias:jitter")
    p.add_argument("--cache", default="metaworld_goal_cache", help="folder of executions")
    p.add_argument("--part", default="0/1", help="i/n: every n-th task from the i-th")
    p.add_argument("--out", default=None, help="JSON file of the rows")
    a = p.parse_args(argv)
    seeds = a.seeds
    i, n = (int(x) for x in a.part.split("/"))
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in a.tasks.split(",")[i::n]:
        for seed in seeds:
            t0 = time.perf_counter()
            path = cache / f"{task}_{seed}_{a.rule.replace(':', '_')}.npz"
            if path.exists():
                z = np.load(path, allow_pickle=True)
                data = {k: list(z[k]) for k in ("oracle", "kind")}
                data.update({k: [np.asarray(x, dtype=float) for x in z[k]] for k in ("demos", "Q")})
            else:
                try:
                    data = executions(task, seed, a.samples, a.scale, a.rule)
                except Exception as exc:  # a task with no demonstration, say
                    print(f"{task:28s} seed {seed}: {type(exc).__name__}: {exc}", flush=True)
                    continue
                np.savez(path, **{k: _objects(v) for k, v in data.items()})
            for variant in VARIANTS:
                row = {"task": task, "seed": seed, **score(data, seed, variant)}
                rows.append(row)
                print(
                    f"{task:28s} seed {seed} {row['variant']:32s} accuracy {row['accuracy']:.0%} "
                    f"false accepts {row['false_accepts']:2d} false rejects "
                    f"{row['false_rejects']:2d} (successes {row['successes']}/{row['n']}) "
                    f"{time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            if a.out:
                with open(a.out, "w") as f:
                    json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
