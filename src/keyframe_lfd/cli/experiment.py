"""``experiment``: one of the paper's experiments over seeds."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from keyframe_lfd.cli.options import _SETTINGS, _add_settings, _non_negative_int, _positive_int


# --------------------------------------------------------------------------------- experiment
def cmd_experiment(args: argparse.Namespace) -> int:
    from keyframe_lfd.experiments import run_experiment
    from keyframe_lfd.run import Conditions

    names = [name for _, name, _, _, shared in _SETTINGS if shared]
    overrides = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    out = args.out or Path("runs") / "experiments" / args.name
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    extra: dict[str, Any] = {}
    if args.clipped is not None:
        if args.name != "baselines":
            raise ValueError("--clipped is an option of the baselines experiment")
        extra["clipped"] = [] if args.clipped == "none" else args.clipped.split(",")
    if args.tasks is not None:
        if args.name != "metaworld":
            raise ValueError("--tasks is an option of the metaworld experiment")
        extra["tasks"] = [t.strip() for t in args.tasks.split(",") if t.strip()]
    if args.metaworld is not None:
        if args.name != "metaworld":
            raise ValueError("--metaworld is an option of the metaworld experiment")
        from keyframe_lfd.backends.metaworld import MetaWorldConfig

        extra["metaworld"] = MetaWorldConfig.parse(args.metaworld)
    summary = run_experiment(
        args.name,
        out,
        seeds=seeds,
        workers=args.workers,
        ray_address=args.ray,
        only=args.only,
        conditions=None if not args.conditions else Conditions.parse(args.conditions),
        **extra,
        **overrides,
    )
    print((out / "report.md").read_text())
    n_err = len(summary.get("errors", []))
    if n_err:
        print(f"{n_err} run(s) failed; see {out}/summary.json", file=sys.stderr)
    return 1 if n_err else 0


# ------------------------------------------------------------------------------------- parser
def _experiment_parser(sub: Any) -> None:
    from keyframe_lfd.experiments import EXPERIMENTS

    x = sub.add_parser("experiment", help="reproduce one of the paper's experiments over seeds")
    x.add_argument("name", choices=tuple(EXPERIMENTS))
    x.add_argument("--seeds", type=_positive_int, default=5, help="number of seeds (default 5)")
    x.add_argument("--seed0", type=_non_negative_int, default=0, help="first seed (default 0)")
    x.add_argument(
        "--workers", type=_positive_int, default=None, help="local processes (default: all cores)"
    )
    x.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on a Ray cluster at ADDRESS ('local' starts one here)",
    )
    x.add_argument(
        "--out", type=Path, default=None, help="output folder (default: runs/experiments/<name>)"
    )
    g = x.add_argument_group(
        "settings changed in every run (e.g. for a quick look; --alpha, --h, --window and --k "
        "in Algorithm 1's runs only, and fig7 varies alpha and window itself)"
    )
    _add_settings(g, shared_only=True)
    x.add_argument(
        "--only",
        default=None,
        metavar="REGEX",
        help="run only the variants whose name matches REGEX, e.g. '^pour adaptive$'",
    )
    x.add_argument(
        "--conditions",
        default=None,
        metavar="KEY=VALUE,...",
        help="change the robot conditions of the robot variants, e.g. robot=stiff,"
        "teacher_scale=2 (keys: the fields of keyframe_lfd.run.Conditions)",
    )
    x.add_argument(
        "--clipped",
        default=None,
        metavar="METHODS",
        help="baselines: the black-box methods that also run with the clipped log-likelihood "
        "reward, comma-separated (cma-es, pi-bb, power), or 'none' (default: cma-es)",
    )
    x.add_argument(
        "--tasks",
        default=None,
        metavar="T1,T2,...",
        help="metaworld: Meta-World's names of the tasks, comma-separated, e.g. "
        "box-close-v3,drawer-open-v3 (default: the nine tasks reported, METAWORLD_TASKS; needs "
        "the metaworld extra)",
    )
    x.add_argument(
        "--metaworld",
        default=None,
        metavar="FIELD=VALUE,...",
        help="metaworld: change fields of keyframe_lfd.backends.metaworld.MetaWorldConfig in "
        "every run, e.g. frame_rule=contact,keyframes=aligned (the options of "
        "docs/decisions/metaworld.md, 'Meta-World: the approach in the object's frame')",
    )
    x.set_defaults(func=cmd_experiment)
