"""A run folder, the one place that knows its files, and the writer every method records with.

Every run, whatever improves the skill (Algorithm 1 or a black-box search), writes one folder:

============  ===================================================================================
config.json   what the run is (its method's settings, skill, kind, seed, conditions, where the
              demonstrations came from) and what it ran on (:mod:`keyframe_lfd.provenance`)
log.jsonl     one record per execution (``"iteration"``) and per episode (``"episode"``, with its
              evaluation), appended as the run goes
state.json    everything needed to continue the run, rewritten after every step
summary.json  the episode records so far (``initial``: episode 0, the initial model), ``done``
models/       ``goal.json``, ``action_initial.json``, ``action_episode_NNN.json``,
              ``action_final.json``
============  ===================================================================================

A *published* run (:meth:`RunFolder.publish`, what ``docs/results`` commits) is one file,
``log.jsonl.gz`` (:data:`PUBLISHED_LOG`): a first record (:data:`PUBLISHED_HEAD`) holding its
``config.json`` and ``summary.json`` as they were, then the log with what the tables need
(:func:`published_record`), compressed. One file, not three: a thousand runs' small files took
a third more of the disk than their bytes. :meth:`RunFolder.config`, :meth:`RunFolder.summary`
and :meth:`RunFolder.log` read either form, and :meth:`RunFolder.has` says whether a run has
its config or summary in either.

``config.json`` and ``state.json`` carry the folder's ``format_version`` (:data:`FORMAT_VERSION`;
a folder written before the field is of version 1); reading a folder of another version raises a
``ValueError`` naming the file, before anything is written into it.

Every file is written atomically (:mod:`keyframe_lfd.io`). A run killed at any moment restarts
from its last saved state: :meth:`RunWriter.resume` cuts the log back to the lines that state
counts and rewrites the summary from it. This module sits below :mod:`keyframe_lfd.improve` and
:mod:`keyframe_lfd.baselines`, which write through it, and is what
:class:`keyframe_lfd.run.RunFolder` is.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import signal
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, TypeVar

from keyframe_lfd import metrics
from keyframe_lfd.io import (
    append_jsonl,
    atomic_path,
    jsonable,
    read_json,
    read_jsonl,
    truncate_jsonl,
    write_json,
    write_jsonl,
)
from keyframe_lfd.provenance import environment

__all__ = [
    "CONFIG",
    "CRASH_AT_WRITE",
    "FORMAT_VERSION",
    "LOG",
    "MODELS",
    "PUBLISHED_HEAD",
    "PUBLISHED_LOG",
    "STATE",
    "SUMMARY",
    "RunFolder",
    "RunWriter",
    "load_model",
    "monitored_executions",
    "published_record",
]

CONFIG = "config.json"
LOG = "log.jsonl"
PUBLISHED_LOG = "log.jsonl.gz"
#: The ``type`` of a published log's first record: ``{"type": ..., "config.json": {...},
#: "summary.json": {...}}``, the run's two files as they were.
PUBLISHED_HEAD = "published_run"
#: Significant digits of a published log's numbers: micrometres for a keyframe, 1e-6 of a
#: log-likelihood; the rates, verdicts and counts the tables are made of are exact.
PUBLISHED_DIGITS = 6
STATE = "state.json"
SUMMARY = "summary.json"
MODELS = "models"

#: The format of the run folder's files that a run continues from (``config.json``,
#: ``state.json``); raised when they change so that an older release refuses the folder.
FORMAT_VERSION = 1

#: Test-only, off by default: ``"<run name>@<n>"`` (a run name is ``<variant>/seed_NNN``) makes
#: the process kill itself (SIGKILL, as a segfault or the OOM killer would end it) just before
#: its n-th write into the run folder whose path ends with that name. The tests of a crashed
#: experiment worker set it; :func:`keyframe_lfd.experiments.run_in_worker` unsets it in the
#: restarted attempts, so it fires once.
CRASH_AT_WRITE = "KEYFRAME_LFD_TEST_CRASH_AT_WRITE"
_writes: dict[str, int] = {}


def _crash_hook(folder: Path) -> None:
    """Count a write into ``folder``; die at the one :data:`CRASH_AT_WRITE` names."""
    hook = os.environ.get(CRASH_AT_WRITE)
    if not hook:
        return
    name, _, n = hook.rpartition("@")
    if name and folder.as_posix().endswith(name):
        _writes[name] = _writes.get(name, 0) + 1
        if _writes[name] == int(n):
            os.kill(os.getpid(), signal.SIGKILL)


class _Saveable(Protocol):
    def save(self, path: str | os.PathLike) -> None: ...


def _is_published_head(record: Any) -> bool:
    """Whether a published log's record is its :data:`PUBLISHED_HEAD` (config and summary)."""
    return isinstance(record, dict) and record.get("type") == PUBLISHED_HEAD


class RunFolder:
    """The files of one run (see the module docstring); reads them and writes them atomically.

    Parameters
    ----------
    path : path
        The folder (it need not exist yet).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    def file(self, name: str) -> Path:
        """The path of one of the run's files (:data:`CONFIG`, :data:`LOG`, ...)."""
        return self.path / name

    def model_path(self, name: str) -> Path:
        """``models/<name>.json``."""
        return self.path / MODELS / f"{name}.json"

    # ---------------------------------------------------------------------------- what is there
    def has_state(self) -> bool:
        """Whether a run was started here (its ``state.json`` exists)."""
        return self.file(STATE).is_file()

    def has(self, name: str) -> bool:
        """Whether the run has ``name`` (:data:`CONFIG`, :data:`SUMMARY`, ...): its file, or
        (config and summary) a published log's copy."""
        if self.file(name).is_file():
            return True
        try:
            head = self._published_head()
        except ValueError:
            return False
        return head is not None and isinstance(head.get(name), dict)

    def where(self, name: str) -> Path:
        """The file ``name`` is read from: its own, or the published log that holds it."""
        if not self.file(name).is_file() and self.has(name):
            return self.file(PUBLISHED_LOG)
        return self.file(name)

    def has_log(self) -> bool:
        """Whether the folder holds a log, a run's or a published one."""
        return self.file(LOG).is_file() or self.file(PUBLISHED_LOG).is_file()

    def is_run(self) -> bool:
        """Whether the folder holds a run's summary and log (a run to report on)."""
        if not (self.has(SUMMARY) and self.has_log()):
            return False
        try:
            return "episodes" in self.summary()
        except ValueError:
            return False

    def is_done(self) -> bool:
        """Whether the run here finished (its summary says ``done``)."""
        if not self.has(SUMMARY):
            return False
        try:
            return bool(self.summary().get("done"))
        except ValueError:
            return False

    # ----------------------------------------------------------------------------------- reading
    def _published_head(self) -> dict[str, Any] | None:
        """A published log's first record if it is :data:`PUBLISHED_HEAD` (None: no published
        log, a full log beside it, or a log published before the head)."""
        if self.file(LOG).is_file() or not self.file(PUBLISHED_LOG).is_file():
            return None
        first = self._published_records(first_only=True)
        return first[0] if first and _is_published_head(first[0]) else None

    def _published_records(self, first_only: bool = False) -> list[Any]:
        """The published log's records (only its first line's with ``first_only``)."""
        path = self.file(PUBLISHED_LOG)
        try:
            with gzip.open(path, "rt", encoding="utf-8") as f:
                lines = [f.readline()] if first_only else list(f)
            return [json.loads(line) for line in lines if line.strip()]
        except (OSError, EOFError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: expected a published run log, got {exc}") from None

    def _object(self, name: str, what: str) -> dict[str, Any]:
        path = self.file(name)
        head = None if path.is_file() else self._published_head()
        if head is not None and name in head:
            path, d = self.file(PUBLISHED_LOG), head[name]
        else:
            d = read_json(path)
        if not isinstance(d, dict):
            kind = "array" if isinstance(d, list) else type(d).__name__
            raise ValueError(f"{path}: expected {what}, got a JSON {kind}")
        return d

    def _versioned(self, name: str, what: str) -> dict[str, Any]:
        """``name``'s object, checked to be of :data:`FORMAT_VERSION`."""
        d = self._object(name, what)
        version = d.get("format_version", 1)  # folders before the field: version 1
        if isinstance(version, bool) or version != FORMAT_VERSION:
            raise ValueError(
                f"{self.file(name)}: expected a run folder of format_version {FORMAT_VERSION} "
                f"(what this keyframe_lfd reads and writes), got format_version {version!r}: "
                f"the run was written by another version of keyframe_lfd; resume it with that "
                f"version, or start the run again in another folder"
            )
        return d

    def check_format(self) -> None:
        """Raise a ``ValueError`` naming the file if ``config.json`` or ``state.json`` (those
        there are) is of another :data:`FORMAT_VERSION` (or not JSON)."""
        for name, what in ((CONFIG, "the config of a run"), (STATE, "the state of a run")):
            if self.has(name):
                self._versioned(name, what)

    def config(self) -> dict[str, Any]:
        """``config.json`` (with its ``format_version``, if it has one)."""
        return self._versioned(CONFIG, "the config of a run")

    def summary(self) -> dict[str, Any]:
        """``summary.json``."""
        return self._object(SUMMARY, "the summary of a run")

    def state(self) -> dict[str, Any]:
        """``state.json``, without its ``format_version``: what the method saved."""
        d = self._versioned(STATE, "the state of a run")
        d.pop("format_version", None)
        return d

    def log(self) -> list[dict[str, Any]]:
        """The records of ``log.jsonl`` (or of a published run's ``log.jsonl.gz``), in order."""
        if not self.file(LOG).is_file() and self.file(PUBLISHED_LOG).is_file():
            records = self._published_records()
            return records[1:] if records and _is_published_head(records[0]) else records
        return read_jsonl(self.file(LOG))

    def publish(self, dest: str | os.PathLike) -> RunFolder:
        """This finished run in folder ``dest`` as one file, :data:`PUBLISHED_LOG`: its
        ``config.json`` and ``summary.json`` as they are (the :data:`PUBLISHED_HEAD` record),
        then its log (:func:`published_record`); the same bytes for the same run, whenever
        written. Its models, state and videos stay here. ``dest`` may be a published run's own
        folder (published again in place); files of an earlier publication there go.

        Raises
        ------
        ValueError
            The run is not done.
        """
        if not self.is_done():
            raise ValueError(f"{self.path}: expected a finished run to publish, got none")
        out = RunFolder(dest)
        if out.path.resolve() == self.path.resolve() and self.file(LOG).is_file():
            raise ValueError(f"{self.path}: publishing a full run in place would lose its log")
        head = {"type": PUBLISHED_HEAD, CONFIG: self._object(CONFIG, "the config of a run")}
        head[SUMMARY] = self.summary()
        records = [jsonable(head), *(jsonable(published_record(r)) for r in self.log())]
        text = "".join(json.dumps(r, allow_nan=False) + "\n" for r in records).encode("utf-8")
        out.path.mkdir(parents=True, exist_ok=True)
        with atomic_path(out.file(PUBLISHED_LOG)) as tmp, open(tmp, "wb") as raw:
            with gzip.GzipFile(filename="", fileobj=raw, mode="wb", mtime=0) as f:
                f.write(text)  # mtime 0, no file name: the bytes depend on the records alone
            raw.flush()
            os.fsync(raw.fileno())
        for name in (LOG, CONFIG, SUMMARY):  # a folder published before: the one file only
            if out.file(name).is_file():
                out.file(name).unlink()
        return out

    def iterations(self) -> list[dict[str, Any]]:
        """The log's execution records (``"iteration"``)."""
        return [r for r in self.log() if r.get("type") == "iteration"]

    def monitored(self) -> list[dict[str, Any]]:
        """The log's judged executions (:func:`monitored_executions`)."""
        return monitored_executions(self.log())

    def episodes(self) -> list[dict[str, Any]]:
        """The summary's episode records, episode 0 (the initial model) first."""
        return metrics.episodes(self.summary())

    def curve(self, key: str) -> list[Any]:
        """One quantity per episode (:func:`keyframe_lfd.metrics.curve`)."""
        return metrics.curve(self.summary(), key)

    def load_model(self, cls: Any, name: str) -> Any:
        """``cls.load(models/<name>.json)`` (:func:`load_model`)."""
        return load_model(cls, self.model_path(name))

    # ----------------------------------------------------------------------------------- writing
    def create(self, config: Mapping[str, Any], models: Mapping[str, _Saveable]) -> None:
        """A new run: the folder, ``config.json`` (with what it runs on), an empty log, and
        ``models/<name>.json`` of each of ``models``."""
        _crash_hook(self.path)
        (self.path / MODELS).mkdir(parents=True, exist_ok=True)
        config = {"format_version": FORMAT_VERSION, **config, "environment": environment()}
        write_json(self.file(CONFIG), config)
        write_jsonl(self.file(LOG), [])
        for name, model in models.items():
            self.save_model(model, name)

    def append(self, record: Mapping[str, Any]) -> None:
        """Append one record to the log."""
        _crash_hook(self.path)
        append_jsonl(self.file(LOG), dict(record))

    def truncate_log(self, n: int) -> None:
        """Keep the first ``n`` complete lines of the log."""
        _crash_hook(self.path)
        truncate_jsonl(self.file(LOG), n)

    def write_state(self, state: Mapping[str, Any]) -> None:
        _crash_hook(self.path)
        write_json(self.file(STATE), {"format_version": FORMAT_VERSION, **state})

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        _crash_hook(self.path)
        write_json(self.file(SUMMARY), summary)

    def save_model(self, model: _Saveable, name: str) -> None:
        _crash_hook(self.path)
        model.save(self.model_path(name))


#: What a published log keeps of each evaluation execution: what the tables count (the
#: oracle, the verdict, its log-likelihood, the reason and the measurements), not the executed
#: keyframes or the object pose (10 or 20 per episode; the sampled executions keep theirs).
PUBLISHED_EVALUATION_FIELDS = ("log_likelihood", "g", "oracle", "reason", "measured")


def published_record(record: Mapping[str, Any], digits: int = PUBLISHED_DIGITS) -> dict[str, Any]:
    """A log record as a published log keeps it: an episode's evaluation executions with
    :data:`PUBLISHED_EVALUATION_FIELDS` only, and every number to ``digits`` significant
    digits (integers, booleans and non-finite numbers as they are)."""
    out = dict(record)
    for key in EVALUATION_RECORDS:
        if key in out:
            out[key] = [
                {k: v for k, v in it.items() if k in PUBLISHED_EVALUATION_FIELDS} for it in out[key]
            ]
    return _rounded(out, digits)


def _rounded(x: Any, digits: int) -> Any:
    if isinstance(x, float):
        return float(f"{x:.{digits}g}") if math.isfinite(x) else x
    if isinstance(x, list):
        return [_rounded(v, digits) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    return x


def monitored_executions(records: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Every execution of a run's log that the goal model judged and the oracle scored: its
    sampled executions (``"iteration"`` records) and each episode's evaluations (the
    configured one, ``"evaluation"``, then the other of ``"both"``: ``"sample_evaluation"`` or
    ``"mean_evaluation"``), in order.

    An execution without a verdict ``g`` or an ``oracle`` (a real robot's, say) is left out."""
    out = []
    for rec in records:
        if rec.get("type") == "iteration":
            items = [rec]
        else:
            items = [it for key in EVALUATION_RECORDS for it in rec.get(key, [])]
        out += [it for it in items if it.get("oracle") is not None and it.get("g") is not None]
    return out


#: The lists of executions an episode record of a log may hold: its configured evaluation's,
#: and with ``evaluation="both"`` the other one's.
EVALUATION_RECORDS = ("evaluation", "sample_evaluation", "mean_evaluation")


def load_model(cls: Any, path: str | os.PathLike) -> Any:
    """``cls.load(path)``, a file that is not such a model reported as a ``ValueError`` naming
    it (a missing field, a wrong type)."""
    try:
        return cls.load(path)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(path) in str(exc):
            raise  # read_json's: it names the file
        what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: expected a saved {cls.__name__}, got {what}") from None


class _State(Protocol):
    """What a method's run state offers :class:`RunWriter` (``improve.RunState``,
    ``baselines.BaselineState``)."""

    config: Any
    metadata: dict[str, Any]
    episodes: list[dict[str, Any]]
    n_log_lines: int
    done: bool

    def to_json(self) -> dict[str, Any]: ...


S = TypeVar("S", bound=_State)


class RunWriter:
    """Records a run as it goes: into a :class:`RunFolder`, or in memory only (``out_dir=None``).

    Parameters
    ----------
    out_dir : path or None
    """

    def __init__(self, out_dir: str | os.PathLike | None) -> None:
        self.folder = RunFolder(out_dir) if out_dir is not None else None
        self._records: list[dict[str, Any]] = []

    def start(self, state: _State, config_key: str, models: Mapping[str, _Saveable]) -> None:
        """A new run: ``config.json`` holds the method's settings under ``config_key`` and the
        state's metadata; the initial models are saved."""
        if self.folder is not None:
            config = {config_key: state.config.to_dict(), **state.metadata}
            self.folder.create(config, models)

    def resume(
        self,
        from_json: Callable[[dict[str, Any]], S],
        config: Any | None,
        describe: Callable[[Any, Any], str] | None = None,
    ) -> S:
        """The saved state, the folder brought back to it.

        The log is cut back to the lines the state counts (a line appended after the last saved
        state, or torn by a crash, goes) and the summary is rewritten from the state.

        Parameters
        ----------
        from_json : callable
            Builds the state from ``state.json``'s object.
        config : optional
            The method's settings the caller expects; must equal the saved ones.
        describe : callable, optional
            ``describe(saved, given) -> str``: what differs, for the error message.

        Raises
        ------
        ValueError
            No folder, no saved run in it, a ``state.json`` that is not a run's state, or a
            ``config`` that differs from the saved one (each named).
        """
        if self.folder is None:
            raise ValueError("resume=True needs the out_dir of the run to resume")
        path = self.folder.file(STATE)
        if not path.exists():
            raise ValueError(f"resume: no run to resume in {self.folder.path} (no {STATE})")
        saved = self.folder.state()
        try:
            state = from_json(saved)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{path}: expected the state of a run, got {what}") from None
        if config is not None and config != state.config:
            diff = describe(state.config, config) if describe else f"{state.config}, not {config}"
            raise ValueError(f"resume: the run in {self.folder.path} was started with {diff}")
        self.folder.truncate_log(state.n_log_lines)
        return state

    def log(self, state: _State, record: dict[str, Any]) -> None:
        """Append a record to the log (and count it in the state)."""
        self._records.append(record)
        if self.folder is not None:
            self.folder.append(record)
        state.n_log_lines += 1

    def save_state(self, state: _State) -> None:
        if self.folder is not None:
            self.folder.write_state(state.to_json())

    def save_model(self, model: _Saveable, name: str) -> None:
        if self.folder is not None:
            self.folder.save_model(model, name)

    def write_summary(self, state: _State, **extra: Any) -> None:
        """``summary.json``: the metadata, the settings, ``extra``, the episodes, the first and
        the held episode of the oracle's evaluations at >= 80% (:mod:`keyframe_lfd.metrics`),
        ``done``."""
        if self.folder is not None:
            oracle = [e.get("oracle_success_rate") for e in state.episodes]
            self.folder.write_summary(
                {
                    **state.metadata,
                    "config": state.config.to_dict(),
                    **extra,
                    "initial": state.episodes[0] if state.episodes else None,
                    "episodes": state.episodes[1:],
                    "episode_first_80_oracle": metrics.episodes_to_reach(oracle),
                    "episode_held_80_oracle": metrics.episode_held(oracle),
                    "stopped_early": bool(getattr(state, "stopped_early", False)),
                    "done": state.done,
                }
            )

    def iterations(self) -> list[dict[str, Any]]:
        """The execution records of the whole run (a resumed run's earlier ones included)."""
        if self.folder is not None:
            return self.folder.iterations()
        return [r for r in self._records if r["type"] == "iteration"]
