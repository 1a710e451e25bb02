"""Build and load the arms' compiled control loop (``_control.c``) for the installed MuJoCo.

The C file is compiled once per MuJoCo version and source (a C compiler, ``cc`` or ``$CC``, and
MuJoCo's own headers and library from its Python package: nothing else), into
``$KEYFRAME_LFD_KERNEL_DIR``, else a ``_build`` folder beside this file when it is writable,
else ``~/.cache/keyframe_lfd``. ``make install`` builds it (``python -m
keyframe_lfd.sim._kernel``); a missing build is made on first use. The library is loaded with
:mod:`ctypes` and links the very ``libmujoco`` the ``mujoco`` module loaded, so the
``MjModel`` and ``MjData`` it is handed (their ``_address``) are the same structs.

Why C, not MuJoCo actuators or numba: the compliant arm's law needs the site Jacobian, the
inertia and the bias forces at every step (MuJoCo's API), which numba cannot call and actuators
cannot express; docs/decisions/speed.md, "The controllers in C".
"""

from __future__ import annotations

import ctypes
import glob
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco

__all__ = ["KernelBuildError", "build", "load"]

_SOURCE = Path(__file__).with_name("_control.c")
#: No fast-math and no fused multiply-adds: the same numbers on every x86-64 and arm64 machine.
_FLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off")
_LIB: ctypes.CDLL | None = None


class KernelBuildError(RuntimeError):
    """The control kernel could not be compiled (no C compiler, or MuJoCo's headers missing)."""


def _mujoco_dir() -> Path:
    return Path(mujoco.__file__).parent


def _libmujoco() -> Path:
    """The MuJoCo shared library the ``mujoco`` package ships (and has loaded)."""
    names = sorted(glob.glob(str(_mujoco_dir() / "libmujoco.so*")))
    names += sorted(glob.glob(str(_mujoco_dir() / "libmujoco*.dylib")))
    if not names:
        raise KernelBuildError(f"expected MuJoCo's shared library in {_mujoco_dir()}, found none")
    return Path(names[0])


def _target() -> Path:
    """Where the build for this MuJoCo and this source lives."""
    key = hashlib.sha256(_SOURCE.read_bytes() + " ".join(_FLAGS).encode()).hexdigest()[:12]
    name = f"_control-{mujoco.__version__}-{key}.so"
    env = os.environ.get("KEYFRAME_LFD_KERNEL_DIR")
    if env:
        return Path(env) / name
    here = _SOURCE.parent / "_build"
    if os.access(_SOURCE.parent, os.W_OK):
        return here / name
    return Path.home() / ".cache" / "keyframe_lfd" / name


def build(force: bool = False) -> Path:
    """Compile ``_control.c`` for the installed MuJoCo (if not built already); return its path.

    Raises
    ------
    KernelBuildError
        No C compiler, or the compilation failed (its output is in the message).
    """
    target = _target()
    if target.exists() and not force:
        return target
    name = os.environ.get("CC") or "cc"
    cc = shutil.which(name) or (shutil.which("gcc") if name == "cc" else None)
    if not cc:
        raise KernelBuildError(
            "keyframe_lfd's arm controllers are compiled C: expected a C compiler "
            f"({name!r}, from $CC or else cc), found none (Debian: apt-get install gcc)"
        )
    include = _mujoco_dir() / "include"
    if not (include / "mujoco" / "mujoco.h").exists():
        raise KernelBuildError(f"expected MuJoCo's headers in {include}, found none")
    lib = _libmujoco()
    target.parent.mkdir(parents=True, exist_ok=True)
    # compile to a temporary name and rename: parallel test workers may build at once
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    cmd = [cc, *_FLAGS, f"-I{include}", str(_SOURCE), str(lib), f"-Wl,-rpath,{lib.parent}"]
    proc = subprocess.run([*cmd, "-o", tmp], capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise KernelBuildError(f"compiling {_SOURCE.name} failed:\n{' '.join(cmd)}\n{proc.stderr}")
    os.replace(tmp, target)
    return target


def load() -> ctypes.CDLL:
    """The compiled kernel (built first if needed), its functions' signatures declared."""
    global _LIB
    if _LIB is not None:
        return _LIB
    lib = ctypes.CDLL(str(build()))
    if lib.kl_version() != mujoco.mj_version():
        raise KernelBuildError(
            f"the control kernel was built for MuJoCo {lib.kl_version()}, the installed one is "
            f"{mujoco.mj_version()}: rebuild with python -m keyframe_lfd.sim._kernel --force"
        )
    p, i = ctypes.c_void_p, ctypes.c_int
    lib.kl_servo_step.argtypes = [p, p, p, p, p, p, i, p]
    lib.kl_impedance_step.argtypes = [p, p, p, p, p, p, p, p, i, p]
    lib.kl_servo_step.restype = lib.kl_impedance_step.restype = i
    _LIB = lib
    return lib


if __name__ == "__main__":  # python -m keyframe_lfd.sim._kernel [--force]
    path = build(force="--force" in sys.argv[1:])
    load()
    print(f"keyframe_lfd control kernel: {path}")
