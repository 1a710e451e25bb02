"""The box's hinge (issue 24): releases and random pushes, on development seeds.

``release``
    The lid released at rest at each angle of a grid (the arm holding its home posture, out of
    the way): where it is after 1 s and 2 s, and when it first reaches <= 2 deg.
``pushes``
    Random scripted pushes by the stiff (or ``--robot``) arm: approach in front of the lid, a
    push keyframe drawn uniformly around the teacher's (box frame, site x -0.10..0.04, z
    0.12..0.24 m, y +- 3 cm), an optional press keyframe, a retract; then 1 s more with the arm
    still, and the lid's final angle and speed. Physics faults are counted.

``press``
    Good demonstrations of the teacher (teacher seeds ``--seed`` ...), the lid angle at each
    keyframe's snapshot: how far the press keyframe pushes the closed lid into its stop.

The hinge parameters can be overridden (``--frictionloss``, ``--damping``, ``--armature``,
``--mass``, ``--stop-solref``, ``--stop-solimp``) to compare candidates.

Backs docs/decisions/box.md, "The lid: 9 g of cardboard on a nearly frictionless hinge", "The
hinge's friction: a lid that does not stand at vertical" and "The lid's stops: the open stop it
starts on, rigid for a light lid".

    python lab/box_physics_dev.py [--n 200] [--seed 50] [--armature 0]
"""

from __future__ import annotations

import argparse
import json
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _seeds import development_seed  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.perception import N_FEATURES  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.skills.close_box import POSITIONS, QUAT_DOWN  # noqa: E402


def _zeros(*_args) -> np.ndarray:
    return np.zeros(N_FEATURES)


def build(args):
    env = make_env("close-box", robot=args.robot, observe=_zeros)
    m = env.model
    j = m.joint("lid_hinge").id
    dof = m.jnt_dofadr[j]
    if args.frictionloss is not None:
        m.dof_frictionloss[dof] = args.frictionloss
    if args.damping is not None:
        m.dof_damping[dof] = args.damping
    if args.armature is not None:
        m.dof_armature[dof] = args.armature
    if args.mass is not None:
        b = m.body("lid").id
        scale = args.mass / m.body_mass[b]
        m.body_mass[b] *= scale
        m.body_inertia[b] *= scale
    if args.stop_solref is not None:
        m.jnt_solref[j] = args.stop_solref
    if args.stop_solimp is not None:
        m.jnt_solimp[j, :3] = args.stop_solimp
    mujoco.mj_setConst(m, env.data)
    return env, m.jnt_qposadr[j], dof


def release(env, qadr, dof, angles) -> list[dict]:
    m, d = env.model, env.data
    out = []
    for a in angles:
        env.reset(np.random.default_rng(50))
        d.qpos[qadr] = math.radians(a)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        n = round(2.0 / m.opt.timestep)
        trace = np.empty(n)
        for k in range(n):
            env.hold_home(1)
            trace[k] = math.degrees(d.qpos[qadr])
        shut = np.flatnonzero(trace <= 2.0)
        out.append(
            {
                "start_deg": a,
                "at_1s": float(trace[round(1.0 / m.opt.timestep) - 1]),
                "at_2s": float(trace[-1]),
                "shut_s": float((shut[0] + 1) * m.opt.timestep) if len(shut) else None,
                "fault": env._fault(),
            }
        )
    return out


def random_push(rng: np.random.Generator) -> np.ndarray:
    """Keyframes (box frame, (m, 7)): approach, push, optional press, retract."""
    y = rng.uniform(-0.03, 0.03)
    kf = [
        [rng.uniform(-0.19, -0.14), y, rng.uniform(0.14, 0.19)],
        [rng.uniform(-0.10, 0.04), y + rng.uniform(-0.01, 0.01), rng.uniform(0.12, 0.24)],
    ]
    if rng.random() < 0.5:
        kf.append([rng.uniform(-0.04, 0.04), y, rng.uniform(0.10, 0.16)])
    kf.append(list(POSITIONS[3]))
    return np.array([[*p, *QUAT_DOWN] for p in kf])


def pushes(env, qadr, dof, n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kf = random_push(rng)
        obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
        ex = env.execute(to_robot_frame(kf, obj))
        fault = ex.reason if ex.reason.startswith("physics fault") else None
        q_end = env.data.qpos[env._arm_qadr].copy()
        for _ in range(50):  # 1 s more, the arm still
            fault = fault or env._control_tick(q_end, np.zeros(7), env._timer_stub)
        out.append(
            {
                "lid_deg": math.degrees(env.data.qpos[qadr]),
                "lid_speed": float(abs(env.data.qvel[dof])),
                "judged_deg": ex.info.get("oracle", {}).get("lid_angle_deg"),
                "success": ex.success,
                "fault": fault,
            }
        )
    return out


def press(env, qadr, n: int, seed: int) -> list[list[float]]:
    """The lid angle (deg) at each keyframe's snapshot of ``n`` good demonstrations."""
    from keyframe_lfd.sim.teacher import demonstrate

    angles: list = []
    observe = env.observe

    def watch(frame):
        angles.append(math.degrees(env.data.qpos[qadr]))
        return observe(frame)

    env.observe = watch
    out = []
    for s in range(seed, seed + n):
        angles.clear()
        demonstrate(env, "good", np.random.default_rng(s))
        out.append([round(a, 2) for a in angles])
    env.observe = observe
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sections", default="release,pushes,press")
    ap.add_argument("--robot", default="stiff")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=development_seed, default=50)
    ap.add_argument("--frictionloss", type=float, default=None)
    ap.add_argument("--damping", type=float, default=None)
    ap.add_argument("--armature", type=float, default=None)
    ap.add_argument("--mass", type=float, default=None)
    ap.add_argument("--stop-solref", type=float, nargs=2, default=None)
    ap.add_argument("--stop-solimp", type=float, nargs=3, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    env, qadr, dof = build(args)
    from keyframe_lfd.sim.env import _Timer

    env._timer_stub = _Timer()
    m = env.model
    print(
        f"lid mass {m.body_mass[m.body('lid').id] * 1e3:.1f} g, frictionloss "
        f"{m.dof_frictionloss[dof]:.3g} N m, damping {m.dof_damping[dof]:.3g}, armature "
        f"{m.dof_armature[dof]:.3g}, robot {args.robot}"
    )
    result: dict = {"config": vars(args)}
    if "release" in args.sections:
        rel = release(env, qadr, dof, list(range(0, 111, 5)) + [84, 86, 94, 96])
        result["release"] = rel
        for r in rel:
            print(
                f"  released at {r['start_deg']:5.1f} deg: 1 s {r['at_1s']:6.1f}, 2 s "
                f"{r['at_2s']:6.1f}, <= 2 deg after {r['shut_s']} s, fault {r['fault']}"
            )
    if "pushes" in args.sections:
        res = pushes(env, qadr, dof, args.n, args.seed)
        result["pushes"] = res
        ang = np.array([r["lid_deg"] for r in res])
        mid = int(((ang > 10) & (ang < 80)).sum())
        faults = [r["fault"] for r in res if r["fault"]]
        print(
            f"  {len(res)} random pushes: final angle <= 10 deg {int((ang <= 10).sum())}, "
            f"10-80 deg {mid}, >= 80 deg {int((ang >= 80).sum())}; lid speed at the end max "
            f"{max(r['lid_speed'] for r in res):.2g} rad/s; faults {len(faults)} "
            f"{faults[:3]}; histogram (-5, 2, 10, 30, 60, 80, 100, 112 deg) "
            f"{np.histogram(ang, bins=[-5, 2, 10, 30, 60, 80, 100, 112])[0].tolist()}"
        )
    if "press" in args.sections:
        res = press(env, qadr, 10, args.seed)
        result["press"] = res
        lowest = [min(a) for a in res]
        print(
            f"  10 good demonstrations: the lid's lowest angle at a snapshot min "
            f"{min(lowest):.2f} deg, median {np.median(lowest):.2f} deg"
        )
    env.close()
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()
