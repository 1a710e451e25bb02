"""An experiment on 2 workers against 1, and its overhead against the work it cannot avoid.

One experiment (default: fig7's ``bad a=0.5 w=10`` variant, 2 seeds, at its published length:
about 25 s of work per seed; ``--args`` to change it) is run twice in this process, into fresh
folders: with ``--workers 1`` (the runs one after the other in this process) and with
``--workers 2`` (two spawned worker processes). Every execution (``SimEnv.execute``, the
teacher's demonstrations included) and every fit (``ActionModel.learn``, ``GoalModel.learn``)
is timed where it runs (this module installs the timers when it is imported, and the spawned
workers import it as their main module), as is each environment's construction.

Figures (``_bench.report``):

``experiment_workers_2_vs_1``
    wall time with 2 workers / wall time with 1, target <= 0.55. It needs two free cores:
    on a loaded machine the figure says how loaded it is, not how the pool scales (the
    report prints the load average beside it).
``experiment_overhead``
    wall time / ((sum of the executions' and fits' times) / workers), target <= 1.15, with 1
    worker; the 2-worker figure is printed beside it. What the rest is: environment builds,
    worker start-up (imports), the runs' storage, the monitor, sampling; the smaller the
    experiment, the larger the fixed share (printed: per run and per worker).

Both invocations are repeated ``--repeats`` times, alternately (1, 2, 1, 2, ...), each in a
fresh process (as a user's command runs: a repeat in this process would find the figures' and
the runs' modules already imported) into a fresh folder, and each figure is the median over the
repeats: one pair moved by 0.56x-0.68x between two runs of ``make bench`` on this 2-core machine,
with the load the benchmark before it left. The runs of the first pair are compared value for
value (``scripts/compare_results.py``): the pool must not change what a run computes.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_experiment.py [--keep DIR] [--repeats 3]
        [--args "fig7 --seeds 2 --episodes 4 --only '^bad a=0.5 w=10$'"]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # as the command line sets it

#: The file each process appends its timed calls to (set by main(), inherited by the workers).
TIMES = "KEYFRAME_LFD_BENCH_TIMES"
#: A published experiment's runs, not a shortened one: with a few seconds of work per run the
#: fixed costs (the figures, the workers' start) would be what is measured
#: (docs/decisions/speed.md, "Two workers: one BLAS thread each").
DEFAULT = "fig7 --seeds 2 --only '^bad a=0.5 w=10$'"


_installed = False


def _install_timers() -> None:
    """Wrap the calls whose time is the experiment's unavoidable work; append each call's
    seconds to the file named by ``$KEYFRAME_LFD_BENCH_TIMES`` (read at each call) as a JSON
    line ``{"what", "s", "pid"}``. Once per process."""
    global _installed
    if _installed:
        return
    _installed = True
    from keyframe_lfd.models import ActionModel, GoalModel
    from keyframe_lfd.sim.env import SimEnv

    def record(what: str, seconds: float) -> None:
        path = os.environ.get(TIMES)
        if path:
            with open(path, "a") as f:
                f.write(json.dumps({"what": what, "s": seconds, "pid": os.getpid()}) + "\n")

    def timed_method(cls, name: str, what: str) -> None:
        inner = getattr(cls, name)

        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                record(what, time.perf_counter() - t0)

        setattr(cls, name, wrapper)

    def timed_classmethod(cls, name: str, what: str) -> None:
        inner = getattr(cls, name).__func__

        def wrapper(klass, *args, **kwargs):
            t0 = time.perf_counter()
            try:
                return inner(klass, *args, **kwargs)
            finally:
                record(what, time.perf_counter() - t0)

        setattr(cls, name, classmethod(wrapper))

    timed_method(SimEnv, "execute", "execution")
    timed_method(SimEnv, "__init__", "environment")
    timed_classmethod(ActionModel, "learn", "fit")
    timed_classmethod(GoalModel, "learn", "fit")


if os.environ.get(TIMES):  # the workers spawned from main() import this module as their main
    _install_timers()


def _parse(args: str):
    from keyframe_lfd.cli import build_parser

    ns = build_parser().parse_args(["experiment", *shlex.split(args)])
    names = ("n_episodes", "n_iterations", "n_eval", "tol_per_observation")
    overrides = {k: getattr(ns, k) for k in names if getattr(ns, k, None) is not None}
    seeds = list(range(ns.seed0, ns.seed0 + ns.seeds))
    return ns.name, seeds, ns.only, overrides


def _child(args: str, workers: int, out: Path) -> None:
    """One invocation, in this (fresh) process: its wall time appended to the times file."""
    from keyframe_lfd.experiments import run_experiment

    name, seeds, only, overrides = _parse(args)
    t0 = time.perf_counter()
    run_experiment(
        name, out, seeds=seeds, workers=workers, show_progress=False, only=only, **overrides
    )
    wall = time.perf_counter() - t0
    with open(os.environ[TIMES], "a") as f:
        f.write(json.dumps({"what": "wall", "s": wall, "pid": os.getpid()}) + "\n")


def run(args: str, workers: int, out: Path, times: Path) -> tuple[float, dict]:
    """One invocation in a fresh process, timed around ``run_experiment`` (the imports before
    it excluded, as a user's command pays them whatever the workers): its wall time and the
    timed calls' totals, counts and processes."""
    import subprocess

    times.write_text("")
    env = {**os.environ, TIMES: str(times)}
    cmd = [sys.executable, __file__, "--child", str(workers), "--out", str(out), "--args", args]
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = 0.0
    totals: dict = defaultdict(float)
    counts: dict = defaultdict(int)
    pids = set()
    for line in times.read_text().splitlines():
        rec = json.loads(line)
        if rec["what"] == "wall":
            wall = rec["s"]
            continue
        totals[rec["what"]] += rec["s"]
        counts[rec["what"]] += 1
        pids.add(rec["pid"])
    return wall, {"totals": dict(totals), "counts": dict(counts), "processes": len(pids)}


def main() -> None:
    from _bench import report

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from compare_results import compare

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--args", default=DEFAULT, help="the experiment's command-line arguments")
    ap.add_argument("--keep", type=Path, help="keep the experiment folders here")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of invocations (default 3)")
    ap.add_argument("--child", type=int, metavar="WORKERS", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        _child(a.args, a.child, a.out)
        return
    if a.repeats < 1:
        ap.error("--repeats must be at least 1")
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_experiment_"))
    root.mkdir(parents=True, exist_ok=True)
    pairs = []
    for rep in range(a.repeats):
        results = {}
        for workers in (1, 2):
            out = root / f"workers_{workers}" if rep == 0 else root / f"workers_{workers}_{rep}"
            if out.exists() and any(out.iterdir()):
                sys.exit(f"{out} is not empty: its done runs would be reused")
            load = os.getloadavg()[0]
            wall, rec = run(a.args, workers, out, root / f"times_{workers}_{rep}.jsonl")
            work = rec["totals"].get("execution", 0.0) + rec["totals"].get("fit", 0.0)
            results[workers] = (wall, work, load)
            t = rec["totals"]
            c = rec["counts"]
            print(
                f"--workers {workers}: wall {wall:.1f} s (load average {load:.1f} before); "
                f"{c.get('execution', 0)} executions {t.get('execution', 0):.1f} s, "
                f"{c.get('fit', 0)} fits {t.get('fit', 0):.1f} s, "
                f"{c.get('environment', 0)} environments built {t.get('environment', 0):.1f} s; "
                f"overhead {wall / (work / workers):.2f}x",
                flush=True,
            )
        pairs.append(results)
    identical = compare(root / "workers_1", root / "workers_2")

    def median_pair(key):  # the pair whose ratio is the median (the upper one of an even count)
        return sorted(pairs, key=key)[len(pairs) // 2]

    speedups = [p[2][0] / p[1][0] for p in pairs]
    overheads = [p[1][0] / p[1][1] for p in pairs]
    loads = ", ".join(f"{p[1][2]:.1f} / {p[2][2]:.1f}" for p in pairs)
    mid = median_pair(lambda p: p[2][0] / p[1][0])
    (w1, _, _), (w2, work2, _) = mid[1], mid[2]
    report(
        "experiment_workers_2_vs_1",
        w2 / w1,
        0.55,
        "the same experiment with --workers 1",
        f"{a.args}; median of {len(pairs)} alternating pairs "
        f"({', '.join(f'{r:.3f}' for r in speedups)}); needs 2 free cores: load average "
        f"{loads} before the runs; runs identical: {identical}",
        workers_2_s=w2,
        workers_1_s=w1,
    )
    (w1, work1, _) = median_pair(lambda p: p[1][0] / p[1][1])[1]
    report(
        "experiment_overhead",
        w1 / work1,
        1.15,
        "the sum of its executions' and fits' times (1 worker)",
        f"{a.args}; median of {len(pairs)} ({', '.join(f'{r:.3f}' for r in overheads)}); "
        f"with 2 workers {w2 / (work2 / 2):.2f}x",
        wall_s=w1,
        work_s=work1,
    )
    if not a.keep:
        import shutil

        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
