"""Teaching in MuJoCo's desktop viewer: ``keyframe-lfd teach --viewer native``.

The session's simulation is shown live in ``mujoco.viewer`` (passive: the session steps the
physics, the viewer draws it) and keys of the viewer's window drive it, the page's commands
(:class:`~keyframe_lfd.teach.server.CommandRunner`):

====================================  =====================================================
arrows left / right, up / down        the hand along x, along z (1 cm)
Page Up / Page Down                   along y
U / O, I / K, J / L                   roll, pitch, yaw (5 deg)
Enter (or keypad Enter)               save a keyframe; F: save it although refused
D, X, N, H, P                         finish, discard, new placement, hand back, play
====================================  =====================================================

MuJoCo's viewer reacts to some of these keys too (it toggles what it draws). It needs a
display (``DISPLAY`` or ``WAYLAND_DISPLAY``); without one :func:`run_native` says so.
"""

from __future__ import annotations

import math
import os
import queue
import time
from collections.abc import Callable

from keyframe_lfd.teach.server import Command, CommandRunner, Output
from keyframe_lfd.teach.session import TeachingSession

__all__ = ["KEYS", "command_for_key", "has_display", "run_native"]

STEP = 0.01
TURN = math.radians(5.0)
# GLFW's key codes (what mujoco.viewer's key callback receives)
_ENTER, _KP_ENTER, _RIGHT, _LEFT, _DOWN, _UP, _PAGE_UP, _PAGE_DOWN = (
    257,
    335,
    262,
    263,
    264,
    265,
    266,
    267,
)
#: Key code -> (command, fields).
KEYS: dict[int, tuple[str, dict]] = {
    _LEFT: ("move", {"axis": "x", "step": -STEP}),
    _RIGHT: ("move", {"axis": "x", "step": STEP}),
    _UP: ("move", {"axis": "z", "step": STEP}),
    _DOWN: ("move", {"axis": "z", "step": -STEP}),
    _PAGE_UP: ("move", {"axis": "y", "step": STEP}),
    _PAGE_DOWN: ("move", {"axis": "y", "step": -STEP}),
    ord("U"): ("rotate", {"axis": "x", "step": -TURN}),
    ord("O"): ("rotate", {"axis": "x", "step": TURN}),
    ord("I"): ("rotate", {"axis": "y", "step": -TURN}),
    ord("K"): ("rotate", {"axis": "y", "step": TURN}),
    ord("J"): ("rotate", {"axis": "z", "step": -TURN}),
    ord("L"): ("rotate", {"axis": "z", "step": TURN}),
    _ENTER: ("keyframe", {"force": False}),
    _KP_ENTER: ("keyframe", {"force": False}),
    ord("F"): ("keyframe", {"force": True}),
    ord("D"): ("finish", {}),
    ord("X"): ("discard", {}),
    ord("N"): ("place", {}),
    ord("H"): ("home", {}),
    ord("P"): ("play", {"sample": False}),
}


def has_display() -> bool:
    """Whether a desktop display is reachable (``DISPLAY`` or ``WAYLAND_DISPLAY`` set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def command_for_key(key: int) -> Command | None:
    """The command of a GLFW key code (:data:`KEYS`), None for another key."""
    if key not in KEYS:
        return None
    name, args = KEYS[key]
    return Command(name, dict(args))


def run_native(
    session: TeachingSession,
    output: Output,
    echo: Callable[[str], None] = print,
) -> int:
    """Teach in MuJoCo's viewer until its window closes; return how many demonstrations the
    file holds.

    Raises
    ------
    ValueError
        No display, or an environment without a MuJoCo model (a real robot: use the
        terminal).
    RuntimeError
        The viewer could not open its window.
    """
    if not has_display():
        raise ValueError(
            "--viewer native needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set): use "
            "the browser page (--viewer web, the default) or --terminal"
        )
    model, data = getattr(session.env, "model", None), getattr(session.env, "data", None)
    if model is None or data is None:
        raise ValueError("--viewer native shows a MuJoCo simulation; this environment has none")
    import mujoco.viewer

    runner = CommandRunner(session, output)
    keys: queue.SimpleQueue[int] = queue.SimpleQueue()
    echo(f"teaching {session.skill} in MuJoCo's viewer; keys: see keyframe_lfd.teach.native")
    with mujoco.viewer.launch_passive(model, data, key_callback=keys.put) as viewer:
        while viewer.is_running():
            try:
                key = keys.get(timeout=1 / 30)
            except queue.Empty:
                viewer.sync()
                continue
            command = command_for_key(key)
            if command is None:
                continue
            with viewer.lock():
                try:
                    echo(runner.run(command))
                except ValueError as exc:
                    echo(f"refused: {exc}")
            viewer.sync()
            time.sleep(0)
    echo(f"{output.path}: {output.n_written} demonstrations")
    return output.n_written
