"""How learning grows with the data: log-log slopes, and the largest sizes against hmmlearn.

``GoalModel.learn`` (the BIC search over 1-8 states x 10 restarts, then the threshold's
calibration on 10 folds) on N = 10 ... 160 synthetic 71-D goal demonstrations of 4 keyframes (a
fixed feature path with noise, features of wildly different scales, as the perception's), and
``ActionModel.learn`` on 10 demonstrations of m = 4 ... 64 keyframes (a smooth 7-D path with
5 mm / 0.02 noise), each with the run layer's default convergence (per observation). Prints the
wall seconds per size (the median of ``--repeats`` rounds over all the sizes), and the slope of
log(time) against log(size) (1: linear), fitted over the sizes from the second one, as the
previous measurements were.

Figures (``_bench.report``): ``goal_learning_slope`` and ``action_learning_slope`` (target
<= 1.1), and, at the largest size, the BIC search (``_peers.our_search``) against hmmlearn's
``GaussianHMM`` doing the same search from the same initialisations
(``goal_learning_160_vs_hmmlearn_em``, ``action_learning_64_vs_hmmlearn_em``, target <= 1;
hmmlearn's own initialisation, scikit-learn's k-means, is timed at the paper's size by
``bench_hmm.py``).

Usage::

    .venv/bin/python benchmarks/bench_scaling.py [--goal-sizes 10 20 40 80 160]
        [--action-sizes 4 8 16 32 64] [--no-peer] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _bench import report, side_by_side
from _peers import action_inputs, goal_inputs, hmmlearn_search, initial_parameters, our_search

from keyframe_lfd.models import ActionModel, GoalModel

D = 71


def goal_demos(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = np.random.default_rng(123)
    scales = np.concatenate([np.full(20, 0.05), np.full(6, 1000.0), np.full(45, 0.1)])
    path = base.normal(size=(4, D)) * scales * 3
    path[:, -5:] = 0.0
    out = []
    for _ in range(n):
        z = path + 0.3 * scales * rng.standard_normal((4, D))
        z[:, -5:] = 0.0
        out.append(z)
    return out


def action_demos(m: int, k: int = 10, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, m)
    path = np.stack([0.3 * s, 0.1 * np.sin(3 * s), 0.2 - 0.1 * s], axis=1)
    out = []
    for _ in range(k):
        pos = path + 0.005 * rng.standard_normal((m, 3))
        q = np.array([0.0, 1.0, 0.0, 0.0]) + 0.02 * rng.standard_normal((m, 4))
        out.append(np.hstack([pos, q]))
    return out


def timed(fn) -> tuple[float, float]:
    """(CPU seconds of this process, wall seconds) of one call."""
    c, w = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c, time.perf_counter() - w


def slope(sizes: list[int], times: list[float]) -> float:
    x, y = np.log(sizes[1:]), np.log(times[1:])
    return float(np.polyfit(x, y, 1)[0])


def series(name: str, sizes: list[int], fn, repeats: int = 3) -> tuple[list[float], float]:
    """Time ``fn(size)`` at each size, ``repeats`` rounds over all the sizes (so that a drift of
    the machine's speed spreads over every size), and fit the slope of the median CPU time
    (learning runs on one core: its CPU time is its wall time on an idle machine, and moves less
    with the machine's load). One round's slopes moved by 0.1-0.3 between runs on one day."""
    cpus: dict[int, list[float]] = {n: [] for n in sizes}
    walls: dict[int, list[float]] = {n: [] for n in sizes}
    print(f"{name}:")
    for _ in range(repeats):
        for n in sizes:
            cpu, wall = timed(lambda n=n: fn(n))
            cpus[n].append(cpu)
            walls[n].append(wall)
    cpu_med = [float(np.median(cpus[n])) for n in sizes]
    wall_med = [float(np.median(walls[n])) for n in sizes]
    for n, c, w in zip(sizes, cpu_med, wall_med, strict=True):
        spread = ", ".join(f"{x:.2f}" for x in cpus[n])
        print(f"  {n:5d}  CPU {c:7.2f} s (median of {spread})  wall {w:7.2f} s", flush=True)
    k = slope(sizes, cpu_med)
    rounds = [slope(sizes, [cpus[n][r] for n in sizes]) for r in range(repeats)]
    print(
        f"  log-log slope {k:.3f} (median CPU), {slope(sizes, wall_med):.3f} (median wall); "
        f"each round's: {', '.join(f'{x:.3f}' for x in rounds)}"
    )
    return cpu_med, k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal-sizes", type=int, nargs="+", default=[10, 20, 40, 80, 160])
    ap.add_argument("--action-sizes", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    ap.add_argument("--no-peer", action="store_true", help="skip the comparison with hmmlearn")
    ap.add_argument("--repeats", type=int, default=3, help="rounds over the sizes (default 3)")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    _, k = series(
        "GoalModel.learn, N demonstrations of 4 x 71-D",
        args.goal_sizes,
        lambda n: GoalModel.learn(goal_demos(n), random_state=0),
        args.repeats,
    )
    n = args.goal_sizes
    report(
        "goal_learning_slope",
        k,
        1.1,
        f"log-log slope of GoalModel.learn's median CPU time ({args.repeats} rounds) against "
        f"N = {n[1]}..{n[-1]}",
        unit="",
    )
    _, k = series(
        "ActionModel.learn, 10 demonstrations of m keyframes",
        args.action_sizes,
        lambda m: ActionModel.learn(action_demos(m), random_state=0),
        args.repeats,
    )
    m = args.action_sizes
    report(
        "action_learning_slope",
        k,
        1.1,
        f"log-log slope of ActionModel.learn's median CPU time ({args.repeats} rounds) against "
        f"m = {m[1]}..{m[-1]}",
        unit="",
    )
    if args.no_peer:
        return
    for kind, size, seqs in (
        ("goal", n[-1], goal_inputs(goal_demos(n[-1]))),
        ("action", m[-1], action_inputs(action_demos(m[-1]))),
    ):
        starts = initial_parameters(kind, seqs)
        ratio, to, tp = side_by_side(
            lambda kind=kind, seqs=seqs: our_search(kind, seqs),
            lambda kind=kind, seqs=seqs, starts=starts: hmmlearn_search(kind, seqs, starts=starts),
            1,
        )
        report(
            f"{kind}_learning_{size}_vs_hmmlearn_em",
            ratio,
            1.0,
            "hmmlearn's GaussianHMM doing the same BIC search from the same initialisations",
            f"the BIC search at the largest size ({size} "
            + ("demonstrations)" if kind == "goal" else "keyframes)"),
            ours_s=to,
            hmmlearn_s=tp,
        )


if __name__ == "__main__":
    main()
