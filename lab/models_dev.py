"""Learned models on the new box and arms (issue 24), on development seeds only.

For a skill, a kind of initial demonstrations, an arm and the conditions (``sim``: true object
frame, no self-filter, as fig7; ``robot``: self-filter and perceived frame, as fig8), per seed:

1. 10 demonstrations of the scripted teacher (seeded as the experiments seed it,
   :func:`keyframe_lfd.experiments.prepare_skill`) and the action and goal models from them;
2. ``--n`` samples of the action model at the step sizes ``--lambdas`` in turn (``1``: the
   initial success rate, the paper's *sample*; ``1,1.25,1.5``: the range Algorithm 1 samples
   in), at new object poses;
3. per execution: the oracle, the goal model's verdict, and (close the box) the lid angle at each
   keyframe's snapshot, so that a success can be told an *early* close (the lid shut at the push
   keyframe's snapshot, the third from the end) from a *late* one (shut only afterwards).

``--kind`` takes the skill's kinds and, for close the box, the two readings of the paper's
robot-style modification (Sec. V-B): ``bad-robot:from-robot`` (keyframe 2 3 cm away from the
robot, +x, and up; keyframe 3 up) and ``bad-robot:from-box`` (keyframe 2 3 cm towards the robot,
away from the box as in Sec. V-A, and up; keyframe 3 up).

The seeds must be development seeds (50 and up): 0-4 are every reported experiment's.

Backs docs/decisions/bad-models.md, "`bad`: Sec. V-A's bias, as before" and "`bad-robot`: Sec.
V-B read as "away from the box""; docs/decisions/algorithm1.md, "The goal model and late closes
(issue 24): measured, left as it is"; docs/decisions/box.md, "The hinge's friction: a lid that
does not stand at vertical" and "Self-improvement on the new box: a sanity check, not an
experiment"; docs/decisions/robot-conditions.md, "Which arm fig8 runs: compliant".

    python lab/models_dev.py --skill close-box --kind bad --robot stiff --conditions sim \\
        --seeds 50-53 --n 30 --lambdas 1 --json /tmp/models.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seeds  # noqa: E402

from keyframe_lfd.environment import attempt  # noqa: E402
from keyframe_lfd.run import prepare_skill, seed_streams  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.skills import SKILLS  # noqa: E402
from keyframe_lfd.sim.skills import close_box as cb  # noqa: E402

#: The two readings of Sec. V-B's modification: (keyframe 2, keyframe 3) offsets, box frame (m).
READINGS = {
    "from-robot": ([0.03, 0.0, 0.03], [0.0, 0.0, 0.03]),
    "from-box": ([-0.03, 0.0, 0.03], [0.0, 0.0, 0.03]),
}


def use_reading(name: str) -> str:
    """Register close-box with ``bad-robot`` read as ``name``; returns the kind to ask for."""
    k2, k3 = (np.array(v) for v in READINGS[name])
    original = cb.CLOSE_BOX.script

    def script(kind: str = "good", style: float = 0.0) -> np.ndarray:
        if kind != "bad-robot":
            return original(kind, style)
        X = original("good", style)
        X[1, :3] += k2
        X[2, :3] += k3
        return X

    SKILLS["close-box"] = dataclasses.replace(cb.CLOSE_BOX, script=script)
    return "bad-robot"


def use_teacher(kf2: str | None, push_style: float) -> None:
    """Move the teacher's push keyframe (box frame ``x,z``) and give each demonstration a push
    depth of its own: keyframe 2's x moved by the skill's style, N(0, ``push_style``) m."""
    if kf2:
        x, z = (float(v) for v in kf2.split(","))
        cb.POSITIONS[1, [0, 2]] = [x, z]  # script() reads it at every call
    if push_style > 0:
        spec = SKILLS["close-box"]
        original = spec.script

        def script(kind: str = "good", style: float = 0.0) -> np.ndarray:
            X = original(kind, 0.0)
            X[1, 0] += style
            return X

        SKILLS["close-box"] = dataclasses.replace(spec, script=script, style_noise=push_style)


def use_lid_friction(frictionloss: float | None) -> None:
    """Rebuild close-box with another hinge dry friction (N m)."""
    if frictionloss is None:
        return
    cb.LID_FRICTIONLOSS = frictionloss
    SKILLS["close-box"] = dataclasses.replace(SKILLS["close-box"], objects_xml=cb._box_xml())


def _watch_lid(env) -> tuple[list, list]:
    """Record the lid angle (deg) at each keyframe snapshot (the environment's observe):
    ``(this execution's, [(every execution's, its success), ...])``."""
    angles: list = []
    history: list = []
    if env.skill != "close-box":
        return angles, history
    qadr = env.model.jnt_qposadr[env.model.joint("lid_hinge").id]
    orig_observe, orig_execute = env.observe, env.execute

    def observe(frame):
        angles.append(math.degrees(float(env.data.qpos[qadr])))
        return orig_observe(frame)

    def execute(*a, **kw):
        angles.clear()
        ex = orig_execute(*a, **kw)
        history.append(([round(x, 2) for x in angles], bool(ex.success)))
        return ex

    env.observe, env.execute = observe, execute
    return angles, history


def measure(args: argparse.Namespace, kind: str, seed: int) -> dict:
    cond = {"self_filter": True, "perceived_frame": True} if args.conditions == "robot" else {}
    env = make_env(args.skill, robot=args.robot, **cond)
    lid, history = _watch_lid(env)
    t0 = time.perf_counter()
    setup = prepare_skill(args.skill, kind, 10, seed, env=env)
    # every execution of the teacher (the good script's; failed ones were redone)
    demos = [{"lid_deg": a, "success": ok} for a, ok in history]
    rng = seed_streams(seed + 1000).algorithm
    lams = [float(x) for x in args.lambdas.split(",")]
    rows = []
    for i in range(args.n):
        lam = lams[i % len(lams)]
        a = attempt(setup.action_model, setup.goal_model, env, lam, rng)
        rows.append(
            {
                "lambda": lam,
                "oracle": bool(a.oracle),
                "g": None if a.g is None else bool(a.g),
                "ll": a.log_likelihood,
                "reason": a.reason[:80],
                "lid_deg": [round(x, 2) for x in lid],
                "measured": a.measured,
            }
        )
    env.close()
    return {
        "seed": seed,
        "demos": demos,
        "executions": rows,
        "threshold": setup.goal_model.threshold,
        "seconds": time.perf_counter() - t0,
    }


def summarize(rows: list[dict]) -> dict:
    y = np.array([r["oracle"] for r in rows])
    g = np.array([bool(r["g"]) for r in rows])
    out = {
        "n": len(rows),
        "success": float(y.mean()),
        "accepted": float(g.mean()),
        "precision": float((y & g).sum() / max(g.sum(), 1)),
        "recall": float((y & g).sum() / max(y.sum(), 1)),
        "accuracy": float((y == g).mean()),
        "faults": sum("physics fault" in r["reason"] for r in rows),
    }
    early = [r for r in rows if r["oracle"] and len(r["lid_deg"]) >= 3 and r["lid_deg"][-3] <= 10]
    late = [r for r in rows if r["oracle"] and len(r["lid_deg"]) >= 3 and r["lid_deg"][-3] > 10]
    out["early"] = [sum(bool(r["g"]) for r in early), len(early)]
    out["late"] = [sum(bool(r["g"]) for r in late), len(late)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skill", default="close-box")
    ap.add_argument("--kind", default="good")
    ap.add_argument("--robot", default="stiff", choices=("stiff", "compliant"))
    ap.add_argument("--conditions", default="sim", choices=("sim", "robot"))
    ap.add_argument("--seeds", type=development_seeds, default="50-52", help="50-52 or 50,51")
    ap.add_argument("--n", type=int, default=30, help="executions per seed")
    ap.add_argument("--lambdas", default="1")
    ap.add_argument("--kf2", default=None, help="the teacher's push keyframe, box frame 'x,z'")
    ap.add_argument("--push-style", type=float, default=0.0, help="per-demo push depth std, m")
    ap.add_argument("--lid-friction", type=float, default=None, help="hinge dry friction, N m")
    ap.add_argument("--json", default=None, help="append the result as a JSON line here")
    args = ap.parse_args()
    seeds = args.seeds
    kind = args.kind
    if ":" in kind:
        kind = use_reading(kind.split(":", 1)[1])
    use_teacher(args.kf2, args.push_style)
    use_lid_friction(args.lid_friction)
    per_seed = []
    for s in seeds:
        r = measure(args, kind, s)
        r["summary"] = summarize(r["executions"])
        per_seed.append(r)
        print(f"  seed {s}: {r['summary']}  ({r['seconds']:.0f} s)", flush=True)
    total = summarize([e for r in per_seed for e in r["executions"]])
    print(
        f"{args.skill}/{args.kind} {args.robot} {args.conditions} lambdas {args.lambdas}: "
        f"success {total['success']:.2f} (per seed "
        + ", ".join(f"{r['summary']['success']:.2f}" for r in per_seed)
        + f"), accepted {total['accepted']:.2f}, precision {total['precision']:.2f}, recall "
        f"{total['recall']:.2f}, accuracy {total['accuracy']:.2f}; early closes accepted "
        f"{total['early'][0]}/{total['early'][1]}, late {total['late'][0]}/{total['late'][1]}; "
        f"faults {total['faults']}",
        flush=True,
    )
    if args.json:
        with open(args.json, "a") as f:
            f.write(json.dumps({"config": vars(args), "total": total, "per_seed": per_seed}) + "\n")


if __name__ == "__main__":
    main()
