"""Perception of one frame against PCL doing the same work in C++, side by side in one process.

The frames: the overhead camera's view of each object of ``benchmarks/pcl_vfh/scenes.py`` (the
box and the bowl, three yaws each: the frames the VFH comparison with PCL uses) and the frames at
the keyframes of a good and a bad teacher execution of each skill (teacher seed 52, a development
seed). On each frame, ``--rounds`` times, alternately:

- ours: :func:`keyframe_lfd.perception.perceive`, the whole pipeline (checks, back-projection,
  table plane, colour segmentation, connected components, box fit, 26 generic features, normals,
  VFH), with its stages timed inside (``run_pipeline(..., timings=)``);
- PCL (``benchmarks/pcl_vfh/pcl_perception.cpp``, a shared library called through ctypes): the
  RANSAC table plane on the same points (at most 128 hypotheses, 5 mm, within 30 deg of
  horizontal, stopping as PCL does once 99% sure, then least squares on the inliers),
  integral-image normals of the segment (5x5 window) and VFH of the segment (see the C++ file).
  ``--all-hypotheses`` makes PCL draw all 128 hypotheses, each scored on every point (ours
  scores its 128 on a subset of 1000 points, then refines on all). ``--numpy`` times our numpy
  stages (``PerceptionConfig(compiled=False)``, the reference implementation) instead of the
  compiled kernel's (the same numbers).

Figures: ``perception_vs_pcl`` (the median over frames of the median over rounds of ours / PCL,
target <= 1.5, the goal 1) and ``perception_stages_vs_pcl`` (our table plane + normals + VFH
only, against the same). Printed beside: each stage's ratio, and that both did the same job (the
angle between the two table normals, the offset difference, the median angle between the two
normals of a segment pixel).

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_perception.py [--rounds 20] [--profile 25]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _bench import report  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent / "pcl_vfh"))

import harness  # noqa: E402
import scenes  # noqa: E402

from keyframe_lfd.perception.cloud import back_project_pixels  # noqa: E402
from keyframe_lfd.perception.pipeline import (  # noqa: E402
    PerceptionConfig,
    _grid_pixels,
    run_pipeline,
)

TARGET = 1.5
STAGES = ("table_plane", "normals", "vfh_45")
_D = ctypes.POINTER(ctypes.c_double)


def load_peer():
    lib = ctypes.CDLL(str(harness.build_library()))
    fn = lib.pcl_perception
    fn.restype = ctypes.c_int
    fn.argtypes = [_D, ctypes.c_int64, _D, ctypes.c_int64, ctypes.c_int64, _D]
    fn.argtypes += [ctypes.c_int, ctypes.c_int, ctypes.c_double, _D, _D, _D, _D, _D]
    return fn


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


class Peer:
    """PCL's work on one frame: its inputs are built from ours once, then timed calls."""

    def __init__(self, fn, frame, percept, cfg: PerceptionConfig, probability: float) -> None:
        depth = np.asarray(frame.depth, dtype=np.float64)
        valid = np.isfinite(depth) & (depth > 0.0)
        rows, cols = _grid_pixels(valid)
        K, T = np.asarray(frame.K, float), np.asarray(frame.T_cam, float)
        self.table = np.ascontiguousarray(back_project_pixels(depth, K, T, rows, cols))
        r = cfg.normal_radius
        mr, mc = np.nonzero(percept.mask)
        r0, c0 = max(mr.min() - r, 0), max(mc.min() - r, 0)
        r1 = min(mr.max() + r + 1, depth.shape[0])
        c1 = min(mc.max() + r + 1, depth.shape[1])
        crop = np.full((r1 - r0, c1 - c0, 3), np.nan)
        crop[mr - r0, mc - c0] = percept.points  # row-major pixel order, as the mask's
        self.crop = crop
        self.where = (mr - r0, mc - c0)
        self.viewpoint = np.ascontiguousarray(T[:3, 3])
        self.fn, self.radius, self.iterations = fn, r, cfg.plane_iterations
        self.probability = probability
        self.times = np.zeros(3)
        self.plane = np.zeros(4)
        self.normals = np.zeros(crop.shape)
        self.vfh308 = np.zeros(308)
        self.n_iter = np.zeros(1)

    def __call__(self) -> None:
        h, w = self.crop.shape[:2]
        code = self.fn(
            _ptr(self.table),
            self.table.shape[0],
            _ptr(self.crop),
            h,
            w,
            _ptr(self.viewpoint),
            self.radius,
            self.iterations,
            self.probability,
            _ptr(self.times),
            _ptr(self.plane),
            _ptr(self.normals),
            _ptr(self.vfh308),
            _ptr(self.n_iter),
        )
        if code != 0:
            raise RuntimeError(f"the PCL peer failed (stage {-code})")


def all_frames(seed: int):
    """(label, frame, target_rgb) of the harness's scenes and of teacher executions."""
    for name, yaw, frame, target in scenes.frames():
        yield f"{name} {yaw:+.0f} deg", frame, target
    from keyframe_lfd.geometry import to_robot_frame
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim import teacher as T

    for skill in ("close-box", "pour"):
        env = make_env(skill)
        rng = np.random.default_rng(seed)
        try:
            for kind in ("good", "bad"):
                kf = T.demo_keyframes(skill, kind, rng)[kind == "bad"]
                ex = env.execute(to_robot_frame(kf, env.reset(rng)), record_frames=True)
                for k, frame in enumerate(ex.info["frames"]):
                    yield f"{skill} {kind} keyframe {k}", frame, np.array(env.target_rgb)
        finally:
            env.close()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.abs(np.einsum("...i,...i->...", a, b))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def side_by_side_frame(args_: tuple, peer: Peer, rounds: int, prof=None) -> dict:
    """Our pipeline on one frame (``run_pipeline(*args_)``) and the PCL ``peer``, alternately,
    ``rounds`` times each (``prof``, a ``cProfile.Profile``, profiles ours): the medians of our
    and PCL's seconds (``ours``, ``pcl``), of their ratio (``ratio``), of the ratio of our table
    plane, normals and VFH to PCL's whole (``stages``) and of each stage's ratio (``each``)."""
    ours_t, peer_t, stage_r, whole_r, part_r = [], [], [], [], []
    for i in range(rounds):
        t: dict[str, float] = {}

        def ours(t=t, args_=args_) -> None:
            if prof is not None:
                prof.enable()
            run_pipeline(*args_, timings=t)
            if prof is not None:
                prof.disable()

        calls = (ours, peer) if i % 2 == 0 else (peer, ours)
        spent = {}
        for c in calls:
            t0 = time.perf_counter()
            c()
            spent[c] = time.perf_counter() - t0
        pcl = float(peer.times.sum())
        ours_t.append(spent[ours])
        peer_t.append(pcl)
        whole_r.append(spent[ours] / pcl)
        part_r.append(sum(t[s] for s in STAGES) * 1e-3 / pcl)
        stage_r.append([t[s] * 1e-3 / peer.times[k] for k, s in enumerate(STAGES)])
    return {
        "ratio": statistics.median(whole_r),
        "stages": statistics.median(part_r),
        "each": np.median(np.array(stage_r), axis=0),
        "ours": statistics.median(ours_t),
        "pcl": statistics.median(peer_t),
    }


def agreement(peer: Peer, p) -> tuple[float, float, float]:
    """How PCL's last results agree with our percept ``p``: the table planes' angle (deg) and
    offset (mm), and the median angle between the object's normals (deg)."""
    n = peer.plane[:3] / np.linalg.norm(peer.plane[:3])
    d = peer.plane[3] / np.linalg.norm(peer.plane[:3])
    if n @ peer.viewpoint + d < 0:
        n, d = -n, -d
    plane_deg = float(_angle_deg(n, p.plane_normal))
    plane_mm = 1e3 * abs(d - p.plane_offset)
    theirs = peer.normals[peer.where]
    ok = np.isfinite(theirs).all(axis=1) & np.isfinite(p.normals).all(axis=1)
    normal_deg = float(np.median(_angle_deg(theirs[ok], p.normals[ok])))
    return plane_deg, plane_mm, normal_deg


def report_figures(
    rows: list[dict], rounds: int, all_hypotheses: bool, numpy_stages: bool = False
) -> None:
    """The two figures over the frames' ``rows`` (:func:`side_by_side_frame`'s medians)."""
    med = lambda k: statistics.median(r[k] for r in rows)  # noqa: E731
    against = "PCL's RANSAC plane + integral-image normals + VFH on the same frames"
    if all_hypotheses:
        against += " (all 128 RANSAC hypotheses)"
    tag = ("_all_hypotheses" if all_hypotheses else "") + ("_numpy" if numpy_stages else "")
    report(
        f"perception_vs_pcl{tag}",
        med("ratio"),
        TARGET,
        against,
        f"our whole perceive{' (numpy stages)' if numpy_stages else ''}; median of "
        f"{len(rows)} frames x {rounds} rounds",
        ours_s=med("ours"),
        pcl_s=med("pcl"),
    )
    report(
        f"perception_stages_vs_pcl{tag}",
        med("stages"),
        TARGET,
        against,
        "our table plane + normals + VFH only",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=20, help="side-by-side rounds per frame")
    ap.add_argument("--seed", type=int, default=52)
    ap.add_argument("--profile", type=int, default=0, help="cProfile ours: the N costliest")
    ap.add_argument(
        "--all-hypotheses",
        action="store_true",
        help="PCL's RANSAC draws all 128 hypotheses (as ours) instead of stopping early",
    )
    ap.add_argument(
        "--numpy",
        action="store_true",
        help="time our numpy stages (the reference implementation) instead of the compiled ones",
    )
    args = ap.parse_args()
    reason = harness.missing_toolchain()
    if reason is not None:
        sys.exit(f"bench_perception: cannot build the PCL peer: {reason}")
    fn = load_peer()
    cfg = PerceptionConfig(compiled=not args.numpy)
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
    rows = []
    print(
        f"{'frame':28s} {'N':>5s} {'ours ms':>8s} {'PCL ms':>7s} {'ratio':>6s}  "
        + "  ".join(f"{s:>11s}" for s in STAGES)
        + "   plane deg/mm  normals deg"
    )
    for label, frame, target in all_frames(args.seed):
        args_ = (frame.rgb, frame.depth, frame.K, frame.T_cam, target, cfg)
        try:
            p = run_pipeline(*args_)
        except ValueError:
            print(f"{label:28s} (no object seen: skipped)")
            continue
        peer = Peer(fn, frame, p, cfg, 1.0 if args.all_hypotheses else 0.99)
        peer()  # warm-up
        row = {"label": label, **side_by_side_frame(args_, peer, args.rounds, prof)}
        plane_deg, plane_mm, normal_deg = agreement(peer, p)
        rows.append(row)
        print(
            f"{label:28s} {p.n_points:5d} {1e3 * row['ours']:8.2f} {1e3 * row['pcl']:7.2f} "
            f"{row['ratio']:6.2f}  "
            + "  ".join(f"{x:10.2f}x" for x in row["each"])
            + f"   {plane_deg:5.2f}/{plane_mm:4.1f}   {normal_deg:5.1f}  "
            f"(RANSAC {peer.n_iter[0]:.0f} it.)"
        )
    each = np.median(np.array([r["each"] for r in rows]), axis=0)
    print(
        "median over frames, ours / PCL per stage: "
        + ", ".join(f"{s} {x:.2f}x" for s, x in zip(STAGES, each, strict=True))
    )
    if prof is not None:
        import pstats

        print("cProfile of our pipeline over every round of every frame")
        pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile)
    report_figures(rows, args.rounds, args.all_hypotheses, args.numpy)


if __name__ == "__main__":
    main()
