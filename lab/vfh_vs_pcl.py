"""L1 distances between our VFH and PCL's on rendered segments (box and cylinder, three yaws).

Builds the PCL harness (``benchmarks/pcl_vfh/vfh_reference.cpp``, cached) and, for each segment
of :mod:`scenes` (``benchmarks/pcl_vfh/scenes.py``), gives PCL the pipeline's points and normals
and prints the L1 distance (of 2) of each 15-bin histogram f1, f2, f3 between
``Percept.vfh`` and

- ``pairs[-1,1]``: ``pcl::computePairFeatures(centroid, mean normal, p_i, n_i)`` binned with
  f1 over [-pi, pi] and f2, f3 over [-1, 1], the paper's definition (and the binning of PCL's
  ``VFHEstimation`` up to 1.10.0): the reference our VFH must match (< 0.1);
- ``VFHEstimation``: PCL 1.13's ``VFHEstimation`` signature read as 15-bin histograms (f1's 45
  bins merged three at a time; f2's and f3's bins 15-29, the only ones they reach, because
  PCL 1.10.1 to 1.15 bin f2 and f3 like f1, over [-pi, pi]). This is not the paper's feature: its
  f2, f3 bins are 2 pi / 45 wide over [-1.047, 1.047] instead of 2 / 15 over [-1, 1]; it shows
  the f2/f3-only discrepancy (f1 exact) of the issue;
- with ``--variants``, also the other suspects: the pair reversed, a re-normalised mean normal,
  normals negated, and PCL's own normals (``NormalEstimation``, radius 1 and 2 cm).

Usage::

    MUJOCO_GL=egl .venv/bin/python lab/vfh_vs_pcl.py [--variants]

Backs docs/decisions/perception.md, "VFH: the paper's binning, not PCL 1.10.1's" (the L1 table).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "pcl_vfh"))

import harness  # noqa: E402
import scenes  # noqa: E402


def _fmt(d: np.ndarray) -> str:
    return " ".join(f"{x:5.3f}" for x in d)


def main() -> None:
    ap = argparse.ArgumentParser(description="L1 of our VFH against PCL's")
    ap.add_argument("--variants", action="store_true", help="also the other suspected causes")
    args = ap.parse_args()
    reason = harness.missing_toolchain()
    if reason is not None:
        sys.exit(f"vfh_vs_pcl: cannot build the PCL harness: {reason}")
    t0 = time.perf_counter()
    exe = harness.build()
    print(f"harness: {exe} ({time.perf_counter() - t0:.1f} s to build or find)")
    cols = ["pairs[-1,1]", "VFHEstimation"]
    if args.variants:
        cols += ["reversed", "unit n_mean", "-normals", "PCL n r=1cm", "PCL n r=2cm"]
    print("L1 per 15-bin histogram (of 2), f1 f2 f3, ours vs PCL")
    print(f"{'object':9s} {'yaw':>5s} {'N':>5s}  " + "  ".join(f"{c:^17s}" for c in cols))
    worst = np.zeros(3)
    version = ""
    for seg in scenes.segments():
        p = seg.percept
        ok = np.all(np.isfinite(p.normals), axis=1)
        ours = p.vfh
        ref = harness.run(exe, p.points[ok], p.normals[ok], seg.viewpoint)
        version = ref.pcl_version
        row = [
            harness.l1_per_histogram(ours, ref.hist15["c_first"]),
            harness.l1_per_histogram(ours, harness.vfh_signature_as_15(ref.vfh308)),
        ]
        worst = np.maximum(worst, row[0])
        if args.variants:
            neg = harness.run(exe, p.points[ok], -p.normals[ok], seg.viewpoint)
            row += [
                harness.l1_per_histogram(ours, ref.hist15["p_first"]),
                harness.l1_per_histogram(ours, ref.hist15["unit_mean"]),
                harness.l1_per_histogram(ours, neg.hist15["c_first"]),
            ]
            for r in (0.01, 0.02):
                own = harness.run(exe, p.points, p.normals, seg.viewpoint, pcl_normal_radius=r)
                row.append(harness.l1_per_histogram(ours, own.hist15["c_first"]))
        print(
            f"{seg.name:9s} {seg.yaw_deg:5.0f} {p.n_points:5d}  " + "  ".join(_fmt(d) for d in row)
        )
    print(f"PCL {version}; worst L1 against pairs[-1,1]: f1 f2 f3 = {_fmt(worst)} (limit 0.1)")


if __name__ == "__main__":
    main()
