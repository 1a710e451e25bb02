"""Tests of keyframe_lfd.backends.metaworld.keyframes: extraction, alignment, frame weights."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.backends.metaworld.keyframes import (
    align_keyframes,
    debounce,
    dtw_first_match,
    extract_keyframes,
    frame_weights,
)
from keyframe_lfd.backends.metaworld.settings import ExtractionSettings, MetaWorldConfig


def test_keyframes_where_the_hand_rests_the_path_turns_and_the_gripper_acts():
    # an L: 20 steps along x, then 20 along y; the gripper closes at step 30 on the way and
    # acts where the hand comes to rest, at 40, until the end
    hand = np.vstack(
        [
            np.c_[np.linspace(0, 0.2, 21), np.zeros(21), np.zeros(21)],
            np.c_[np.full(20, 0.2), np.linspace(0.01, 0.2, 20), np.zeros(20)],
            np.tile([0.2, 0.2, 0.0], (10, 1)),
        ]
    )
    grip = np.where(np.arange(len(hand) - 1) < 30, -1.0, 1.0)
    keys, commands = extract_keyframes(hand, grip)
    assert keys == [20, 40, len(grip)]
    # the command given at each keyframe: the change acts at the rest, not at the corner
    assert_array_equal(commands, [-1.0, 1.0, 1.0])
    # a tolerance wider than the L: no corner; keyframes closer than min_gap merge into the later
    wide = extract_keyframes(
        hand, grip, MetaWorldConfig(extraction=ExtractionSettings(path_tolerance=0.5))
    )
    assert wide[0] == [40, 50]
    cfg = MetaWorldConfig(extraction=ExtractionSettings(path_tolerance=0.5, min_gap=12))
    assert extract_keyframes(hand, grip, cfg)[0] == [len(grip)]
    # a change that no rest follows acts where it happens
    moving = np.c_[np.linspace(0, 0.5, 51), np.zeros(51), np.zeros(51)]
    keys, commands = extract_keyframes(moving, grip)
    assert keys == [30, 50]
    assert_array_equal(commands, [1.0, 1.0])
    with pytest.raises(ValueError, match=r"\(T \+ 1, 3\) and \(T,\)"):
        extract_keyframes(hand, grip[:-1])


def test_debounce_removes_short_runs_but_the_first():
    g = np.array([0.5] * 3 + [1.0] * 10 + [0.5] * 2 + [1.0] * 6 + [0.5] * 12)
    assert_array_equal(
        debounce(g, min_run=5), [0.5] * 3 + [1.0] * 10 + [1.0] * 2 + [1.0] * 6 + [0.5] * 12
    )
    assert_array_equal(debounce(g, min_run=1), g)


def test_the_contact_rule_puts_the_approach_in_the_objects_frame_and_the_retreat_in_the_goals():
    frames = np.array([[0, 0, 0, 1, 0, 0, 0], [0.3, 0, 0, 1, 0, 0, 0]], dtype=float)
    p = np.array(
        [
            [0.1, 0, 0.2],  # high over the object: about as far from both frames
            [0, 0, 0.05],  # the grasp, the nearest approach to the object
            [0.005, 0, 0.05],  # at rest by it, within the 1 cm radius
            [0.15, 0, 0.1],  # carried halfway
            [0.3, 0, 0.02],  # at the goal
            [0.3, 0, 0.2],  # leaving it
        ]
    )
    d_o = np.sum(p**2, axis=1)
    d_g = np.sum((p - [0.3, 0, 0]) ** 2, axis=1)
    shepard = d_o / (d_o + d_g)
    assert_allclose(frame_weights(p, frames), shepard)
    contact = frame_weights(p, frames, "contact", radius=0.01)
    assert_allclose(contact, [0, 0, 0, shepard[3], 1, 1])
    # with no radius only the nearest approaches themselves are cut to their frame
    assert_allclose(frame_weights(p, frames, "contact", radius=0.0), [0, 0, *shepard[2:4], 1, 1])
    # a goal reached before the object is left (a press whose goal is by the object): the
    # object's frame wins, the later keyframes keep their distance weights
    near = np.array([[0.3, 0, 0.1], [0.02, 0, 0], [0.0, 0, 0.0], [0.25, 0, 0.1]])
    w = frame_weights(near, np.array([[0, 0, 0, 1, 0, 0, 0], [0.02, 0, 0, 1, 0, 0, 0]]), "contact")
    assert_array_equal(w[:3], 0.0)
    assert 0.0 < w[3] < 1.0
    with pytest.raises(ValueError, match="rule: expected"):
        frame_weights(p, frames, "nearest")
    with pytest.raises(ValueError, match="frame_rule: expected"):
        ExtractionSettings(frame_rule="nearest")


# ------------------------------------------------------------------ keyframes aligned by DTW
def _warping_paths(n: int, m: int):
    """Every warping path from (0, 0) to (n - 1, m - 1), steps of one row of either or both."""
    if n == 1 and m == 1:
        yield [(0, 0)]
        return
    for di, dj in ((1, 1), (1, 0), (0, 1)):
        if n - di >= 1 and m - dj >= 1:
            for path in _warping_paths(n - di, m - dj):
                yield [*path, (n - 1, m - 1)]


def test_dtw_first_match_follows_an_optimal_warping_path_by_brute_force():
    rng = np.random.default_rng(0)
    for n, m in [(1, 1), (1, 4), (4, 1), (3, 5), (5, 3), (5, 5)]:
        a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        cost = np.linalg.norm(a[:, None] - b[None], axis=2)
        paths = list(_warping_paths(n, m))
        totals = np.array([sum(cost[i, j] for i, j in p) for p in paths])
        optimal = [p for p, t in zip(paths, totals, strict=True) if t <= totals.min() + 1e-12]
        firsts = {tuple(min(j for i, j in p if i == r) for r in range(n)) for p in optimal}
        assert tuple(dtw_first_match(a, b)) in firsts
    # a sequence against itself slowed down: each row meets its first copy
    a = np.arange(4.0)[:, None]
    assert_array_equal(dtw_first_match(a, np.repeat(a, 3, axis=0)), [0, 3, 6, 9])
    with pytest.raises(ValueError, match=r"expected shapes \(n, d\) and \(m, d\)"):
        dtw_first_match(np.zeros((3, 2)), np.zeros((3, 3)))


def test_aligned_keyframes_give_every_demonstration_the_references_keyframes():
    # three recordings of one motion: over the object, rest; down, rest, close; on through a
    # bend to the goal, rest. The bend is sharp enough to be a keyframe in one recording only.
    def track(speed: float, bend: float):
        points = [[0.05, 0, 0.2], [0, 0, 0.2], [0, 0, 0.05], [0, 0.1, 0.075 + bend], [0, 0.2, 0.1]]
        hand = [np.array(points[0], dtype=float)]
        for i, (a, b) in enumerate(zip(points[:-1], points[1:], strict=True)):
            hand += list(np.linspace(a, b, int(30 / speed) + 1)[1:])
            if i != 2:  # no rest at the bend
                hand += [hand[-1]] * 6
        hand = np.array(hand)
        grip = np.full(len(hand) - 1, -1.0)
        grip[int(np.flatnonzero(hand[:, 2] <= 0.05)[0]) :] = 1.0
        return hand, grip, np.zeros(3)

    tracks = [track(1.0, 0.002), track(0.8, 0.02), track(1.25, 0.002)]
    own = [extract_keyframes(h, g) for h, g, _ in tracks]
    counts = [len(k) for k, _ in own]
    assert counts[1] == counts[0] + 1 == counts[2] + 1  # the bend: a keyframe of one only
    aligned = align_keyframes(tracks)
    assert aligned[0][0] == own[0][0]  # the reference: the first with the median count
    for (keys, commands), (hand, grip, _) in zip(aligned, tracks, strict=True):
        assert len(keys) == counts[0] and keys[-1] == len(grip)
        assert np.all(np.diff(keys) > 0) and keys[0] >= 1
        assert_array_equal(commands, own[0][1])
        # every carried keyframe lands where the reference's is on the shared path
        assert_allclose(hand[keys], tracks[0][0][own[0][0]], atol=0.003)
