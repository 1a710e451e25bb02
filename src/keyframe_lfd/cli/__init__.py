"""The ``keyframe-lfd`` command.

::

    keyframe-lfd demo       --skill close-box --kind good -n 10 --out demos/clb_good.h5
    keyframe-lfd evaluate   --skill close-box --demos demos/clb_good.h5 -n 20 --seed 0 [--json]
    keyframe-lfd render     --skill close-box --demos demos/clb_good.h5 --out clb.gif
    keyframe-lfd teach      --skill close-box --out demos/mine.h5 [--port 8000] [--terminal]
    keyframe-lfd improve    --skill close-box [--demos FILE] [--episodes 10] [--resume] ...
    keyframe-lfd plot       runs/close-box-seed0
    keyframe-lfd experiment fig7 --seeds 5 [--workers 2] [--ray local]
    keyframe-lfd experiment baselines --seeds 5 [--clipped cma-es,pi-bb,power]
    keyframe-lfd export     --to lerobot DATASET_DIR (--demos FILE.h5 | --run RUN_DIR)
    keyframe-lfd import     --from lerobot DATASET_DIR --out FILE.h5
    keyframe-lfd report     RUN_OR_EXPERIMENT_DIR

Each sub-command has its own ``--help``.

The package: this module builds the parser and runs a command (:func:`main`);
:mod:`~keyframe_lfd.cli.options` holds the options several commands share,
:mod:`~keyframe_lfd.cli.teach` ``demo``, ``evaluate`` and ``render``,
:mod:`~keyframe_lfd.cli.teaching` ``teach`` (a person's demonstrations),
:mod:`~keyframe_lfd.cli.improve` ``improve``, :mod:`~keyframe_lfd.cli.experiment` ``experiment``,
:mod:`~keyframe_lfd.cli.data` ``plot``, ``export``, ``import`` and ``report``, and
:mod:`~keyframe_lfd.cli.errors` what counts as bad input and how an error is worded.

Exit status: 0 on success; 2 for bad input (an option, a missing or malformed file, a run folder
that cannot be resumed), reported as one line ``error: ...`` that names the option or the file;
1 when the machine fails (a full disk, no OpenGL) or an experiment's run fails; 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import NoReturn

from keyframe_lfd.cli.data import _export_parser, _import_parser, _plot_parser, _report_parser
from keyframe_lfd.cli.errors import BAD_INPUT, _message, _one_line
from keyframe_lfd.cli.experiment import _experiment_parser
from keyframe_lfd.cli.improve import _improve_parser
from keyframe_lfd.cli.teach import _demo_parser, _evaluate_parser, _render_parser
from keyframe_lfd.cli.teaching import _teach_parser

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as every other error of the command: one line, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {_one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="keyframe-lfd",
        description=(
            "Learn a manipulation skill from keyframe demonstrations and improve it by itself, "
            "judged by a goal model learned from the same demonstrations (Akgun & Thomaz). "
            "Runs in a MuJoCo simulation of a Franka Panda with an overhead RGB-D camera."
        ),
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        _demo_parser,
        _evaluate_parser,
        _render_parser,
        _teach_parser,
        _improve_parser,
        _plot_parser,
        _experiment_parser,
        _export_parser,
        _import_parser,
        _report_parser,
    ):
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    # the entry point, the one place that sets process-wide state: offscreen rendering (read
    # when mujoco is first imported) and a file-only matplotlib backend
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Mesa's llvmpipe (EGL on a CPU) rasterises in the drawing thread: a 320x240 frame in
    # 3.8 ms against 6.5 ms with its thread pool, the same pixels (docs/decisions/speed.md,
    # "llvmpipe without threads"); spawned experiment workers inherit it
    os.environ.setdefault("LP_NUM_THREADS", "0")
    # SVT-AV1, the LeRobot export's video encoder, prints its configuration unless told not to
    os.environ.setdefault("SVT_LOG", "1")
    import matplotlib

    matplotlib.use("Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("\ninterrupted; a self-improvement run continues with --resume", file=sys.stderr)
        return 130
    except BAD_INPUT as exc:
        print(f"error: {_message(exc)}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as exc:  # the machine failed us (disk full, no GL, ...)
        print(f"error: {_message(exc)}", file=sys.stderr)
        return 1
