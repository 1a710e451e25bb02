"""``plot``, ``export``, ``import`` and ``report``: a run folder's figures, LeRobot datasets
written and read, and the self-contained report of a run or an experiment."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from keyframe_lfd.cli.errors import _message
from keyframe_lfd.cli.options import _existing_file, _positive_int


# --------------------------------------------------------------------------------------- plot
def cmd_plot(args: argparse.Namespace) -> int:
    from keyframe_lfd.plots import plot_run

    for p in plot_run(args.run):
        print(f"wrote {p}")
    return 0


# ------------------------------------------------------------------------- export, import, report
def _fail(exc: Exception) -> int:
    """Bad input of export / import / report: one line on stderr, exit status 2."""
    print(f"error: {_message(exc)}", file=sys.stderr)
    return 2


def cmd_export(args: argparse.Namespace) -> int:
    from keyframe_lfd.export import LeRobotExportConfig, export_lerobot

    try:
        config = LeRobotExportConfig(
            fps=args.fps,
            video_codec=args.codec,
            depth=not args.no_depth,
            evaluations=not args.no_evaluations,
        )
        out = export_lerobot(
            args.dir, demos=args.demos, run_dir=args.run, config=config, overwrite=args.overwrite
        )
    except (ValueError, OSError, ImportError) as exc:
        return _fail(exc)
    info = json.loads((out / "meta" / "info.json").read_text())
    print(
        f"wrote a LeRobotDataset {info['codebase_version']} to {out}: "
        f"{info['total_episodes']} episodes, {info['total_frames']} frames (keyframes)"
    )
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from keyframe_lfd.dataset import save_demos
    from keyframe_lfd.export import import_lerobot

    try:
        demos = import_lerobot(args.dir)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        save_demos(args.out, demos)
    except (ValueError, OSError, ImportError) as exc:
        return _fail(exc)
    print(f"wrote {len(demos)} demonstrations from {args.dir} to {args.out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from keyframe_lfd.report import write_report

    try:
        path = write_report(args.dir)
    except (ValueError, OSError) as exc:
        return _fail(exc)
    print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------------- parser
def _plot_parser(sub: Any) -> None:
    pl = sub.add_parser("plot", help="redraw the figures of a run folder")
    pl.add_argument("run", type=Path)
    pl.set_defaults(func=cmd_plot)


def _export_parser(sub: Any) -> None:
    ex = sub.add_parser(
        "export",
        help="write demonstrations or a run's executions as a LeRobotDataset (v3.0)",
        description=(
            "Write a LeRobotDataset v3.0 folder: one episode per demonstration (or per execution "
            "of a run), one frame per keyframe. observation.state is the end-effector pose, "
            "action the next keyframe's, observation.environment_state the object pose (robot "
            "frame, [x, y, z, qw, qx, qy, qz], float64); observation.action_keyframe the pose in "
            "the object frame; observation.images.overhead the RGB video and "
            "observation.images.overhead_depth the depth (float32 TIFF images, metres); "
            "goal.log_likelihood, goal.accepted and oracle.success the verdicts; the task is the "
            "skill. A run's log has no images, so its export has the poses and verdicts only."
        ),
    )
    ex.add_argument("--to", choices=("lerobot",), required=True, help="the dataset format")
    ex.add_argument("dir", type=Path, help="the dataset folder to write (new or empty)")
    exsrc = ex.add_mutually_exclusive_group(required=True)
    exsrc.add_argument("--demos", type=_existing_file, help="an HDF5 demonstration file")
    exsrc.add_argument("--run", type=Path, help="a run folder of `keyframe-lfd improve`")
    ex.add_argument("--fps", type=_positive_int, default=1, help="keyframes per second (default 1)")
    ex.add_argument(
        "--codec",
        choices=("libsvtav1", "h264", "libx264rgb"),
        default="libsvtav1",
        help="video codec: AV1 (LeRobot's default), H.264, or lossless H.264 RGB",
    )
    ex.add_argument("--no-depth", action="store_true", help="leave the depth frames out")
    ex.add_argument(
        "--no-evaluations",
        action="store_true",
        help="for a run: export the sampled executions only, not the evaluations",
    )
    ex.add_argument("--overwrite", action="store_true", help="replace an existing dataset folder")
    ex.set_defaults(func=cmd_export)


def _import_parser(sub: Any) -> None:
    im = sub.add_parser(
        "import",
        help="turn a LeRobotDataset's keyframes into an HDF5 demonstration file",
        description=(
            "Read a LeRobotDataset v3.0 folder (an export of `keyframe-lfd export`, or any dataset "
            "whose observation.state and observation.environment_state are 7-D poses named x, y, "
            "z, qw, qx, qy, qz) and write one demonstration per episode."
        ),
    )
    im.add_argument("--from", dest="fmt", choices=("lerobot",), required=True)
    im.add_argument("dir", type=Path, help="the LeRobot dataset folder")
    im.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    im.set_defaults(func=cmd_import)


def _report_parser(sub: Any) -> None:
    rp = sub.add_parser(
        "report",
        help="write a self-contained report.html (and report.md) of a run or an experiment",
        description=(
            "Write DIR/report.html and DIR/report.md: the figures and before/after videos "
            "(inline in the HTML), the per-episode table, the recognition confusion table, the "
            "paper's values beside ours and, for a run, every iteration's sample, verdict, "
            "oracle and lambda in a table that can be filtered. Nothing in it is fetched."
        ),
    )
    rp.add_argument("dir", type=Path, help="a run folder or an experiment folder")
    rp.set_defaults(func=cmd_report)
