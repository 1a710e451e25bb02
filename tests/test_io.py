"""Tests of keyframe_lfd.io: atomic writes that survive a failure at every step, strict JSON,
and readers that name the file (and the line) of what they cannot read.

The failure tests run each writer against a deliberately naive one (it opens the destination
itself) that must fail them: a test the naive writer passes could not tell an atomic writer from
a plain one.
"""

from __future__ import annotations

import builtins
import errno
import json
import math
import os
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd import io


# --------------------------------------------------------------------------- injected failures
class FailingFile:
    """A file whose ``write`` (after writing half of what it was given) or ``flush`` fails."""

    def __init__(self, f, failure: str) -> None:
        self._f, self._failure = f, failure

    def write(self, text: str) -> int:
        if self._failure == "write":
            self._f.write(text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "injected: no space left on device")
        return self._f.write(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        self._f.flush()
        if self._failure == "flush":
            raise OSError(errno.EIO, "injected: flush failed")

    def __getattr__(self, name: str):
        return getattr(self._f, name)

    def __enter__(self) -> FailingFile:
        return self

    def __exit__(self, *exc) -> None:
        self._f.close()


def _injected(*args, **kwargs):
    raise OSError(errno.EIO, "injected: the call failed")


@contextmanager
def failing(monkeypatch, failure: str):
    """Make the next write, flush, fsync or rename fail, for every file opened for writing."""
    real_open = builtins.open

    def open_(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        return FailingFile(f, failure) if any(c in mode for c in "wa+") else f

    with monkeypatch.context() as m:
        if failure in ("write", "flush"):
            m.setattr(builtins, "open", open_)
        elif failure == "fsync":
            m.setattr(os, "fsync", _injected)
        elif failure == "rename":
            m.setattr(os, "replace", _injected)
        yield


def naive_write_json(path, obj) -> None:
    """What io.write_json must not be: it writes the destination in place."""
    with open(path, "w") as f:
        json.dump(io.jsonable(obj), f, indent=1, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())


def naive_write_jsonl(path, records) -> None:
    with open(path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in records)
        f.flush()
        os.fsync(f.fileno())


NAIVE = pytest.mark.xfail(strict=True, raises=AssertionError, reason="a plain write loses it")
FAILURES = ["write", "flush", "fsync", "rename"]


def _params(atomic, naive, failures=FAILURES):
    """(writer, failure) pairs: the atomic writer under every failure, the naive one (expected
    to fail the test) under each but a failed rename, which it has not got."""
    atomic_ = [pytest.param(atomic, f, id=f"{atomic.__name__}-{f}") for f in failures]
    naive_ = [pytest.param(naive, f, id=f"naive-{f}", marks=NAIVE) for f in failures]
    return atomic_ + [p for p in naive_ if p.values[1] != "rename"]


@pytest.mark.parametrize("writer, failure", _params(io.write_json, naive_write_json))
def test_a_failed_json_write_keeps_the_old_file_and_no_temporary(
    writer, failure, tmp_path, monkeypatch
):
    path = tmp_path / "state.json"
    io.write_json(path, {"episode": 1, "G": [0, 1]})
    old = path.read_bytes()
    with failing(monkeypatch, failure), pytest.raises(OSError, match="injected"):
        writer(path, {"episode": 2, "G": list(range(5000))})
    assert path.read_bytes() == old
    assert json.loads(old) == {"episode": 1, "G": [0, 1]}
    assert os.listdir(tmp_path) == ["state.json"]
    # and without a failure the same call replaces the file
    writer(path, {"episode": 2})
    assert io.read_json(path) == {"episode": 2}
    assert os.listdir(tmp_path) == ["state.json"]


@pytest.mark.parametrize("writer, failure", _params(io.write_jsonl, naive_write_jsonl))
def test_a_failed_jsonl_write_keeps_the_old_file_and_no_temporary(
    writer, failure, tmp_path, monkeypatch
):
    path = tmp_path / "log.jsonl"
    io.write_jsonl(path, [{"i": 0}, {"i": 1}])
    with failing(monkeypatch, failure), pytest.raises(OSError, match="injected"):
        writer(path, [{"i": i} for i in range(5000)])
    assert path.read_text() == '{"i": 0}\n{"i": 1}\n'
    assert os.listdir(tmp_path) == ["log.jsonl"]


@pytest.mark.parametrize("failure", FAILURES)
def test_a_failed_truncation_keeps_the_log(failure, tmp_path, monkeypatch):
    path = tmp_path / "log.jsonl"
    text = '{"i": 0}\n{"i": 1}\n{"i": 2}\n'
    path.write_text(text)
    with failing(monkeypatch, failure), pytest.raises(OSError, match="injected"):
        io.truncate_jsonl(path, 1)
    assert path.read_text() == text
    assert os.listdir(tmp_path) == ["log.jsonl"]


@pytest.mark.parametrize("failure", ["write", "flush", "fsync"])
def test_a_failed_append_leaves_the_records_before_it(failure, tmp_path, monkeypatch):
    path = tmp_path / "log.jsonl"
    for i in range(3):
        io.append_jsonl(path, {"i": i, "x": [0.5] * 20})
    with failing(monkeypatch, failure), pytest.raises(OSError, match="injected"):
        io.append_jsonl(path, {"i": 3, "x": [0.25] * 20})
    # at most the new record is torn: readers skip it, resuming cuts it off
    assert [r["i"] for r in io.read_jsonl(path)] in ([0, 1, 2], [0, 1, 2, 3])
    io.truncate_jsonl(path, 3)
    assert [r["i"] for r in io.read_jsonl(path)] == [0, 1, 2]
    assert path.read_text().count("\n") == 3


def _naive_hdf5(path):
    """An HDF5 writer that is not atomic (what io.atomic_hdf5 must not be)."""

    @contextmanager
    def writer(p):
        with h5py.File(p, "w") as f:
            yield f

    return writer(path)


@pytest.mark.parametrize(
    "writer",
    [
        pytest.param(io.atomic_hdf5, id="atomic_hdf5"),
        pytest.param(_naive_hdf5, id="naive", marks=NAIVE),
    ],
)
def test_a_failed_hdf5_write_keeps_the_old_file_and_no_temporary(writer, tmp_path):
    path = tmp_path / "demos.h5"
    with io.atomic_hdf5(path) as f:
        f["x"] = np.arange(3)
    with pytest.raises(RuntimeError, match="halfway"), writer(path) as f:
        f["x"] = np.arange(1000)
        raise RuntimeError("halfway through the file")
    with h5py.File(path, "r") as f:
        assert_array_equal(f["x"][()], np.arange(3))
    assert os.listdir(tmp_path) == ["demos.h5"]


def test_atomic_path_gives_new_files_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        io.write_json(tmp_path / "a.json", {})
    finally:
        os.umask(umask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644  # mkstemp alone gives 0o600


def test_atomic_path_can_keep_the_suffix(tmp_path):
    with io.atomic_path(tmp_path / "clip.gif", keep_suffix=True) as tmp:
        assert tmp.name.startswith(".clip.gif.") and tmp.name.endswith(".tmp.gif")
        tmp.write_bytes(b"GIF89a")
    assert (tmp_path / "clip.gif").read_bytes() == b"GIF89a"
    assert os.listdir(tmp_path) == ["clip.gif"]


# --------------------------------------------------------------------------------- strict JSON
def test_jsonable_writes_non_finite_values_as_null_and_numpy_as_python():
    obj = {
        "a": np.float32(0.5),
        "b": [math.nan, math.inf, -math.inf, 1.0],
        "c": np.array([[1, 2], [3, 4]], dtype=np.int64),
        "d": (np.bool_(True), np.int16(-3)),
        "e": np.array([np.nan, 2.0]),
    }
    out = io.jsonable(obj)
    assert out == {"a": 0.5, "b": [None, None, None, 1.0], "c": [[1, 2], [3, 4]]} | {
        "d": [True, -3],
        "e": [None, 2.0],
    }
    assert type(out["a"]) is float and type(out["c"][0][0]) is int and type(out["d"][0]) is bool
    json.dumps(out, allow_nan=False)  # strict JSON


def test_floats_from_json_reads_null_as_the_writers_meaning():
    assert_array_equal(io.floats_from_json([1.5, None, -2.0]), [1.5, -np.inf, -2.0])
    assert_array_equal(io.floats_from_json([None], null=np.nan), [np.nan])


def test_write_json_refuses_nothing_it_can_spell_and_round_trips(tmp_path):
    obj = {"x": [0.1, 1e-300, 123456789.125], "nested": {"k": [None, True, "s"]}}
    io.write_json(tmp_path / "sub" / "f.json", obj)  # missing folders are created
    assert io.read_json(tmp_path / "sub" / "f.json") == obj


# ------------------------------------------------------------------------------------ readers
@pytest.mark.parametrize(
    "text, message",
    [
        ("", "expected JSON, got nothing"),
        ('{"a": 1,', "expected JSON, got invalid JSON at column 9"),
        ('{\n "a": [1,\n 2,\n', "expected JSON, got invalid JSON at line 4, column 1"),
    ],
)
def test_read_json_names_the_file(text, message, tmp_path):
    path = tmp_path / "state.json"
    path.write_text(text)
    with pytest.raises(ValueError) as exc:
        io.read_json(path)
    assert str(exc.value).startswith(f"{path}: {message}")


def test_read_jsonl_skips_a_torn_last_line_and_names_a_bad_one(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"i": 0}\n{"i": 1}\n{"i": 2, "x": [0.1, 0.')  # the crash tore the last
    assert io.read_jsonl(path) == [{"i": 0}, {"i": 1}]
    path.write_text('{"i": 0}\n\n{"i": 1}')  # a complete last record without its newline
    assert io.read_jsonl(path) == [{"i": 0}, {"i": 1}]
    path.write_text('{"i": 0}\n{"i": \n{"i": 2}\n')
    with pytest.raises(ValueError) as exc:
        io.read_jsonl(path)
    assert str(exc.value).startswith(f"{path}: line 2: expected one JSON record, got invalid")


def test_truncate_jsonl_keeps_complete_lines_and_refuses_a_short_log(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"i": 0}\n{"i": 1}\n{"i": 2}\n{"i": 3')
    io.truncate_jsonl(path, 3)  # only the torn line goes
    assert path.read_text() == '{"i": 0}\n{"i": 1}\n{"i": 2}\n'
    io.truncate_jsonl(path, 1)
    assert path.read_text() == '{"i": 0}\n'
    before = path.stat().st_mtime_ns, path.stat().st_ino
    io.truncate_jsonl(path, 1)  # nothing to drop: not rewritten
    assert (path.stat().st_mtime_ns, path.stat().st_ino) == before
    with pytest.raises(ValueError, match=r"log.jsonl: expected at least 2 complete lines, got 1$"):
        io.truncate_jsonl(path, 2)
    path.write_text('{"i": 0}\n{"i": 1')
    with pytest.raises(ValueError, match="got 1 and a torn one"):
        io.truncate_jsonl(path, 2)
    path.write_text('{"i": 0}\nnot json\n{"i": 2}\n')
    with pytest.raises(ValueError, match=r"log.jsonl: line 2: expected one JSON record"):
        io.truncate_jsonl(path, 3)
    assert path.read_text() == '{"i": 0}\nnot json\n{"i": 2}\n'  # a refused cut changes nothing
    io.truncate_jsonl(tmp_path / "none.jsonl", 0)  # no log and no lines to keep: fine
    assert not (tmp_path / "none.jsonl").exists()


def test_write_jsonl_and_append_agree(tmp_path):
    records = [{"i": i, "v": [i / 3, None]} for i in range(4)]
    io.write_jsonl(tmp_path / "a.jsonl", records)
    for r in records:
        io.append_jsonl(tmp_path / "b.jsonl", r)
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    assert io.read_jsonl(tmp_path / "a.jsonl") == records
    io.write_jsonl(tmp_path / "empty.jsonl", [])
    assert Path(tmp_path / "empty.jsonl").read_text() == ""


def test_hdf5_is_written_in_a_format_whose_structure_is_checksummed(tmp_path):
    # superblock versions 2 and 3 (HDF5 >= 1.8 / 1.10) carry a checksum, and so do the object
    # headers written with them; version 0 (h5py's default) has none: see atomic_hdf5
    path = tmp_path / "a.h5"
    with io.atomic_hdf5(path) as f:
        f["x"] = np.arange(3)
        f.attrs["note"] = "checksummed"
    raw = path.read_bytes()
    assert raw[:8] == b"\x89HDF\r\n\x1a\n"
    assert raw[8] >= 3  # the superblock version byte follows the signature
    assert b"OHDR" in raw  # version 2 object headers start with this signature
