"""Tests of the run-folder names (issue 44): the slug rule, unique within every experiment."""

from __future__ import annotations

import re

import pytest

from keyframe_lfd.experiments import EXPERIMENTS, METAWORLD_SEARCHES, METAWORLD_TASKS, Variant
from keyframe_lfd.experiments.definition import specs
from keyframe_lfd.run import RunSpec
from keyframe_lfd.slug import slug


@pytest.mark.parametrize(
    "name, expected",
    [
        ("pour adaptive, true object frame", "pour-adaptive-true-object-frame"),
        ("bad a=0.5 w=10", "bad-a0.5-w10"),
        ("non-adaptive", "non-adaptive"),
        ("close-box x0.5", "close-box-x0.5"),
        ("fig8 pour, cma-es clipped", "fig8-pour-cma-es-clipped"),
        ("drawer-open-v3, good", "drawer-open-v3-good"),
        ("  Odd -- NAME!  ", "odd-name"),
        ("", ""),
    ],
)
def test_slug_rule(name, expected):
    assert slug(name) == expected
    assert slug(expected) == expected  # a slug is its own slug


def test_a_name_with_nothing_to_name_a_folder_by_is_refused():
    with pytest.raises(ValueError, match="letters or digits"):
        slug(", ")
    with pytest.raises(ValueError):
        slug("..")


def _all_variants():
    for name, make in EXPERIMENTS.items():
        if name != "metaworld":  # needs Meta-World; its names are built below
            yield name, [v.name for v in make({})]
    yield (
        "metaworld",
        [f"{t}, {m}" for t in METAWORLD_TASKS for m in ("good", "alg1", *METAWORLD_SEARCHES)],
    )


@pytest.mark.parametrize("experiment, names", list(_all_variants()))
def test_every_experiments_slugs_are_unique_and_plain(experiment, names):
    slugs = [slug(n) for n in names]
    assert len(set(slugs)) == len(slugs), experiment
    assert all(re.fullmatch(r"[a-z0-9.-]+", s) for s in slugs)


def test_a_run_is_named_by_its_variants_slug_and_the_display_name_is_kept():
    spec = RunSpec("pour", variant="pour adaptive, true object frame", seed=7)
    assert spec.name == "pour-adaptive-true-object-frame/seed_007"
    assert spec.to_dict()["variant"] == "pour adaptive, true object frame"
    assert RunSpec("close-box", seed=2).name == "/seed_002"  # a run of its own: as before


def test_variants_whose_slugs_collide_are_refused():
    a = Variant("bad a=0.5", "close-box", "bad", {})
    b = Variant("bad a0.5", "close-box", "bad", {})
    assert a.slug == b.slug == "bad-a0.5"
    with pytest.raises(ValueError, match="one run folder name, 'bad-a0.5'"):
        specs("fig7", [a, b], [0])
