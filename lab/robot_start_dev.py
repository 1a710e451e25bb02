"""What decides the robot-style close-the-box model's executions (issue 43), development seeds.

Under fig8's conditions (compliant arm, self-filter, perceived frame), per seed: the 10
demonstrations of ``--kind`` and the two models learned from them (seeded as the experiments
seed them), then ``--n`` samples at lambda = 1 at new object poses, the experiment's initial
evaluation. Each execution is watched at every control tick (``batched_ticks`` off: the same
ticks): the lid's angle, the robot geoms touching the lid, and the segment (``k``: on the way to
keyframe ``k``, 1-based; ``k.s``: settling at it) in which the lid first passed vertical, and
who touched it then. Printed per execution with the sampled keyframes' push and press (object
frame), the perceived frame's error and the oracle's verdict, then a summary: which segment and
which body closes the successful executions.

    python lab/robot_start_dev.py --seeds 50-53 --n 10 --json /tmp/robot_start.jsonl
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _seeds import development_seeds  # noqa: E402

from keyframe_lfd.environment import attempt  # noqa: E402
from keyframe_lfd.run import ROBOT, prepare_skill, seed_streams  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.env import robot_geoms  # noqa: E402


def watch(env) -> dict:
    """Wrap the env's control tick: per tick, the lid angle and robot-lid contacts."""
    m = env.model
    qadr = m.jnt_qposadr[m.joint("lid_hinge").id]
    lid_geom = m.geom("lid").id
    robot = set(int(g) for g in robot_geoms(m))
    box_geoms = {m.geom(f"box_{n}").id for n in ("bottom", "front", "back", "left", "right")}
    log: dict = {"ticks": 0, "angle": [], "touch": [], "box_touch": [], "obs_ticks": []}
    env.batched_ticks = False
    orig_tick, orig_obs = env._control_tick, env._observe_keyframe

    def tick(q, qd, timer):
        out = orig_tick(q, qd, timer)
        d = env.data
        log["angle"].append(math.degrees(float(d.qpos[qadr])))
        who, box = set(), set()
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            for a, b in ((g1, g2), (g2, g1)):
                if a == lid_geom and b in robot:
                    who.add(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[b]))
                if a in box_geoms and b in robot:
                    box.add(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[b]))
        log["touch"].append(sorted(who))
        log["box_touch"].append(sorted(box))
        log["ticks"] += 1
        return out

    def observe(rec, timer, record_frames):
        log["obs_ticks"].append(log["ticks"])
        return orig_obs(rec, timer, record_frames)

    env._control_tick, env._observe_keyframe = tick, observe
    return log


def segment(t: int, obs: list[int], settle: int) -> str:
    """The segment of tick ``t``: ``k`` on the way to keyframe k, ``k.s`` settling at it."""
    for k, o in enumerate(obs, start=1):
        if t < o - settle:
            return str(k)
        if t < o:
            return f"{k}.s"
    return "end"


def use_offsets(kf2: str | None, kf3: str | None) -> None:
    """Make ``bad-robot`` the good script with keyframes 2 and 3 moved by ``dx,dz`` (box frame)."""
    if kf2 is None and kf3 is None:
        return
    import dataclasses

    from keyframe_lfd.sim.skills import SKILLS
    from keyframe_lfd.sim.skills import close_box as cb

    d2 = [float(v) for v in (kf2 or "0,0").split(",")]
    d3 = [float(v) for v in (kf3 or "0,0").split(",")]
    original = cb.CLOSE_BOX.script

    def script(kind: str = "good", style: float = 0.0) -> np.ndarray:
        if kind != "bad-robot":
            return original(kind, style)
        X = original("good", style)
        X[1, [0, 2]] += d2
        X[2, [0, 2]] += d3
        return X

    SKILLS["close-box"] = dataclasses.replace(cb.CLOSE_BOX, script=script)


def measure(args, seed: int) -> list[dict]:
    env = make_env("close-box", **ROBOT.env())
    setup = prepare_skill("close-box", args.kind, 10, seed, env=env, conditions=ROBOT)
    log = watch(env)
    settle = round(env.config.settle_time * env.config.control_rate)
    rng = seed_streams(seed).algorithm
    rows = []
    for _ in range(args.n):
        for key in ("angle", "touch", "box_touch", "obs_ticks"):
            log[key].clear()
        log["ticks"] = 0
        a = attempt(setup.action_model, setup.goal_model, env, 1.0, rng)
        ang = np.array(log["angle"])
        crossed = np.nonzero(ang < 90.0)[0]
        t_cross = int(crossed[0]) if len(crossed) else None
        near = (
            []
            if t_cross is None
            else sorted(
                {b for tt in range(max(0, t_cross - 200), t_cross + 1) for b in log["touch"][tt]}
            )
        )
        first_touch = next((i for i, w in enumerate(log["touch"]) if w), None)
        rows.append(
            {
                "seed": seed,
                "oracle": bool(a.oracle),
                "g": a.g,
                "reason": a.reason[:90],
                "push": np.round(a.sample[1, :3], 3).tolist(),
                "press": np.round(a.sample[2, :3], 3).tolist(),
                "approach": np.round(a.sample[0, :3], 3).tolist(),
                "m": int(len(a.sample)),
                "pose_error_mm": a.measured.get("pose_error_mm"),
                "crossed_in": None
                if t_cross is None
                else segment(t_cross, log["obs_ticks"], settle),
                "closers": near,
                "first_touch_in": None
                if first_touch is None
                else segment(first_touch, log["obs_ticks"], settle),
                "first_touch_by": None if first_touch is None else log["touch"][first_touch],
                "min_angle": float(ang.min()) if len(ang) else None,
                "final_angle": float(ang[-1]) if len(ang) else None,
                "box_touched": sorted({b for w in log["box_touch"] for b in w}),
            }
        )
        r = rows[-1]
        print(
            f"seed {seed} ok={r['oracle']:d} g={r['g']} m={r['m']} push={r['push']} "
            f"press={r['press']} err={r['pose_error_mm'] and round(r['pose_error_mm'], 1)}mm "
            f"cross={r['crossed_in']} by={r['closers']} first={r['first_touch_in']}"
            f"{r['first_touch_by']} min={r['min_angle']:.0f} end={r['final_angle']:.0f} "
            f"box={r['box_touched']} | {r['reason'][:50]}",
            flush=True,
        )
    env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", default="bad-robot")
    ap.add_argument("--seeds", type=development_seeds, default="50-53")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument("--kf2", default=None, help="bad-robot's keyframe 2 offset 'dx,dz' (box frame)")
    ap.add_argument("--kf3", default=None, help="bad-robot's keyframe 3 offset 'dx,dz'")
    args = ap.parse_args()
    use_offsets(args.kf2, args.kf3)
    t0 = time.perf_counter()
    rows = [r for s in args.seeds for r in measure(args, s)]
    ok = [r for r in rows if r["oracle"]]
    print(f"success {len(ok)}/{len(rows)} ({time.perf_counter() - t0:.0f} s)")
    print("closing segment (successes):", collections.Counter(r["crossed_in"] for r in ok))
    print("closing bodies (successes):", collections.Counter(tuple(r["closers"]) for r in ok))
    fails = [r for r in rows if not r["oracle"]]
    print("failures crossing vertical:", collections.Counter(r["crossed_in"] for r in fails))
    if args.json:
        with open(args.json, "a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
