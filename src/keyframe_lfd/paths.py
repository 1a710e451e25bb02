"""The most likely state path of an HMM from a prior state to a terminal state (Sec. III-C).

The paper executes a skill by "finding the maximum likelihood path between the prior and
terminal states by using the transition matrix". Over a model's ``(start, transmat, end)``, a
path ``s_1 .. s_L`` has probability ``start[s_1] prod_t A[s_{t-1}, s_t] end[s_L]``; with costs
``-log`` of each factor it is a shortest-path problem from a virtual source (the prior states,
``start > PROB_EPS``, the paper's ``S_pi``) to a virtual sink (the terminal states, ``end >
PROB_EPS``, ``S_zeta``). Self-loops are left out: a keyframe is executed once.

Three searches, each the right tool for one case:

* :func:`most_likely_path` with ``min_length=1``: Dijkstra. Every cost is non-negative, so the
  best path never repeats a state.
* ``min_length > 1``: depth-first branch and bound over simple paths of at least that many
  states (``n <= 8`` states in practice).
* If no simple path is that long: the most probable *walk* of ``min_length`` to
  ``min_length + n - 1`` states, states recurring but never twice in a row, by dynamic
  programming over walk lengths (:func:`best_walk`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["PROB_EPS", "best_walk", "most_likely_path", "path_costs"]

#: Probabilities below this are treated as zero (the paper's epsilon for prior/terminal states).
PROB_EPS = 1e-6


def path_costs(
    startprob: np.ndarray, transmat: np.ndarray, endprob: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``-log`` costs of a path's factors.

    Parameters
    ----------
    startprob, endprob : array, shape (n,)
    transmat : array, shape (n, n)

    Returns
    -------
    c_start, c_end : arrays, shape (n,)
        ``-log start`` (inf off the prior states) and ``-log end`` (inf off the terminal states).
    c_a : array, shape (n, n)
        ``-log A`` with the diagonal set to inf (no self-loops).
    """
    with np.errstate(divide="ignore"):
        c_start = np.where(startprob > PROB_EPS, -np.log(startprob), np.inf)
        c_end = np.where(endprob > PROB_EPS, -np.log(endprob), np.inf)
        c_a = -np.log(transmat)
    np.fill_diagonal(c_a, np.inf)
    return c_start, c_end, c_a


def most_likely_path(
    startprob: np.ndarray, transmat: np.ndarray, endprob: np.ndarray, min_length: int = 1
) -> list[int]:
    """The most probable state path from a prior state to a terminal state.

    Maximises ``start[s_1] prod A[s_{t-1}, s_t] end[s_L]`` over paths without self-loops.

    Parameters
    ----------
    startprob, endprob : array, shape (n,)
    transmat : array, shape (n, n)
    min_length : int
        Only paths of at least this many states (each visited once) are considered; with ``1``
        (the paper's procedure) this is the unconstrained maximum. A larger value guards against
        a degenerate answer: when one state is both a prior and a terminal state, the one-state
        path can be as probable as the whole skill. If no simple path is that long, the most
        probable walk of ``min_length .. min_length + n - 1`` states (:func:`best_walk`); only if
        no such walk exists either, the longest achievable simple path.

    Returns
    -------
    list of int

    Raises
    ------
    RuntimeError
        If no prior state reaches a terminal state.
    """
    costs = path_costs(startprob, transmat, endprob)
    if min_length > 1:
        return _constrained_path(int(min_length), *costs)
    return _shortest_path(*costs)


def _shortest_path(c_start: np.ndarray, c_end: np.ndarray, c_a: np.ndarray) -> list[int]:
    """Dijkstra from the virtual source (costs ``c_start``) to the virtual sink (``c_end``)."""
    n = len(c_start)
    dist = c_start.copy()
    prev = np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    for _ in range(n):
        cand = np.where(done, np.inf, dist)
        u = int(np.argmin(cand))
        if not np.isfinite(cand[u]):
            break
        done[u] = True
        alt = dist[u] + c_a[u]
        better = (alt < dist) & ~done
        dist[better] = alt[better]
        prev[better] = u
    total = dist + c_end
    last = int(np.argmin(total))
    if not np.isfinite(total[last]):
        raise RuntimeError("no path from a prior state to a terminal state")
    path = [last]
    while prev[path[-1]] >= 0:
        path.append(int(prev[path[-1]]))
    return path[::-1]


def _best_simple_path(
    length: int, c_start: np.ndarray, c_end: np.ndarray, c_a: np.ndarray
) -> list[int]:
    """Cheapest simple path of at least ``length`` states, by branch and bound; [] if none."""
    n = len(c_start)
    best: tuple[float, list[int]] = (np.inf, [])

    def extend(path: list[int], cost: float) -> None:
        nonlocal best
        if cost >= best[0]:
            return  # costs only grow: prune
        u = path[-1]
        if len(path) >= length and cost + c_end[u] < best[0]:
            best = (cost + c_end[u], list(path))
        for v in range(n):
            if v not in path and np.isfinite(c_a[u, v]):
                path.append(v)
                extend(path, cost + c_a[u, v])
                path.pop()

    for s0 in np.flatnonzero(np.isfinite(c_start)):
        extend([int(s0)], float(c_start[s0]))
    return best[1]


def _constrained_path(
    min_length: int, c_start: np.ndarray, c_end: np.ndarray, c_a: np.ndarray
) -> list[int]:
    n = len(c_start)
    if min_length <= n and (path := _best_simple_path(min_length, c_start, c_end, c_a)):
        return path
    walk = best_walk(min_length, min_length + n - 1, c_start, c_end, c_a)
    if walk:
        return walk
    # the longest achievable: all n states first when min_length > n (none of that length tried)
    for length in range(min(min_length - 1, n), 0, -1):
        if path := _best_simple_path(length, c_start, c_end, c_a):
            return path
    raise RuntimeError("no path from a prior state to a terminal state")


def best_walk(
    lo: int, hi: int, c_start: np.ndarray, c_end: np.ndarray, c_a: np.ndarray
) -> list[int]:
    """Cheapest walk of ``lo`` to ``hi`` states (states may recur, no self-loops); [] if none.

    Parameters
    ----------
    lo, hi : int
        Smallest and largest number of states.
    c_start, c_end, c_a
        As :func:`path_costs` returns them.

    Returns
    -------
    list of int
    """
    cost = c_start.copy()  # cost[v]: cheapest walk of the current length ending in v
    back: list[np.ndarray] = []
    best: tuple[float, int, int] = (np.inf, -1, -1)  # (total, length, last state)
    for length in range(1, hi + 1):
        if length > 1:
            step = cost[:, None] + c_a  # (from, to)
            back.append(np.argmin(step, axis=0))
            cost = step.min(axis=0)
        if length >= lo:
            total = cost + c_end
            v = int(np.argmin(total))
            if total[v] < best[0]:
                best = (float(total[v]), length, v)
    if not np.isfinite(best[0]):
        return []
    _, length, v = best
    walk = [v]
    for t in range(length - 2, -1, -1):
        walk.append(int(back[t][walk[-1]]))
    return walk[::-1]
