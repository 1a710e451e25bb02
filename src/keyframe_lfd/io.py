"""Files on disk: every writer of the project is atomic, and JSON is strict.

Atomic means: the data goes to a temporary file in the destination's folder, which is flushed,
synced and then renamed over the destination in one step, so that an interrupted run never
leaves a half-written model, dataset, log or state behind (:func:`atomic_path`). If writing,
flushing, syncing or renaming fails, the destination keeps its old content and the temporary
file is removed. The one exception is the append to a JSON-lines log (:func:`append_jsonl`): a
crash can tear its last line, which :func:`truncate_jsonl` (on resume) and :func:`read_jsonl`
tolerate.

Readers name the file (and the line) in their errors: a file that is not valid JSON raises
``ValueError`` with its path, not a bare :class:`json.JSONDecodeError`.

Strict JSON: NaN and infinities have no JSON spelling; :func:`jsonable` writes them as ``null``
and turns numpy scalars and arrays into Python numbers and lists. :func:`floats_from_json`
reads such a list back, with ``null`` as the value the writer meant (``-inf`` for a
log-likelihood of an impossible observation).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = [
    "append_jsonl",
    "atomic_hdf5",
    "atomic_path",
    "floats_from_json",
    "jsonable",
    "read_json",
    "read_jsonl",
    "truncate_jsonl",
    "write_json",
    "write_jsonl",
]


@contextmanager
def atomic_path(path: str | os.PathLike, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends, rename it over ``path``.

    The temporary file exists (empty) when the block starts. If the block raises, it is removed
    and ``path`` is untouched. On success it gets the permissions a newly created file would
    (``mkstemp`` makes it 0600) and replaces ``path`` in one rename.

    Parameters
    ----------
    path : path
        The destination. Its folder must exist.
    keep_suffix : bool
        End the temporary name with ``path``'s suffix (for writers that choose the format by
        the file name, such as imageio).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    suffix = f".tmp{path.suffix}" if keep_suffix else ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _sync_folder(folder)


def _sync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (where the platform can sync a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows cannot open a folder
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse to sync a folder
        pass
    finally:
        os.close(fd)


def jsonable(obj: object) -> object:
    """``obj`` with NaN/inf as None and numpy values as Python ones, for strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.floating):
        return jsonable(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def floats_from_json(values: Sequence[float | None], null: float = -math.inf) -> np.ndarray:
    """A list of numbers as :func:`jsonable` wrote it, back to an array (``None`` -> ``null``)."""
    return np.array([null if v is None else v for v in values], dtype=float)


def write_json(path: str | os.PathLike, obj: object) -> None:
    """Write ``obj`` as strict JSON to ``path``, atomically; missing folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(jsonable(obj), f, indent=1, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())


def read_json(path: str | os.PathLike) -> Any:
    """The object in a JSON file.

    Raises
    ------
    ValueError
        If the file is not valid JSON (the message names the file and where it broke).
    FileNotFoundError
        If there is no file.
    """
    with open(path) as f:
        text = f.read()
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: expected JSON, got {_describe(exc, text)}") from None


def _describe(exc: json.JSONDecodeError, text: str) -> str:
    if not text.strip():
        return "nothing"
    one_line = "\n" not in text.rstrip("\n")
    where = f"column {exc.colno}" if one_line else f"line {exc.lineno}, column {exc.colno}"
    return f"invalid JSON at {where} ({exc.msg})"


def append_jsonl(path: str | os.PathLike, record: dict[str, Any]) -> None:
    """Append one record as a line of strict JSON, flushed and synced before returning."""
    line = json.dumps(jsonable(record), allow_nan=False) + "\n"
    with open(path, "a") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def write_jsonl(path: str | os.PathLike, records: Sequence[dict[str, Any]]) -> None:
    """Write a whole JSON-lines file (one record per line; none: an empty file), atomically."""
    lines = [json.dumps(jsonable(r), allow_nan=False) + "\n" for r in records]
    _write_lines(path, lines)


def _write_lines(path: str | os.PathLike, lines: Sequence[str]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.writelines(lines)
        f.flush()
        os.fsync(f.fileno())


def _complete_lines(path: Path) -> tuple[list[str], str | None]:
    """The lines of a JSON-lines file that end in a newline, and the last one if it does not."""
    with open(path) as f:
        lines = f.readlines()
    if lines and not lines[-1].endswith("\n"):
        return lines[:-1], lines[-1]
    return lines, None


def _parse_line(path: Path, number: int, line: str) -> dict[str, Any]:
    try:
        return json.loads(line)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"{path}: line {number}: expected one JSON record, got {_describe(exc, line)}"
        ) from None


def truncate_jsonl(path: str | os.PathLike, n: int) -> None:
    """Keep the first ``n`` complete lines of a JSON-lines file (a torn last line goes too).

    The kept lines are checked to be JSON; the file is rewritten (atomically) only if there is
    something to drop. A missing file counts as empty.

    Raises
    ------
    ValueError
        If the file has fewer than ``n`` complete lines, or one of them is not JSON.
    """
    path = Path(path)
    lines, torn = _complete_lines(path) if path.exists() else ([], None)
    if len(lines) < n:
        raise ValueError(
            f"{path}: expected at least {n} complete lines, got {len(lines)}"
            + (" and a torn one" if torn is not None else "")
        )
    for i, line in enumerate(lines[:n]):
        _parse_line(path, i + 1, line)
    if torn is not None or len(lines) > n:
        _write_lines(path, lines[:n])


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a JSON-lines file, in order (blank lines are skipped).

    A last line without its newline that is not JSON (a record torn by a crash during the
    append) is left out.

    Raises
    ------
    ValueError
        If a complete line is not JSON (the message names the file and the line).
    """
    path = Path(path)
    lines, torn = _complete_lines(path)
    records = [_parse_line(path, i + 1, ln) for i, ln in enumerate(lines) if ln.strip()]
    if torn is not None and torn.strip():
        try:
            records.append(json.loads(torn))
        except json.JSONDecodeError:
            pass  # torn by a crash: not a record
    return records


#: The HDF5 format versions :func:`atomic_hdf5` writes (lowest, highest): see there.
HDF5_LIBVER = ("v110", "latest")


@contextmanager
def atomic_hdf5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """An HDF5 file open for writing that replaces ``path`` atomically when the block ends.

    The file is written in the HDF5 1.10 format or newer (``libver=HDF5_LIBVER``), whose
    superblock and object headers carry checksums: damage to the file's structure is then an
    error on reading, where in the oldest format (h5py's default) HDF5 can read garbage
    metadata and crash the process (docs/decisions/reproducibility.md, "HDF5: the 1.10 format and
    fixed-length strings"). Readable by HDF5 >= 1.10 (2017).
    """
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", libver=HDF5_LIBVER) as f:
            yield f
