"""The teaching page's server as a person meets it: ``keyframe-lfd teach`` in a process of its
own, its URL read from what it prints (tests/test_teach.py, tests/test_teach_browser.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: Seconds the server may take to start (the simulation, on a loaded machine): a guard against
#: a hang, not a measurement.
START_TIMEOUT = 180.0


class Served:
    """A running ``keyframe-lfd teach``: its URL and everything it printed so far."""

    def __init__(self, proc: subprocess.Popen, url: str, lines: list[str]) -> None:
        self.proc, self.url, self._lines = proc, url, lines

    @property
    def output(self) -> str:
        return "".join(self._lines)


@contextmanager
def teach_server(cwd: Path, *args: str) -> Iterator[Served]:
    """Run ``keyframe-lfd teach --port 0 ARGS`` in ``cwd`` until the block ends (then Ctrl-C,
    as a person stops it)."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "keyframe_lfd.cli", "teach", "--port", "0", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    found = threading.Event()
    url: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"open (http://\S+/)", line)
            if m and not url:
                url.append(m.group(1))
                found.set()
        found.set()  # the process ended

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        found.wait(START_TIMEOUT)
        if not url:
            raise AssertionError(f"the server printed no URL:\n{''.join(lines)}")
        yield Served(proc, url[0], lines)
    finally:
        if proc.poll() is None:
            proc.send_signal(2)  # SIGINT: what Ctrl-C sends
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        reader.join(10)
