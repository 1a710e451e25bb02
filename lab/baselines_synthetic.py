"""How many updates the baseline optimisers need on synthetic success regions.

The problems are those of ``tests/synthetic_search.py``; the tests assert medians over 4 seeds,
this script measures over more. Keyframe-like parameters (per keyframe 3 positions with a 1 cm
exploration std and 3 rotation-vector coordinates with 0.05 rad), the start at a random point,
the optimum ``offset`` exploration stds away (:meth:`keyframe_lfd.baselines.SuccessRegion.around`):

``binary-6d``    one keyframe, the ball of radius 2.8 stds; reward: the binary verdict.
``binary-24d``   four keyframes; only the first keyframe's position matters (radius 2.5 stds),
                 the other 21 coordinates must stay within 8 stds; binary verdict.
``clipped-24d``  the same region; reward: the log-likelihood clipped at the threshold.

In every problem the start mean fails and a few of its samples succeed (the script prints that
rate, p0). For each optimiser and problem, over ``--seeds`` seeds and Algorithm 1's budget of 5
executions per update, it prints: the median over seeds of the first update after which the
mean succeeds (``never`` counted as infinite), the first update after which the mean succeeds
in at least 75 % of the seeds, the fraction of seeds whose mean succeeds after 10 (fig8's
budget) and after 20 updates (fig7's), and the median success rate of the rollouts of updates
6-10 and 16-20.

Measured (2026-12-13, 64 seeds, pycma 4.6.0). Fraction of seeds whose mean succeeds after 10 /
20 updates: binary-6d CMA-ES 0.77 / 0.78, PI^BB 0.80 / 0.81, PoWER 1.00 / 1.00; binary-24d
0.38 / 0.38, 0.52 / 0.53, 1.00 / 1.00; clipped-24d 0.94 / 1.00, 0.95 / 1.00, 1.00 / 1.00. The
mean succeeds in 75 % of the seeds after 8, 3, 2 updates (binary-6d); never, never, 4
(binary-24d); 2, 4, 2 (clipped-24d). Without a memory, CMA-ES and PI^BB lose a region they had
found after a batch of failures; PoWER keeps its best rollouts. PoWER's rollouts succeed less
often (0.4-0.6) because its exploration stays at the start's.

Backs docs/decisions/baselines.md, "CMA-ES: sigma0 = 1 and pycma's defaults" (CMA-ES losing a
success region it had found, most in 24-D). The success regions and the ask/tell loop are the
tests' own (``tests/synthetic_search.py``).

Usage::

    .venv/bin/python lab/baselines_synthetic.py [--seeds 64] [--method cma-es] \
        [--option cma-es:options='{"CMA_active": False}']
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

import numpy as np

from keyframe_lfd.baselines import METHODS, goal_reward, make_optimizer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from synthetic_search import SuccessRegion, run_search  # noqa: E402

PROBLEMS = {
    "binary-6d": ("binary", dict(d=6, offset=3.0, tight_radius=2.8)),
    "binary-24d": (
        "binary",
        dict(d=24, offset=3.0, n_tight=3, tight_radius=2.5, loose_radius=8.0),
    ),
    "clipped-24d": (
        "clipped",
        dict(d=24, offset=3.0, n_tight=3, tight_radius=2.5, loose_radius=8.0),
    ),
}
N_UPDATES = 20


def problem(d: int, seed: int, **region):
    rng = np.random.default_rng(1000 + seed)
    stds = np.tile([0.01, 0.01, 0.01, 0.05, 0.05, 0.05], d // 6)
    start = 0.1 * rng.normal(size=d)
    return start, np.diag(stds**2), SuccessRegion.around(start, stds, rng, **region)


def one_run(method: str, name: str, seed: int, options: dict):
    kind, spec = PROBLEMS[name]
    spec = dict(spec)
    d = spec.pop("d")
    start, cov, reg = problem(d, seed, **spec)
    opts = dict(options)
    if method == "power" and kind == "clipped":
        opts.setdefault("reward_transform", "exp")
    opt = make_optimizer(method, start, cov, 5, **opts)

    def reward(X):
        return goal_reward(reg.log_likelihood(X), reg.threshold, kind)

    hist = run_search(opt, reward, N_UPDATES, np.random.default_rng(seed))
    mean_ok = reg.success(hist.means)  # (N_UPDATES + 1,), index 0 = start
    rollouts = reg.success(hist.candidates.reshape(-1, d)).reshape(N_UPDATES, -1)
    return mean_ok, rollouts


def p0(name: str) -> float:
    kind, spec = PROBLEMS[name]
    spec = dict(spec)
    d = spec.pop("d")
    start, cov, reg = problem(d, 0, **spec)
    draws = np.random.default_rng(99).multivariate_normal(start, cov, size=100_000)
    return float(reg.success(draws).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--method", action="append", choices=METHODS)
    ap.add_argument(
        "--option",
        action="append",
        default=[],
        help="METHOD:NAME=PYTHON_LITERAL, passed to make_optimizer",
    )
    args = ap.parse_args()
    options: dict[str, dict] = {m: {} for m in METHODS}
    for o in args.option:
        method, rest = o.split(":", 1)
        key, value = rest.split("=", 1)
        options[method][key] = ast.literal_eval(value)
    methods = args.method or list(METHODS)
    print(f"{args.seeds} seeds, 5 rollouts per update; options {options}")
    for name in PROBLEMS:
        print(f"\n{name}  (p0 = {p0(name):.3f})")
        print(
            f"  {'method':7s} {'first mean ok':>14s} {'75% of seeds':>13s} {'mean ok @10':>12s} "
            f"{'@20':>6s} {'rollouts 6-10':>14s} {'16-20':>6s}"
        )
        for method in methods:
            first, ok10, ok20, r10, r20, oks = [], [], [], [], [], []
            for seed in range(args.seeds):
                mean_ok, rollouts = one_run(method, name, seed, options[method])
                oks.append(mean_ok)
                hits = np.flatnonzero(mean_ok[1:])
                first.append(hits[0] + 1 if hits.size else np.inf)
                ok10.append(mean_ok[10])
                ok20.append(mean_ok[20])
                r10.append(rollouts[5:10].mean())
                r20.append(rollouts[15:20].mean())
            med = np.median(first)
            q75 = np.flatnonzero(np.mean(oks, axis=0)[1:] >= 0.75)
            print(
                f"  {method:7s} {('never' if np.isinf(med) else f'{med:g}'):>14s} "
                f"{(str(q75[0] + 1) if q75.size else 'never'):>13s} "
                f"{np.mean(ok10):12.2f} {np.mean(ok20):6.2f} "
                f"{np.median(r10):14.2f} {np.median(r20):6.2f}"
            )


if __name__ == "__main__":
    main()
