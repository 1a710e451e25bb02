"""Teaching from a terminal beside the robot: ``keyframe-lfd teach --terminal``.

The person guides the arm (gravity compensation on a real one) and presses a key at each
keyframe:

=============  ==============================================================================
``Enter``      save a keyframe (the hand's pose in the object frame, what the camera sees)
``f``          save it although it was refused (the hand touching the table, no object seen)
``d``          finish the demonstration (written to the file at once); a new placement
``x``          discard the demonstration in progress; a new placement
``n``          a new placement (the environment's reset)
``q``          quit (twice with a demonstration in progress, which is then not kept)
``h``, ``?``   this help
=============  ==============================================================================

Where the environment can move the hand itself (the simulation standing in for the robot) a
line moves it: ``m X Y Z [QW QX QY QZ]`` to a pose in the robot frame, ``o X Y Z [QW QX QY
QZ]`` in the object frame (metres; the orientation stays without a quaternion), then Enter.

In a terminal the keys act at once (the terminal is put in cbreak mode and restored); from a
pipe every line is one command, an empty line a keyframe.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from typing import IO

import numpy as np

from keyframe_lfd.teach.server import Output
from keyframe_lfd.teach.session import TeachingSession

__all__ = ["HELP", "Terminal", "run_terminal"]

HELP = (
    "keys: Enter keyframe, f keyframe anyway, d finish, x discard, n new placement, q quit, "
    "h help; 'm X Y Z [QW QX QY QZ]' / 'o X Y Z [...]' + Enter moves the hand (robot / object "
    "frame, m) where the environment can"
)
_IMMEDIATE = set("fdxnqh?")


class Terminal:
    """The terminal's commands over a session and its output file.

    Parameters
    ----------
    session : TeachingSession
    output : Output
    echo : callable
        Where the replies go (one line each).
    """

    def __init__(self, session: TeachingSession, output: Output, echo: Callable[[str], None]):
        self.session, self.output, self.echo = session, output, echo
        self._quit_asked = False

    def line(self, text: str) -> bool:
        """Execute one command (a key, or a line); False when the person quits."""
        text = text.strip()
        word = text[:1].lower()
        if word != "q":
            self._quit_asked = False
        try:
            return self._execute(text, word)
        except ValueError as exc:  # the session's refusals (TeachingError), bad coordinates
            self.echo(f"refused: {exc}")
            return True

    def _execute(self, text: str, word: str) -> bool:
        s = self.session
        if text == "" or (word == "f" and len(text) == 1):
            n = s.save_keyframe(force=word == "f")
            pose = s.hand_pose("object")
            self.echo(f"keyframe {n} saved: hand at {_mm(pose[:3])} mm (object frame)")
        elif text.lower() == "d":
            demo = s.finish_demonstration()
            n = self.output.write()
            verdict = "success" if demo.success else "failure"
            self.echo(
                f"demonstration finished ({len(demo.action_keyframes)} keyframes; {verdict}: "
                f"{demo.reason}); {self.output.path} holds {n}"
            )
            self._place()
        elif text.lower() == "x":
            n = s.discard()
            self.echo(f"discarded the demonstration in progress ({n} keyframes)")
            self._place()
        elif text.lower() == "n":
            self._place()
        elif text.lower() == "q":
            if s.keyframes and not self._quit_asked:
                self._quit_asked = True
                self.echo(
                    f"a demonstration of {len(s.keyframes)} keyframes is in progress and would "
                    "not be kept: q again to quit, d to finish it"
                )
                return True
            return False
        elif text.lower() in ("h", "?"):
            self.echo(HELP)
        elif word in ("m", "o") and text[1:2] in (" ", "\t"):
            values = [float(v) for v in text[1:].split()]
            if len(values) not in (3, 7):
                raise ValueError(f"expected X Y Z [QW QX QY QZ], got {len(values)} numbers")
            frame = "robot" if word == "m" else "object"
            quat = np.array(values[3:]) if len(values) == 7 else None
            reached = s.move_hand(np.array(values[:3]), quat, frame=frame)
            self.echo(f"hand at {_mm(reached[:3])} mm ({frame} frame)")
        else:
            self.echo(f"unknown command {text!r}; {HELP}")
        return True

    def _place(self) -> None:
        pose = self.session.place()
        self.echo(f"new placement: object at {_mm(pose[:3])} mm; teach the next demonstration")


def _mm(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{1000 * x:.0f}" for x in v) + "]"


@contextlib.contextmanager
def _cbreak(fd: int) -> Iterator[bool]:
    """The terminal at ``fd`` in cbreak mode (keys at once, no echo), restored after; False
    if ``fd`` is not a terminal."""
    try:
        import termios
        import tty
    except ImportError:  # pragma: no cover - not a POSIX system
        yield False
        return
    if not os.isatty(fd):
        yield False
        return
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd, termios.TCSANOW)  # not TCSAFLUSH: keys typed ahead are kept
        yield True
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _keys(fd: int, out: IO[str]) -> Iterator[str]:
    """Commands from a terminal in cbreak mode: a key of :data:`_IMMEDIATE` (or Enter) at the
    start of a line acts at once, anything else is echoed and collected up to Enter."""
    buffer = ""
    while True:
        raw = os.read(fd, 1)
        if not raw:
            if buffer:
                yield buffer
            return
        ch = raw.decode("utf-8", errors="replace")
        if ch in ("\r", "\n"):
            out.write("\n")
            out.flush()
            yield buffer
            buffer = ""
        elif ch in ("\x7f", "\b"):
            if buffer:
                buffer = buffer[:-1]
                out.write("\b \b")
                out.flush()
        elif ch == "\x04":  # Ctrl-D
            return
        elif not buffer and ch.lower() in _IMMEDIATE:
            out.write(ch + "\n")
            out.flush()
            yield ch
        elif ch.isprintable():
            buffer += ch
            out.write(ch)
            out.flush()


def run_terminal(
    session: TeachingSession,
    output: Output,
    stdin: IO[str] | None = None,
    stdout: IO[str] | None = None,
) -> int:
    """Teach from a terminal until ``q`` (or the end of the input); return how many
    demonstrations the file holds.

    Parameters
    ----------
    session : TeachingSession
        Of any :class:`~keyframe_lfd.environment.TeachableEnvironment`.
    output : Output
        Written after every finished demonstration.
    stdin, stdout : text streams, optional
        Default: the process's. A terminal is read key by key, anything else line by line.
    """
    import sys

    stdin = sys.stdin if stdin is None else stdin
    stdout = sys.stdout if stdout is None else stdout

    def echo(message: str) -> None:
        stdout.write(message + "\n")
        stdout.flush()

    term = Terminal(session, output, echo)
    try:
        fd = stdin.fileno()
    except (AttributeError, OSError, ValueError):
        fd = -1
    with _cbreak(fd) if fd >= 0 else contextlib.nullcontext(False) as keyed:
        pose = session.object_pose  # printed once the keys are read: then the person types
        echo(f"teaching {session.skill}: object at {_mm(pose[:3])} mm; output {output.path}")
        echo(HELP)
        commands = _keys(fd, stdout) if keyed else (line.rstrip("\n") for line in stdin)
        for command in commands:
            if not term.line(command):
                break
    echo(f"{output.path}: {output.n_written} demonstrations")
    return output.n_written
