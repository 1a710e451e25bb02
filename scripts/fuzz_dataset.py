"""Damage a dataset file at random and load each copy in a child process: how does it fail?

A damaged file must load or raise a ValueError naming it (``keyframe_lfd.dataset.load``); HDF5
is C, so a crash or a hang inside it cannot be caught, and only a child process can tell them
apart. Each damage overwrites 1-64 bytes at a random offset of a valid two-demonstration file
(random bytes, a run of one byte value, or of 0x00/0xff), and the child has ``--timeout``
seconds. Prints the counts (ok, valueerror, other, crash, hang) and the damages that crashed or
hung; exits 1 if any did.

Usage::

    MUJOCO_GL=egl .venv/bin/python scripts/fuzz_dataset.py [--n 1500] [--seed 0]

Measured (2026-12-21, 1500 damages per run): h5py's default format with variable-length string
attributes hung once (zeros over the global heap); the 1.10 format with them, once in another
run; the 1.10 format with fixed-length strings (what ``dataset.save`` writes now): no crash or
hang in 2 x 1500, 72% raised.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

from keyframe_lfd import dataset as ds


def valid_file(folder: Path) -> Path:
    rng = np.random.default_rng(0)
    demos = []
    for m in (4, 5):
        demos.append(
            ds.Demonstration(
                skill="close-box",
                kind="bad",
                action_keyframes=np.tile([0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], (m, 1)),
                ee_poses=np.tile([0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], (m, 1)),
                goal_keyframes=rng.standard_normal((m, 71)),
                object_pose=np.array([0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
                rgb=rng.integers(0, 255, (m, 24, 32, 3), dtype=np.uint8),
                depth=rng.random((m, 24, 32)).astype(np.float32),
                K=np.eye(3),
                T_cam=np.eye(4),
                success=False,
                reason="lid still open",
            )
        )
    return ds.save(folder / "demos.h5", demos, kind="bad")


def damage(clean: bytes, rng: np.random.Generator) -> tuple[int, bytes]:
    n = int(rng.integers(1, 65))
    kind = rng.integers(3)
    if kind == 0:
        junk = rng.integers(0, 256, n).astype(np.uint8).tobytes()
    elif kind == 1:
        junk = bytes([int(rng.choice([0, 255, 1, 127, 128]))]) * n
    else:
        junk = rng.choice([0, 255], n).astype(np.uint8).tobytes()
    return int(rng.random() * (len(clean) - n)), junk


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1500, help="damaged copies to load (1500)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the damages (0)")
    ap.add_argument("--timeout", type=int, default=3, help="seconds a load may take (3)")
    args = ap.parse_args(argv)
    folder = Path(tempfile.mkdtemp())
    clean = valid_file(folder).read_bytes()
    rng = np.random.default_rng(args.seed)
    counts = dict.fromkeys(("ok", "valueerror", "other", "crash", "hang"), 0)
    bad = []
    path = folder / "damaged.h5"
    for _ in range(args.n):
        at, junk = damage(clean, rng)
        data = bytearray(clean)
        data[at : at + len(junk)] = junk
        path.write_bytes(bytes(data))
        pid = os.fork()
        if pid == 0:  # the child: load, report by exit status
            signal.alarm(args.timeout)
            try:
                ds.load(path)
                code = 0
            except ValueError:
                code = 1
            except BaseException:
                code = 2
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        if os.WIFSIGNALED(status):
            what = "hang" if os.WTERMSIG(status) == signal.SIGALRM else "crash"
            bad.append((what, at, junk.hex()))
        else:
            what = ("ok", "valueerror", "other")[os.WEXITSTATUS(status)]
        counts[what] += 1
    print(f"{len(clean)}-byte file, {args.n} damages (seed {args.seed}): {counts}")
    for what, at, hexed in bad:
        print(f"  {what}: {len(hexed) // 2} bytes at offset {at}: {hexed}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
