"""Compile one of the package's small C files into a shared library, once per source and flags.

Shared by the compiled kernels (:mod:`keyframe_lfd.sim._kernel`, the arms' control loop, and
:mod:`keyframe_lfd.perception._kernel`, perception's inner loops). A build is named by its
stem and a hash of the source and the flags, so a changed source or flag gets a new build and
an old one is never loaded by mistake. It lives in ``$KEYFRAME_LFD_KERNEL_DIR`` if set, else a
``_build`` folder beside the source when that folder's parent is writable, else
``~/.cache/keyframe_lfd``. The compiler is ``$CC``, else ``cc`` (else ``gcc``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["KernelBuildError", "build", "compiler", "target"]


class KernelBuildError(RuntimeError):
    """A compiled kernel could not be built (no C compiler, or the compilation failed)."""


def target(source: Path, stem: str, flags: Sequence[str]) -> Path:
    """Where the build of ``source`` with ``flags`` lives: ``<dir>/<stem>-<hash>.so``.

    Parameters
    ----------
    source : Path
        The C file.
    stem : str
        The build's name before its hash (e.g. ``_control-3.3.0``: a build per MuJoCo version).
    flags : sequence of str
        The compiler flags that change the build (hashed with the source).
    """
    key = hashlib.sha256(source.read_bytes() + " ".join(flags).encode()).hexdigest()[:12]
    name = f"{stem}-{key}.so"
    env = os.environ.get("KEYFRAME_LFD_KERNEL_DIR")
    if env:
        return Path(env) / name
    if os.access(source.parent, os.W_OK):
        return source.parent / "_build" / name
    return Path.home() / ".cache" / "keyframe_lfd" / name


def compiler(what: str) -> str:
    """The C compiler's path: ``$CC``, else ``cc`` (else ``gcc``).

    Raises
    ------
    KernelBuildError
        None found; the message begins with ``what`` (what needs it).
    """
    name = os.environ.get("CC") or "cc"
    cc = shutil.which(name) or (shutil.which("gcc") if name == "cc" else None)
    if not cc:
        raise KernelBuildError(
            f"{what}: expected a C compiler ({name!r}, from $CC or else cc), found none "
            "(Debian: apt-get install gcc)"
        )
    return cc


def build(
    source: Path,
    out: Path,
    flags: Sequence[str],
    *,
    what: str,
    before: Sequence[str] = (),
    after: Sequence[str] = (),
) -> Path:
    """Compile ``source`` into the shared library ``out``: ``cc flags before source after -o``.

    The library is written under a temporary name and renamed, so that processes building at
    once (parallel test workers) never load a half-written file.

    Parameters
    ----------
    source : Path
        The C file.
    out : Path
        The library to write (:func:`target`).
    flags, before, after : sequence of str
        Compiler arguments before the source (``flags``, then ``before``: include folders)
        and after it (libraries to link).
    what : str
        What the build is for, to begin the error message with.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    KernelBuildError
        No C compiler, or the compilation failed (its command and output are in the message).
    """
    cc = compiler(what)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    cmd = [cc, *flags, *before, str(source), *after]
    proc = subprocess.run([*cmd, "-o", tmp], capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise KernelBuildError(f"compiling {source.name} failed:\n{' '.join(cmd)}\n{proc.stderr}")
    os.replace(tmp, out)
    return out
