"""``demo``, ``evaluate`` and ``render``: the teacher's demonstrations, the models learned from
them measured, and one execution filmed."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from keyframe_lfd.cli.options import (
    _RERUN_HELP,
    _add_conditions,
    _add_skill,
    _add_source,
    _check_kind,
    _conditions,
    _models,
    _non_negative_int,
    _open_recorder,
    _positive_float,
    _positive_int,
    _recording_env,
    _skills,
)


# ------------------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from keyframe_lfd.dataset import save_demos
    from keyframe_lfd.run import make_skill_env, skill_layout, teacher_demos

    _check_kind(args.skill, args.kind)
    t0 = time.perf_counter()
    cond = _conditions(args)
    env = make_skill_env(args.skill, cond)  # a Meta-World task's (its expert), or ours
    try:
        demos = teacher_demos(args.skill, args.kind, args.n, args.seed, env, cond)
    finally:
        env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_demos(args.out, demos, layout=skill_layout(args.skill))
    lengths = [len(d.action_keyframes) for d in demos]
    print(
        f"wrote {len(demos)} {args.kind} demonstrations of {args.skill} to {args.out} "
        f"({min(lengths)}-{max(lengths)} keyframes each, {time.perf_counter() - t0:.1f} s)"
    )
    return 0


# ----------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args: argparse.Namespace) -> int:
    from keyframe_lfd.run import make_skill_env, seed_streams
    from keyframe_lfd.sim.evaluate import evaluate

    # a demonstration file is read (and checked) before the simulation starts
    setup = _models(args) if args.demos else None
    env = make_skill_env(args.skill, _conditions(args))  # a Meta-World task's, or ours
    setup = setup or _models(args, env)
    rng = seed_streams(args.seed).view
    ev = evaluate(env, setup.action_model, setup.goal_model, n=args.n, rng=rng)
    result = {
        "oracle_success_rate": ev.oracle_success_rate,
        "goal_acceptance_rate": ev.goal_acceptance_rate,
        "agreement": ev.agreement,
        "n": ev.n,
    }
    if args.json:
        print(json.dumps(result))
    else:
        src = args.demos or f"the teacher's {args.kind} demonstrations of seed {args.seed}"
        print(f"{args.skill}: {ev.n} executions of the action model learned from {src}")
        print(f"  oracle success rate      {100 * ev.oracle_success_rate:5.1f}%")
        print(f"  goal-model acceptance     {100 * ev.goal_acceptance_rate:5.1f}%")
        print(f"  agreement                {100 * ev.agreement:5.1f}%")
    return 0


# ------------------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    from keyframe_lfd.backends import backend_of
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.run import make_skill_env, seed_streams

    backend = backend_of(args.skill)
    if args.rerun is not None and not backend.rerun:
        print(
            f"error: --rerun: recordings of our own skills' RGB-D camera; {args.skill} has "
            "--camera",
            file=sys.stderr,
        )
        return 2
    goal = None
    camera = args.camera or backend.camera  # our skills film their side and overhead views
    setup = _models(args) if args.demos else None  # the file is read before the simulation
    env = make_skill_env(args.skill, _conditions(args), camera=camera)
    recorder = None
    try:
        if args.model is not None:
            action = _load_model(ActionModel, args.model)
            layout = backend.layout(args.skill)
            if action.layout != layout:
                raise ValueError(
                    f"--model: keyframes of {action.layout.dim} dimensions, expected a "
                    f"{args.skill} model's {layout.dim} ({', '.join(layout.names)})"
                )
        else:
            setup = setup or _models(args, env)
            action, goal = setup.action_model, setup.goal_model
        recorder = _open_recorder(args.rerun, f"render {args.skill} seed {args.seed}")
        if recorder is False:
            return 2
        rng = seed_streams(args.seed).view
        keyframes = action.mean_keyframes() if args.mean else action.sample(1.0, rng)
        run_env = env if recorder is None else _recording_env(env, recorder)
        robot = action.to_robot_frame(keyframes, run_env.reset(rng), action.layout)
        ex = backend.film(run_env, robot, args.out, args.fps)
        if recorder is not None and goal is not None:
            g, ll = goal.monitor(ex.observations, ex.hidden, return_log_likelihood=True)
            recorder.log_verdict(g, ll, None if args.mean else 1.0)
    finally:
        if recorder:
            recorder.close()
        env.close()
    print(f"wrote {args.out}: {'success' if ex.success else 'failure'} ({ex.reason})")
    if recorder is not None:
        print(f"wrote {recorder.path}")
    return 0


def _load_model(cls: Any, path: Path) -> Any:
    """``cls.load(path)`` with a file that is not such a model reported as bad input."""
    from keyframe_lfd.runfolder import load_model

    return load_model(cls, path)


# ------------------------------------------------------------------------------------- parser
def _demo_parser(sub: Any) -> None:
    _, kinds = _skills()
    d = sub.add_parser(
        "demo",
        help="record scripted keyframe demonstrations to an HDF5 file",
        description="Record the scripted teacher's demonstrations of a seed: exactly those "
        "that `improve --seed N` (same skill, kind, count and conditions) learns from (a "
        "Meta-World task's: its expert's, without camera frames).",
    )
    _add_skill(d)
    d.add_argument(
        "--kind", default="bad", help=f"kind of demonstrations, per skill: {kinds} (default: bad)"
    )
    d.add_argument("-n", type=_positive_int, default=10, help="demonstrations (default: 10)")
    d.add_argument("--seed", type=_non_negative_int, default=0, help="the seed (default: 0)")
    d.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    _add_conditions(d)
    d.set_defaults(func=cmd_demo)


def _evaluate_parser(sub: Any) -> None:
    e = sub.add_parser(
        "evaluate",
        help="learn models from demonstrations and measure their success",
        description="Learn the action and goal models (from --demos, or the teacher's "
        "--kind demonstrations of --seed) and execute -n samples at new object poses (the "
        "seed's view stream): the oracle's success, the goal model's acceptance, agreement.",
    )
    _add_source(e)
    e.add_argument("-n", type=_positive_int, default=20, help="executions (default: 20)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=cmd_evaluate)


def _render_parser(sub: Any) -> None:
    r = sub.add_parser(
        "render",
        help="write a GIF/MP4 of one execution (side + overhead view)",
        description="Execute one sample (or, --mean, the mean keyframes) of an action model "
        "and write the side view beside the overhead view (a Meta-World task: its --camera's "
        "view, at half resolution). Without --model, the model is the initial model of "
        "`improve --seed` (from --demos or the teacher's --kind).",
    )
    _add_source(r, model=True)
    r.add_argument(
        "--camera",
        default=None,
        help="a camera of the skill's backend (a Meta-World task: one of Meta-World's, default "
        "corner); our own skills film their side and overhead views",
    )
    r.add_argument(
        "--mean",
        action="store_true",
        help="execute the mean keyframes (optimalPath) instead of a sample",
    )
    r.add_argument("--fps", type=_positive_float, default=15.0)
    r.add_argument("--out", type=Path, required=True, help=".gif or .mp4")
    r.add_argument("--rerun", type=Path, metavar="FILE.rrd", help=_RERUN_HELP)
    r.set_defaults(func=cmd_render)
