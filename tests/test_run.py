"""Tests of keyframe_lfd.run: conditions, seeds, specs, and every method's run folder in the
cheap fake world of test_improve (start, kill at a write, resume: the uninterrupted run's files).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd import run
from keyframe_lfd.baselines import BaselineConfig
from keyframe_lfd.improve import ImproveConfig
from keyframe_lfd.run import (
    METHODS,
    ROBOT,
    SIMULATION,
    Conditions,
    RunSpec,
    method_config,
    run_one,
    seed_streams,
)
from test_cli import fake_setup, files
from test_improve import Crash, PushEnv, WriteFaults


# ------------------------------------------------------------------------------------ conditions
def test_the_simulation_conditions_are_the_simulators_defaults():
    """Conditions.env() names SimConfig fields, and the simulation's are SimConfig's defaults."""
    from keyframe_lfd.sim import SimConfig
    from keyframe_lfd.sim.control import ROBOTS

    sim_fields = {f.name: f.default for f in dataclasses.fields(SimConfig)}
    env = SIMULATION.env()
    assert env and all(sim_fields[k] == v for k, v in env.items())
    assert set(ROBOT.env()) == set(env)
    assert {f.name for f in dataclasses.fields(Conditions)} - set(env) == {"teacher_scale"}
    assert SIMULATION.replace(robot=ROBOTS[1]).robot == ROBOTS[1]


def test_conditions_parse_and_refuse_what_they_do_not_know():
    c = Conditions.parse("robot=compliant, teacher_scale=2,self_filter=true")
    assert c == {"robot": "compliant", "teacher_scale": 2.0, "self_filter": True}
    assert ROBOT.replace(**c) == Conditions("compliant", True, True, 2.0)
    for text, match in (
        ("arm=stiff", "unknown 'arm'"),
        ("robot", "KEY=VALUE"),
        ("self_filter=yes", "true or false"),
        ("teacher_scale=x", "a number"),
    ):
        with pytest.raises(ValueError, match=match):
            Conditions.parse(text)
    with pytest.raises(ValueError, match=r"robot: expected one of \('stiff', 'compliant'\)"):
        SIMULATION.replace(robot="soft")
    with pytest.raises(ValueError, match="teacher_scale: expected a finite number > 0"):
        Conditions(teacher_scale=0.0)
    assert ROBOT.describe() == "compliant arm, self-filter, perceived object frame"


# ------------------------------------------------------------------------------------------ seeds
def test_seed_streams_are_the_seed_sequences_children():
    for seed in (0, 1, 7):
        children = np.random.SeedSequence(seed).spawn(3)
        for stream, child in zip(seed_streams(seed), children, strict=True):
            assert stream.random() == np.random.default_rng(child).random()
    draws = {seed: [g.random() for g in seed_streams(seed)] for seed in (0, 1)}
    assert len(set(draws[0])) == 3  # three different streams of one seed
    assert not set(draws[0]) & set(draws[1])  # another seed, other streams
    with pytest.raises(ValueError, match="seed: expected an integer >= 0"):
        seed_streams(-1)


# ------------------------------------------------------------------------------------------ specs
def test_method_config_builds_each_methods_settings():
    assert method_config("alg1", alpha=1.0) == ImproveConfig(alpha=1.0)
    assert method_config("failure-aware") == ImproveConfig(use_failures=True)
    power = method_config("power", n_episodes=3, n_iterations=4, n_eval=2)
    assert power == BaselineConfig("power", n_updates=3, n_rollouts=4, n_eval=2)
    assert method_config("cma-es", reward="clipped").n_updates == ImproveConfig().n_episodes
    with pytest.raises(ValueError, match=r"\['alpha'\]: not settings of the search pi-bb"):
        method_config("pi-bb", alpha=1.0)
    with pytest.raises(ValueError, match=r"\['reward'\]: not settings of Algorithm 1"):
        method_config("alg1", reward="binary")
    with pytest.raises(ValueError, match="method: expected one of"):
        method_config("reinforce")


@pytest.mark.parametrize("method", METHODS)
def test_a_spec_is_read_back_from_its_run_folders_config(method):
    spec = RunSpec(
        "pour", "bad", 4, method_config(method, n_episodes=2), ROBOT, variant="v", experiment="x"
    )
    assert spec.method == method
    config = {
        ("improve" if method in ("alg1", "failure-aware") else "baseline"): spec.config.to_dict()
    }
    assert RunSpec.from_config({**config, **spec.metadata()}) == spec
    with pytest.raises(ValueError, match="config.json: expected seed of type int, got '4'"):
        RunSpec.from_config({**config, **spec.metadata(), "seed": "4"})


# --------------------------------------------------------------------- runs in the fake world
@pytest.fixture()
def fake_world(monkeypatch):
    import keyframe_lfd.sim

    monkeypatch.setattr(keyframe_lfd.sim, "make_env", lambda skill, **kw: PushEnv())
    monkeypatch.setattr(run, "prepare_skill", fake_setup)


def small_spec(method: str, seed: int = 3) -> RunSpec:
    settings = {"n_episodes": 2, "n_iterations": 3, "n_eval": 2}
    if method in ("alg1", "failure-aware"):
        settings.update(window=4, k=2, n_restarts=1)
    return RunSpec("close-box", "bad", seed, method_config(method, **settings))


def log(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("method", METHODS)
def test_every_method_resumes_a_killed_run_to_the_uninterrupted_one(
    method, fake_world, tmp_path, monkeypatch
):
    spec = small_spec(method)
    summary = run_one(spec, tmp_path / "reference")
    assert summary["done"] and summary["method"] == method and summary["wall_time_s"] > 0
    assert run_one(spec, tmp_path / "reference")["reused"]  # a finished run is not rerun
    reference = files(tmp_path / "reference")
    n_writes = 0
    with monkeypatch.context() as m:  # count the writes of the uninterrupted run
        counter = WriteFaults(m)
        run_one(spec, tmp_path / "counted")
        n_writes = counter.n
    assert n_writes > 10
    for crash_at in (3, n_writes // 2, n_writes - 1):
        out = tmp_path / f"killed_{crash_at}"
        with monkeypatch.context() as m:
            WriteFaults(m, crash_at=crash_at, mode="torn")
            with pytest.raises(Crash):
                run_one(spec, out)
        run_one(spec, out)  # resumes
        assert files(out) == reference, crash_at


@pytest.mark.parametrize("method", ["alg1", "power"])
def test_two_seeds_give_two_runs(method, fake_world, tmp_path):
    """The seed reaches the run (its algorithm stream): another seed, another log."""
    a = run_one(small_spec(method, seed=1), tmp_path / "a")
    b = run_one(small_spec(method, seed=2), tmp_path / "b")
    assert (a["seed"], b["seed"]) == (1, 2)
    la, lb = log(tmp_path / "a"), log(tmp_path / "b")
    assert [r["object_pose"] for r in la if r["type"] == "iteration"] != [
        r["object_pose"] for r in lb if r["type"] == "iteration"
    ]
    run_one(small_spec(method, seed=1), tmp_path / "a again")
    assert log(tmp_path / "a again") == la


@pytest.mark.parametrize("method", ["alg1", "power"])
def test_run_one_gives_the_method_the_algorithm_stream(method, fake_world, tmp_path, monkeypatch):
    """The generator a method draws from is child 1 of the seed's SeedSequence (the algorithm
    stream), not the teacher's (0) or the view's (2): its first draws, computed by numpy alone."""
    seen = {}

    class Seen(Exception):
        pass

    def capture(*args, rng, **kwargs):
        seen["draws"] = rng.random(4)
        raise Seen

    monkeypatch.setattr(run, "self_improve", capture)
    monkeypatch.setattr(run, "run_baseline", capture)
    with pytest.raises(Seen):
        run_one(small_spec(method, seed=5), tmp_path / "run")
    children = np.random.SeedSequence(5).spawn(3)
    assert_array_equal(seen["draws"], np.random.default_rng(children[1]).random(4))


def test_run_one_refuses_what_the_folder_contradicts(fake_world, tmp_path):
    spec = small_spec("alg1")
    with pytest.raises(ValueError, match="no run to resume"):
        run_one(spec, tmp_path / "none", resume=True)
    run_one(spec, tmp_path / "done")
    with pytest.raises(ValueError, match="holds a finished run"):
        run_one(spec, tmp_path / "done", resume=False)
    (tmp_path / "started").mkdir()
    (tmp_path / "started" / "state.json").write_text("{}")
    with pytest.raises(ValueError, match="holds an unfinished run"):
        run_one(spec, tmp_path / "started", resume=False)
    other = dataclasses.replace(spec, seed=4)
    with pytest.raises(ValueError, match="is close-box bad seed 3, not close-box bad seed 4"):
        # a folder left unfinished by another seed is not continued with this one
        killed = tmp_path / "done"
        (killed / "summary.json").write_text(
            (killed / "summary.json").read_text().replace('"done": true', '"done": false')
        )
        run_one(other, killed)
    # nor by another kind of demonstrations or another skill with the same seed
    for changed, says in (
        ({"kind": "good"}, "close-box good seed 3"),
        ({"skill": "pour"}, "pour bad"),
    ):
        with pytest.raises(ValueError, match=f"is close-box bad seed 3, not {says}"):
            run_one(dataclasses.replace(spec, **changed), tmp_path / "done")


def test_every_entry_point_names_a_skill_that_is_not_registered(tmp_path, capsys):
    import gymnasium

    import keyframe_lfd.gym as kgym
    from keyframe_lfd.cli import main

    named = re.escape("expected skill in ('close-box', 'pour'")  # and those registered later
    with pytest.raises(ValueError, match=named + r".*got 'juggle'"):
        RunSpec("juggle")
    config = {"skill": "juggle", "kind": "bad", "seed": 0, "improve": {}}
    with pytest.raises(ValueError, match=r"^config.json: " + named):
        RunSpec.from_config(config)
    with pytest.raises(ValueError, match=named):
        run.prepare_skill("juggle")
    with pytest.raises(ValueError, match=named):
        kgym.KeyframeEnv("juggle")
    with pytest.raises(ValueError, match=named):
        gymnasium.make("keyframe_lfd/CloseBox-v0", skill="juggle")
    with pytest.raises(ValueError, match=named):
        kgym.teacher_goal_model("juggle")
    for command in ("improve", "demo", "evaluate", "render"):
        with pytest.raises(SystemExit) as exc:
            main([command, "--skill", "juggle", "--out", str(tmp_path / "x")])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert re.search("argument --skill: " + named + r".*got 'juggle'", err), err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_run_of_another_simulated_world_is_neither_reused_nor_continued(fake_world, tmp_path):
    from keyframe_lfd.sim import WORLD_VERSION

    spec = small_spec("alg1")
    out = tmp_path / "run"
    run_one(spec, out)
    config = json.loads((out / "config.json").read_text())
    assert config["world"] == WORLD_VERSION
    assert run_one(spec, out)["reused"]
    del config["world"]  # a run from before worlds were recorded: world 1
    (out / "config.json").write_text(json.dumps(config))
    before = files(out)
    with pytest.raises(ValueError, match="a run of simulated world 1, not of this one"):
        run_one(spec, out)
    assert files(out) == before
