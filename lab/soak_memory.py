"""Memory soak: many executions with rendering and perception in one process stay flat.

An overnight experiment runs thousands of executions per worker process; a leak of a renderer,
a GL context or a per-execution buffer would end it out of memory. This script runs, in one
process, what a worker runs: the robot's conditions (``make_env("close-box", self_filter=True,
perceived_frame=True)``: the overhead RGB-D frame, the robot mask, perception at every keyframe
and at every reset), 10 teacher demonstrations and the two models learned from them, then
``--executions`` samples of the action model executed and monitored by the goal model
(:func:`keyframe_lfd.environment.attempt`, Alg. 1 lines 7-9), and every ``--every`` executions
a second environment created, reset, rendered (the side camera too) and closed, as a worker
does for each new run.

Every ``--every`` executions it prints the resident memory (psutil), the open file descriptors
(an EGL context holds some) and the threads; at the end the growth after ``--warmup``
executions, in MB per 100 executions (least-squares slope of the samples), as the figure
``soak_rss_growth_mb_per_100`` (target 6 MB: "500 executions grow by at most a few tens of MB").
Backs docs/decisions/reproducibility.md, "Memory stays flat over hundreds of executions". Its
seed draws the teacher and the samples of a memory measurement that tunes nothing (default 0,
as measured there).

Usage::

    MUJOCO_GL=egl .venv/bin/python lab/soak_memory.py [--executions 500] [--every 50]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import psutil  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _bench import report  # noqa: E402

from keyframe_lfd.environment import attempt  # noqa: E402
from keyframe_lfd.models import learn_models  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.teacher import generate_demos  # noqa: E402

CONDITIONS = {"self_filter": True, "perceived_frame": True}


def sample_process(proc: psutil.Process) -> tuple[float, int, int]:
    """Resident memory (MB), open file descriptors and threads of ``proc`` now."""
    return proc.memory_info().rss / 2**20, proc.num_fds(), proc.num_threads()


def env_cycle(skill: str, rng: np.random.Generator) -> None:
    """Create an environment, reset it, render both cameras, close it (a new run's set-up)."""
    env = make_env(skill, **CONDITIONS)
    try:
        env.reset(rng)
        env.render_overhead()
        env.render_side(160, 120)
    finally:
        env.close()


def growth_per_100(counts: list[int], rss: list[float]) -> float:
    """Least-squares slope of resident memory against executions, MB per 100 executions."""
    if len(counts) < 2:
        return float("nan")
    slope = np.polyfit(np.asarray(counts, float), np.asarray(rss, float), 1)[0]
    return float(100.0 * slope)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skill", default="close-box")
    ap.add_argument("--executions", type=int, default=500)
    ap.add_argument("--every", type=int, default=50, help="print and cycle an env every N")
    ap.add_argument("--warmup", type=int, default=100, help="executions before the slope")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    proc = psutil.Process()
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    rss0, fds0, thr0 = sample_process(proc)
    print(f"start: rss {rss0:.1f} MB, fds {fds0}, threads {thr0}", flush=True)
    env = make_env(args.skill, **CONDITIONS)
    demos = generate_demos(args.skill, "bad", 10, rng=rng, env=env)
    action, goal = learn_models(demos, random_state=args.seed)
    rss, fds, thr = sample_process(proc)
    print(f"models learned: rss {rss:.1f} MB, fds {fds}, threads {thr}", flush=True)
    counts: list[int] = []
    samples: list[float] = []
    n_success = n_accepted = 0
    try:
        for i in range(1, args.executions + 1):
            a = attempt(action, goal, env, 1.0, rng)
            n_success += bool(a.oracle)
            n_accepted += bool(a.g)
            if i % args.every == 0:
                env_cycle(args.skill, rng)
                rss, fds, thr = sample_process(proc)
                print(
                    f"{i:5d} executions: rss {rss:7.1f} MB, fds {fds}, threads {thr}, "
                    f"{time.perf_counter() - t0:6.0f} s",
                    flush=True,
                )
                if i >= args.warmup:
                    counts.append(i)
                    samples.append(rss)
    finally:
        env.close()
    growth = growth_per_100(counts, samples)
    print(
        f"oracle successes {n_success}/{args.executions}, goal model accepted {n_accepted}; "
        f"rss {samples[0] if samples else float('nan'):.1f} -> "
        f"{samples[-1] if samples else float('nan'):.1f} MB after the warm-up of {args.warmup}"
    )
    report(
        "soak_rss_growth_mb_per_100",
        growth,
        6.0,
        "MB per 100 executions",
        note=f"{args.skill}, robot conditions, {args.executions} executions, "
        f"env cycle every {args.every}, slope after {args.warmup}",
    )


if __name__ == "__main__":
    main()
