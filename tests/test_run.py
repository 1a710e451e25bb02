"""Tests of keyframe_lfd.run: conditions, seeds, specs, and every method's run folder in the
cheap fake world of test_improve (start, kill at a write, resume: the uninterrupted run's files).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd import run
from keyframe_lfd.backends import backend_of
from keyframe_lfd.baselines import BaselineConfig
from keyframe_lfd.improve import ImproveConfig
from keyframe_lfd.layout import POSE
from keyframe_lfd.run import (
    ALG1_METHODS,
    METHODS,
    ROBOT,
    SIMULATION,
    Conditions,
    RunSpec,
    Setup,
    method_config,
    run_one,
    seed_streams,
)
from test_cli import fake_setup, files
from test_improve import Crash, PushEnv, WriteFaults
from test_metaworld import use_fake_metaworld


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
        children = np.random.SeedSequence(seed).spawn(4)
        for stream, child in zip(seed_streams(seed), children, strict=True):
            assert stream.random() == np.random.default_rng(child).random()
    draws = {seed: [g.random() for g in seed_streams(seed)] for seed in (0, 1)}
    assert len(set(draws[0])) == 4  # four different streams of one seed
    assert not set(draws[0]) & set(draws[1])  # another seed, other streams
    with pytest.raises(ValueError, match="seed: expected an integer >= 0"):
        seed_streams(-1)


# ------------------------------------------------------------------------------------------ specs
def test_method_config_builds_each_methods_settings():
    assert method_config("alg1", alpha=1.0) == ImproveConfig(alpha=1.0)
    assert method_config("failure-aware") == ImproveConfig(use_failures=True)
    assert method_config("map", prior_mean_strength=2.0) == ImproveConfig(
        update="map", prior_mean_strength=2.0, lambda_doubling=3
    )
    assert method_config("map", lambda_doubling=10).lambda_doubling == 10  # a default, not fixed
    assert method_config("alg1").lambda_doubling is None  # the paper's Eq. 1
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
    config = {("improve" if method in ALG1_METHODS else "baseline"): spec.config.to_dict()}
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
    if method in ALG1_METHODS:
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


# ------------------------------------------------------------- conditions: each field, each word
@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"robot": 3}, "robot: expected a string, got 3"),
        ({"robot": None}, "robot: expected a string, got None"),
        ({"self_filter": "yes"}, "self_filter: expected true or false, got 'yes'"),
        ({"self_filter": 1}, "self_filter: expected true or false, got 1"),
        ({"perceived_frame": 0}, "perceived_frame: expected true or false, got 0"),
        ({"teacher_scale": True}, "teacher_scale: expected a finite number > 0, got True"),
        ({"teacher_scale": "2"}, "teacher_scale: expected a finite number > 0, got '2'"),
        ({"teacher_scale": 0}, "teacher_scale: expected a finite number > 0, got 0"),
        ({"teacher_scale": -0.5}, "teacher_scale: expected a finite number > 0, got -0.5"),
        ({"teacher_scale": math.inf}, "teacher_scale: expected a finite number > 0, got inf"),
        ({"teacher_scale": math.nan}, "teacher_scale: expected a finite number > 0, got nan"),
    ],
)
def test_conditions_refuse_a_field_of_the_wrong_kind_naming_it(fields, message):
    with pytest.raises(ValueError) as exc:
        Conditions(**fields)
    assert str(exc.value) == message


def test_conditions_take_any_positive_finite_teacher_scale():
    assert Conditions(teacher_scale=2).teacher_scale == 2
    assert Conditions(teacher_scale=1e-9).teacher_scale == 1e-9
    assert Conditions(teacher_scale=1e300).teacher_scale == 1e300


def test_conditions_env_are_the_three_sim_fields_and_teacher_the_scale():
    from keyframe_lfd.sim.teacher import TeacherConfig

    assert SIMULATION.env() == {"robot": "stiff", "self_filter": False, "perceived_frame": False}
    assert ROBOT.env() == {"robot": "compliant", "self_filter": True, "perceived_frame": True}
    assert list(ROBOT.env()) == ["robot", "self_filter", "perceived_frame"]
    assert Conditions(teacher_scale=2.5).teacher() == TeacherConfig(scale=2.5)
    assert SIMULATION.teacher() == TeacherConfig()


def test_conditions_replace_names_the_unknown_fields_and_the_known_ones():
    with pytest.raises(ValueError) as exc:
        SIMULATION.replace(zeta=1, arm="stiff", robot="stiff")
    assert str(exc.value) == (
        "conditions: unknown ['arm', 'zeta']; expected some of "
        "['robot', 'self_filter', 'perceived_frame', 'teacher_scale']"
    )
    with pytest.raises(ValueError) as exc:
        SIMULATION.replace(robot="soft")
    assert str(exc.value) == "robot: expected one of ('stiff', 'compliant'), got 'soft'"
    assert SIMULATION.replace(teacher_scale=3.0, self_filter=True) == Conditions(
        "stiff", True, False, 3.0
    )
    assert ROBOT.replace() == ROBOT


def test_conditions_parse_converts_each_value_to_its_fields_type():
    got = Conditions.parse("perceived_frame=false, teacher_scale=3, robot=stiff")
    assert got == {"perceived_frame": False, "teacher_scale": 3.0, "robot": "stiff"}
    assert type(got["teacher_scale"]) is float
    for text, message in (
        ("arm=stiff", "conditions: unknown 'arm'; expected some of "),
        ("robot", "conditions: expected KEY=VALUE items, got 'robot'"),
        ("self_filter=yes", "conditions: self_filter must be true or false, got 'yes'"),
        ("teacher_scale=x", "conditions: teacher_scale must be a number, got 'x'"),
    ):
        with pytest.raises(ValueError) as exc:
            Conditions.parse(text)
        assert str(exc.value).startswith(message), str(exc.value)


def test_changes_switch_back_each_condition_that_differs_and_swap_the_arm():
    assert SIMULATION.changes() == {"compliant arm": Conditions(robot="compliant")}
    assert Conditions(robot="compliant").changes() == {"stiff arm": SIMULATION}
    robot = dataclasses.replace(ROBOT, teacher_scale=0.5)
    changes = robot.changes()
    assert list(changes) == [
        "stiff arm",
        "no self-filter",
        "true object frame",
        "teacher variation x1",
    ]
    assert changes["stiff arm"] == Conditions("stiff", True, True, 0.5)
    assert changes["no self-filter"] == Conditions("compliant", False, True, 0.5)
    assert changes["true object frame"] == Conditions("compliant", True, False, 0.5)
    assert changes["teacher variation x1"] == ROBOT
    assert ROBOT.changes() == {
        "stiff arm": Conditions("stiff", True, True),
        "no self-filter": Conditions("compliant", False, True),
        "true object frame": Conditions("compliant", True, False),
    }


def test_describe_says_each_condition_in_words():
    assert SIMULATION.describe() == "stiff arm, no self-filter, true object frame"
    assert Conditions(teacher_scale=0.5).describe() == (
        "stiff arm, no self-filter, true object frame, teacher variation x0.5"
    )
    assert dataclasses.replace(ROBOT, teacher_scale=2.0).describe() == (
        "compliant arm, self-filter, perceived object frame, teacher variation x2"
    )


# ------------------------------------------------------------------------- seeds, specs: errors
@pytest.mark.parametrize("seed", [-1, True, False, 1.5, -2.0])
def test_seed_streams_refuse_what_is_not_a_seed(seed):
    with pytest.raises(ValueError) as exc:
        seed_streams(seed)
    assert str(exc.value) == f"seed: expected an integer >= 0, got {seed!r}"


def test_a_whole_float_or_numpy_seed_is_that_integer_seed():
    want = [g.random() for g in seed_streams(2)]
    assert [g.random() for g in seed_streams(2.0)] == want
    assert [g.random() for g in seed_streams(np.int64(2))] == want
    assert isinstance(seed_streams(0), run.SeedStreams)
    first = seed_streams(9)
    children = np.random.SeedSequence(9).spawn(3)
    for name, child in zip(("teacher", "algorithm", "view"), children, strict=True):
        assert getattr(first, name).random() == np.random.default_rng(child).random()


def test_method_config_names_what_it_refuses():
    with pytest.raises(ValueError) as exc:
        method_config("reinforce")
    assert str(exc.value) == (
        "method: expected one of ('alg1', 'failure-aware', 'map', 'cma-es', 'pi-bb', 'power'), "
        "got 'reinforce'"
    )
    with pytest.raises(ValueError) as exc:
        method_config("failure-aware", zeta=1, reward="binary")
    assert (
        str(exc.value) == "['reward', 'zeta']: not settings of Algorithm 1 (method failure-aware)"
    )
    with pytest.raises(ValueError) as exc:
        method_config("power", alpha=1.0, k=2)
    assert str(exc.value) == "['alpha', 'k']: not settings of the search power"


def test_method_config_gives_a_search_algorithm_1s_budget():
    """A search's n_updates / n_rollouts default to Algorithm 1's n_episodes / n_iterations, and
    may be given by either name (its own wins)."""
    default = ImproveConfig()
    assert method_config("cma-es") == BaselineConfig(
        "cma-es", n_updates=default.n_episodes, n_rollouts=default.n_iterations
    )
    assert method_config("pi-bb", n_updates=3, n_rollouts=2) == BaselineConfig(
        "pi-bb", n_updates=3, n_rollouts=2
    )
    both = method_config("power", n_updates=7, n_episodes=3, n_rollouts=6, n_iterations=2)
    assert both == BaselineConfig("power", n_updates=7, n_rollouts=6)
    assert method_config("alg1", use_failures=True).use_failures is False
    assert method_config("alg1", update="map").update == "relearn"  # the method says it
    assert method_config("failure-aware", update="map").update == "relearn"
    assert method_config("failure-aware", n_episodes=4) == ImproveConfig(
        n_episodes=4, use_failures=True
    )


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"config": "alg1"}, "config: expected an ImproveConfig or a BaselineConfig, got 'alg1'"),
        ({"n_demos": 0}, "n_demos: expected a positive integer, got 0"),
        ({"n_demos": True}, "n_demos: expected a positive integer, got True"),
        ({"n_demos": 2.5}, "n_demos: expected a positive integer, got 2.5"),
        ({"seed": -3}, "seed: expected an integer >= 0, got -3"),
    ],
)
def test_a_spec_refuses_a_field_of_the_wrong_kind(fields, message):
    with pytest.raises(ValueError) as exc:
        RunSpec("pour", **fields)
    assert str(exc.value) == message


def test_a_spec_of_one_demonstration_is_allowed():
    assert RunSpec("pour", n_demos=1).n_demos == 1


def test_a_specs_metadata_and_dict_say_what_the_run_is():
    from keyframe_lfd.sim import WORLD_VERSION

    spec = RunSpec(
        "pour",
        "good",
        7,
        method_config("power"),
        ROBOT,
        n_demos=4,
        threshold=-3.5,
        experiment="fig8",
        variant="power",
    )
    metadata = {
        "skill": "pour",
        "kind": "good",
        "seed": 7,
        "method": "power",
        "demos": "teacher:good",
        "n_demos": 4,
        "threshold": -3.5,
        "experiment": "fig8",
        "variant": "power",
        "conditions": {
            "robot": "compliant",
            "self_filter": True,
            "perceived_frame": True,
            "teacher_scale": 1.0,
        },
        "world": WORLD_VERSION,
    }
    assert spec.metadata() == metadata
    assert spec.to_dict() == {**metadata, "config": spec.config.to_dict(), "name": "power/seed_007"}
    assert list(spec.to_dict())[-2:] == ["config", "name"]
    own = dataclasses.replace(spec, demos="mine.h5")
    assert own.metadata()["demos"] == "mine.h5"


# ------------------------------------------------------------------ specs from a folder's config
def spec_config(**changes) -> dict:
    return {"skill": "pour", "kind": "bad", "seed": 2, "improve": {}, **changes}


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ([1, 2], "expected a JSON object, got list"),
        ("x", "expected a JSON object, got str"),
        ({"kind": "bad", "seed": 2}, "expected skill of type str, got none"),
        (spec_config(skill=3), "expected skill of type str, got 3"),
        (spec_config(kind=None), "expected kind of type str, got None"),
        ({"skill": "pour", "seed": 2}, "expected kind of type str, got none"),
        (spec_config(seed=True), "expected seed of type int, got True"),
        (spec_config(seed=2.0), "expected seed of type int, got 2.0"),
        ({"skill": "pour", "kind": "bad"}, "expected seed of type int, got none"),
        (
            {"skill": "pour", "kind": "bad", "seed": 2},
            "expected the settings of a method ('improve' or 'baseline')",
        ),
        (spec_config(improve=None), "expected the settings of a method ('improve' or 'baseline')"),
        (spec_config(improve=[1]), "expected the settings of a method ('improve' or 'baseline')"),
        (spec_config(seed=-1), "seed: expected an integer >= 0, got -1"),
        (spec_config(conditions={"robot": 1}), "robot: expected a string, got 1"),
    ],
)
def test_from_config_names_the_file_and_what_is_wrong(config, message):
    with pytest.raises(ValueError) as exc:
        RunSpec.from_config(config, "runs/a/config.json")
    assert str(exc.value) == f"runs/a/config.json: {message}"


def test_from_config_names_config_json_by_default_and_passes_on_a_settings_error():
    with pytest.raises(ValueError) as exc:
        RunSpec.from_config([])
    assert str(exc.value) == "config.json: expected a JSON object, got list"
    for key, cls in (("improve", ImproveConfig), ("baseline", BaselineConfig)):
        try:
            cls(zeta=1)
        except TypeError as e:
            want = f"config.json: {e}"
        with pytest.raises(ValueError) as exc:
            RunSpec.from_config({"skill": "pour", "kind": "bad", "seed": 2, key: {"zeta": 1}})
        assert str(exc.value) == want
        assert exc.value.__cause__ is None


def test_from_config_fills_what_an_older_folder_does_not_say():
    spec = RunSpec.from_config(spec_config())
    assert spec == RunSpec("pour", "bad", 2, ImproveConfig())
    assert (spec.n_demos, spec.demos, spec.threshold, spec.experiment, spec.variant) == (
        10,
        None,
        None,
        "",
        "",
    )
    assert spec.conditions == SIMULATION and spec.settings == {}


def test_from_config_reads_each_field_back():
    spec = RunSpec.from_config(
        spec_config(
            kind="good",
            improve=None,
            baseline={"method": "pi-bb", "n_updates": 3},
            conditions={"robot": "compliant", "teacher_scale": 2.0},
            n_demos=3.0,
            demos="my/demos.h5",
            threshold=-2.0,
            experiment=5,
            variant="v",
        )
    )
    assert spec == RunSpec(
        "pour",
        "good",
        2,
        BaselineConfig("pi-bb", n_updates=3),
        Conditions("compliant", teacher_scale=2.0),
        n_demos=3,
        demos="my/demos.h5",
        threshold=-2.0,
        experiment="5",
        variant="v",
    )
    assert type(spec.n_demos) is int
    # the settings of Algorithm 1 are read before a search's; teacher:<kind> is the teacher
    both = RunSpec.from_config(
        spec_config(improve={"alpha": 2.0}, baseline={"method": "power"}, demos="teacher:bad")
    )
    assert both.config == ImproveConfig(alpha=2.0) and both.demos is None


# ---------------------------------------------------------------------- skills and environments
@pytest.fixture()
def fake_metaworld(monkeypatch):
    """Meta-World's tasks as test_metaworld's fake: ``metaworld:fake-pick-place``."""
    use_fake_metaworld(monkeypatch)


def test_a_metaworld_skill_needs_meta_world_installed():
    try:
        import metaworld  # noqa: F401
    except ImportError as exc:
        missing = str(exc)
    else:  # pragma: no cover - with Meta-World installed
        pytest.skip("Meta-World is installed")
    with pytest.raises(ValueError) as raised:
        run.check_skill("metaworld:box-close-v3")
    assert str(raised.value) == (
        "metaworld:box-close-v3: Meta-World is not installed "
        f"(pip install 'keyframe_lfd[metaworld]'): {missing}"
    )
    assert raised.value.__cause__ is None and raised.value.__suppress_context__


def test_check_skill_names_the_meta_world_tasks_it_knows(fake_metaworld, monkeypatch):
    from keyframe_lfd.backends import metaworld as mw

    monkeypatch.setattr(mw, "task_names", lambda: ["z-task", "fake-pick-place"])
    run.check_skill("metaworld:z-task")
    run.check_skill("close-box")
    with pytest.raises(ValueError) as exc:
        run.check_skill("metaworld:nope")
    assert str(exc.value) == (
        "expected a Meta-World task with a scripted policy, got 'nope'; "
        "the tasks: fake-pick-place, z-task"
    )
    with pytest.raises(ValueError, match="got 'close-box'; the tasks"):
        run.check_skill("metaworld:close-box")  # a skill of ours is not a Meta-World task


def test_a_skills_layout_and_topology():
    from keyframe_lfd.backends import metaworld as mw
    from keyframe_lfd.layout import POSE

    assert run.skill_layout("close-box") == POSE and run.skill_layout("pour") == POSE
    assert run.skill_layout("metaworld:box-close-v3") == mw.LAYOUT != POSE
    assert backend_of("pour").topology("pour") == "ergodic"
    assert backend_of("metaworld:box-close-v3").topology("metaworld:box-close-v3") == "left-right"


def test_the_simulations_environment_is_made_under_the_conditions(monkeypatch):
    import keyframe_lfd.sim

    made = []
    monkeypatch.setattr(keyframe_lfd.sim, "make_env", lambda skill, **kw: made.append((skill, kw)))
    run.make_skill_env("pour", ROBOT)
    run.make_skill_env("close-box")
    assert made == [
        ("pour", {"robot": "compliant", "self_filter": True, "perceived_frame": True}),
        ("close-box", {"robot": "stiff", "self_filter": False, "perceived_frame": False}),
    ]
    with pytest.raises(ValueError) as exc:
        run.make_skill_env("pour", camera="corner3")
    assert str(exc.value) == "camera: Meta-World's cameras; pour films its side and overhead views"
    with pytest.raises(ValueError) as exc:
        run.make_skill_env("pour", settings={"bias": 0.05})
    assert str(exc.value) == (
        "settings: the simulation's skills take none ('pour': its robot conditions are "
        "keyframe_lfd.run.Conditions); got {'bias': 0.05}"
    )
    assert len(made) == 2


def test_a_meta_world_environment_gets_its_task_settings_and_camera(fake_metaworld, monkeypatch):
    from keyframe_lfd.backends import metaworld as mw

    made = []
    monkeypatch.setattr(mw, "make_env", lambda *args, **kw: made.append((args, kw)) or "env")
    got = run.make_skill_env("metaworld:fake-pick-place", settings={"bias": 0.05}, camera="c")
    assert got == "env"
    run.make_skill_env("metaworld:fake-pick-place")
    assert made == [
        (("fake-pick-place", mw.MetaWorldConfig().replace(bias=0.05)), {"camera": "c"}),
        (("fake-pick-place", mw.MetaWorldConfig()), {"camera": None}),
    ]
    with pytest.raises(ValueError) as exc:
        run.make_skill_env("metaworld:fake-pick-place", Conditions(teacher_scale=2.0))
    assert str(exc.value) == (
        "the robot-condition options are the simulation's; metaworld:fake-pick-place's Sawyer "
        f"has none, got {Conditions(teacher_scale=2.0).describe()}"
    )
    with pytest.raises(ValueError) as exc:  # a spec is refused as early, in the same words
        RunSpec("metaworld:fake-pick-place", conditions=Conditions(teacher_scale=2.0))
    assert str(exc.value) == (
        "the robot-condition options are the simulation's; metaworld:fake-pick-place's Sawyer "
        f"has none, got {Conditions(teacher_scale=2.0).describe()}"
    )


def test_a_meta_world_specs_metadata_records_all_its_settings(fake_metaworld):
    from keyframe_lfd.backends import metaworld as mw

    spec = RunSpec("metaworld:fake-pick-place", settings={"bias": 0.05, "success": "end"})
    recorded = spec.metadata()["metaworld"]
    assert recorded == {
        "config": mw.MetaWorldConfig().replace(bias=0.05, success="end").to_settings(),
        "version": mw.metaworld_version(),
    }
    assert "metaworld" not in RunSpec("pour").metadata()
    back = RunSpec.from_config({**spec.metadata(), "improve": {}})
    assert back.settings == {"bias": 0.05, "success": "end"}


# --------------------------------------------------------------------- the teacher, the set-up
class Closing:
    """An environment that counts its closes."""

    def __init__(self) -> None:
        self.closed = 0

    def close(self) -> None:
        self.closed += 1


def test_teacher_demos_draw_from_the_teachers_stream_in_an_environment_of_the_conditions(
    monkeypatch,
):
    from keyframe_lfd.sim import teacher
    from keyframe_lfd.sim.teacher import TeacherConfig

    envs, calls = [], []

    def make_skill_env(skill, conditions):
        envs.append((skill, conditions, Closing()))
        return envs[-1][2]

    def generate_demos(skill, kind, n, rng, env, config):
        calls.append((skill, kind, n, rng.random(3), env, config))
        return ["demo"] * n

    monkeypatch.setattr(run, "make_skill_env", make_skill_env)
    monkeypatch.setattr(teacher, "generate_demos", generate_demos)
    conditions = Conditions(teacher_scale=2.0)
    assert run.teacher_demos("pour", "good", 3, 4, conditions=conditions) == ["demo"] * 3
    ((skill, kind, n, draws, env, config),) = calls
    assert (skill, kind, n, config) == ("pour", "good", 3, TeacherConfig(scale=2.0))
    teacher_child = np.random.SeedSequence(4).spawn(3)[0]
    assert_array_equal(draws, np.random.default_rng(teacher_child).random(3))
    assert envs == [("pour", conditions, env)] and env.closed == 1  # its own: closed
    given = Closing()
    run.teacher_demos("close-box", "bad", 2, 0, env=given)
    assert calls[-1][4] is given and given.closed == 0 and len(envs) == 1  # the caller's
    assert calls[-1][5] == TeacherConfig(scale=1.0)


def test_teacher_demos_close_their_environment_when_the_teacher_fails(monkeypatch):
    from keyframe_lfd.sim import teacher

    env = Closing()
    monkeypatch.setattr(run, "make_skill_env", lambda skill, conditions: env)

    def fail(*args, **kwargs):
        raise RuntimeError("the teacher failed")

    monkeypatch.setattr(teacher, "generate_demos", fail)
    with pytest.raises(RuntimeError, match="the teacher failed"):
        run.teacher_demos("pour", "good", 3, 4)
    assert env.closed == 1


def test_a_meta_world_skills_teacher_is_its_expert(fake_metaworld, monkeypatch):
    from keyframe_lfd.backends import metaworld as mw

    calls = []

    def expert_demos(env, kind, n, rng):
        calls.append((env, kind, n, rng.random(2)))
        return ["expert"]

    monkeypatch.setattr(mw, "expert_demos", expert_demos)
    env = Closing()
    assert run.teacher_demos("metaworld:fake-pick-place", "bad", 2, 6, env=env) == ["expert"]
    ((got_env, kind, n, draws),) = calls
    assert (got_env, kind, n) == (env, "bad", 2) and env.closed == 0
    assert_array_equal(
        draws, np.random.default_rng(np.random.SeedSequence(6).spawn(3)[0]).random(2)
    )


def demonstration(rng, skill: str = "close-box", dim: int = 7):
    from keyframe_lfd.dataset import Demonstration

    X = rng.normal(size=(3, dim))
    if dim == 7:
        X[:, 3:] /= np.linalg.norm(X[:, 3:], axis=1, keepdims=True)
    return Demonstration(
        skill=skill,
        kind="bad",
        action_keyframes=X,
        ee_poses=X + 1.0,
        goal_keyframes=rng.normal(size=(3, 5)),
        object_pose=np.array([0.55, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0]),
        rgb=np.zeros((1, 2, 2, 3), dtype=np.uint8),
        depth=np.zeros((1, 2, 2), dtype=np.float32),
        K=np.eye(3),
        T_cam=np.eye(4),
        success=True,
        reason="",
        action_kind="bad",
        goal_kind="good",
    )


@pytest.fixture()
def learned(monkeypatch):
    """learn_models recorded, not run: its arguments, and two stand-in models."""
    calls = []

    def learn_models(demos, **kwargs):
        calls.append((list(demos), kwargs))
        return "action model", "goal model"

    monkeypatch.setattr(run, "learn_models", learn_models)
    return calls


def test_prepare_skill_learns_the_teachers_demonstrations(monkeypatch, learned):
    rng = np.random.default_rng(0)
    demos = [demonstration(rng), demonstration(rng)]
    asked = []

    def teacher_demos(*args):
        asked.append(args)
        return demos

    monkeypatch.setattr(run, "teacher_demos", teacher_demos)
    env = Closing()
    setup = run.prepare_skill("close-box", "good", 2, 5, env, threshold=-1.5, conditions=ROBOT)
    assert asked == [("close-box", "good", 2, 5, env, ROBOT)]
    from keyframe_lfd.layout import POSE
    from keyframe_lfd.models import TOL_PER_OBSERVATION

    assert learned == [
        (
            demos,
            {
                "random_state": 5,
                "threshold": -1.5,
                "tol_per_observation": TOL_PER_OBSERVATION,
                "layout": POSE,
                "topology": "ergodic",
            },
        )
    ]
    assert (setup.skill, setup.kind) == ("close-box", "good")
    assert (setup.action_model, setup.goal_model) == ("action model", "goal model")
    assert setup.demos == demos
    for got, d in zip(setup.action_demos, demos, strict=True):
        assert_array_equal(got, d.action_keyframes)
    for got, d in zip(setup.goal_demos, demos, strict=True):
        assert_array_equal(got, d.goal_keyframes)
    run.prepare_skill("pour", tol_per_observation=None)
    assert asked[-1] == ("pour", "bad", 10, 0, None, SIMULATION)
    assert learned[-1][1]["tol_per_observation"] is None
    assert learned[-1][1]["random_state"] == 0 and learned[-1][1]["threshold"] is None


def test_prepare_skill_learns_a_files_demonstrations_of_the_skill(tmp_path, monkeypatch, learned):
    from keyframe_lfd import dataset

    monkeypatch.setattr(run, "teacher_demos", lambda *a: pytest.fail("the teacher was asked"))
    rng = np.random.default_rng(1)
    path = dataset.save(tmp_path / "mine.h5", [demonstration(rng) for _ in range(2)])
    setup = run.prepare_skill("close-box", "good", demos_path=path, seed=2)
    (demos, kwargs), loaded = learned[0], dataset.load(path).demos
    assert len(demos) == 2 and kwargs["random_state"] == 2
    for got, d in zip(setup.action_demos, loaded, strict=True):
        assert_array_equal(got, d.action_keyframes)


def test_prepare_skill_refuses_a_file_of_no_or_other_demonstrations(tmp_path, learned):
    from keyframe_lfd import dataset
    from keyframe_lfd.backends import metaworld as mw

    rng = np.random.default_rng(2)
    empty = dataset.save(tmp_path / "empty.h5", [], skill="close-box")
    mixed = dataset.save(
        tmp_path / "mixed.h5",
        [demonstration(rng, "pour"), demonstration(rng, "close-box"), demonstration(rng, "pour")],
    )
    other = dataset.save(
        tmp_path / "other.h5", [demonstration(rng, "close-box"), demonstration(rng, "wipe")]
    )
    mw_demo = dataclasses.replace(
        demonstration(rng, "metaworld:fake-pick-place", dim=mw.LAYOUT.dim),
        object_pose=np.tile([0.55, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0], (2, 1)),
    )
    posed = dataset.save(tmp_path / "posed.h5", [demonstration(rng, "metaworld:fake-pick-place")])
    unposed = dataset.save(tmp_path / "unposed.h5", [mw_demo], layout=mw.LAYOUT)
    names = ", ".join(mw.LAYOUT.names)
    pose = "x, y, z, qw, qx, qy, qz"
    for path, skill, message in (
        (empty, "close-box", "expected demonstrations, got none"),
        (mixed, "close-box", "expected demonstrations of close-box, got pour"),
        (other, "pour", "expected demonstrations of pour, got close-box, wipe"),
        (
            posed,
            "metaworld:fake-pick-place",
            f"expected keyframes of {names} (metaworld:fake-pick-place), got {pose}",
        ),
    ):
        with pytest.raises(ValueError) as exc:
            run.prepare_skill(skill, demos_path=path)
        assert str(exc.value) == f"{path}: {message}"
    assert learned == []
    run.prepare_skill("metaworld:fake-pick-place", demos_path=unposed)
    assert learned[0][1]["layout"] == mw.LAYOUT
    assert learned[0][1]["topology"] == "left-right"


# ------------------------------------------------------------ run_one: what the folder says
def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def finished(folder: Path, spec: RunSpec, **config) -> dict:
    """A folder as a finished run of ``spec`` leaves it (its config, a done summary)."""
    summary = {"done": True, "episodes": [], "wall_time_s": 1.0}
    write_json(folder / "config.json", {**spec.metadata(), "improve": {}, **config})
    write_json(folder / "summary.json", summary)
    return summary


def test_a_finished_run_is_returned_as_it_is_without_a_simulation(tmp_path, monkeypatch):
    monkeypatch.setattr(run, "make_skill_env", lambda *a: pytest.fail("a simulation was made"))
    spec = small_spec("alg1")
    summary = finished(tmp_path / "run", spec)
    before = files(tmp_path / "run")
    assert run_one(spec, tmp_path / "run") == {**summary, "reused": True}
    assert files(tmp_path / "run") == before
    # a finished run of before config.json recorded its world is of this world
    (tmp_path / "run" / "config.json").unlink()
    assert run_one(spec, tmp_path / "run")["reused"] is True


def test_a_finished_run_is_refused_when_resume_says_otherwise(tmp_path):
    spec = small_spec("alg1")
    finished(tmp_path / "run", spec)
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run", resume=True)
    assert str(exc.value) == f"--resume: no run to resume in {tmp_path / 'run'} (no state.json)"
    (tmp_path / "run" / "state.json").write_text("{}")
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run", resume=False)
    assert str(exc.value) == f"{tmp_path / 'run'} holds a finished run; choose another --out"


def test_a_finished_run_without_its_state_is_not_overwritten_by_a_new_one(tmp_path, monkeypatch):
    # a published run folder keeps config, log and summary, not state.json
    monkeypatch.setattr(run, "make_skill_env", lambda *a: pytest.fail("a simulation was made"))
    spec = small_spec("alg1")
    finished(tmp_path / "run", spec)
    assert not (tmp_path / "run" / "state.json").exists()
    before = files(tmp_path / "run")
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run", resume=False)
    assert str(exc.value) == f"{tmp_path / 'run'} holds a finished run; choose another --out"
    assert files(tmp_path / "run") == before


def test_an_unfinished_run_is_refused_when_resume_is_false(tmp_path):
    spec = small_spec("alg1")
    write_json(tmp_path / "run" / "state.json", {})
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run", resume=False)
    assert str(exc.value) == (
        f"{tmp_path / 'run'} holds an unfinished run; add --resume to continue it"
    )


def test_a_run_of_another_world_names_both_worlds(tmp_path):
    from keyframe_lfd.sim import WORLD_VERSION

    spec = small_spec("alg1")
    for world, shown in ((None, 1), (WORLD_VERSION + 1, WORLD_VERSION + 1)):
        finished(tmp_path / "run", spec, world=world)
        if world is None:
            config = json.loads((tmp_path / "run" / "config.json").read_text())
            del config["world"]
            write_json(tmp_path / "run" / "config.json", config)
        with pytest.raises(ValueError) as exc:
            run_one(spec, tmp_path / "run")
        assert str(exc.value) == (
            f"{tmp_path / 'run' / 'config.json'}: a run of simulated world {shown}, not of this "
            f"one ({WORLD_VERSION}); its results would mix two worlds: delete the run folder to "
            "run it again"
        )
    # a published run (one file, its config inside) is checked as its folder was
    (tmp_path / "run" / "log.jsonl").write_text("")
    run.RunFolder(tmp_path / "run").publish(tmp_path / "pub")
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "pub")
    assert str(exc.value).startswith(
        f"{tmp_path / 'pub' / 'log.jsonl.gz'}: a run of simulated world {WORLD_VERSION + 1}"
    )
    (tmp_path / "run" / "log.jsonl").unlink()
    # an unfinished run is checked too, before its config is read as a spec
    (tmp_path / "run" / "summary.json").unlink()
    write_json(tmp_path / "run" / "state.json", {})
    with pytest.raises(ValueError, match="a run of simulated world"):
        run_one(spec, tmp_path / "run")


def test_a_folder_of_another_format_version_is_refused_and_left_as_it_is(tmp_path):
    spec = small_spec("alg1")
    finished(tmp_path / "run", spec, format_version=2)
    before = files(tmp_path / "run")
    with pytest.raises(ValueError, match=r"config.json: expected a run folder of format_version 1"):
        run_one(spec, tmp_path / "run")
    assert files(tmp_path / "run") == before


def test_a_meta_world_run_of_other_settings_is_neither_reused_nor_continued(
    fake_metaworld, tmp_path
):
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, settings={"bias": 0.05})
    other = dataclasses.replace(spec, settings={"bias_rule": "nearest"})
    summary = finished(tmp_path / "run", spec)
    assert run_one(spec, tmp_path / "run") == {**summary, "reused": True}
    with pytest.raises(ValueError) as exc:
        run_one(other, tmp_path / "run")
    assert str(exc.value) == (
        f"{tmp_path / 'run' / 'config.json'}: a run with the metaworld:fake-pick-place settings "
        "{'bias': 0.05}, not {'bias_rule': 'nearest'}; choose another --out, or delete the run "
        "folder to run it again"
    )
    write_json(tmp_path / "run" / "state.json", {})  # an unfinished one
    (tmp_path / "run" / "summary.json").unlink()
    with pytest.raises(ValueError, match="a run with the metaworld:fake-pick-place settings"):
        run_one(other, tmp_path / "run")
    # a folder without its config (no settings recorded) is not refused for them
    (tmp_path / "run" / "state.json").unlink()
    (tmp_path / "run" / "config.json").unlink()
    finished(tmp_path / "run", spec)
    (tmp_path / "run" / "config.json").unlink()
    assert run_one(other, tmp_path / "run")["reused"] is True


def test_an_unfinished_run_of_another_spec_names_both(tmp_path, monkeypatch):
    monkeypatch.setattr(run, "make_skill_env", lambda *a: pytest.fail("a simulation was made"))
    spec = small_spec("alg1")
    write_json(tmp_path / "run" / "state.json", {})
    write_json(tmp_path / "run" / "config.json", {**spec.metadata(), "seed": 4, "improve": {}})
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run")
    assert str(exc.value) == (
        f"resume: the run in {tmp_path / 'run'} is close-box bad seed 4, not close-box bad seed 3"
    )
    write_json(tmp_path / "run" / "config.json", {**spec.metadata(), "seed": "4", "improve": {}})
    with pytest.raises(ValueError) as exc:
        run_one(spec, tmp_path / "run")
    assert str(exc.value) == (
        f"{tmp_path / 'run' / 'config.json'}: expected seed of type int, got '4'"
    )


# --------------------------------------------------------- run_one: what it gives the method
class ClosingPushEnv(PushEnv):
    """The fake world's environment, with the close a simulation has."""

    def __init__(self) -> None:
        super().__init__()
        self.closed = 0

    def close(self) -> None:
        self.closed += 1


class Stop(Exception):
    pass


@pytest.fixture()
def method_calls(monkeypatch):
    """The fake world whose method is recorded: self_improve / run_baseline write a finished
    summary (or raise Stop if asked); what run_one made and prepared, in order."""
    import keyframe_lfd.sim

    seen: dict = {"order": [], "envs": [], "prepared": [], "method": []}

    def make_env(skill, **kw):
        seen["envs"].append(ClosingPushEnv())
        seen["order"].append(("env", skill, kw))
        return seen["envs"][-1]

    def prepare_skill(*args, **kwargs):
        seen["order"].append(("prepare", args, kwargs))
        seen["prepared"].append(fake_setup())
        return seen["prepared"][-1]

    def method(*args, rng, out_dir, eval_rng, **kwargs):
        draws = {"draws": rng.random(3), "eval_draws": eval_rng.random(3), "out_dir": out_dir}
        seen["method"].append((args, {**draws, **kwargs}))
        if seen.get("stop"):
            raise Stop
        run.RunFolder(out_dir).write_summary({"done": True, "episodes": []})

    monkeypatch.setattr(keyframe_lfd.sim, "make_env", make_env)
    monkeypatch.setattr(run, "prepare_skill", prepare_skill)
    monkeypatch.setattr(run, "self_improve", method)
    monkeypatch.setattr(run, "run_baseline", method)
    return seen


def algorithm_draws(seed: int, child: int = 1) -> np.ndarray:
    """The first draws of a seed's stream (1: the algorithm's, 3: the evaluations'), computed by
    numpy alone."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[child]).random(3)


@pytest.mark.parametrize("method", ["alg1", "cma-es"])
def test_a_new_run_gives_the_method_the_prepared_models_and_the_specs_metadata(
    method, method_calls, tmp_path
):
    from keyframe_lfd.models import TOL_PER_OBSERVATION

    settings = {"tol_per_observation": 1e-3} if method == "alg1" else {}
    spec = dataclasses.replace(
        small_spec(method, seed=6),
        config=method_config(method, n_episodes=2, **settings),
        conditions=ROBOT,
        n_demos=4,
        threshold=-2.0,
    )
    told = []
    summary = run_one(
        spec, tmp_path / "run", progress=lambda *a: told.append(a), wrap_env=lambda e: ("w", e)
    )
    (env,) = method_calls["envs"]
    (setup,) = method_calls["prepared"]
    assert method_calls["order"] == [
        ("env", "close-box", ROBOT.env()),
        (
            "prepare",
            ("close-box", "bad", 4, 6),
            {
                "env": env,
                "demos_path": None,
                "threshold": -2.0,
                "conditions": ROBOT,
                "tol_per_observation": 1e-3 if method == "alg1" else TOL_PER_OBSERVATION,
            },
        ),
    ]
    ((args, kwargs),) = method_calls["method"]
    if method == "alg1":
        goal, action, demos, run_env, config = args
        assert demos is setup.action_demos
    else:
        goal, action, run_env, config = args
    assert (goal, action, run_env, config) == (
        setup.goal_model,
        setup.action_model,
        ("w", env),
        spec.config,
    )
    assert_array_equal(kwargs.pop("draws"), algorithm_draws(6))
    assert_array_equal(kwargs.pop("eval_draws"), algorithm_draws(6, child=3))
    progress = kwargs.pop("progress")
    assert kwargs == {"out_dir": tmp_path / "run", "resume": False, "metadata": spec.metadata()}
    progress("x", {})  # the callback given is the one the method calls
    assert told[-1] == ("x", {})
    # told once the models are learned: their states and threshold (fake_setup's, by hand)
    assert told[0] == (
        "prepared",
        {
            "action_states": setup.action_model.n_states,
            "goal_states": setup.goal_model.hmm.n_states,
            "threshold": setup.goal_model.threshold,
        },
    )
    assert len(told) == 2 and env.closed == 1
    assert summary["done"] is True and summary["wall_time_s"] > 0
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert (
        on_disk == summary == {"done": True, "episodes": [], "wall_time_s": summary["wall_time_s"]}
    )


def test_without_a_wrapper_the_method_executes_in_the_simulation(method_calls, tmp_path):
    run_one(small_spec("alg1"), tmp_path / "run")
    ((args, kwargs),) = method_calls["method"]
    assert args[3] is method_calls["envs"][0] and kwargs["progress"] is None


def test_the_simulation_is_closed_when_the_method_fails(method_calls, tmp_path):
    method_calls["stop"] = True
    with pytest.raises(Stop):
        run_one(small_spec("power"), tmp_path / "run")
    assert [e.closed for e in method_calls["envs"]] == [1]


def test_a_runs_own_demonstrations_are_read_before_the_simulation_starts(method_calls, tmp_path):
    spec = dataclasses.replace(small_spec("alg1"), demos="mine.h5")
    run_one(spec, tmp_path / "run")
    kinds = [entry[0] for entry in method_calls["order"]]
    assert kinds == ["prepare", "env"]  # learned once, from the file, without the simulation
    assert method_calls["order"][0][2]["env"] is None
    assert method_calls["order"][0][2]["demos_path"] == "mine.h5"
    ((args, _),) = method_calls["method"]
    assert args[2] is method_calls["prepared"][0].action_demos


def started_run(folder: Path, spec: RunSpec) -> Setup:
    """A folder as a started run of ``spec`` leaves it: its config, state and models."""
    setup = fake_setup()
    key = "improve" if isinstance(spec.config, ImproveConfig) else "baseline"
    write_json(folder / "config.json", {**spec.metadata(), key: spec.config.to_dict()})
    write_json(folder / "state.json", {})
    (folder / "models").mkdir()
    setup.goal_model.save(folder / "models" / "goal.json")
    setup.action_model.save(folder / "models" / "action_initial.json")
    return setup


@pytest.mark.parametrize("method", ["alg1", "pi-bb"])
def test_a_started_run_continues_from_its_saved_models_and_state(
    method, method_calls, tmp_path, monkeypatch
):
    from keyframe_lfd import baselines, improve

    spec = dataclasses.replace(small_spec(method), conditions=ROBOT)
    saved = started_run(tmp_path / "run", spec)
    resumed = []
    for module in (improve, baselines):
        monkeypatch.setattr(
            module,
            "resume_state",
            lambda path, config, m=module.__name__: resumed.append((m, path, config)),
        )
    made = []
    monkeypatch.setattr(
        run, "make_skill_env", lambda *a: made.append((len(resumed), a)) or ClosingPushEnv()
    )
    run_one(spec, tmp_path / "run")
    module = "keyframe_lfd.improve" if method == "alg1" else "keyframe_lfd.baselines"
    assert resumed == [(module, tmp_path / "run", spec.config)]
    assert made == [(1, ("close-box", ROBOT, {}))]  # after the state was checked
    assert method_calls["prepared"] == []  # nothing learned again
    ((args, kwargs),) = method_calls["method"]
    goal, action = args[0], args[1]
    assert_array_equal(goal.hmm.means_, saved.goal_model.hmm.means_)
    assert goal.threshold == saved.goal_model.threshold
    if method == "alg1":
        assert_array_equal(action.mean_keyframes(), saved.action_model.mean_keyframes())
        assert args[2] is None  # the demonstrations are in the saved state
    else:
        assert action is None  # the search's start is in its saved state
    assert kwargs["resume"] is True
    assert_array_equal(kwargs["draws"], algorithm_draws(3))


# ------------------------------------------------------------------------------ final_keyframes
def test_final_keyframes_of_algorithm_1_are_its_models_mean_path(tmp_path):
    from keyframe_lfd.models import ActionModel

    setup = fake_setup()
    write_json(tmp_path / "config.json", {"improve": {}})
    (tmp_path / "models").mkdir()
    setup.action_model.save(tmp_path / "models" / "action_initial.json")
    other = ActionModel.learn(
        [d + [0.1, 0, 0, 0, 0, 0, 0] for d in setup.action_demos], random_state=0, n_restarts=1
    )
    other.save(tmp_path / "models" / "action_final.json")
    assert_array_equal(run.final_keyframes(tmp_path), other.mean_keyframes())
    assert_array_equal(
        run.final_keyframes(str(tmp_path), "initial"), setup.action_model.mean_keyframes()
    )
    with pytest.raises(ValueError) as exc:
        run.final_keyframes(tmp_path, "best")
    assert str(exc.value) == "which: expected 'initial' or 'final', got 'best'"


def test_final_keyframes_of_a_search_are_its_last_mean(tmp_path):
    """Zero rotation vectors about the references: the references' own quaternions."""
    ref = np.array([[1.0, 0.0, 0.0, 0.0], [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]])
    write_json(tmp_path / "config.json", {"baseline": {}})
    means = [[9.0] * 12, [1, 2, 3, 0, 0, 0, 4, 5, 6, 0, 0, 0]]
    write_json(
        tmp_path / "state.json", {"start": {"reference_quats": ref.tolist()}, "means": means}
    )
    want = np.array([[1, 2, 3, *ref[0]], [4, 5, 6, *ref[1]]])
    np.testing.assert_allclose(run.final_keyframes(tmp_path), want, atol=1e-12)
    # a layout without orientation: the parameters are the keyframes
    from keyframe_lfd.backends import metaworld as mw

    write_json(
        tmp_path / "state.json",
        {
            "start": {"reference_quats": [[], []], "layout": mw.LAYOUT.to_dict()},
            "means": [list(range(10))],
        },
    )
    assert_array_equal(run.final_keyframes(tmp_path), np.arange(10.0).reshape(2, 5))
    # the initial model of a search is Algorithm 1's, saved as such
    setup = fake_setup()
    (tmp_path / "models").mkdir()
    setup.action_model.save(tmp_path / "models" / "action_initial.json")
    assert_array_equal(
        run.final_keyframes(tmp_path, "initial"), setup.action_model.mean_keyframes()
    )


def test_final_keyframes_report_a_searchs_non_finite_mean_or_reference(tmp_path):
    """A NaN is saved as null (strict JSON): read back as NaN, it is reported as non-finite."""
    write_json(tmp_path / "config.json", {"baseline": {}})
    ref = [[1.0, 0.0, 0.0, 0.0]]
    for start, mean, message in (
        (
            {"reference_quats": ref},
            [0.0, None, 0.0, 0.0, 0.0, 0.0],
            "params: expected finite values, got 1 non-finite (NaN), first at index 1",
        ),
        (
            {"reference_quats": [[None, 0.0, 0.0, 1.0]]},
            [0.0] * 6,
            "reference_quats: expected finite values, got 1 non-finite (NaN), first at index "
            "(0, 0)",
        ),
    ):
        write_json(tmp_path / "state.json", {"start": start, "means": [mean]})
        with pytest.raises(ValueError) as exc:
            run.final_keyframes(tmp_path)
        assert str(exc.value) == message


@pytest.mark.parametrize(
    ("state", "what"),
    [
        ({"means": [[0.0] * 6]}, "field 'start' missing"),
        ({"start": {"reference_quats": [[1.0, 0, 0, 0]]}}, "field 'means' missing"),
        ({"start": {"reference_quats": [[1.0, 0, 0, 0]]}, "means": []}, "list index out of range"),
        (  # numbers the state file does not hold are its fault, not the search parameters'
            {"start": {"reference_quats": [[1.0, 0, 0, 0]]}, "means": [["x"] * 6]},
            "could not convert string to float: 'x'",
        ),
        (
            {"start": {"reference_quats": [["x", 0, 0, 0]]}, "means": [[0.0] * 6]},
            "could not convert string to float: 'x'",
        ),
    ],
)
def test_final_keyframes_name_the_state_file_that_holds_no_searchs_state(tmp_path, state, what):
    write_json(tmp_path / "config.json", {"baseline": {}})
    write_json(tmp_path / "state.json", state)
    with pytest.raises(ValueError) as exc:
        run.final_keyframes(tmp_path)
    assert str(exc.value) == (
        f"{tmp_path / 'state.json'}: expected a search's state (its start and means), got {what}"
    )


def test_a_spec_checks_its_meta_world_settings(fake_metaworld):
    with pytest.raises(ValueError) as exc:
        RunSpec("pour", settings={"bias": 0.05})
    assert str(exc.value) == (
        "settings: the simulation's skills take none ('pour': its robot conditions are "
        "keyframe_lfd.run.Conditions); got {'bias': 0.05}"
    )
    with pytest.raises(ValueError, match=r"^metaworld: unknown \['biass'\]; expected some of"):
        RunSpec("metaworld:fake-pick-place", settings={"biass": 0.05})
    with pytest.raises(ValueError, match=r"^success: expected 'any' or 'end', got 'never'"):
        RunSpec("metaworld:fake-pick-place", settings={"success": "never"})


def test_a_run_reports_the_wall_time_of_its_call(method_calls, tmp_path, monkeypatch):
    import types

    clock = iter([100.0, 102.5])
    monkeypatch.setattr(run, "time", types.SimpleNamespace(perf_counter=lambda: next(clock)))
    summary = run_one(small_spec("alg1"), tmp_path / "run")
    assert summary["wall_time_s"] == 2.5
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["wall_time_s"] == 2.5


def test_a_started_meta_world_run_continues_in_its_settings(
    fake_metaworld, method_calls, tmp_path, monkeypatch
):
    from keyframe_lfd import improve

    spec = RunSpec(
        "metaworld:fake-pick-place", "good", 3, small_spec("alg1").config, settings={"bias": 0.05}
    )
    started_run(tmp_path / "run", spec)
    monkeypatch.setattr(improve, "resume_state", lambda path, config: None)
    made = []
    monkeypatch.setattr(run, "make_skill_env", lambda *a: made.append(a) or ClosingPushEnv())
    run_one(spec, tmp_path / "run")
    assert made == [("metaworld:fake-pick-place", SIMULATION, {"bias": 0.05})]
    assert method_calls["method"][0][1]["metadata"]["kind"] == "good"


def test_a_new_meta_world_run_executes_in_its_settings(
    fake_metaworld, method_calls, tmp_path, monkeypatch
):
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, settings={"bias_rule": "nearest"})
    made = []
    monkeypatch.setattr(run, "make_skill_env", lambda *a: made.append(a) or ClosingPushEnv())
    run_one(spec, tmp_path / "run")
    assert made == [("metaworld:fake-pick-place", SIMULATION, {"bias_rule": "nearest"})]
    assert method_calls["order"][0][2]["env"] is method_calls["method"][0][0][3]


# ------------------------------------------------------------------ what a backend is asked
class _SpyBackend:
    """test_backends' push task, recording every call the run layer makes of it."""

    def __init__(self):
        from test_backends import PushBackend

        self.inner, self.calls = PushBackend(), []

    def __getattr__(self, name):
        attr = getattr(self.inner, name)
        if not callable(attr):
            return attr

        def spy(*args):
            self.calls.append((name, *args))
            return attr(*(("push:point" if a == "spy:point" else a) for a in args))

        return spy


@pytest.fixture()
def spy():
    from keyframe_lfd.backends import register, unregister

    backend = _SpyBackend()
    register("spy", backend)
    yield backend
    unregister("spy")


def test_the_run_layer_asks_the_skills_backend_with_the_skill_and_its_arguments(spy):
    from test_backends import PushSettings

    env = run.make_skill_env("spy:point", SIMULATION, {"push_x": 0.04}, camera="top")
    assert env.push_x == 0.04
    assert spy.calls == [
        ("settings", "spy:point", {"push_x": 0.04}),
        ("check_conditions", "spy:point", SIMULATION),
        ("make_env", "spy:point", SIMULATION, PushSettings(0.04), "top"),
    ]
    spy.calls.clear()
    assert run.skill_layout("spy:point") == POSE and spy.calls == [("layout", "spy:point")]
    spec = RunSpec("spy:point", "good", settings={"push_x": 0.04})
    spy.calls.clear()
    assert spec.backend_settings() == PushSettings(0.04)
    assert spec.metadata()["push"] == {"push_x": 0.04}
    spec.make_env()
    spec.make_env(camera="side")
    made = [c for c in spy.calls if c[0] == "make_env"]
    assert made == [
        ("make_env", "spy:point", SIMULATION, PushSettings(0.04), None),
        ("make_env", "spy:point", SIMULATION, PushSettings(0.04), "side"),
    ]
    assert ("record", "spy:point", PushSettings(0.04)) in spy.calls
    assert all(c[1] == "spy:point" for c in spy.calls if c[0] != "recorded_changes")


def test_a_run_is_refused_when_its_backends_record_of_the_settings_differs(spy, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"push": {"push_x": 0.06}}))
    spec = RunSpec("spy:point", "good", settings={"push_x": 0.04})
    spy.calls.clear()
    with pytest.raises(ValueError, match=r"settings \{'push_x': 0.06\}, not \{'push_x': 0.04\}"):
        run._check_settings(run.RunFolder(folder), spec)
    assert ("record", "spy:point", spy.inner.settings("", {"push_x": 0.04})) in spy.calls


def test_the_models_are_learned_with_the_skills_backends_topology(spy):
    setup = run.prepare_skill("spy:point", "good", 3, seed=0)
    assert [c for c in spy.calls if c[0] == "topology"] == [("topology", "spy:point")]
    assert [c for c in spy.calls if c[0] == "layout"] == [("layout", "spy:point")]
    assert setup.action_model.layout == POSE
