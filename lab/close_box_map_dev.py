"""Where the push keyframe closes the box (issue 24): a map over keyframe 2, development poses.

The teacher's nominal keyframes with keyframe 2 moved over a grid (box frame x, z of the site),
executed at ``--poses`` object poses (development seeds 60, 61, ...); each cell prints one
letter per pose: ``E`` the lid shut at keyframe 2's snapshot (an early close), ``L`` shut at the
press keyframe's snapshot but not before (a late close), ``R`` shut only after the press
keyframe's snapshot (during the retract), ``.`` not shut (a failure), ``!`` a failure other than
the lid (box pushed or tipped, a fault). ``--kf3-up`` raises keyframe 3 (the robot-style bad
model's second change).

Backs docs/decisions/bad-models.md, "`bad-robot`: Sec. V-B read as "away from the box"" (the
third keyframe's change) and docs/decisions/robot-conditions.md, "Which arm fig8 runs:
compliant" (the two arms' maps).

    python lab/close_box_map_dev.py --robot stiff [--poses 2] [--kf3-up 0.03]
"""

from __future__ import annotations

import argparse
import json
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import check_development  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.perception import N_FEATURES  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.skills import close_box as cb  # noqa: E402

#: The object poses' seeds: pose ``s`` of ``--poses`` is drawn from seed ``POSE_SEED0 + s``.
POSE_SEED0 = 60


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="stiff")
    ap.add_argument("--poses", type=int, default=2)
    ap.add_argument("--kf3-up", type=float, default=0.0)
    ap.add_argument("--x", default="-0.10,0.03,0.01", help="start, stop, step (m)")
    ap.add_argument("--z", default="0.164,0.254,0.01", help="start, stop, step (m)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    check_development(range(POSE_SEED0, POSE_SEED0 + args.poses), ap)
    env = make_env("close-box", robot=args.robot, observe=lambda *a: np.zeros(N_FEATURES))
    qadr = env.model.jnt_qposadr[env.model.joint("lid_hinge").id]
    lid: list = []
    observe = env.observe

    def watch(frame):
        lid.append(math.degrees(env.data.qpos[qadr]))
        return observe(frame)

    env.observe = watch
    xs = np.arange(*[float(v) for v in args.x.split(",")])
    zs = np.arange(*[float(v) for v in args.z.split(",")])
    rows = {}
    print(f"robot {args.robot}, keyframe 3 raised {args.kf3_up} m; rows z, columns x")
    print("z \\ x  " + " ".join(f"{x:+.2f}".rjust(args.poses) for x in xs))
    for z in zs[::-1]:
        line = []
        for x in xs:
            cell = ""
            for s in range(args.poses):
                P = cb.POSITIONS.copy()
                P[1] = [x, 0.0, z]
                P[2, 2] += args.kf3_up
                kf = np.array([cb._pose(p) for p in P])
                obj = env.reset(np.random.default_rng(POSE_SEED0 + s))
                lid.clear()
                ex = env.execute(to_robot_frame(kf, obj))
                tol = math.degrees(cb.LID_TOLERANCE)
                if ex.success:
                    cell += "E" if lid[1] <= tol else ("L" if lid[2] <= tol else "R")
                else:
                    cell += "." if "lid open" in ex.reason else "!"
            line.append(cell)
            rows[f"{x:.3f},{z:.3f}"] = cell
        print(f"{z:.3f}  " + " ".join(c.rjust(args.poses) for c in line), flush=True)
    env.close()
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps({"config": vars(args), "cells": rows}) + "\n")


if __name__ == "__main__":
    main()
