"""Where pour's samples go, read from published runs' logs (issue 43: "Pour, understood").

For each variant's runs (``<results>/runs/<variant>/seed_*``), every sampled execution's pour
keyframe (the one that tips the cup furthest) as the cup's tilt from upright (deg, whichever
way it tips: yaw-free), the direction it tips (deg about z) and the cup's distance from the
bowl (its x in the object frame), beside the oracle's verdict; then the success by tilt and by
distance, the samples' spread, and the mean tilt per episode. Nothing is simulated.

    python lab/pour_samples_dev.py docs/results/fig8 pour-adaptive pour-adaptive-true-object-frame
"""

from __future__ import annotations

import argparse
import collections
import math
from pathlib import Path

import numpy as np

from keyframe_lfd.geometry import compose_poses, quat_multiply, rotation
from keyframe_lfd.runfolder import RunFolder
from keyframe_lfd.sim.skills import pour as P

_UP = rotation(quat_multiply(P.QUAT_POUR, P.CUP_IN_EE[3:])).as_matrix() @ [0.0, 0.0, 1.0]


def cup(keyframe: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The held cup of an end-effector keyframe: (centre (3,), tilt from upright, direction)."""
    c = compose_poses(np.asarray(keyframe, dtype=float), P.CUP_IN_EE)
    axis = rotation(c[3:] / np.linalg.norm(c[3:])).as_matrix() @ [0.0, 0.0, 1.0]
    tilt = math.degrees(math.acos(float(np.clip(axis @ _UP, -1.0, 1.0))))
    return c[:3], tilt, math.degrees(math.atan2(axis[1], axis[0]))


def samples(results: Path, variant: str) -> list[dict]:
    out = []
    for run in sorted((results / "runs" / variant).glob("seed_*")):
        for r in RunFolder(run).log():
            if r["type"] != "iteration":
                continue
            cups = [cup(k) for k in r["sample"]]
            k = int(np.argmax([t for _, t, _ in cups]))
            (x, _, _), tilt, direction = cups[k]
            out.append(
                {"episode": r["episode"], "tilt": tilt, "direction": direction, "x": x,
                 "ok": bool(r["oracle"]), "g": bool(r["g"])}
            )  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", type=Path, help="an experiment's folder (docs/results/fig8)")
    ap.add_argument("variants", nargs="+", help="run folder names (pour-adaptive ...)")
    args = ap.parse_args()
    for variant in args.variants:
        R = samples(args.results, variant)
        t = np.array([r["tilt"] for r in R])
        ok = np.array([r["ok"] for r in R])
        x = np.array([r["x"] for r in R])
        print(f"== {variant}: {len(R)} samples, oracle {ok.sum()}, goal {sum(r['g'] for r in R)}")
        for lo, hi in [(0, 80), (80, 85), (85, 90), (90, 95), (95, 100), (100, 180)]:
            m = (t >= lo) & (t < hi)
            print(f"  tilt {lo}-{hi} deg: {m.sum()} samples, {ok[m].sum()} succeeded")
        for lo, hi in [(-1, -0.095), (-0.095, -0.085), (-0.085, -0.075), (-0.075, 1)]:
            m = (x >= lo) & (x < hi)
            print(f"  x {lo}..{hi} m: {m.sum()} samples, {ok[m].sum()} succeeded")
        d = np.array([r["direction"] for r in R])
        print(
            f"  spread (std): tilt {t.std():.1f} deg, direction {d.std():.1f} deg, "
            f"distance {1000 * x.std():.1f} mm"
        )
        by = collections.defaultdict(list)
        for r in R:
            by[r["episode"]].append(r["tilt"])
        print(
            "  mean tilt by episode:",
            {e: round(float(np.mean(v)), 1) for e, v in sorted(by.items())},
        )


if __name__ == "__main__":
    main()
