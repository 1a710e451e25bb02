"""Tests of keyframe_lfd.paths: every search against brute force over all paths and walks of
small random models (itertools, probabilities multiplied directly, no costs)."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from keyframe_lfd.paths import PROB_EPS, best_walk, most_likely_path, path_costs


def random_model(rng, n, zeros=0.3):
    """start, transmat, end of n states, some entries exactly 0 (and a state that is neither
    prior nor terminal), rows normalised."""
    A = rng.uniform(0.05, 1.0, (n, n)) * (rng.random((n, n)) > zeros)
    A[np.arange(n), (np.arange(n) + 1) % n] += 0.1  # a cycle: every state reaches every other
    A /= A.sum(axis=1, keepdims=True)
    start = rng.uniform(0.05, 1.0, n) * (rng.random(n) > 0.4)
    end = rng.uniform(0.05, 1.0, n) * (rng.random(n) > 0.4)
    start[rng.integers(n)] += 0.5
    end[rng.integers(n)] += 0.5
    return start / start.sum(), A, end / end.sum()


def probability(path, start, A, end):
    """start[s_1] prod A[s_{t-1}, s_t] end[s_L], zero with a self-loop or an epsilon factor."""
    if start[path[0]] <= PROB_EPS or end[path[-1]] <= PROB_EPS:
        return 0.0
    p = start[path[0]] * end[path[-1]]
    for a, b in itertools.pairwise(path):
        p = 0.0 if a == b else p * A[a, b]
    return p


def best_of(paths, start, A, end):
    scored = [(probability(p, start, A, end), list(p)) for p in paths]
    best = max(scored, key=lambda s: s[0], default=(0.0, []))
    return best[1] if best[0] > 0 else []


def simple_paths(n, lo=1):
    for L in range(lo, n + 1):
        yield from itertools.permutations(range(n), L)


def walks(n, lo, hi):
    for L in range(lo, hi + 1):
        yield from itertools.product(range(n), repeat=L)


def test_path_costs_are_minus_log_with_epsilon_and_no_self_loops():
    start = np.array([0.5, PROB_EPS, 2 * PROB_EPS, 0.5 - 3 * PROB_EPS])
    end = np.array([0.0, 0.25, 0.25, 0.5])
    A = np.full((4, 4), 0.25)
    c_start, c_end, c_a = path_costs(start, A, end)
    assert c_start[1] == np.inf  # at epsilon: not a prior state
    assert c_start[2] == pytest.approx(-math.log(2 * PROB_EPS))
    assert c_start[0] == pytest.approx(math.log(2)) and c_end[3] == pytest.approx(math.log(2))
    assert c_end[0] == np.inf
    assert_array_equal(np.diag(c_a), np.inf)
    off = ~np.eye(4, dtype=bool)
    np.testing.assert_allclose(c_a[off], math.log(4))
    assert start[1] == PROB_EPS  # the inputs are left as they were
    assert A[0, 0] == 0.25


@pytest.mark.parametrize("seed", range(12))
def test_the_most_likely_path_is_the_most_probable_simple_path(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 6))
    start, A, end = random_model(rng, n)
    expected = best_of(simple_paths(n), start, A, end)
    assert most_likely_path(start, A, end) == expected
    # no simple path of the unconstrained search is beaten by a walk (costs are non-negative)
    assert probability(expected, start, A, end) >= probability(
        best_of(walks(n, 1, n + 1), start, A, end), start, A, end
    ) * (1 - 1e-12)


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("min_length", [2, 3, 4])
def test_a_minimum_length_takes_the_best_long_enough_simple_path(seed, min_length):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(3, 6))
    start, A, end = random_model(rng, n)
    expected = best_of(simple_paths(n, lo=min_length), start, A, end)
    if not expected:  # no simple path is that long: the best walk of L .. L + n - 1 states
        expected = best_of(walks(n, min_length, min_length + n - 1), start, A, end)
    assert most_likely_path(start, A, end, min_length=min_length) == expected


def test_longer_than_the_states_a_walk_revisits_them():
    rng = np.random.default_rng(7)
    start, A, end = random_model(rng, 3, zeros=0.0)
    path = most_likely_path(start, A, end, min_length=5)
    assert path == best_of(walks(3, 5, 7), start, A, end)
    assert len(path) >= 5 and all(a != b for a, b in itertools.pairwise(path))


def test_with_no_long_walk_the_longest_simple_path_is_taken():
    """A chain 0 -> 1 -> 2 with no way back: no walk of 5 states, the longest path is 3."""
    start = np.array([1.0, 0.0, 0.0])
    end = np.array([0.2, 0.3, 0.5])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    A[2, 2] = 1.0  # a self-loop, which a path never takes
    assert most_likely_path(start, A, end, min_length=5) == [0, 1, 2]
    assert most_likely_path(start, A, end, min_length=2) == [0, 1, 2]  # 0.5 beats 0 -> 1's 0.3
    assert most_likely_path(start, A, end) == [0, 1, 2]
    end2 = np.array([0.9, 0.07, 0.03])
    assert most_likely_path(start, A, end2) == [0]  # the one-state path, unconstrained
    assert most_likely_path(start, A, end2, min_length=2) == [0, 1]  # 0.07 against 0.03


@pytest.mark.parametrize("seed", range(8))
def test_best_walk_is_the_most_probable_walk(seed):
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(2, 5))
    start, A, end = random_model(rng, n)
    costs = path_costs(start, A, end)
    for lo, hi in ((1, 1), (1, 3), (2, 4), (3, 5)):
        assert best_walk(lo, hi, *costs) == best_of(walks(n, lo, hi), start, A, end), (lo, hi)


def test_best_walk_of_lengths_that_exist_nowhere_is_empty():
    start, end = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    A = np.array([[0.0, 1.0], [0.0, 0.0]])  # 0 -> 1 only: every walk has 2 states
    costs = path_costs(start, A, end)
    assert best_walk(3, 4, *costs) == []
    assert best_walk(1, 1, *costs) == []
    assert best_walk(1, 2, *costs) == [0, 1]


@pytest.mark.parametrize("min_length", [1, 2, 4])
def test_no_prior_state_reaching_a_terminal_one_is_an_error(min_length):
    start, end = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    A = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 2 is unreachable
    with pytest.raises(RuntimeError) as excinfo:
        most_likely_path(start, A, end, min_length=min_length)
    assert str(excinfo.value) == "no path from a prior state to a terminal state"


def test_an_end_probability_at_epsilon_is_not_a_terminal_state():
    """The terminal states are those with end > PROB_EPS, as the prior states: at exactly
    epsilon a state is neither (the cost is inf), just above it is one."""
    start = np.array([0.5, 0.5, 0.0])
    end = np.array([PROB_EPS, 2 * PROB_EPS, 1.0 - 3 * PROB_EPS])
    c_start, c_end, _ = path_costs(start, np.full((3, 3), 1 / 3), end)
    assert c_end[0] == np.inf
    assert c_end[1] == pytest.approx(-math.log(2 * PROB_EPS))
    assert c_start[2] == np.inf
    # the one state whose end is epsilon is no terminal state: there is no path at all
    A = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0]])
    with pytest.raises(RuntimeError):
        most_likely_path(np.array([1.0, 0.0, 0.0]), A, np.array([PROB_EPS, 0.0, 0.0]))


def test_zero_probabilities_cost_inf_without_a_warning():
    """log 0 is the intended -inf: no divide-by-zero RuntimeWarning reaches the caller."""
    start, end = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    A = np.array([[0.0, 1.0], [0.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c_start, c_end, c_a = path_costs(start, A, end)
        assert most_likely_path(start, A, end) == [0, 1]
    assert c_start[1] == c_end[0] == c_a[1, 0] == np.inf


def test_an_equally_probable_detour_is_not_taken():
    """start = [0.5, 0.5] and A[0, 1] = 1: the path [1] and the detour [0, 1] are equally
    probable; the search, like brute force scanning the shorter paths first, keeps [1]."""
    start, end = np.array([0.5, 0.5]), np.array([0.0, 1.0])
    A = np.array([[0.0, 1.0], [0.0, 1.0]])
    assert probability([1], start, A, end) == probability([0, 1], start, A, end)
    assert best_of(simple_paths(2), start, A, end) == [1]
    assert most_likely_path(start, A, end) == [1]
    assert most_likely_path(start, A, end, min_length=1) == [1]


def test_best_walk_of_equally_probable_lengths_keeps_the_shortest():
    """0 <-> 1 with probability 1: the walks [0], [0, 1], [0, 1, 0] all have probability 0.5;
    the first in order of length (as brute force scans) is kept."""
    start, end = np.array([1.0, 0.0]), np.array([0.5, 0.5])
    A = np.array([[0.0, 1.0], [1.0, 0.0]])
    costs = path_costs(start, A, end)
    assert best_walk(1, 3, *costs) == best_of(walks(2, 1, 3), start, A, end) == [0]
    assert best_walk(2, 4, *costs) == [0, 1]


def test_no_walk_has_zero_states():
    start, end = np.array([1.0, 0.0]), np.array([0.5, 0.5])
    costs = path_costs(start, np.array([[0.0, 1.0], [1.0, 0.0]]), end)
    assert best_walk(0, 0, *costs) == []
    assert best_walk(0, 1, *costs) == [0]


def test_a_walk_may_need_all_n_extra_lengths():
    """A cycle 0 -> 1 -> 2 -> 0 from prior 0 to terminal 2: walks have 3, 6, 9 ... states, so
    a walk of at least 4 is the last length of the range 4 .. 4 + n - 1 = 6."""
    start, end = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert best_of(walks(3, 4, 5), start, A, end) == []
    assert most_likely_path(start, A, end, min_length=4) == [0, 1, 2, 0, 1, 2]


def test_with_no_long_path_the_next_shorter_length_is_tried_first():
    """A chain 0 -> 1 -> 2 with 2 not terminal: no path of 3, so the best of at least 2
    states, [0, 1] (0.3), though the one-state [0] (0.7) is more probable."""
    start, end = np.array([1.0, 0.0, 0.0]), np.array([0.7, 0.3, 0.0])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert best_of(simple_paths(3, lo=3), start, A, end) == []
    assert most_likely_path(start, A, end, min_length=3) == best_of(
        simple_paths(3, lo=2), start, A, end
    )
    assert most_likely_path(start, A, end, min_length=3) == [0, 1]


def test_with_only_the_one_state_path_it_is_taken_at_any_minimum_length():
    """Prior and terminal state 0 only, and nothing leads back to it: [0] is the only path."""
    start, end = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    for min_length in (1, 2, 3, 5):
        assert most_likely_path(start, A, end, min_length=min_length) == [0], min_length


def test_with_no_long_walk_the_longest_path_is_taken_even_when_a_shorter_one_is_likelier():
    start, end = np.array([1.0, 0.0, 0.0]), np.array([0.1, 0.6, 0.3])
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert most_likely_path(start, A, end, min_length=3) == [0, 1, 2]
    assert most_likely_path(start, A, end, min_length=5) == [0, 1, 2]  # the longest, as at 3


@pytest.mark.parametrize("seed", range(10))
def test_a_left_right_model_below_the_minimum_takes_its_likeliest_longest_path(seed):
    """Meta-World's left-right models (A upper triangular: no walk comes back) with fewer states
    than the minimum: brute force over the simple paths, longest achievable length first."""
    rng = np.random.default_rng(300 + seed)
    n = int(rng.integers(3, 6))
    A = np.triu(rng.uniform(0.05, 1.0, (n, n)) * (rng.random((n, n)) > 0.3), k=1)
    A[np.arange(n - 1), np.arange(1, n)] += 0.05
    A[-1, -1] = 1.0  # the last state's row: a self-loop, which no path takes
    A /= A.sum(axis=1, keepdims=True)
    start, end = rng.uniform(0.05, 1.0, n), rng.uniform(0.05, 1.0, n)
    start, end = start / start.sum(), end / end.sum()
    for length in range(n, 0, -1):
        expected = best_of(itertools.permutations(range(n), length), start, A, end)
        if expected:
            break
    assert most_likely_path(start, A, end, min_length=n + 2) == expected
