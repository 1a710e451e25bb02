"""Tests of keyframe_lfd.backends: the registry, and a third backend that runs through the run
layer and the command line with no change to either (the push task of test_improve)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd import backends, cli
from keyframe_lfd.backends import backend_of, get_backend, register, split_skill, unregister
from keyframe_lfd.environment import Demonstration
from keyframe_lfd.geometry import to_robot_frame
from keyframe_lfd.improve import ImproveConfig
from keyframe_lfd.layout import POSE
from keyframe_lfd.models import GoalModel
from keyframe_lfd.run import SIMULATION, Conditions, RunFolder, RunSpec, run_one
from keyframe_lfd.settings import parse_fields
from test_improve import GOAL_DIM, PushEnv, demo


# ------------------------------------------------------------------------------------ registry
def test_a_skill_names_its_backend_before_a_colon_and_the_simulation_by_default():
    assert split_skill("close-box") == ("sim", "close-box")
    assert split_skill("metaworld:box-close-v3") == ("metaworld", "box-close-v3")
    assert split_skill("a:b:c") == ("a", "b:c")
    for bad in ("", None, 3):
        with pytest.raises(ValueError, match="skill: expected a name"):
            split_skill(bad)


def test_the_two_backends_are_registered_the_default_first():
    assert backends.backends()[0] == "sim" and "metaworld" in backends.backends()
    assert backend_of("pour") is get_backend("sim")  # made once, on first use
    assert isinstance(get_backend("sim"), backends.Backend)


def test_an_unknown_backend_is_refused_naming_the_registered_ones():
    with pytest.raises(ValueError) as exc:
        backend_of("nowhere:close-box")
    assert str(exc.value) == (
        f"expected one of the backends {list(backends.backends())}, got 'nowhere'"
    )
    with pytest.raises(ValueError, match="expected one of the backends"):
        RunSpec("nowhere:close-box")


@pytest.mark.parametrize("name", ["", "a:b", None])
def test_a_backend_name_is_a_word_without_a_colon(name):
    with pytest.raises(ValueError, match="expected a non-empty name without ':'"):
        register(name, "x:y")


def test_a_name_taken_or_an_entry_point_without_an_attribute_is_refused():
    with pytest.raises(ValueError, match="a backend 'sim' is registered already"):
        register("sim", "my.module:Backend")
    with pytest.raises(ValueError, match="expected an entry point 'module:attribute'"):
        register("elsewhere", "my.module")
    assert "elsewhere" not in backends.backends()


def test_an_entry_point_is_imported_on_first_use(monkeypatch):
    monkeypatch.setattr(backends, "_ENTRIES", dict(backends._ENTRIES))
    register("push2", "test_backends:PushBackend")
    assert backends._ENTRIES["push2"] == "test_backends:PushBackend"  # not imported yet
    assert isinstance(get_backend("push2"), PushBackend)
    assert isinstance(backends._ENTRIES["push2"], PushBackend)


def test_the_simulation_takes_no_settings_and_films_its_own_views():
    sim = get_backend("sim")
    assert sim.settings("pour", {}) is None and sim.parse_settings("") == {}
    with pytest.raises(ValueError, match="the simulation's skills take none"):
        sim.settings("pour", {"bias": 0.05})
    with pytest.raises(ValueError, match="the simulation's skills take none"):
        sim.parse_settings("bias=0.05")
    assert sim.layout("pour") == POSE and sim.topology("close-box") == "ergodic"
    assert sim.kinds("close-box") == ("good", "bad", "bad-robot")
    assert "close-box" in sim.skills_help and "pour: good, bad" in sim.kinds_help


# ------------------------------------------------------------------------------ a third backend
@dataclass(frozen=True)
class PushSettings:
    """The push task's one setting: how far the object frame's x the demonstrations push, m."""

    push_x: float = 0.05


class PushBackend:
    """test_improve's push task as a backend of its own: a 2-keyframe pose skill whose teacher
    pushes to ``push_x`` (0.05 m succeeds; below 0.03 m fails)."""

    skills_help = "push:point (a point pushed past 3 cm)"
    kinds_help = "push:point: good"
    camera = None
    rerun = False

    def check_skill(self, skill):
        if skill != "push:point":
            raise ValueError(f"expected push:point, got {skill!r}")

    def kinds(self, skill):
        return ("good",)

    def layout(self, skill):
        return POSE

    def topology(self, skill):
        return "ergodic"

    def settings(self, skill, changes):
        return PushSettings(**dict(changes or {}))

    def parse_settings(self, text):
        return parse_fields(text, PushSettings, "settings")

    def check_conditions(self, skill, conditions):
        if conditions != SIMULATION:
            raise ValueError(f"{skill}: no robot conditions")

    def make_env(self, skill, conditions, settings, camera):
        env = PushEnv()
        env.push_x = settings.push_x
        env.close = lambda: None
        return env

    def teacher_demos(self, skill, kind, n, rng, env, conditions):
        out = []
        for _ in range(n):
            pose = env.reset(rng)
            X = demo(rng, env.push_x)
            ex = env.execute(to_robot_frame(X, pose))
            out.append(
                Demonstration(
                    skill=skill,
                    kind=kind,
                    action_keyframes=X,
                    ee_poses=to_robot_frame(X, pose),
                    goal_keyframes=ex.observations,
                    object_pose=pose,
                    rgb=np.zeros((0, 0, 0, 3), dtype=np.uint8),  # no camera
                    depth=np.zeros((0, 0, 0), dtype=np.float32),
                    K=np.eye(3),
                    T_cam=np.eye(4),
                    success=ex.success,
                )
            )
        return out

    def outcome_bins(self, skill):
        return None

    def record(self, skill, settings):
        return {"push": dataclasses.asdict(settings)}

    def recorded_changes(self, config):
        saved = config.get("push") or {}
        return {k: v for k, v in saved.items() if v != getattr(PushSettings(), k)}

    def record_rows(self, config):
        return [("push settings", json.dumps(config.get("push")))]

    def film(self, env, keyframes_robot, path, fps):
        from keyframe_lfd.sim.video import save_video

        ex = env.execute(keyframes_robot)
        save_video([np.zeros((8, 8, 3), np.uint8)] * 2, path, fps=fps or 10.0)
        return ex


@pytest.fixture()
def push_backend():
    register("push", PushBackend())
    yield
    unregister("push")


SMALL = {"n_episodes": 2, "n_iterations": 3, "n_eval": 2}


def test_a_third_backends_run_goes_through_the_run_layer(push_backend, tmp_path):
    spec = RunSpec("push:point", "good", 3, ImproveConfig(**SMALL), settings={"push_x": 0.04})
    summary = run_one(spec, tmp_path / "run")
    assert summary["done"] and len(summary["episodes"]) == SMALL["n_episodes"]
    config = RunFolder(tmp_path / "run").config()
    assert config["push"] == {"push_x": 0.04} and config["skill"] == "push:point"
    back = RunSpec.from_config(config)
    assert back.settings == {"push_x": 0.04} and back == spec
    # its demonstrations are its teacher's: GOAL_DIM features, the keyframes it pushed
    goal = RunFolder(tmp_path / "run").load_model(GoalModel, "goal")
    assert goal.hmm.means_.shape[1] == GOAL_DIM
    again = run_one(spec, tmp_path / "run")  # a finished run is reused
    assert again["reused"] is True
    other = dataclasses.replace(spec, settings={"push_x": 0.06})
    with pytest.raises(ValueError, match=r"a run with the push:point settings \{'push_x': 0.04\}"):
        run_one(other, tmp_path / "run")
    with pytest.raises(ValueError, match="push:point: no robot conditions"):
        run_one(dataclasses.replace(spec, conditions=Conditions(robot="compliant")), tmp_path / "b")


def test_a_third_backends_skill_is_improved_from_the_command_line(push_backend, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["improve", "--skill", "push:point", "--kind", "good", "--episodes", "1"]
    argv += ["--iterations", "2", "--n-eval", "2", "--settings", "push_x=0.045"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "push:point: oracle success" in printed
    assert json.loads((out / "config.json").read_text())["push"] == {"push_x": 0.045}
    assert (out / "before.gif").is_file() and (out / "after.gif").is_file()
    assert (out / "report.html").is_file()
    # its kinds are its own: the simulation's bad is refused for it
    assert cli.main([*argv[:4], "bad", "--out", str(tmp_path / "x")]) == 2
    assert "--kind for push:point must be one of ('good',)" in capsys.readouterr().err


def test_a_third_backends_demonstrations_are_written_by_the_command_line(push_backend, tmp_path):
    from keyframe_lfd.dataset import load

    path = tmp_path / "push.h5"
    argv = ["demo", "--skill", "push:point", "--kind", "good", "-n", "3", "--out", str(path)]
    assert cli.main(argv) == 0
    demos = load(path).demos
    assert len(demos) == 3 and {d.skill for d in demos} == {"push:point"}
    assert_array_equal(demos[0].action_keyframes.shape, (2, 7))


def test_an_installed_package_registers_its_backend_through_its_entry_points(monkeypatch):
    from importlib.metadata import EntryPoint

    monkeypatch.setattr(backends, "_ENTRIES", dict(backends._ENTRIES))
    found = [EntryPoint("push3", "test_backends:PushBackend", backends.ENTRY_POINTS)]
    monkeypatch.setattr(
        "importlib.metadata.entry_points",
        lambda group: found if group == backends.ENTRY_POINTS else [],
    )
    assert "push3" in backends.backends()
    assert isinstance(backend_of("push3:point"), PushBackend)
    # a name registered here wins over a package's of the same name
    found.append(EntryPoint("sim", "elsewhere:Backend", backends.ENTRY_POINTS))
    assert backend_of("pour") is get_backend("sim") and backends.backends()[0] == "sim"
