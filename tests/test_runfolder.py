"""Tests of keyframe_lfd.runfolder: a run folder's files written in tmp_path and read back (by
``json`` here, not by the module), the errors that name the file, the test-only crash hook, and
the :class:`RunWriter` that every method records with (into a folder or in memory).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
from pathlib import Path
from typing import Any

import pytest

from keyframe_lfd import runfolder
from keyframe_lfd.provenance import environment
from keyframe_lfd.runfolder import (
    CONFIG,
    CRASH_AT_WRITE,
    FORMAT_VERSION,
    LOG,
    MODELS,
    STATE,
    SUMMARY,
    RunFolder,
    RunWriter,
    load_model,
)


@pytest.fixture(autouse=True)
def no_crash_hook(monkeypatch):
    """No test here inherits a crash hook, nor the write counts of another test."""
    monkeypatch.delenv(CRASH_AT_WRITE, raising=False)
    monkeypatch.setattr(runfolder, "_writes", {})


# ---------------------------------------------------------------------------------- helpers
def read(path: Path) -> Any:
    return json.loads(path.read_text())


def lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


class Model:
    """A saveable model: ``save`` writes its value as JSON."""

    def __init__(self, value: Any) -> None:
        self.value = value

    def save(self, path) -> None:
        Path(path).write_text(json.dumps({"value": self.value}))


@dataclasses.dataclass
class Settings:
    a: int = 1

    def to_dict(self) -> dict[str, Any]:
        return {"a": self.a}


@dataclasses.dataclass
class State:
    """What RunWriter needs of a method's state (improve.RunState, baselines.BaselineState)."""

    config: Settings = dataclasses.field(default_factory=Settings)
    metadata: dict[str, Any] = dataclasses.field(default_factory=lambda: {"skill": "pour"})
    episodes: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    n_log_lines: int = 0
    done: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"a": self.config.a, "n_log_lines": self.n_log_lines, "done": self.done}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> State:
        return cls(Settings(d["a"]), n_log_lines=d["n_log_lines"], done=d["done"])


# -------------------------------------------------------------------------------- the files
def test_a_folder_names_its_files_under_its_path(tmp_path):
    folder = RunFolder(str(tmp_path / "run"))
    assert folder.path == tmp_path / "run"
    assert repr(folder) == f"RunFolder({str(tmp_path / 'run')!r})"
    assert folder.file(CONFIG) == tmp_path / "run" / "config.json"
    assert folder.file(LOG) == tmp_path / "run" / "log.jsonl"
    assert folder.model_path("goal") == tmp_path / "run" / "models" / "goal.json"
    assert (CONFIG, LOG, STATE, SUMMARY, MODELS) == (
        "config.json",
        "log.jsonl",
        "state.json",
        "summary.json",
        "models",
    )


def test_create_writes_the_config_an_empty_log_and_the_models(tmp_path):
    folder = RunFolder(tmp_path / "a" / "run")  # missing parents are made
    folder.create({"skill": "pour", "seed": 3}, {"goal": Model(1), "action_initial": Model([2])})
    config = read(tmp_path / "a" / "run" / "config.json")
    # format_version first, then the given config, then what it ran on (provenance's own)
    assert list(config) == ["format_version", "skill", "seed", "environment"]
    assert config["format_version"] == FORMAT_VERSION == 1
    assert (config["skill"], config["seed"]) == ("pour", 3)
    assert config["environment"] == json.loads(json.dumps(environment()))
    assert (tmp_path / "a" / "run" / "log.jsonl").read_text() == ""
    assert read(tmp_path / "a" / "run" / "models" / "goal.json") == {"value": 1}
    assert read(tmp_path / "a" / "run" / "models" / "action_initial.json") == {"value": [2]}
    assert sorted(p.name for p in (tmp_path / "a" / "run").iterdir()) == [
        "config.json",
        "log.jsonl",
        "models",
    ]


def test_create_without_models_still_makes_the_models_folder(tmp_path):
    RunFolder(tmp_path / "run").create({}, {})
    assert (tmp_path / "run" / "models").is_dir()
    assert list((tmp_path / "run" / "models").iterdir()) == []


def test_create_empties_the_log_of_an_earlier_start(tmp_path):
    folder = RunFolder(tmp_path)
    (tmp_path / "log.jsonl").write_text('{"type": "iteration"}\n')
    folder.create({}, {})
    assert (tmp_path / "log.jsonl").read_text() == ""


def test_appended_records_are_lines_of_the_log_in_order(tmp_path):
    folder = RunFolder(tmp_path)
    folder.create({}, {})
    folder.append({"type": "iteration", "i": 0})
    folder.append({"type": "episode", "e": 1})
    folder.append({"type": "iteration", "i": 1})
    assert (tmp_path / "log.jsonl").read_text().splitlines() == [
        '{"type": "iteration", "i": 0}',
        '{"type": "episode", "e": 1}',
        '{"type": "iteration", "i": 1}',
    ]
    assert folder.log() == lines(tmp_path / "log.jsonl")
    assert folder.iterations() == [{"type": "iteration", "i": 0}, {"type": "iteration", "i": 1}]


def test_truncate_log_keeps_the_first_complete_lines(tmp_path):
    folder = RunFolder(tmp_path)
    (tmp_path / "log.jsonl").write_text('{"i": 0}\n{"i": 1}\n{"i": 2}\n{"i": 3')  # torn last
    folder.truncate_log(2)
    assert (tmp_path / "log.jsonl").read_text() == '{"i": 0}\n{"i": 1}\n'


def test_the_state_is_written_with_the_format_version_and_read_without_it(tmp_path):
    folder = RunFolder(tmp_path)
    assert not folder.has_state()
    folder.write_state({"episode": 2, "G": [1, 0]})
    assert list(read(tmp_path / "state.json").items()) == [
        ("format_version", FORMAT_VERSION),
        ("episode", 2),
        ("G", [1, 0]),
    ]
    assert folder.has_state()
    assert folder.state() == {"episode": 2, "G": [1, 0]}


def test_a_state_from_before_the_format_version_is_read_as_it_is(tmp_path):
    (tmp_path / "state.json").write_text('{"episode": 1}')
    assert RunFolder(tmp_path).state() == {"episode": 1}


def test_has_state_needs_a_state_file_not_a_folder_of_that_name(tmp_path):
    (tmp_path / "state.json").mkdir()
    assert not RunFolder(tmp_path).has_state()


def test_the_summary_is_written_as_given_and_read_back(tmp_path):
    folder = RunFolder(tmp_path)
    summary = {"initial": {"e": 0, "r": 0.1}, "episodes": [{"e": 1, "r": 0.5}], "done": False}
    folder.write_summary(summary)
    assert read(tmp_path / "summary.json") == summary
    assert folder.summary() == summary
    assert folder.episodes() == [{"e": 0, "r": 0.1}, {"e": 1, "r": 0.5}]
    assert folder.curve("r") == [0.1, 0.5]
    assert folder.curve("missing") == [None, None]


def test_the_config_is_read_with_its_format_version(tmp_path):
    (tmp_path / "config.json").write_text('{"format_version": 1, "seed": 2}')
    assert RunFolder(tmp_path).config() == {"format_version": 1, "seed": 2}
    (tmp_path / "config.json").write_text('{"seed": 2}')  # before the field: version 1
    assert RunFolder(tmp_path).config() == {"seed": 2}


def test_save_model_and_load_model_use_models_name_json(tmp_path):
    folder = RunFolder(tmp_path)
    (tmp_path / "models").mkdir()
    folder.save_model(Model("x"), "action_episode_001")
    assert read(tmp_path / "models" / "action_episode_001.json") == {"value": "x"}

    class Loader:
        @classmethod
        def load(cls, path):
            return ("loaded", Path(path))

    loaded = folder.load_model(Loader, "action_episode_001")
    assert loaded == ("loaded", tmp_path / "models" / "action_episode_001.json")


# ---------------------------------------------------------------------------- what is there
def test_is_run_needs_a_summary_with_episodes_and_a_log(tmp_path):
    folder = RunFolder(tmp_path)
    assert not folder.is_run()
    (tmp_path / "summary.json").write_text('{"episodes": []}')
    assert not folder.is_run()  # no log
    (tmp_path / "log.jsonl").write_text("")
    assert folder.is_run()
    (tmp_path / "summary.json").unlink()
    assert not folder.is_run()  # a log alone
    (tmp_path / "summary.json").write_text('{"done": true}')
    assert not folder.is_run()  # a summary without episodes
    for text in ("{not json", "[1, 2]"):
        (tmp_path / "summary.json").write_text(text)
        assert folder.is_run() is False


def test_is_done_is_the_summarys_done(tmp_path):
    folder = RunFolder(tmp_path)
    assert folder.is_done() is False  # no summary
    for text, done in (
        ('{"done": true}', True),
        ('{"done": 1}', True),
        ('{"done": false}', False),
        ('{"episodes": []}', False),
        ("{not json", False),
        ('"done"', False),
    ):
        (tmp_path / "summary.json").write_text(text)
        assert folder.is_done() is done, text


# -------------------------------------------------------------------- what cannot be read
@pytest.mark.parametrize(
    ("text", "kind"),
    [("[1]", "array"), ("3", "int"), ("2.5", "float"), ('"x"', "str"), ("null", "NoneType")],
)
def test_a_file_that_is_not_an_object_is_named_with_what_it_holds(tmp_path, text, kind):
    folder = RunFolder(tmp_path)
    for name, read_it, what in (
        (CONFIG, folder.config, "the config of a run"),
        (STATE, folder.state, "the state of a run"),
        (SUMMARY, folder.summary, "the summary of a run"),
    ):
        (tmp_path / name).write_text(text)
        with pytest.raises(ValueError) as exc:
            read_it()
        assert str(exc.value) == f"{tmp_path / name}: expected {what}, got a JSON {kind}"


def version_error(path: Path, version: str) -> str:
    return (
        f"{path}: expected a run folder of format_version 1 (what this keyframe_lfd reads and "
        f"writes), got format_version {version}: the run was written by another version of "
        f"keyframe_lfd; resume it with that version, or start the run again in another folder"
    )


@pytest.mark.parametrize(("value", "shown"), [("2", "2"), ("true", "True"), ('"1"', "'1'")])
def test_a_config_or_state_of_another_format_version_is_refused(tmp_path, value, shown):
    """true equals 1 in Python, and "1" is not the number: both are refused."""
    folder = RunFolder(tmp_path)
    for name, read_it in ((CONFIG, folder.config), (STATE, folder.state)):
        (tmp_path / name).write_text(f'{{"format_version": {value}, "seed": 1}}')
        with pytest.raises(ValueError) as exc:
            read_it()
        assert str(exc.value) == version_error(tmp_path / name, shown)
        (tmp_path / name).unlink()


def test_check_format_checks_the_config_and_the_state_that_are_there(tmp_path):
    folder = RunFolder(tmp_path)
    folder.check_format()  # nothing there: nothing to refuse
    (tmp_path / "config.json").write_text('{"format_version": 1}')
    (tmp_path / "state.json").write_text("{}")
    folder.check_format()
    (tmp_path / "state.json").write_text('{"format_version": 0}')
    with pytest.raises(ValueError) as exc:
        folder.check_format()
    assert str(exc.value) == version_error(tmp_path / "state.json", "0")
    (tmp_path / "state.json").unlink()
    folder.check_format()  # a config alone
    (tmp_path / "config.json").write_text('{"format_version": 3}')
    with pytest.raises(ValueError) as exc:
        folder.check_format()
    assert str(exc.value) == version_error(tmp_path / "config.json", "3")
    (tmp_path / "config.json").write_text("[]")
    with pytest.raises(ValueError) as exc:
        folder.check_format()
    assert (
        str(exc.value)
        == f"{tmp_path / 'config.json'}: expected the config of a run, got a JSON array"
    )
    (tmp_path / "config.json").unlink()
    (tmp_path / "state.json").write_text("[]")
    with pytest.raises(ValueError) as exc:
        folder.check_format()
    assert (
        str(exc.value)
        == f"{tmp_path / 'state.json'}: expected the state of a run, got a JSON array"
    )


# ------------------------------------------------------------------------------ load_model
def loader(exc: BaseException):
    class Broken:
        @classmethod
        def load(cls, path):
            raise exc

    return Broken


@pytest.mark.parametrize(
    ("exc", "what"),
    [
        (KeyError("means"), "field 'means' missing"),
        (TypeError("n must be an int"), "n must be an int"),
        (AttributeError("no attribute 'x'"), "no attribute 'x'"),
        (IndexError("list index out of range"), "list index out of range"),
        (ValueError("shape (2,) is not (3,)"), "shape (2,) is not (3,)"),
    ],
)
def test_load_model_names_the_file_that_is_not_such_a_model(tmp_path, exc, what):
    path = tmp_path / "goal.json"
    with pytest.raises(ValueError) as raised:
        load_model(loader(exc), path)
    assert str(raised.value) == f"{path}: expected a saved Broken, got {what}"
    assert raised.value.__cause__ is None and raised.value.__suppress_context__


def test_load_model_passes_on_an_error_that_already_names_the_file(tmp_path):
    path = tmp_path / "goal.json"
    exc = ValueError(f"{path}: expected JSON, got nothing")
    with pytest.raises(ValueError) as raised:
        load_model(loader(exc), path)
    assert raised.value is exc


def test_load_model_lets_other_errors_through(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(loader(FileNotFoundError("gone")), tmp_path / "goal.json")


def test_load_model_returns_what_the_class_loads(tmp_path):
    class Loader:
        @classmethod
        def load(cls, path):
            return {"from": path}

    assert load_model(Loader, "x.json") == {"from": "x.json"}


# ---------------------------------------------------------------------------- the crash hook
@pytest.fixture()
def kills(monkeypatch):
    """The process's SIGKILLs, recorded instead of sent."""
    sent = []
    monkeypatch.setattr(runfolder.os, "kill", lambda pid, sig: sent.append((pid, sig)))
    return sent


@pytest.mark.parametrize(("n", "log_then"), [(1, None), (3, "")])
def test_the_crash_hook_kills_just_before_the_write(tmp_path, monkeypatch, n, log_then):
    """At write 1 (create) there is no log yet; at write 3 (the first append) it is still
    empty."""
    folder = RunFolder(tmp_path / "v" / "seed_001")
    seen = []

    def kill(pid, sig):
        log = folder.file(LOG)
        seen.append(log.read_text() if log.exists() else None)

    monkeypatch.setattr(runfolder.os, "kill", kill)
    monkeypatch.setenv(CRASH_AT_WRITE, f"v/seed_001@{n}")
    every_write(folder)
    assert seen == [log_then]


def every_write(folder: RunFolder) -> None:
    """Each of the folder's seven writers once."""
    folder.create({}, {"goal": Model(0)})  # two writes: create, then its save_model
    folder.append({"type": "iteration"})
    folder.truncate_log(1)
    folder.write_state({})
    folder.write_summary({})
    folder.save_model(Model(1), "action_final")


def test_the_crash_hook_kills_the_process_at_the_named_write(tmp_path, monkeypatch, kills):
    for n in range(1, 8):
        monkeypatch.setattr(runfolder, "_writes", {})
        monkeypatch.setenv(CRASH_AT_WRITE, f"v/seed_00{n}@{n}")
        every_write(RunFolder(tmp_path / "v" / f"seed_00{n}"))
        assert kills == [(os.getpid(), signal.SIGKILL)], n
        kills.clear()


def test_the_crash_hook_counts_the_writes_of_its_folder_only(tmp_path, monkeypatch, kills):
    monkeypatch.setenv(CRASH_AT_WRITE, "v/seed_001@3")
    every_write(RunFolder(tmp_path / "v" / "seed_002"))
    every_write(RunFolder(tmp_path / "w" / "seed_001x"))
    assert kills == []
    assert runfolder._writes == {}
    every_write(RunFolder(tmp_path / "w" / "v" / "seed_001"))  # the path ends with the name
    assert kills == [(os.getpid(), signal.SIGKILL)]
    assert runfolder._writes == {"v/seed_001": 7}


def test_the_crash_hook_fires_once(tmp_path, monkeypatch, kills):
    monkeypatch.setenv(CRASH_AT_WRITE, "v/seed_001@2")
    every_write(RunFolder(tmp_path / "v" / "seed_001"))
    every_write(RunFolder(tmp_path / "v" / "seed_001"))
    assert len(kills) == 1


def test_a_run_name_may_hold_an_at_sign(tmp_path, monkeypatch, kills):
    """The count is after the last "@"."""
    monkeypatch.setenv(CRASH_AT_WRITE, "lr@0.1/seed_001@2")
    every_write(RunFolder(tmp_path / "lr@0.1" / "seed_001"))
    assert runfolder._writes == {"lr@0.1/seed_001": 7}
    assert len(kills) == 1


@pytest.mark.parametrize("hook", ["", "@1", "seed_001"])
def test_a_crash_hook_without_a_run_name_counts_nothing(tmp_path, monkeypatch, kills, hook):
    monkeypatch.setenv(CRASH_AT_WRITE, hook)
    every_write(RunFolder(tmp_path / "seed_001"))
    assert (kills, runfolder._writes) == ([], {})


# ------------------------------------------------------------------------------- RunWriter
def test_a_writer_in_memory_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    writer = RunWriter(None)
    assert writer.folder is None
    state = State(episodes=[{"oracle_success_rate": 1.0}])
    writer.start(state, "improve", {"goal": Model(0)})
    writer.log(state, {"type": "iteration", "i": 0})
    writer.log(state, {"type": "episode", "e": 1})
    writer.log(state, {"type": "iteration", "i": 1})
    writer.save_state(state)
    writer.save_model(Model(1), "action_final")
    writer.write_summary(state, extra=1)
    assert list(tmp_path.iterdir()) == []
    assert state.n_log_lines == 3
    assert writer.iterations() == [{"type": "iteration", "i": 0}, {"type": "iteration", "i": 1}]
    with pytest.raises(ValueError) as exc:
        writer.resume(State.from_json, None)
    assert str(exc.value) == "resume=True needs the out_dir of the run to resume"


def test_a_writer_records_the_run_into_its_folder(tmp_path):
    writer = RunWriter(str(tmp_path / "run"))
    assert writer.folder.path == tmp_path / "run"
    state = State(Settings(5), metadata={"skill": "pour", "seed": 2})
    writer.start(state, "baseline", {"goal": Model("g")})
    config = read(tmp_path / "run" / "config.json")
    assert list(config) == ["format_version", "baseline", "skill", "seed", "environment"]
    assert (config["baseline"], config["skill"], config["seed"]) == ({"a": 5}, "pour", 2)
    assert read(tmp_path / "run" / "models" / "goal.json") == {"value": "g"}
    writer.log(state, {"type": "iteration", "i": 0})
    writer.log(state, {"type": "episode", "e": 1})
    assert state.n_log_lines == 2
    assert lines(tmp_path / "run" / "log.jsonl") == [
        {"type": "iteration", "i": 0},
        {"type": "episode", "e": 1},
    ]
    assert writer.iterations() == [{"type": "iteration", "i": 0}]
    writer.save_state(state)
    assert read(tmp_path / "run" / "state.json") == {
        "format_version": 1,
        "a": 5,
        "n_log_lines": 2,
        "done": False,
    }
    writer.save_model(Model("f"), "action_final")
    assert read(tmp_path / "run" / "models" / "action_final.json") == {"value": "f"}


def test_the_iterations_of_a_resumed_run_include_the_earlier_ones(tmp_path):
    """A folder's iterations are its log's, not only those this writer logged."""
    (tmp_path / "log.jsonl").write_text('{"type": "iteration", "i": 0}\n')
    writer = RunWriter(tmp_path)
    writer.log(State(), {"type": "iteration", "i": 1})
    assert writer.iterations() == [{"type": "iteration", "i": 0}, {"type": "iteration", "i": 1}]


def test_the_summary_holds_the_metadata_settings_extra_episodes_and_the_80_percent_marks(
    tmp_path,
):
    """Oracle rates 0.5 | 0.9, 0.7, 0.85, 0.8 (episodes 1-4): first >= 0.8 at episode 1, held
    from episode 3 on (by hand); episode 0 is the initial model."""
    episodes = [
        {"e": 0, "oracle_success_rate": 0.5},
        {"e": 1, "oracle_success_rate": 0.9},
        {"e": 2, "oracle_success_rate": 0.7},
        {"e": 3, "oracle_success_rate": 0.85},
        {"e": 4, "oracle_success_rate": 0.8},
    ]
    state = State(Settings(7), {"skill": "pour", "seed": 1}, episodes, done=True)
    RunWriter(tmp_path).write_summary(state, method="power", wall_time_s=2.5)
    summary = read(tmp_path / "summary.json")
    assert list(summary.items()) == [
        ("skill", "pour"),
        ("seed", 1),
        ("config", {"a": 7}),
        ("method", "power"),
        ("wall_time_s", 2.5),
        ("initial", episodes[0]),
        ("episodes", episodes[1:]),
        ("episode_first_80_oracle", 1),
        ("episode_held_80_oracle", 3),
        ("stopped_early", False),
        ("done", True),
    ]


def test_the_summary_of_a_run_with_no_episode_yet(tmp_path):
    state = State(metadata={}, episodes=[])
    RunWriter(tmp_path).write_summary(state)
    assert read(tmp_path / "summary.json") == {
        "config": {"a": 1},
        "initial": None,
        "episodes": [],
        "episode_first_80_oracle": None,
        "episode_held_80_oracle": None,
        "stopped_early": False,
        "done": False,
    }


def test_the_summary_says_whether_the_run_stopped_early(tmp_path):
    """Episodes without an oracle rate count as below 80%; a state's stopped_early is kept."""
    state = State(episodes=[{"e": 0}, {"e": 1, "oracle_success_rate": 1.0}, {"e": 2}])
    state.stopped_early = 1
    RunWriter(tmp_path).write_summary(state)
    summary = read(tmp_path / "summary.json")
    assert summary["stopped_early"] is True
    assert (summary["episode_first_80_oracle"], summary["episode_held_80_oracle"]) == (1, None)


# ---------------------------------------------------------------------------------- resume
def started(tmp_path: Path, n_log_lines: int = 2) -> RunWriter:
    """A folder whose state counts ``n_log_lines`` lines of a log of three and a torn one."""
    (tmp_path / "log.jsonl").write_text('{"i": 0}\n{"i": 1}\n{"i": 2}\n{"i"')
    (tmp_path / "state.json").write_text(
        json.dumps({"format_version": 1, "a": 4, "n_log_lines": n_log_lines, "done": False})
    )
    return RunWriter(tmp_path)


def test_resume_returns_the_saved_state_and_cuts_the_log_back_to_it(tmp_path):
    state = started(tmp_path).resume(State.from_json, Settings(4))
    assert state == State(Settings(4), n_log_lines=2)
    assert (tmp_path / "log.jsonl").read_text() == '{"i": 0}\n{"i": 1}\n'


def test_resume_without_a_config_does_not_compare_it(tmp_path):
    state = started(tmp_path, n_log_lines=3).resume(State.from_json, None)
    assert state.config == Settings(4)
    assert (tmp_path / "log.jsonl").read_text() == '{"i": 0}\n{"i": 1}\n{"i": 2}\n'


def test_resume_refuses_a_folder_without_a_state(tmp_path):
    (tmp_path / "log.jsonl").write_text("")
    with pytest.raises(ValueError) as exc:
        RunWriter(tmp_path).resume(State.from_json, None)
    assert str(exc.value) == f"resume: no run to resume in {tmp_path} (no state.json)"


def test_resume_refuses_a_state_of_another_format_version(tmp_path):
    (tmp_path / "state.json").write_text('{"format_version": 2}')
    with pytest.raises(ValueError) as exc:
        RunWriter(tmp_path).resume(State.from_json, None)
    assert str(exc.value) == version_error(tmp_path / "state.json", "2")


@pytest.mark.parametrize(
    ("exc", "what"),
    [
        (KeyError("n_log_lines"), "field 'n_log_lines' missing"),
        (TypeError("unexpected field 'x'"), "unexpected field 'x'"),
        (ValueError("a: expected an int, got '1'"), "a: expected an int, got '1'"),
        (AttributeError("'NoneType' has no attribute 'a'"), "'NoneType' has no attribute 'a'"),
    ],
)
def test_resume_names_a_state_that_is_not_a_runs(tmp_path, exc, what):
    """Whatever the method's from_json raises of a state it cannot read is named with the file."""
    seen = []

    def from_json(d):
        seen.append(d)
        raise exc

    (tmp_path / "state.json").write_text('{"format_version": 1, "a": 1}')
    with pytest.raises(ValueError) as raised:
        RunWriter(tmp_path).resume(from_json, None)
    assert (
        str(raised.value) == f"{tmp_path / 'state.json'}: expected the state of a run, got {what}"
    )
    assert raised.value.__cause__ is None and raised.value.__suppress_context__
    assert seen == [{"a": 1}]  # the saved state, without its format_version


def test_resume_lets_other_errors_of_from_json_through(tmp_path):
    (tmp_path / "state.json").write_text("{}")

    def from_json(d):
        raise IndexError("not a state error")

    with pytest.raises(IndexError, match="^not a state error$"):
        RunWriter(tmp_path).resume(from_json, None)


def test_resume_refuses_other_settings_than_the_saved_ones(tmp_path):
    writer = started(tmp_path)
    before = (tmp_path / "log.jsonl").read_text()
    with pytest.raises(ValueError) as exc:
        writer.resume(State.from_json, Settings(5))
    assert str(exc.value) == (
        f"resume: the run in {tmp_path} was started with Settings(a=4), not Settings(a=5)"
    )
    seen = []

    def describe(saved, given):
        seen.append((saved, given))
        return "a=4 (given: a=5)"

    with pytest.raises(ValueError) as exc:
        writer.resume(State.from_json, Settings(5), describe)
    assert str(exc.value) == f"resume: the run in {tmp_path} was started with a=4 (given: a=5)"
    assert seen == [(Settings(4), Settings(5))]
    assert (tmp_path / "log.jsonl").read_text() == before  # refused before cutting the log


def test_resume_refuses_a_state_that_counts_more_lines_than_the_log_has(tmp_path):
    writer = started(tmp_path, n_log_lines=4)
    with pytest.raises(ValueError) as exc:
        writer.resume(State.from_json, None)
    assert str(exc.value) == (
        f"{tmp_path / 'log.jsonl'}: expected at least 4 complete lines, got 3 and a torn one"
    )


# --------------------------------------------------------------------- monitored executions
def _log_with_every_case() -> tuple[list[dict[str, Any]], list[str]]:
    """A log whose records cover every case, and the ids of the judged executions in order,
    written down by hand: sampled executions and evaluations with a verdict and an oracle are
    kept; one without either, an episode without evaluations and other records are not."""
    log = [
        {"type": "iteration", "id": "i1", "g": 1, "oracle": True},
        {"type": "iteration", "id": "i2", "g": None, "oracle": True},  # no verdict
        {"type": "iteration", "id": "i3", "g": 0, "oracle": None},  # no oracle (a real robot)
        {"type": "iteration", "id": "i4", "g": 0, "oracle": False},
        {
            "type": "episode",
            "id": "e1",
            "g": 1,  # an episode's own fields are not an execution
            "oracle": True,
            "evaluation": [
                {"id": "v1", "g": 1, "oracle": False},
                {"id": "v2", "g": None, "oracle": False},
                {"id": "v3", "g": 0, "oracle": True},
            ],
        },
        {"type": "episode", "id": "e2"},  # no evaluations
        {"type": "note", "id": "n1", "g": 1, "oracle": True, "evaluation": [{"id": "v4"}]},
        {"type": "iteration", "id": "i5", "g": 1, "oracle": False},
    ]
    return log, ["i1", "i4", "v1", "v3", "i5"]


def test_the_monitored_executions_are_the_judged_samples_and_evaluations_in_order():
    log, expected = _log_with_every_case()
    got = runfolder.monitored_executions(log)
    assert [it["id"] for it in got] == expected
    assert all(it in log or any(it in r.get("evaluation", []) for r in log) for it in got)
    assert runfolder.monitored_executions([]) == []


def test_a_folder_reads_its_monitored_executions_from_its_log(tmp_path):
    log, expected = _log_with_every_case()
    folder = RunFolder(tmp_path / "run")
    folder.path.mkdir()
    folder.file(LOG).write_text("".join(json.dumps(r) + "\n" for r in log))
    assert [it["id"] for it in folder.monitored()] == expected


# ---------------------------------------------------------------------------- published runs
def _done_run(path: Path) -> RunFolder:
    """A finished run's folder: its config, its summary, a log of one sampled execution and one
    episode evaluated both ways (a -inf log-likelihood written as JSON's null)."""
    folder = RunFolder(path)
    execution = {
        "sample": [[0.123456789123, 0.5, 0.25, 1.0, 0.0, 0.0, 0.0]],
        "object_pose": [0.5, 0.01, 0.1, 1.0, 0.0, 0.0, 0.0],
        "log_likelihood": -1968.6431043294817,
        "g": 1,
        "oracle": True,
        "reason": "lid closed",
        "measured": {"lid_angle_deg": 0.123456789, "hidden_keyframes": [False, True]},
    }
    folder.create({"seed": 3}, {})
    folder.append({"type": "iteration", "episode": 1, "iteration": 1, "r": 0.5, **execution})
    failed = {**execution, "g": 0, "oracle": False, "log_likelihood": None}
    folder.append(
        {
            "type": "episode",
            "episode": 1,
            "coverage": 1.436156610283571e-27,
            "evaluation": [execution, failed],
            "mean_evaluation": [failed],
        }
    )
    folder.write_summary({"done": True, "episodes": [{"episode": 1}]})
    return folder


def test_a_published_run_keeps_what_the_tables_need_to_six_digits(tmp_path):
    import gzip

    run = _done_run(tmp_path / "run")
    out = run.publish(tmp_path / "pub")
    assert [p.name for p in out.path.iterdir()] == ["log.jsonl.gz"]  # one file
    with gzip.open(out.file("log.jsonl.gz"), "rt") as f:  # read here by gzip and json alone
        head, it, ep = (json.loads(line) for line in f)
    # its first record: config.json and summary.json as they were, read back as the files were
    assert head["type"] == "published_run"
    assert head[CONFIG] == json.loads(run.file(CONFIG).read_text()) == out.config()
    assert head[SUMMARY] == {"done": True, "episodes": [{"episode": 1}]} == out.summary()
    assert out.has(CONFIG) and out.has(SUMMARY) and not out.has("state.json")
    assert out.where(CONFIG) == out.file("log.jsonl.gz") and run.where(CONFIG) == run.file(CONFIG)
    assert it["sample"] == [[0.123457, 0.5, 0.25, 1.0, 0.0, 0.0, 0.0]]  # kept, 6 digits
    assert it["log_likelihood"] == -1968.64 and it["episode"] == 1 and it["g"] == 1
    assert it["measured"] == {"lid_angle_deg": 0.123457, "hidden_keyframes": [False, True]}
    assert ep["coverage"] == 1.43616e-27
    # the evaluations: the verdicts, the reason and the measurements, not keyframes or poses
    for key, n in (("evaluation", 2), ("mean_evaluation", 1)):
        assert len(ep[key]) == n
        assert all(
            set(e) == {"log_likelihood", "g", "oracle", "reason", "measured"} for e in ep[key]
        )
    assert [e["oracle"] for e in ep["evaluation"]] == [True, False]
    assert ep["evaluation"][1]["log_likelihood"] is None
    assert out.log() == [it, ep]  # the folder reads its published log
    assert out.is_run() and out.is_done()
    # the same bytes when published again (no time stamp in the archive), and in place
    first = out.file("log.jsonl.gz").read_bytes()
    run.publish(tmp_path / "pub")
    assert out.file("log.jsonl.gz").read_bytes() == first
    out.publish(out.path)
    assert out.file("log.jsonl.gz").read_bytes() == first
    with pytest.raises(ValueError, match="in place would lose its log"):
        run.publish(run.path)  # a full run stays as it is
    assert run.file("log.jsonl").is_file()


def test_publishing_replaces_a_full_log_and_refuses_an_unfinished_run(tmp_path):
    run = _done_run(tmp_path / "run")
    dest = RunFolder(tmp_path / "pub")
    dest.path.mkdir()
    dest.file(LOG).write_text('{"type": "old"}\n')  # published before in the old ways
    dest.file(CONFIG).write_text('{"seed": 1}')
    dest.file(SUMMARY).write_text('{"done": true, "episodes": []}')
    run.publish(dest.path)
    assert [p.name for p in dest.path.iterdir()] == ["log.jsonl.gz"]
    assert dest.log()[0]["type"] == "iteration" and dest.config()["seed"] == 3
    run.write_summary({"done": False, "episodes": []})
    with pytest.raises(ValueError, match="expected a finished run to publish"):
        run.publish(tmp_path / "other")
    assert not (tmp_path / "other").exists()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "log.jsonl.gz").write_bytes(b"not gzip")
    with pytest.raises(ValueError, match="log.jsonl.gz: expected a published run log"):
        RunFolder(tmp_path / "broken").log()


def _gz(path: Path, text: str) -> None:
    import gzip

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(text.encode("utf-8"), mtime=0))


def test_a_published_log_is_a_plain_gzip_member_without_time_or_name(tmp_path):
    """RFC 1952's header: no flags (so no file name), modification time 0, whatever the clock."""
    out = _done_run(tmp_path / "run").publish(tmp_path / "a" / "b" / "pub")  # parents made
    data = out.file("log.jsonl.gz").read_bytes()
    assert data[:3] == b"\x1f\x8b\x08" and data[3] == 0 and data[4:8] == b"\0\0\0\0"


def test_what_a_published_log_holds_and_what_beside_it_wins(tmp_path):
    # a full run's folder with a stray published log (restored beside it): its own files win
    run = _done_run(tmp_path / "run")
    _gz(run.file("log.jsonl.gz"), '{"type": "published_run", "config.json": {"seed": 9}}\n')
    assert run.config()["seed"] == 3 and run.log()[0]["type"] == "iteration"
    # a published run beside a config.json written by hand: the file wins
    pub = run.publish(tmp_path / "pub")
    pub.file(CONFIG).write_text('{"seed": 5}')
    assert pub.config() == {"seed": 5} and pub.summary()["done"] is True
    # a folder with nothing: no config to read, and no published log looked for
    with pytest.raises(FileNotFoundError, match="config.json"):
        RunFolder(tmp_path / "nothing").config()
    # an empty published log: no records, no config, and config() names the file it wanted
    empty = RunFolder(tmp_path / "empty")
    _gz(empty.file("log.jsonl.gz"), "")
    assert empty.log() == [] and not empty.has(CONFIG) and not empty.is_done()
    with pytest.raises(FileNotFoundError, match="config.json"):
        empty.config()
    # a log published before the head, or whose first line is not an object: no config in it
    for first in ('{"type": "iteration"}', "[1, 2]"):
        old = RunFolder(tmp_path / "old")
        _gz(old.file("log.jsonl.gz"), first + "\n")
        assert not old.has(CONFIG) and not old.has(SUMMARY) and len(old.log()) == 1
    # its config read from the first line alone: a log broken further on does not hide it
    cut = RunFolder(tmp_path / "cut")
    _gz(cut.file("log.jsonl.gz"), '{"type": "published_run", "config.json": {"seed": 4}}\n{"ty')
    assert cut.config() == {"seed": 4} and cut.has(CONFIG)
    with pytest.raises(ValueError, match="log.jsonl.gz: expected a published run log"):
        cut.log()
    # a broken one: has() says no, reading it names it
    broken = RunFolder(tmp_path / "broken")
    broken.path.mkdir()
    broken.file("log.jsonl.gz").write_bytes(b"not gzip")
    assert not broken.has(CONFIG)
    with pytest.raises(ValueError, match="log.jsonl.gz: expected a published run log"):
        broken.config()


def test_publishing_refuses_what_its_files_would_not_hold(tmp_path):
    run = _done_run(tmp_path / "run")
    run.file(CONFIG).write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected the config of a run, got a JSON array"):
        run.publish(tmp_path / "pub")
