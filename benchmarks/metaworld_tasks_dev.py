"""Which Meta-World tasks the keyframe models can learn from the scripted expert: a screen of
every task with a scripted policy, on development seeds only (docs/decisions.md, "Meta-World:
the tasks reported").

Per task and development seed, as ``experiment metaworld`` prepares a run (the run layer's
``prepare_skill``, 10 demonstrations): the good model's and the bad model's success over
``--samples`` samples at lambda = 1 (Meta-World's ``info["success"]``), and the goal model's
recognition (its verdict against the oracle) over all of them. Runs in the Meta-World venv::

    .venv-metaworld/bin/python benchmarks/metaworld_tasks_dev.py --seeds 50,51 --out screen.json

Prints one line per task and writes the table as JSON (``--out``); ``--tasks`` a subset,
``--part i/n`` every n-th task from the i-th, to split the screen between processes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np


def screen(task: str, seed: int, samples: int, biases: tuple[float, ...] = ()) -> dict:
    import dataclasses

    from keyframe_lfd.environment import attempt
    from keyframe_lfd.run import make_skill_env, prepare_skill

    skill = "metaworld:" + task
    env = make_skill_env(skill)
    row: dict = {"task": task, "seed": seed}
    t0 = time.perf_counter()
    try:
        base = env.config
        for kind in ("good", "bad", *(f"bad@{b}" for b in biases)):
            if "@" in kind:
                env.config = dataclasses.replace(base, bias=float(kind.split("@")[1]))
            setup = prepare_skill(skill, kind.split("@")[0], 10, seed, env=env)
            env.config = base
            rng = np.random.default_rng([seed, 1])
            outcomes = [
                attempt(setup.action_model, setup.goal_model, env, 1.0, rng) for _ in range(samples)
            ]
            row[kind] = float(np.mean([bool(a.oracle) for a in outcomes]))
            row[f"{kind}_verdicts"] = [[bool(a.oracle), bool(a.g)] for a in outcomes]
            row[f"{kind}_keyframes"] = setup.action_model.n_states
    except Exception as exc:  # a task whose expert never succeeds, say
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        env.close()
    row["seconds"] = time.perf_counter() - t0
    return row


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    from keyframe_lfd.adapters.metaworld import task_names

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="50,51", help="development seeds (comma-separated)")
    p.add_argument("--samples", type=int, default=10, help="samples per model and seed")
    p.add_argument("--tasks", default=None, help="comma-separated (default: every task)")
    p.add_argument("--part", default="0/1", help="i/n: every n-th task from the i-th")
    p.add_argument("--biases", default="", help="other biases of the bad rule to try, m")
    p.add_argument("--out", default=None, help="JSON file of the rows")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    if any(s < 50 for s in seeds):
        p.error("--seeds: development seeds only (>= 50); seeds 0-4 are the reported ones")
    tasks = a.tasks.split(",") if a.tasks else task_names()
    i, n = (int(x) for x in a.part.split("/"))
    tasks = tasks[i::n]
    biases = tuple(float(b) for b in a.biases.split(",") if b)
    rows = []
    for task in tasks:
        for seed in seeds:
            row = screen(task, seed, a.samples, biases)
            rows.append(row)
            print(
                f"{task:28s} seed {seed}: good {row.get('good', float('nan')):.0%} "
                f"bad {row.get('bad', float('nan')):.0%} "
                + "".join(f"bad@{b} {row.get(f'bad@{b}', float('nan')):.0%} " for b in biases)
                + f"({row.get('good_keyframes', '-')} keyframes) {row['seconds']:.0f} s "
                f"{row.get('error', '')}",
                flush=True,
            )
            if a.out:
                with open(a.out, "w") as f:
                    json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
