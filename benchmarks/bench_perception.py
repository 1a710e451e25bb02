"""Time keyframe_lfd.perception per frame and per stage at 320x240 and 640x480.

Frames are ray-cast in numpy by the renderer of ``tests/test_perception.py`` (a red box, a green
distractor, a grey table; 1 mm depth noise; camera 1 m above the table). Prints, for each size,
the median over ``--repeats`` runs of each stage of ``perceive`` (timed inside the pipeline by
``run_pipeline(..., timings=...)``), of the whole ``perceive`` call, and its ratio to the 30 ms
budget per 320x240 frame.

Usage::

    .venv/bin/python benchmarks/bench_perception.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from keyframe_lfd.perception import perceive  # noqa: E402
from keyframe_lfd.perception.pipeline import PerceptionConfig, run_pipeline  # noqa: E402
from test_perception import BOX, DISTRACTOR, RED, render  # noqa: E402

BUDGET_MS = 30.0


def main() -> None:
    ap = argparse.ArgumentParser(description="time keyframe_lfd.perception per stage")
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    print(
        f"perception benchmark: median of {args.repeats} runs; budget {BUDGET_MS:.0f} ms "
        "per 320x240 frame"
    )
    cfg = PerceptionConfig()
    for W, H in ((320, 240), (640, 480)):
        f = render([BOX, DISTRACTOR], W=W, H=H)
        for _ in range(3):  # warm-up
            perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
        runs: list[dict[str, float]] = []
        for _ in range(args.repeats):
            t: dict[str, float] = {}
            p = run_pipeline(f.rgb, f.depth, f.K, f.T_cam, RED, cfg, timings=t)
            runs.append(t)
        totals = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            perceive(f.rgb, f.depth, f.K, f.T_cam, RED)
            totals.append((time.perf_counter() - t0) * 1e3)
        print(f"\n{W}x{H}  (segment: {p.n_points} points)")
        for name in runs[0]:
            print(f"  {name:<14s} {float(np.median([r[name] for r in runs])):7.2f} ms")
        total = float(np.median(totals))
        note = "" if (W, H) == (320, 240) else "  (the budget is for 320x240)"
        print(
            f"  {'perceive':<14s} {total:7.2f} ms   (min {min(totals):.2f})   "
            f"ratio to {BUDGET_MS:.0f} ms: {total / BUDGET_MS:.2f}{note}"
        )


if __name__ == "__main__":
    main()
