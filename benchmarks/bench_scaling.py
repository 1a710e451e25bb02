"""How learning grows with the data: time per size and the slope on a log-log plot.

``GoalModel.learn`` (BIC over 1-8 states x 10 restarts, then the threshold calibration) on
N = 10 ... 160 synthetic 71-D goal demonstrations of 4 keyframes (a fixed feature path with
noise, features of wildly different scales, as the perception's), and ``ActionModel.learn`` on
10 demonstrations of m = 4 ... 64 keyframes (a smooth 7-D path with 5 mm / 0.02 noise). Prints
the CPU and wall seconds per size and the slope of log(time) against log(size) (1: linear,
2: quadratic), fitted over the sizes >= the second one.

Figures (``_bench.report``): ``goal_learn_160_s`` (target 5 s), ``goal_learn_slope``
(target 1), ``action_learn_64_s`` (target 2 s), ``action_learn_slope`` (target 1); times are
wall seconds. The same again with ``tol_per_observation=1e-4`` (figures ending ``_tpo``; an
option, not the default: see :class:`keyframe_lfd.hmm.GaussianHMM`), unless ``--no-option``.

Usage::

    .venv/bin/python benchmarks/bench_scaling.py [--goal-sizes 10 20 40 80 160]
        [--action-sizes 4 8 16 32 64]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _bench import report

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
    c, w = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c, time.perf_counter() - w


def slope(sizes: list[int], times: list[float]) -> float:
    x, y = np.log(sizes[1:]), np.log(times[1:])
    return float(np.polyfit(x, y, 1)[0])


def series(name: str, sizes: list[int], fn) -> tuple[list[float], float]:
    walls = []
    print(f"{name}:")
    for n in sizes:
        cpu, wall = timed(lambda n=n: fn(n))
        walls.append(wall)
        print(f"  {n:5d}  wall {wall:7.2f} s  CPU {cpu:7.2f} s", flush=True)
    k = slope(sizes, walls)
    print(f"  log-log slope {k:.2f}")
    return walls, k


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal-sizes", type=int, nargs="+", default=[10, 20, 40, 80, 160])
    ap.add_argument("--action-sizes", type=int, nargs="+", default=[4, 8, 16, 32, 64])
    ap.add_argument("--no-option", action="store_true", help="skip the tol_per_observation runs")
    args = ap.parse_args()
    for tpo in (None,) if args.no_option else (None, 1e-4):
        kw = {} if tpo is None else {"tol_per_observation": tpo}
        tag = "" if tpo is None else "_tpo"
        note = "" if tpo is None else f", tol_per_observation={tpo:g}"
        walls, k = series(
            f"GoalModel.learn, N demonstrations of 4 x 71-D{note}",
            args.goal_sizes,
            lambda n, kw=kw: GoalModel.learn(goal_demos(n), random_state=0, **kw),
        )
        report(f"goal_learn_{args.goal_sizes[-1]}_s{tag}", walls[-1], 5.0, "s", "wall" + note)
        report(f"goal_learn_slope{tag}", k, 1.0, "", "log-log slope of wall time against N" + note)
        walls, k = series(
            f"ActionModel.learn, 10 demonstrations of m keyframes{note}",
            args.action_sizes,
            lambda m, kw=kw: ActionModel.learn(action_demos(m), random_state=0, **kw),
        )
        report(f"action_learn_{args.action_sizes[-1]}_s{tag}", walls[-1], 2.0, "s", "wall" + note)
        report(
            f"action_learn_slope{tag}", k, 1.0, "", "log-log slope of wall time against m" + note
        )


if __name__ == "__main__":
    main()
