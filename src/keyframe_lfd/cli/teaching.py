"""``teach``: a person's keyframe demonstrations, in the browser, the terminal or MuJoCo's
viewer (:mod:`keyframe_lfd.teach`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from keyframe_lfd.cli.options import _add_conditions, _add_skill, _conditions, _non_negative_int


def _echo(message: str) -> None:
    print(message, flush=True)  # at once, also into a pipe (whoever waits for the URL)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port 0-65535, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0-65535, got {port}")
    return port


def cmd_teach(args: argparse.Namespace) -> int:
    from keyframe_lfd.teach import TeachingSession
    from keyframe_lfd.teach.server import Output, serve

    if args.terminal and args.viewer == "native":
        raise ValueError("--terminal and --viewer native: choose one")
    if args.viewer == "native":
        from keyframe_lfd.teach.native import has_display

        if not has_display():  # before the simulation starts
            raise ValueError(
                "--viewer native needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set): "
                "use the browser page (--viewer web, the default) or --terminal"
            )
    cond = _conditions(args)

    def make() -> TeachingSession:
        return TeachingSession(args.skill, seed=args.seed, conditions=cond)

    if not args.terminal and args.viewer == "web":
        serve(make, args.out, host=args.host, port=args.port, echo=_echo)
        return 0
    session = make()
    try:
        output = Output(args.out, session)
        if output.n_existing:
            _echo(f"appending to {args.out}: {output.n_existing} demonstrations of {args.skill}")
        try:
            if args.terminal:
                from keyframe_lfd.teach.terminal import run_terminal

                run_terminal(session, output)
            else:
                from keyframe_lfd.teach.native import run_native

                run_native(session, output, echo=_echo)
        except KeyboardInterrupt:
            print(
                f"\ninterrupted: {args.out} holds {output.n_written} demonstrations",
                file=sys.stderr,
            )
            return 130
    finally:
        session.close()
    return 0


def _teach_parser(sub: Any) -> None:
    t = sub.add_parser(
        "teach",
        help="teach a skill by demonstration: keyframes from a person (browser page, terminal)",
        description="Teach a skill by keyframe demonstrations on the simulated Panda: a page "
        "in the browser (default; its URL is printed) where you move the hand, save keyframes, "
        "finish or discard a demonstration, and learn and play the skill; or --terminal (keys "
        "at a robot's side: Enter keyframe, d finish, x discard, q quit), or MuJoCo's desktop "
        "viewer (--viewer native). Every finished demonstration is written to --out at once; an "
        "existing --out of the same skill is appended to.",
    )
    _add_skill(t)
    t.add_argument("--out", type=Path, required=True, help="the HDF5 file of demonstrations")
    t.add_argument(
        "--port", type=_port, default=8000, help="the page's port (default 8000; 0: a free one)"
    )
    t.add_argument(
        "--host",
        default="127.0.0.1",
        help="the interface the page listens on (default 127.0.0.1, this machine only; another "
        "one lets anyone who reaches it move the robot and write --out: a warning is printed)",
    )
    t.add_argument(
        "--viewer",
        choices=("web", "native"),
        default="web",
        help="web: the page in the browser (default); native: MuJoCo's desktop viewer (needs a "
        "display)",
    )
    t.add_argument(
        "--terminal",
        action="store_true",
        help="keys in this terminal instead of a page: Enter keyframe, d finish, x discard, q "
        "quit; 'm X Y Z' moves the simulated hand",
    )
    t.add_argument(
        "--seed", type=_non_negative_int, default=0, help="the placements and the learning (0)"
    )
    _add_conditions(t)
    t.set_defaults(func=cmd_teach)
