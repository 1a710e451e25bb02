"""The ask/tell optimisers of the baselines: episodic black-box searches that maximise a reward.

One protocol (:class:`Optimizer`): ``X = opt.ask(rng)`` proposes ``n_rollouts`` parameter
vectors, the caller executes them and tells their rewards, ``opt.tell(X, rewards)``; the current
:attr:`~Optimizer.mean` is what gets evaluated. Three of them, built by name with
:func:`make_optimizer`: ``"cma-es"`` (:class:`CMAES`, pycma), ``"pi-bb"`` (:class:`PIBB`) and
``"power"`` (:class:`PoWER`). They know nothing of keyframes or the simulator.

Every optimiser draws only from the ``numpy.random.Generator`` handed to :meth:`Optimizer.ask`
(neither pycma's ``seed`` option nor the global numpy generator is used). Their settings:
docs/decisions/baselines.md, "CMA-ES: sigma0 = 1 and pycma's defaults" and "PI^BB: diagonal
covariance update, bounds relative to the start".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.baselines.validation import (
    _check_finite,
    _check_mean_cov,
    _check_positive_int,
    _check_rng,
    _float_array,
)

if TYPE_CHECKING:  # pragma: no cover
    import cma

#: The method names :func:`make_optimizer` accepts.
METHODS = ("cma-es", "pi-bb", "power")


# ---------------------------------------------------------------------------------------------
# the ask/tell protocol
# ---------------------------------------------------------------------------------------------


@runtime_checkable
class Optimizer(Protocol):
    """An episodic black-box optimiser that maximises a reward.

    One update: ``X = opt.ask(rng)`` proposes ``n_rollouts`` parameter vectors, the caller
    executes them and tells their rewards, ``opt.tell(X, rewards)``; then :attr:`mean` is the
    current estimate (the one that gets evaluated).
    """

    n_rollouts: int

    @property
    def dim(self) -> int: ...

    @property
    def mean(self) -> np.ndarray:
        """The current estimate, shape (d,)."""
        ...

    @property
    def covariance(self) -> np.ndarray:
        """The current exploration covariance, shape (d, d)."""
        ...

    def ask(self, rng: np.random.Generator) -> np.ndarray:
        """Candidates to execute, shape (n_rollouts, d)."""
        ...

    def tell(self, candidates: ArrayLike, rewards: ArrayLike) -> None:
        """Update with the rewards (n_rollouts,) of the candidates last asked; higher is better."""
        ...


class _BatchOptimizer:
    """Shared checks of the ask/tell protocol; subclasses implement ``_ask`` and ``_update``."""

    def __init__(self, mean: ArrayLike, covariance: ArrayLike, n_rollouts: int) -> None:
        self._mean0, self._cov0 = _check_mean_cov(mean, covariance)
        self.n_rollouts = _check_positive_int(n_rollouts, "n_rollouts")
        self._pending: np.ndarray | None = None
        self.n_updates = 0

    @property
    def dim(self) -> int:
        return int(self._mean0.size)

    def ask(self, rng: np.random.Generator) -> np.ndarray:
        """Propose ``n_rollouts`` candidates, shape (n_rollouts, d), drawn from ``rng`` only.

        A new ask replaces candidates not yet told.
        """
        X = np.array(self._ask(_check_rng(rng)), dtype=float)
        if X.shape != (self.n_rollouts, self.dim):  # pragma: no cover - a subclass bug
            raise RuntimeError(f"ask: produced shape {X.shape}, not {(self.n_rollouts, self.dim)}")
        self._pending = X.copy()
        return X

    def tell(self, candidates: ArrayLike, rewards: ArrayLike) -> None:
        """Update from the rewards, shape (n_rollouts,), of exactly the last :meth:`ask`'s batch.

        Rewards must be finite (higher is better); no pending ask, another batch or bad rewards
        raise ``ValueError``.
        """
        if self._pending is None:
            raise ValueError("tell: no candidates pending; call ask() first")
        X = _float_array(candidates, "candidates")
        if X.shape != self._pending.shape or not np.array_equal(X, self._pending):
            raise ValueError(
                f"candidates: expected the {self._pending.shape} batch returned by the last ask()"
            )
        r = _float_array(rewards, "rewards")
        if r.shape != (self.n_rollouts,):
            raise ValueError(f"rewards: expected shape ({self.n_rollouts},), got {r.shape}")
        _check_finite(r, "rewards")
        self._update(self._pending, r)
        self._pending = None
        self.n_updates += 1

    # subclass hooks
    def _ask(self, rng: np.random.Generator) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _update(self, X: np.ndarray, rewards: np.ndarray) -> None:  # pragma: no cover
        raise NotImplementedError


# ---------------------------------------------------------------------------------------------
# CMA-ES (pycma)
# ---------------------------------------------------------------------------------------------


class CMAES(_BatchOptimizer):
    """CMA-ES through pycma's ``cma.CMAEvolutionStrategy``, maximising the reward.

    Parameters
    ----------
    mean : array_like, shape (d,)
        ``x0``, the start.
    covariance : array_like, shape (d, d)
        Its standard deviations ``s`` are pycma's ``CMA_stds``: the search starts as
        ``N(x0, sigma0^2 diag(s)^2)`` (correlations are not used).
    n_rollouts : int
        pycma's ``popsize``, >= 2.
    sigma0 : float
        pycma's initial step size in units of ``s``; 1 expects the optimum within about
        ``x0 +- 3 s`` (docs/decisions/baselines.md, "CMA-ES: sigma0 = 1 and pycma's defaults").
    options : dict, optional
        More pycma options, overriding ``CMA_stds`` and the silencing defaults (``verbose=-9``,
        ``verb_disp=0``, ``verb_log=0``) if given; ``popsize``, ``randn`` and ``seed`` raise
        ValueError. The rest is pycma's default (active CMA, mirrored sampling).

    Notes
    -----
    pycma minimises: :meth:`tell` passes ``-rewards``. Its normal deviates come through ``randn``
    from the generator given to :meth:`ask`; ``seed`` is NaN, so pycma never reseeds numpy.
    """

    def __init__(
        self,
        mean: ArrayLike,
        covariance: ArrayLike,
        n_rollouts: int = 5,
        sigma0: float = 1.0,
        options: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(mean, covariance, n_rollouts)
        _check_positive_int(n_rollouts, "n_rollouts", 2, " (pycma's popsize)")
        if not (math.isfinite(sigma0) and sigma0 > 0):
            raise ValueError(f"sigma0: expected a finite value > 0, got {sigma0!r}")
        self.sigma0 = float(sigma0)
        managed = {"popsize", "randn", "seed"} & set(options or {})
        if managed:
            raise ValueError(
                f"options: {sorted(managed)} are set by CMAES (popsize = n_rollouts, randn from "
                "the generator of ask()); pass n_rollouts instead of popsize"
            )
        self._rng: np.random.Generator | None = None
        opts: dict[str, Any] = {
            "popsize": self.n_rollouts,
            "CMA_stds": np.sqrt(np.diag(self._cov0)),
            "randn": self._randn,
            "seed": float("nan"),
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        opts.update(dict(options or {}))
        # pycma imported here, not with the module: it imports scipy.stats and matplotlib.pyplot
        # (1.1 s), which every worker and command paid for, whatever its method
        import cma

        self._es = cma.CMAEvolutionStrategy(self._mean0.copy(), self.sigma0, opts)

    def _randn(self, *shape: int) -> np.ndarray:
        if self._rng is None:
            raise RuntimeError("pycma drew a random number outside ask()")
        return self._rng.standard_normal(shape)

    def _ask(self, rng: np.random.Generator) -> np.ndarray:
        self._rng = rng
        try:
            return np.array(self._es.ask(), dtype=float)
        finally:
            self._rng = None

    def _update(self, X: np.ndarray, rewards: np.ndarray) -> None:
        self._es.tell(list(X), list(-rewards))

    @property
    def mean(self) -> np.ndarray:
        """pycma's distribution mean, shape (d,)."""
        return np.array(self._es.mean, dtype=float)

    @property
    def sigma(self) -> float:
        """pycma's current overall step size (``sigma0`` at the start)."""
        return float(self._es.sigma)

    @property
    def covariance(self) -> np.ndarray:
        """``sigma^2 diag(s) C diag(s)``: the covariance pycma samples from, shape (d, d)."""
        es = self._es
        C = es.sigma_vec.transform_covariance_matrix(np.asarray(es.sm.covariance_matrix))
        return es.sigma**2 * np.array(C, dtype=float)

    @property
    def es(self) -> cma.CMAEvolutionStrategy:
        """The wrapped pycma object (for inspection)."""
        return self._es


# ---------------------------------------------------------------------------------------------
# shared pieces of PI^BB and PoWER
# ---------------------------------------------------------------------------------------------


def _exp_range_weights(rewards: np.ndarray, eliteness: float) -> np.ndarray:
    """``exp(-h (R_max - R) / (R_max - R_min))``, all ones when the range is zero; (n,)."""
    span = float(rewards.max() - rewards.min())
    if span == 0.0:
        return np.ones_like(rewards)
    return np.exp(-eliteness * (rewards.max() - rewards) / span)


class _CovarianceBounds:
    """Floor (and optional cap) of an adapted covariance, relative to the initial one.

    Diagonal: each standard deviation within ``[lo, hi]`` times its initial value (dmpbbo's
    ``diagonal_min`` / ``diagonal_max``, made relative: the parameters mix metres and radians).
    Full: the same bounds on the eigenvalues of ``L^-1 C L^-T``, ``L L^T = C_0``.
    """

    def __init__(self, cov0: np.ndarray, lo: float, hi: float | None) -> None:
        if not (math.isfinite(lo) and 0 < lo <= 1):
            raise ValueError(f"min_std_ratio: expected a value in (0, 1], got {lo!r}")
        if hi is not None and not (math.isfinite(hi) and hi >= 1):
            raise ValueError(f"max_std_ratio: expected None or a finite value >= 1, got {hi!r}")
        self.lo, self.hi = float(lo), hi
        self._var0 = np.diag(cov0).copy()
        self._L = np.linalg.cholesky(cov0)

    def diagonal(self, var: np.ndarray) -> np.ndarray:
        hi = np.inf if self.hi is None else self.hi**2
        return np.diag(np.clip(var, self.lo**2 * self._var0, hi * self._var0))

    def full(self, cov: np.ndarray) -> np.ndarray:
        W = np.linalg.solve(self._L, np.linalg.solve(self._L, cov).T)
        W = 0.5 * (W + W.T)
        eig, vec = np.linalg.eigh(W)
        hi = np.inf if self.hi is None else self.hi**2
        W = (vec * np.clip(eig, self.lo**2, hi)) @ vec.T
        out = self._L @ W @ self._L.T
        return 0.5 * (out + out.T)


_COVARIANCE_UPDATES = ("diagonal", "full", "none")


# ---------------------------------------------------------------------------------------------
# PI^BB
# ---------------------------------------------------------------------------------------------


class PIBB(_BatchOptimizer):
    """PI^BB: reward-weighted averaging with covariance matrix adaptation.

    Stulp & Sigaud, "Path Integral Policy Improvement with Covariance Matrix Adaptation", ICML 2012
    (and Paladyn 2013); the options are dmpbbo's ``UpdaterCovarAdaptation``'s. One update: sample
    ``theta_k ~ N(theta, Sigma)``, ``k = 1..K``; weight ``P_k = exp(-h (R_max - R_k) / (R_max -
    R_min))``, normalised (all equal if the rewards are); ``theta' = sum_k P_k theta_k``;
    ``Sigma' = (1 - lr) Sigma + lr sum_k P_k (theta_k - theta)(theta_k - theta)^T``, about the *old*
    mean (a long step widens the search), bounded. No memory: after a batch of failures the mean
    moves to their average.

    Parameters
    ----------
    mean : array_like, shape (d,)
    covariance : array_like, shape (d, d)
        ``Sigma_0``.
    n_rollouts : int
        ``K``.
    eliteness : float
        ``h``; 10 as in Stulp & Sigaud and dmpbbo.
    covariance_update : {"diagonal", "full", "none"}
        Adapt the diagonal (default, dmpbbo's ``diag_only``), the full matrix, or nothing.
    learning_rate : float
        ``lr`` in (0, 1].
    min_std_ratio, max_std_ratio : float, float or None
        Every standard deviation (whitened eigenvalue for ``"full"``) stays within these
        multiples of its initial value (docs/decisions/baselines.md, "PI^BB: diagonal
        covariance update, bounds relative to the start").
    """

    def __init__(
        self,
        mean: ArrayLike,
        covariance: ArrayLike,
        n_rollouts: int = 5,
        eliteness: float = 10.0,
        covariance_update: str = "diagonal",
        learning_rate: float = 1.0,
        min_std_ratio: float = 0.1,
        max_std_ratio: float | None = None,
    ) -> None:
        super().__init__(mean, covariance, n_rollouts)
        if not (math.isfinite(eliteness) and eliteness > 0):
            raise ValueError(f"eliteness: expected a finite value > 0, got {eliteness!r}")
        if covariance_update not in _COVARIANCE_UPDATES:
            raise ValueError(
                f"covariance_update: expected one of {_COVARIANCE_UPDATES}, "
                f"got {covariance_update!r}"
            )
        if not (math.isfinite(learning_rate) and 0 < learning_rate <= 1):
            raise ValueError(f"learning_rate: expected a value in (0, 1], got {learning_rate!r}")
        self.eliteness = float(eliteness)
        self.covariance_update = covariance_update
        self.learning_rate = float(learning_rate)
        self._bounds = _CovarianceBounds(self._cov0, min_std_ratio, max_std_ratio)
        self._mean = self._mean0.copy()
        self._cov = self._cov0.copy()
        self._chol = np.linalg.cholesky(self._cov)
        self.last_weights: np.ndarray | None = None

    @property
    def mean(self) -> np.ndarray:
        return self._mean.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._cov.copy()

    def _ask(self, rng: np.random.Generator) -> np.ndarray:
        z = rng.standard_normal((self.n_rollouts, self.dim))
        return self._mean + z @ self._chol.T

    def _update(self, X: np.ndarray, rewards: np.ndarray) -> None:
        w = _exp_range_weights(rewards, self.eliteness)
        w = w / w.sum()
        self.last_weights = w
        eps = X - self._mean  # about the old mean
        self._mean = w @ X
        if self.covariance_update == "none":
            return
        lr = self.learning_rate
        if self.covariance_update == "diagonal":
            var = (1 - lr) * np.diag(self._cov) + lr * (w @ eps**2)
            self._cov = self._bounds.diagonal(var)
        else:
            scatter = (eps * w[:, None]).T @ eps
            self._cov = self._bounds.full((1 - lr) * self._cov + lr * scatter)
        self._chol = np.linalg.cholesky(self._cov)


# ---------------------------------------------------------------------------------------------
# PoWER
# ---------------------------------------------------------------------------------------------

_REWARD_TRANSFORMS = ("identity", "exp")


class PoWER(_BatchOptimizer):
    """Episodic PoWER (Policy learning by Weighting Exploration with the Returns).

    Kober & Peters, "Policy Search for Motor Primitives in Robotics", NIPS 2009 (and Machine
    Learning 84, 2011): with
    ``theta_j = theta + eps_j``, ``eps_j ~ N(0, Sigma)``,
    ``theta' = theta + sum_j R_j eps_j / sum_j R_j`` (returns ``R_j >= 0``) over the best
    rollouts so far. Here the ``n_best`` highest rewards of all rollouts are kept (ties to the
    more recent, so the memory follows a binary reward's search), ``theta'`` is their
    reward-weighted average, and the mean stays while every kept reward is 0.

    Parameters
    ----------
    mean : array_like, shape (d,)
    covariance : array_like, shape (d, d)
        The exploration covariance ``Sigma``.
    n_rollouts, n_best : int
        Rollouts per update; rollouts the update uses (default 10, two batches).
    reward_transform : {"identity", "exp"}
        The rewards as returns (>= 0, else ValueError), or ``exp(-h (R_max - R) / (R_max - R_min))``
        over the kept rollouts, for rewards of any sign.
    eliteness : float
        ``h`` of ``"exp"``.
    adapt_covariance : bool
        ``Sigma`` becomes the reward-weighted second moment of the kept ``eps_j``, diagonal, floored
        at ``min_std_ratio`` times the initial standard deviations (as :class:`PIBB`).
    min_std_ratio : float
    """

    def __init__(
        self,
        mean: ArrayLike,
        covariance: ArrayLike,
        n_rollouts: int = 5,
        n_best: int = 10,
        reward_transform: str = "identity",
        eliteness: float = 10.0,
        adapt_covariance: bool = False,
        min_std_ratio: float = 0.1,
    ) -> None:
        super().__init__(mean, covariance, n_rollouts)
        self.n_best = _check_positive_int(n_best, "n_best")
        if reward_transform not in _REWARD_TRANSFORMS:
            raise ValueError(
                f"reward_transform: expected one of {_REWARD_TRANSFORMS}, got {reward_transform!r}"
            )
        if not (math.isfinite(eliteness) and eliteness > 0):
            raise ValueError(f"eliteness: expected a finite value > 0, got {eliteness!r}")
        self.reward_transform = reward_transform
        self.eliteness = float(eliteness)
        self.adapt_covariance = bool(adapt_covariance)
        self._bounds = _CovarianceBounds(self._cov0, min_std_ratio, None)
        self._mean = self._mean0.copy()
        self._cov = self._cov0.copy()
        self._chol = np.linalg.cholesky(self._cov)
        self._mem_x = np.empty((0, self.dim))
        self._mem_r = np.empty(0)
        self._mem_t = np.empty(0, dtype=int)  # update index, for tie-breaking by recency

    @property
    def mean(self) -> np.ndarray:
        return self._mean.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._cov.copy()

    @property
    def memory(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept rollouts: parameters (n, d) and rewards (n,), best first."""
        return self._mem_x.copy(), self._mem_r.copy()

    def _ask(self, rng: np.random.Generator) -> np.ndarray:
        z = rng.standard_normal((self.n_rollouts, self.dim))
        return self._mean + z @ self._chol.T

    def _update(self, X: np.ndarray, rewards: np.ndarray) -> None:
        if self.reward_transform == "identity" and np.any(rewards < 0):
            i = int(np.flatnonzero(rewards < 0)[0])
            raise ValueError(
                f"rewards: PoWER with reward_transform='identity' needs rewards >= 0, got "
                f"{float(rewards[i])!r} at index {i}; use reward_transform='exp' for rewards of "
                "any sign"
            )
        x = np.vstack([X, self._mem_x])
        r = np.concatenate([rewards, self._mem_r])
        t = np.concatenate([np.full(len(rewards), self.n_updates), self._mem_t])
        order = np.lexsort((-t, -r))[: self.n_best]  # best reward first, then most recent
        self._mem_x, self._mem_r, self._mem_t = x[order], r[order], t[order]
        if self.reward_transform == "exp":
            R = _exp_range_weights(self._mem_r, self.eliteness)
        else:
            R = self._mem_r
        total = float(R.sum())
        if total <= 0.0:
            return
        eps = self._mem_x - self._mean
        self._mean = self._mean + (R @ eps) / total
        if self.adapt_covariance:
            self._cov = self._bounds.diagonal((R @ eps**2) / total)
            self._chol = np.linalg.cholesky(self._cov)


# ---------------------------------------------------------------------------------------------
# construction by name
# ---------------------------------------------------------------------------------------------


def make_optimizer(
    method: str,
    mean: ArrayLike,
    covariance: ArrayLike,
    n_rollouts: int = 5,
    **options: Any,
) -> CMAES | PIBB | PoWER:
    """Build a baseline optimiser by name (an unknown one raises ``ValueError``).

    Parameters
    ----------
    method : {"cma-es", "pi-bb", "power"}
    mean, covariance : array_like, shapes (d,), (d, d)
    n_rollouts : int
        Candidates per update (Algorithm 1's ``n_r``).
    **options
        The optimiser's own (``sigma0``, ``reward_transform``, ...). No seed: randomness comes only
        from the generator given to ``ask``.
    """
    classes: dict[str, type[CMAES] | type[PIBB] | type[PoWER]] = {
        "cma-es": CMAES,
        "pi-bb": PIBB,
        "power": PoWER,
    }
    if not isinstance(method, str) or method.lower() not in classes:
        raise ValueError(f"method: expected one of {METHODS}, got unknown method {method!r}")
    return classes[method.lower()](mean, covariance, n_rollouts, **options)
