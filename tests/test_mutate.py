"""Tests of scripts/mutate.py (``make mutate``): its targets exist, its names parse as mutmut
writes them, its equivalents files are well-formed, and the constants it scales are the
skills' physical numbers."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mutate():
    spec = importlib.util.spec_from_file_location("mutate", ROOT / "scripts" / "mutate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["mutate"] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules["mutate"]


def test_every_target_names_a_module_and_the_tests_that_mirror_it(mutate):
    for name, target in mutate.TARGETS.items():
        assert (ROOT / "src" / "keyframe_lfd" / target.source).is_file(), name
        assert target.tests, name
        for test in target.tests:
            assert (ROOT / test).is_file(), (name, test)


def test_mutant_names_give_their_function(mutate):
    # mutmut's names: x_<function>, and xǁ<Class>ǁ<method> for a method
    assert mutate._function_of("keyframe_lfd.paths.x_best_walk__mutmut_12") == "best_walk"
    key = "keyframe_lfd.layout.xǁKeyframeLayoutǁ_origins__mutmut_3"
    assert mutate._function_of(key) == "KeyframeLayout._origins"
    key = "keyframe_lfd.sim.skills.pour.x__cup_pose__mutmut_1"
    assert mutate._function_of(key) == "_cup_pose"


def test_function_patterns_become_mutmut_globs(mutate):
    t = mutate.Target(
        "baselines.py", ("tests/test_baselines.py",), ("goal_reward", "BaselineState.*")
    )
    assert mutate._globs(t) == [
        "keyframe_lfd.baselines.x_goal_reward__mutmut_*",
        "keyframe_lfd.baselines.xǁBaselineStateǁ*__mutmut_*",
    ]
    assert mutate._counts(t, "keyframe_lfd.baselines.x_goal_reward__mutmut_2")
    assert not mutate._counts(t, "keyframe_lfd.baselines.x_goal_rewards__mutmut_2")
    assert mutate._counts(t, "keyframe_lfd.baselines.xǁBaselineStateǁto_json__mutmut_1")
    assert mutate._globs(mutate.Target("sim/skills/pour.py", ("t",))) == []


def test_equivalents_files_are_well_formed_and_name_their_reason(mutate):
    for path in sorted((ROOT / "docs" / "mutation" / "equivalent").glob("*.toml")):
        assert path.stem in mutate.TARGETS, path
        entries = tomllib.loads(path.read_text())["equivalent"]
        for e in entries:
            assert set(e) == {"function", "from", "to", "why"}, (path, e)
            assert e["why"].strip() and e["from"] != e["to"], (path, e)
        keys = [(e["function"], e["from"], e["to"]) for e in entries]
        assert len(keys) == len(set(keys)), f"{path}: an entry is listed twice"


def test_an_equivalent_matches_its_function_and_lines_only(mutate):
    eqs = [{"function": "f", "from": "a = 1", "to": "a = 2", "why": "w"}]
    assert mutate._is_equivalent(eqs, "f", ("a = 1", "a = 2")) is eqs[0]
    assert mutate._is_equivalent(eqs, "g", ("a = 1", "a = 2")) is None
    assert mutate._is_equivalent(eqs, "f", ("a = 1", "a = 3")) is None


def test_the_constants_scaled_are_the_skills_physical_numbers(mutate):
    names = [c[0] for c in mutate._physical_constants(mutate.TARGETS["close_box"])]
    assert {"LID_FRICTIONLOSS", "LID_MASS", "LID_DAMPING", "BOX_MASS", "BOX_SIZE"} <= set(names)
    assert "BOX_RGB" not in names  # a colour, not physics
    assert "LID_ARMATURE" not in names  # zero: scaling changes nothing
    assert "POSITIONS" not in names and "KINDS" not in names  # arrays and tables
    pour = [c[0] for c in mutate._physical_constants(mutate.TARGETS["pour"])]
    assert {"PELLET_MASS", "N_PELLETS", "MIN_POURED_FRACTION"} <= set(pour)
