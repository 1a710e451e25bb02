"""Which Meta-World tasks the keyframe models can learn from the scripted expert: a screen of
every task with a scripted policy, on development seeds only (backs docs/decisions/metaworld.md,
"Meta-World: the tasks reported").

Per task and development seed, as ``experiment metaworld`` prepares a run (the run layer's
``prepare_skill``, 10 demonstrations): the good model's and the bad model's success over
``--samples`` samples at lambda = 1 (Meta-World's ``info["success"]``), and the goal model's
recognition (its verdict against the oracle) over all of them. Runs in the Meta-World venv::

    .venv-metaworld/bin/python lab/metaworld_tasks_dev.py --seeds 50,51 --out screen.json

Prints one line per task and writes the table as JSON (``--out``); ``--tasks`` a subset,
``--part i/n`` every n-th task from the i-th, to split the screen between processes.

Options the run layer does not expose, to measure alternatives on development seeds (each
defaults to what ``experiment metaworld`` does): ``--set FIELD=VALUE`` changes a
:class:`~keyframe_lfd.backends.metaworld.MetaWorldConfig` field (``--set path_tolerance=0.02``),
``--action-states 1-12``, ``13`` or ``median`` (as many as the median demonstration has keyframes)
the action model's BIC range, and
``--action-covariance full`` its covariance (``ActionModel.learn`` wrapped in this process).

The other entries of docs/decisions/metaworld.md quote its screens too: the left-right models,
success at any step, the approach in the object's frame, the bad demonstrations, the keyframes
(where the gripper changes, aligned across demonstrations) and "Meta-World: box-close's good
model (open)".
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
from _seeds import development_seeds


def _states(text: str) -> list[int]:
    """``"1-12"`` -> [1, ..., 12]; ``"13"`` -> [13]."""
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def wrap_action_learning(states: list[int] | str | None, covariance: str | None) -> None:
    """Make ``ActionModel.learn`` search ``states`` with ``covariance`` in this process."""
    from keyframe_lfd import models

    inner = models.ActionModel.learn.__func__

    def learn(cls, demos, *args, **kwargs):
        if states == "median":  # one state per keyframe of the median demonstration
            kwargs["n_states"] = [int(np.median([len(d) for d in demos]))]
        elif states is not None:
            kwargs["n_states"] = states
        if covariance is not None:
            kwargs["covariance_type"] = covariance
        return inner(cls, demos, *args, **kwargs)

    models.ActionModel.learn = classmethod(learn)


def screen(
    task: str,
    seed: int,
    samples: int,
    biases: tuple[float, ...] = (),
    overrides: dict | None = None,
) -> dict:

    from keyframe_lfd.environment import attempt
    from keyframe_lfd.run import make_skill_env, prepare_skill

    skill = "metaworld:" + task
    env = make_skill_env(skill)
    row: dict = {"task": task, "seed": seed}
    t0 = time.perf_counter()
    try:
        if overrides:
            env.config = env.config.replace(**overrides)
        base = env.config
        for kind in ("good", "bad", *(f"bad@{b}" for b in biases)):
            if "@" in kind:
                env.config = base.replace(bias=float(kind.split("@")[1]))
            setup = prepare_skill(skill, kind.split("@")[0], 10, seed, env=env)
            env.config = base
            rng = np.random.default_rng([seed, 1])
            outcomes = [
                attempt(setup.action_model, setup.goal_model, env, 1.0, rng) for _ in range(samples)
            ]
            row[kind] = float(np.mean([bool(a.oracle) for a in outcomes]))
            row[f"{kind}_verdicts"] = [[bool(a.oracle), bool(a.g)] for a in outcomes]
            row[f"{kind}_keyframes"] = setup.action_model.n_states
            row[f"{kind}_path"] = len(setup.action_model.path())
            row[f"{kind}_demo_lengths"] = [len(d) for d in setup.action_demos]
    except Exception as exc:  # a task whose expert never succeeds, say
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        env.close()
    row["seconds"] = time.perf_counter() - t0
    return row


def _span(lengths: list[int] | None) -> str:
    return "-" if not lengths else f"{min(lengths)}-{max(lengths)}"


def _recognition(row: dict) -> float:
    """The goal model's verdict against the oracle over every sample of the row."""
    pairs = [v for k, vs in row.items() if k.endswith("_verdicts") for v in vs]
    return float(np.mean([o == g for o, g in pairs])) if pairs else float("nan")


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    from keyframe_lfd.backends.metaworld import task_names

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--seeds", type=development_seeds, default="50,51", help="development seeds: 50,51 or 50-52"
    )
    p.add_argument("--samples", type=int, default=10, help="samples per model and seed")
    p.add_argument("--tasks", default=None, help="comma-separated (default: every task)")
    p.add_argument("--part", default="0/1", help="i/n: every n-th task from the i-th")
    p.add_argument("--biases", default="", help="other biases of the bad rule to try, m")
    p.add_argument("--out", default=None, help="JSON file of the rows")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a MetaWorldConfig field for this screen (repeatable)",
    )
    p.add_argument(
        "--action-states", default=None, help="the action model's BIC range: 1-12, 13, median"
    )
    p.add_argument("--action-covariance", choices=("diag", "full"), default=None)
    a = p.parse_args(argv)
    from keyframe_lfd.backends.metaworld import MetaWorldConfig

    try:
        overrides = MetaWorldConfig.parse(",".join(a.set)) if a.set else {}
    except ValueError as exc:
        p.error(f"--set: {exc}")
    try:
        states = (
            a.action_states if a.action_states in (None, "median") else _states(a.action_states)
        )
    except ValueError:
        p.error(f"--action-states {a.action_states!r}: expected N or LO-HI")
    if states is not None or a.action_covariance:
        wrap_action_learning(states, a.action_covariance)
    seeds = a.seeds
    tasks = a.tasks.split(",") if a.tasks else task_names()
    i, n = (int(x) for x in a.part.split("/"))
    tasks = tasks[i::n]
    biases = tuple(float(b) for b in a.biases.split(",") if b)
    rows = []
    for task in tasks:
        for seed in seeds:
            row = screen(task, seed, a.samples, biases, overrides)
            rows.append(row)
            print(
                f"{task:28s} seed {seed}: good {row.get('good', float('nan')):.0%} "
                f"bad {row.get('bad', float('nan')):.0%} "
                + "".join(f"bad@{b} {row.get(f'bad@{b}', float('nan')):.0%} " for b in biases)
                + f"({row.get('good_keyframes', '-')} states, path {row.get('good_path', '-')}, "
                f"demonstrations of {_span(row.get('good_demo_lengths'))} keyframes) "
                f"recognition {_recognition(row):.0%} {row['seconds']:.0f} s "
                f"{row.get('error', '')}",
                flush=True,
            )
            if a.out:
                with open(a.out, "w") as f:
                    json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
