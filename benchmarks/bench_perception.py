"""Time keyframe_lfd.perception per frame and per stage at 320x240 and 640x480.

Frames are ray-cast in numpy by the renderer of ``tests/test_perception.py`` (a red box, a green
distractor, a grey table; 1 mm depth noise; camera 1 m above the table). Prints, for each size,
the median over ``--repeats`` runs of each stage of ``perceive`` (timed inside the pipeline by
``run_pipeline(..., timings=...)``) and of the whole ``perceive`` call. Then the same on frames
the simulation renders (the overhead camera at each keyframe of a good and a bad teacher
execution of each skill, teacher seed 52). Figures (``_bench.report``, target 10 ms per 320x240
frame): ``perception_320x240_ms`` (the ray-cast frame) and ``perception_sim_frames_ms`` (the
median over the simulation's frames).

Usage::

    .venv/bin/python benchmarks/bench_perception.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from _bench import report

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from keyframe_lfd.perception import perceive  # noqa: E402
from keyframe_lfd.perception.pipeline import PerceptionConfig, run_pipeline  # noqa: E402
from test_perception import BOX, DISTRACTOR, RED, render  # noqa: E402

BUDGET_MS = 10.0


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
        print(f"  {'perceive':<14s} {total:7.2f} ms   (min {min(totals):.2f})")
        if (W, H) == (320, 240):
            report("perception_320x240_ms", total, BUDGET_MS, "ms", "ray-cast frame, median")
    sim_frames(args.repeats)


def sim_frames(repeats: int) -> None:
    """The pipeline on frames the simulation renders at the keyframes of teacher executions."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from keyframe_lfd.geometry import to_robot_frame
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim import teacher as T

    per_frame = []
    for skill in ("close-box", "pour"):
        env = make_env(skill)
        rng = np.random.default_rng(52)
        frames = []
        for kind in ("good", "bad"):
            kf, _ = T.demo_keyframes(skill, kind, rng)
            ex = env.execute(to_robot_frame(kf, env.reset(rng)), record_frames=True)
            frames += ex.info["frames"]
        env.close()
        times = []
        for f in frames:
            t = []
            for _ in range(max(3, repeats // 10)):
                t0 = time.perf_counter()
                try:
                    perceive(f.rgb, f.depth, f.K, f.T_cam, env.target_rgb)
                except ValueError:
                    break
                t.append((time.perf_counter() - t0) * 1e3)
            if t:
                times.append(float(np.median(t)))
        print(f"\n{skill}: {len(times)} rendered frames, median {np.median(times):.2f} ms")
        per_frame += times
    report(
        "perception_sim_frames_ms",
        float(np.median(per_frame)),
        BUDGET_MS,
        "ms",
        "frames the simulation renders, median",
    )


if __name__ == "__main__":
    main()
