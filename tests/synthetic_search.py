"""Synthetic search problems with a known optimum, for the black-box baselines' tests and
``lab/baselines_synthetic.py``: a success region and the plain ask/tell loop over it.

Not a model of any task: an execution "succeeds" iff ``q(x) = sum_i ((x_i - optimum_i) /
radii_i)^2 < 1``; its "log-likelihood" is ``-q(x) / 2`` and the threshold ``-1/2``, so
:func:`keyframe_lfd.baselines.goal_reward` turns it into the baselines' binary or clipped reward
exactly as it does a goal model's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.baselines import Optimizer

#: Algorithm 1's budgets in the experiments, in updates of 5 executions: fig7 (close the box)
#: 20 episodes, fig8 (close the box and pour) 10.
UPDATES = {"fig7": 20, "fig8": 10}
ROLLOUTS = 5


@dataclass(frozen=True)
class SuccessRegion:
    """An ellipsoidal success region around ``optimum`` with half-axes ``radii``, shape (d,)."""

    optimum: np.ndarray
    radii: np.ndarray

    #: ``tau_s`` of the region's log-likelihood.
    threshold = -0.5

    @classmethod
    def around(
        cls,
        start: ArrayLike,
        stds: ArrayLike,
        rng: np.random.Generator,
        offset: float = 3.0,
        n_tight: int | None = None,
        tight_radius: float = 2.8,
        loose_radius: float = 8.0,
    ) -> SuccessRegion:
        """A region whose optimum is ``offset`` exploration standard deviations (``stds``,
        shape (d,)) from ``start`` along a random direction of the first ``n_tight``
        coordinates (all by default; the others' optimum is the start), with radii
        ``tight_radius`` (those coordinates) and ``loose_radius`` (the others) in stds."""
        x0 = np.asarray(start, dtype=float)
        s = np.asarray(stds, dtype=float)
        if x0.ndim != 1 or s.shape != x0.shape or np.any(s <= 0):
            raise ValueError(f"start, stds: expected two (d,) arrays, stds > 0; got {x0.shape}")
        d = x0.size
        k = d if n_tight is None else int(n_tight)
        if not 1 <= k <= d:
            raise ValueError(f"n_tight: expected 1 to d = {d}, got {k}")
        u = rng.standard_normal(k)
        a = np.zeros(d)
        a[:k] = offset * u / np.linalg.norm(u)
        radii = s * np.where(np.arange(d) < k, tight_radius, loose_radius)
        return cls(optimum=x0 + s * a, radii=radii)

    def q(self, X: ArrayLike) -> np.ndarray:
        """Squared scaled distance to the optimum, shape (n,) for X (n, d) or (d,)."""
        z = (np.atleast_2d(np.asarray(X, dtype=float)) - self.optimum) / self.radii
        return np.sum(z**2, axis=-1)

    def log_likelihood(self, X: ArrayLike) -> np.ndarray:
        """``-q / 2``, shape (n,)."""
        return -0.5 * self.q(X)

    def success(self, X: ArrayLike) -> np.ndarray:
        """``log_likelihood > threshold``, shape (n,) of bool."""
        return self.log_likelihood(X) > self.threshold


@dataclass(frozen=True)
class SearchHistory:
    """What :func:`run_search` did: ``means`` (n_updates + 1, d), the optimiser's mean before
    the first update and after each; ``candidates`` (n_updates, n_rollouts, d); ``rewards``
    (n_updates, n_rollouts)."""

    means: np.ndarray
    candidates: np.ndarray
    rewards: np.ndarray


def run_search(
    optimizer: Optimizer,
    reward: Callable[[np.ndarray], ArrayLike],
    n_updates: int,
    rng: np.random.Generator,
) -> SearchHistory:
    """``n_updates`` ask/reward/tell updates, every ask drawing from ``rng``.

    ``reward(candidates (n_rollouts, d)) -> (n_rollouts,)``.
    """
    means = [optimizer.mean]
    cands, rews = [], []
    for _ in range(n_updates):
        X = optimizer.ask(rng)
        r = np.asarray(reward(X.copy()), dtype=float)
        if not np.isfinite(r).all():
            raise ValueError(f"rewards: expected finite values, got {r}")
        optimizer.tell(X, r)
        cands.append(X)
        rews.append(r)
        means.append(optimizer.mean)
    return SearchHistory(np.array(means), np.array(cands), np.array(rews))
