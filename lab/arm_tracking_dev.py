"""How closely each arm follows the commanded path in free space (issue 24), development seeds.

The box is moved out of reach; the teacher's good keyframes of a skill (teacher seeds
``--seeds``, each at the object pose its reset draws) are executed, and at the end of every
control period *during motion* the end-effector site is compared with the spline: with the
sample the controller was given for that period (``now``) and with the next one (``next``: where
the spline is at the end of the period). Printed per arm: RMS and largest position error (mm),
along x and z (mm, RMS), and the largest rotation error (deg).

Backs docs/decisions/arms.md, "The stiff arm: servo damping on the velocity error, an
interpolated reference, an inverse-dynamics feed-forward" (the tracking table) and "The
compliant arm: libfranka's Cartesian impedance controller, with a feed-forward".

    python lab/arm_tracking_dev.py [--robots stiff,compliant] [--seeds 50-54]
"""

from __future__ import annotations

import argparse
import json
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _seeds import development_seeds  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.perception import N_FEATURES  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim import teacher as T  # noqa: E402
from keyframe_lfd.sim.ik import pose_error  # noqa: E402


def _zeros(*_args) -> np.ndarray:
    return np.zeros(N_FEATURES)


def instrument(env) -> list:
    """Log at the end of each control period: (error vs this sample (3,), vs the next (3,),
    rotation error vs the next (rad), moving)."""
    log: list = []
    rate = env.config.control_rate
    scratch = mujoco.MjData(env.model)
    env.batched_ticks = False  # one _control_tick per tick, watched below
    orig = env._control_tick

    def fk(q):
        scratch.qpos[env._arm_qadr] = q
        mujoco.mj_kinematics(env.model, scratch)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, scratch.site_xmat[env._site])
        return scratch.site_xpos[env._site].copy(), quat

    def tick(q_target, qdot, timer):
        fault = orig(q_target, qdot, timer)
        p_now, _ = fk(q_target)
        p_next, quat_next = fk(q_target + qdot / rate)
        site = env.data.site_xpos[env._site]
        e = pose_error(site, env.data.site_xmat[env._site], p_next, quat_next)
        log.append((p_now - site, p_next - site, np.linalg.norm(e[3:]), bool(np.any(qdot != 0))))
        return fault

    env._control_tick = tick
    return log


def measure(skill: str, robot: str, seeds: list[int], far: tuple) -> dict:
    env = make_env(skill, robot=robot, observe=_zeros)
    log = instrument(env)
    now, nxt, rot = [], [], []
    free = env.model.joint("box_free").id if skill == "close-box" else None
    for seed in seeds:
        rng = np.random.default_rng(seed)
        good, _ = T.demo_keyframes(skill, "good", rng)
        obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
        if free is not None:
            env.data.qpos[env.model.jnt_qposadr[free] : env.model.jnt_qposadr[free] + 3] = far
            mujoco.mj_forward(env.model, env.data)
        log.clear()
        ex = env.execute(to_robot_frame(good, obj))
        if "unreachable" in ex.reason or "fault" in ex.reason:
            print(f"  {robot} seed {seed}: {ex.reason}")
        for a, b, r, moving in log:
            if moving:
                now.append(a)
                nxt.append(b)
                rot.append(r)
    env.close()
    now, nxt = np.array(now) * 1e3, np.array(nxt) * 1e3
    rms = lambda e: float(math.sqrt((np.linalg.norm(e, axis=1) ** 2).mean()))  # noqa: E731
    return {
        "skill": skill,
        "robot": robot,
        "seeds": seeds,
        "now_rms_mm": rms(now),
        "now_max_mm": float(np.linalg.norm(now, axis=1).max()),
        "next_rms_mm": rms(nxt),
        "next_max_mm": float(np.linalg.norm(nxt, axis=1).max()),
        "next_rms_xyz_mm": np.sqrt((nxt**2).mean(axis=0)).tolist(),
        "next_max_deg": math.degrees(max(rot)),
        "n_ticks": len(nxt),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="stiff,compliant")
    ap.add_argument("--skills", default="close-box,pour")
    ap.add_argument("--seeds", type=development_seeds, default="50-54", help="50-54 or 50,51")
    ap.add_argument("--json", default=None, help="append each result as a JSON line here")
    args = ap.parse_args()
    seeds = args.seeds
    for skill in args.skills.split(","):
        for robot in args.robots.split(","):
            r = measure(skill, robot, seeds, (1.2, 0.8, 0.0515))
            xyz = ", ".join(f"{v:.1f}" for v in r["next_rms_xyz_mm"])
            print(
                f"{skill:9s} {robot:9s} vs this sample: rms {r['now_rms_mm']:.1f} mm, max "
                f"{r['now_max_mm']:.1f}; vs the spline at the period's end: rms "
                f"{r['next_rms_mm']:.1f} mm (x/y/z {xyz}), max {r['next_max_mm']:.1f} mm, "
                f"{r['next_max_deg']:.2f} deg"
            )
            if args.json:
                with open(args.json, "a") as f:
                    f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
