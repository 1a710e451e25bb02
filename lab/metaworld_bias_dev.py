"""The bad demonstrations' rule on Meta-World, measured on development seeds only
(backs docs/decisions/metaworld.md, "Meta-World: the bad demonstrations": the rule and its
bias).

Per task, development seed and rule: the bad model learned from the rule's demonstrations, then
Algorithm 1 with ``experiment metaworld``'s settings (fig8's, 5 evaluations per episode). A rule
is ``<which>:<bias m>:<jitter>[:<direction>]`` (``MetaWorldConfig.bias_rule``, ``bias``,
``bias_jitter``, ``bias_direction``), e.g. ``nearest:0.05:1`` or ``all:0.03:1:away``. Runs in
the Meta-World venv::

    .venv-metaworld/bin/python lab/metaworld_bias_dev.py --seeds 50 \\
        --rules nearest:0.05:1,all:0.05:1 --out bias.json --part 0/2
    .venv-metaworld/bin/python lab/metaworld_bias_dev.py --summarise bias0.json,bias1.json

Prints one line per run (the oracle's success per episode) and writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

from _seeds import development_seeds


def run(task: str, seed: int, rule: str) -> dict:
    from keyframe_lfd.experiments import METAWORLD_EVALUATIONS
    from keyframe_lfd.experiments import ROBOT_RUN as _ROBOT_RUN
    from keyframe_lfd.improve import ImproveConfig, self_improve
    from keyframe_lfd.run import make_skill_env, prepare_skill, seed_streams

    which, bias, jitter, *direction = rule.split(":")
    skill = "metaworld:" + task
    env = make_skill_env(skill)
    row: dict = {"task": task, "seed": seed, "rule": rule}
    t0 = time.perf_counter()
    try:
        env.config = env.config.replace(
            bias_rule=which,
            bias=float(bias),
            bias_jitter=float(jitter),
            bias_direction=direction[0]
            if direction
            else env.config.to_settings()["bias_direction"],
        )
        setup = prepare_skill(skill, "bad", 10, seed, env=env)
        config = ImproveConfig(**{**_ROBOT_RUN, "n_eval": METAWORLD_EVALUATIONS})
        result = self_improve(
            setup.goal_model,
            setup.action_model,
            setup.action_demos,
            env,
            config,
            rng=seed_streams(seed).algorithm,
        )
        row["curve"] = [e.oracle_success_rate for e in result.episodes]
        row["accepted"] = [e.accepted_samples for e in result.episodes]
        oracle = [bool(it.get("oracle")) for it in result.iterations]
        g = [bool(it.get("g")) for it in result.iterations]
        row["samples_succeeded"] = int(sum(oracle))
        row["verdicts"] = [
            [o, v] for o, v in zip(oracle, g, strict=True)
        ]  # [oracle, goal model] per sample
        row["recognition"] = float(
            sum(a == b for a, b in zip(oracle, g, strict=True)) / max(1, len(g))
        )
    except Exception as exc:  # a task whose expert never succeeds, say
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        env.close()
    row["seconds"] = time.perf_counter() - t0
    return row


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--seeds", type=development_seeds, default="50", help="development seeds: 50,51 or 50-52"
    )
    p.add_argument("--tasks", default=None, help="comma-separated Meta-World task names")
    p.add_argument("--rules", default=None, help="comma-separated which:bias:jitter[:direction]")
    p.add_argument(
        "--summarise",
        default=None,
        metavar="FILE,...",
        help="only summarise the rows of these --out files (of the --part runs, say)",
    )
    p.add_argument("--part", default="0/1", help="i/n: every n-th run from the i-th")
    p.add_argument("--out", default=None, help="JSON file of the rows")
    a = p.parse_args(argv)
    if a.summarise:
        summarise([row for f in a.summarise.split(",") for row in json.load(open(f))])
        return 0
    if not a.tasks or not a.rules:
        p.error("--tasks and --rules are required to run (or --summarise FILE,...)")
    seeds = a.seeds
    jobs = [(t, s, r) for r in a.rules.split(",") for t in a.tasks.split(",") for s in seeds]
    i, n = (int(x) for x in a.part.split("/"))
    rows = []
    for task, seed, rule in jobs[i::n]:
        row = run(task, seed, rule)
        rows.append(row)
        curve = " ".join(f"{x:.0%}" for x in row.get("curve", []))
        print(
            f"{task:28s} seed {seed} {rule:16s} [{curve}] "
            f"succeeded {row.get('samples_succeeded', '-')} "
            f"recognition {row.get('recognition', float('nan')):.0%} "
            f"{row['seconds']:.0f} s {row.get('error', '')}",
            flush=True,
        )
        if a.out:
            with open(a.out, "w") as f:
                json.dump(rows, f, indent=1)
    summarise(rows)
    return 0


def summarise(rows: list[dict]) -> None:
    """Per rule, over the tasks: how many start bad (median initial <= 40% over the seeds),
    reach 80% within 10 episodes (median first episode >= 1), and both."""
    from statistics import median

    def first_80(curve: list[float]) -> float:
        return next((i for i, x in enumerate(curve) if i >= 1 and x >= 0.8), float("inf"))

    by: dict[tuple[str, str], list[list[float]]] = {}
    for row in rows:
        if "curve" in row:
            by.setdefault((row["rule"], row["task"]), []).append(row["curve"])
    for rule in dict.fromkeys(r for r, _ in by):
        tasks = [(t, c) for (r, t), c in by.items() if r == rule]
        bad = [median(c[0] for c in curves) <= 0.4 for _, curves in tasks]
        fast = [median(first_80(c) for c in curves) <= 10 for _, curves in tasks]
        print(
            f"{rule}: of {len(tasks)} tasks, bad <= 40% {sum(bad)}, Alg. 1 >= 80% within 10 "
            f"{sum(fast)}, both {sum(b and f for b, f in zip(bad, fast, strict=True))}"
        )


if __name__ == "__main__":
    sys.exit(main())
