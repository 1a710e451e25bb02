"""Black-box policy search over the keyframes of the executed path: baselines for Algorithm 1.

Algorithm 1 improves a skill by sampling its action model and relearning the model from the
executions the goal model calls successful. The baselines here search instead, episodically,
over one fixed-length parameter vector: the object-frame keyframes of the executed state path.
Their only reward is the goal model: its verdict, or its log-likelihood clipped at ``tau_s``
(:func:`goal_reward`). This module is the optimiser core, independent of the simulator.

Parametrisation (:func:`keyframes_to_params`, :func:`params_to_keyframes`)
    ``m`` keyframes ``[x, y, z, qw, qx, qy, qz]`` become ``6 m`` parameters: per keyframe, the
    position and the rotation vector of the keyframe's rotation relative to a fixed reference
    orientation (the action model's mean orientation of that keyframe),
    ``R_keyframe = R_reference @ exp([rotvec]_x)``. Rotation vectors are unconstrained in R^3
    and never leave SO(3), so every parameter vector is a valid keyframe sequence.

Start (:func:`search_start`)
    The bad model's ``optimalPath`` (zero rotation vectors), with the exploration covariance of
    the action model's state covariances along the path (:func:`exploration_covariance`).

Optimisers (:func:`make_optimizer`), all maximising the reward through one ask/tell protocol
(:class:`Optimizer`):

``"cma-es"`` (:class:`CMAES`)
    pycma's ``CMAEvolutionStrategy`` (N. Hansen et al., the reference implementation).
``"pi-bb"`` (:class:`PIBB`)
    PI^BB: reward-weighted averaging with covariance matrix adaptation (F. Stulp and O. Sigaud,
    "Path Integral Policy Improvement with Covariance Matrix Adaptation", ICML 2012; "Robot Skill
    Learning: From Reinforcement Learning to Evolution Strategies", Paladyn 2013), with the
    weighting and update options of dmpbbo's ``UpdaterCovarAdaptation``.
``"power"`` (:class:`PoWER`)
    Episodic PoWER with importance sampling over the best rollouts so far (J. Kober and
    J. Peters, "Policy Search for Motor Primitives in Robotics", NIPS 21, 2009; Machine
    Learning 84, 2011).

Protocol and budget (:class:`BudgetConfig`, :func:`run_search`)
    As Algorithm 1: ``n_r = 5`` executions per update, then the updated :attr:`Optimizer.mean`
    is what gets evaluated; 10 updates for fig8's skills and 20 for fig7's (:data:`BUDGETS`).

Runs in an environment (:class:`BaselineConfig`, :func:`run_baseline`)
    The search executed where Algorithm 1 runs: each candidate's keyframes at a new object pose,
    monitored by the goal model (:func:`keyframe_lfd.environment.execute_keyframes`, lines 8-9
    of Algorithm 1); a crashed execution is a failed rollout. After every update the mean is
    evaluated with 10 executions at new object poses, judged by the oracle (recorded, never
    rewarded), as Algorithm 1's episodes are. Evaluations do not count as the budget. A run
    writes its folder as :func:`keyframe_lfd.improve.self_improve` does (the same record fields)
    and resumes from its last complete update.

Randomness: every optimiser draws only from the ``numpy.random.Generator`` handed to
:meth:`Optimizer.ask`, so a run is reproduced by reproducing that generator (pycma's own
``seed`` option and the global numpy generator are not used).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import cma
import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from keyframe_lfd.environment import Attempt, Environment, execute_keyframes
from keyframe_lfd.io import append_jsonl, read_json, read_jsonl, truncate_jsonl, write_json
from keyframe_lfd.provenance import environment

if TYPE_CHECKING:  # pragma: no cover
    from keyframe_lfd.models import ActionModel, GoalModel

__all__ = [
    "BUDGETS",
    "CMAES",
    "METHODS",
    "PIBB",
    "REWARDS",
    "BaselineConfig",
    "BaselineResult",
    "BudgetConfig",
    "Optimizer",
    "PoWER",
    "SearchHistory",
    "SearchStart",
    "SuccessRegion",
    "exploration_covariance",
    "goal_reward",
    "keyframes_to_params",
    "make_optimizer",
    "params_to_keyframes",
    "rollout_rewards",
    "run_baseline",
    "run_search",
    "search_start",
]

#: The method names :func:`make_optimizer` accepts.
METHODS = ("cma-es", "pi-bb", "power")

#: Quaternion norms below this are treated as zero (no rotation can be recovered from them).
_QUAT_NORM_EPS = 1e-12


# ---------------------------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------------------------


def _float_array(x: ArrayLike, name: str) -> np.ndarray:
    try:
        return np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from exc


def _check_finite(arr: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = np.argwhere(bad)
        first = tuple(int(i) for i in idx[0])
        kinds = sorted({"NaN" if np.isnan(v) else ("inf" if v > 0 else "-inf") for v in arr[bad]})
        raise ValueError(
            f"{name}: expected finite values, got {len(idx)} non-finite ({', '.join(kinds)}), "
            f"first at index {first if len(first) != 1 else first[0]}"
        )


def _check_quats(q: np.ndarray, name: str) -> np.ndarray:
    norms = np.linalg.norm(q, axis=-1)
    if np.any(norms < _QUAT_NORM_EPS):
        first = tuple(int(i) for i in np.argwhere(norms < _QUAT_NORM_EPS)[0])
        raise ValueError(f"{name}: expected non-zero quaternions, got a zero one at {first}")
    return norms


def _check_reference(reference_quats: ArrayLike, m: int | None = None) -> np.ndarray:
    ref = _float_array(reference_quats, "reference_quats")
    if ref.ndim != 2 or ref.shape[1] != 4 or (m is not None and ref.shape[0] != m):
        want = f"({m}, 4)" if m is not None else "(m, 4)"
        raise ValueError(f"reference_quats: expected shape {want}, got {ref.shape}")
    if ref.shape[0] < 1:
        raise ValueError("reference_quats: expected at least one keyframe, got none")
    _check_finite(ref, "reference_quats")
    _check_quats(ref, "reference_quats")
    return ref


def _check_mean_cov(mean: ArrayLike, covariance: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    mu = _float_array(mean, "mean")
    if mu.ndim != 1 or mu.size < 1:
        raise ValueError(f"mean: expected shape (d,) with d >= 1, got {mu.shape}")
    _check_finite(mu, "mean")
    cov = _float_array(covariance, "covariance")
    d = mu.size
    if cov.shape != (d, d):
        raise ValueError(f"covariance: expected shape ({d}, {d}) to match mean, got {cov.shape}")
    _check_finite(cov, "covariance")
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-14 * np.max(np.abs(cov))):
        raise ValueError("covariance: expected a symmetric matrix")
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        eig = float(np.linalg.eigvalsh(cov).min())
        raise ValueError(
            f"covariance: expected a positive definite matrix, smallest eigenvalue {eig:.3g}"
        ) from None
    return mu, cov


def _check_positive_int(value: Any, name: str, minimum: int = 1, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}{what}, got {value!r}")
    return int(value)


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return rng


# ---------------------------------------------------------------------------------------------
# parametrisation
# ---------------------------------------------------------------------------------------------


def _rotations(quats: np.ndarray) -> Rotation:
    """scipy rotations of quaternions ``(n, 4)`` ``[w, x, y, z]`` (normalised by scipy)."""
    return Rotation.from_quat(quats, scalar_first=True)


def keyframes_to_params(keyframes: ArrayLike, reference_quats: ArrayLike) -> np.ndarray:
    """Keyframes -> search parameters: positions and rotation vectors about the references.

    Parameters
    ----------
    keyframes : array_like, shape (..., m, 7)
        Object-frame keyframes ``[x, y, z, qw, qx, qy, qz]``; quaternions need not be unit, and
        their sign does not matter.
    reference_quats : array_like, shape (m, 4)
        The reference orientation of each keyframe ``[w, x, y, z]`` (e.g. the action model's
        mean orientation); normalised here, sign irrelevant.

    Returns
    -------
    params : ndarray, shape (..., 6 m)
        Per keyframe ``[x, y, z, rx, ry, rz]``, keyframe after keyframe, where ``r`` is the
        rotation vector of ``R_ref^T R_keyframe`` (angle in ``[0, pi]``), i.e.
        ``R_keyframe = R_ref @ exp([r]_x)``: the rotation in the reference's own frame.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, zero quaternions.
    """
    kf = _float_array(keyframes, "keyframes")
    if kf.ndim < 2 or kf.shape[-1] != 7:
        raise ValueError(f"keyframes: expected shape (..., m, 7), got {kf.shape}")
    m = kf.shape[-2]
    ref = _check_reference(reference_quats, m)
    _check_finite(kf, "keyframes")
    _check_quats(kf[..., 3:], "keyframes quaternions")
    lead = kf.shape[:-2]
    flat = kf.reshape(-1, m, 7)
    n = flat.shape[0]
    ref_rot = _rotations(np.tile(ref, (n, 1)))
    rel = ref_rot.inv() * _rotations(flat[:, :, 3:].reshape(-1, 4))
    rotvec = rel.as_rotvec().reshape(n, m, 3)
    params = np.concatenate([flat[:, :, :3], rotvec], axis=-1)
    return params.reshape(*lead, 6 * m)


def params_to_keyframes(params: ArrayLike, reference_quats: ArrayLike) -> np.ndarray:
    """Search parameters -> keyframes; the inverse of :func:`keyframes_to_params`.

    Parameters
    ----------
    params : array_like, shape (..., 6 m)
        Per keyframe ``[x, y, z, rx, ry, rz]`` (see :func:`keyframes_to_params`). Any rotation
        vector is valid; those of norm ``>= pi`` give the same rotation as a shorter one.
    reference_quats : array_like, shape (m, 4)
        The reference orientations ``[w, x, y, z]``.

    Returns
    -------
    keyframes : ndarray, shape (..., m, 7)
        Unit quaternions, scalar first (MuJoCo order), each on the hemisphere of its reference
        quaternion as given (``q . ref >= 0``), so they are sign-consistent with an action model
        whose quaternions were aligned to the same hemisphere. ``keyframes_to_params`` of the
        result returns ``params`` exactly for rotation vectors of norm ``< pi``, and
        ``params_to_keyframes(keyframes_to_params(k))`` returns ``k`` for unit quaternions on
        the references' hemispheres (else ``k`` normalised and sign-flipped).
    """
    p = _float_array(params, "params")
    if p.ndim < 1 or p.shape[-1] % 6 != 0 or p.shape[-1] == 0:
        raise ValueError(f"params: expected shape (..., 6 m) with m >= 1, got {p.shape}")
    m = p.shape[-1] // 6
    ref = _check_reference(reference_quats, m)
    _check_finite(p, "params")
    lead = p.shape[:-1]
    flat = p.reshape(-1, m, 6)
    n = flat.shape[0]
    ref_tiled = np.tile(ref, (n, 1))
    rot = _rotations(ref_tiled) * Rotation.from_rotvec(flat[:, :, 3:].reshape(-1, 3))
    quats = rot.as_quat(scalar_first=True)
    flip = np.sum(quats * ref_tiled, axis=-1) < 0.0
    quats[flip] *= -1.0
    keyframes = np.concatenate([flat[:, :, :3], quats.reshape(n, m, 4)], axis=-1)
    return keyframes.reshape(*lead, m, 7)


def _quat_to_rotvec_jacobian(mu: np.ndarray) -> np.ndarray:
    """``d rotvec / d q`` at ``q = mu`` (4,), shape (3, 4); see :func:`exploration_covariance`."""
    norm = float(np.linalg.norm(mu))
    w, v = mu[0] / norm, mu[1:] / norm
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    # vec(r^* (x) dq) = -dq_w v + w dq_v - v x dq_v  for r = (w, v)
    M = np.hstack([-v[:, None], w * np.eye(3) - cross])
    return (2.0 / norm) * M


def exploration_covariance(state_covariances: ArrayLike, reference_quats: ArrayLike) -> np.ndarray:
    """The action model's keyframe covariances in the search parameters, to first order.

    Parameters
    ----------
    state_covariances : array_like, shape (m, 7, 7)
        The emission covariances of the states along the executed path, over
        ``[x, y, z, qw, qx, qy, qz]``.
    reference_quats : array_like, shape (m, 4)
        The quaternion parts ``mu_q`` of the same states' means, as the Gaussians have them
        (their norm is in general slightly below 1): the linearisation points. The parameters'
        reference orientations are their directions, ``mu_q / |mu_q|``. Unit quaternions give
        the plain formula below.

    Returns
    -------
    covariance : ndarray, shape (6 m, 6 m)
        Block diagonal (keyframes along a path are sampled independently); per keyframe
        ``T S T^T`` with ``S`` the 7x7 state covariance and ``T = blockdiag(I_3, J)``: the
        position block and the position-quaternion cross terms are carried over, the rotation
        block is ``J S_q J^T``.

    Notes
    -----
    The action model samples a keyframe quaternion as ``q = (mu_q + dq) / |mu_q + dq|`` with
    ``dq ~ N(0, S_q)``; its parameter is ``rotvec(r^* (x) q)`` with ``r = mu_q / |mu_q|``. To
    first order in ``dq``,

    * ``q = r + (I - r r^T) dq / |mu_q|`` (normalisation removes the radial part),
    * ``r^* (x) q = 1 + r^* (x) (I - r r^T) dq / |mu_q|``, whose vector part is
      ``vec(r^* (x) dq) / |mu_q|`` because ``r^* (x) r = 1`` has no vector part,
    * near the identity, ``rotvec(u) = 2 vec(u)`` (the rotation by ``theta`` about ``n`` is
      ``u = [cos(theta/2), sin(theta/2) n]``).

    Hence ``rotvec = J dq`` with ``J = (2 / |mu_q|) M(r)`` and, for ``r = [w, v]``,
    ``M(r) = [-v | w I_3 - [v]_x]`` (3x4; ``vec(r^* (x) dq) = w dq_v - dq_w v - v x dq_v``). For a
    unit ``mu_q`` this is the familiar ``rotvec = 2 vec(q^-1 dq)``. ``J r = 0``: quaternion
    variance along ``mu_q`` (a change of norm) is no rotation. ``J`` changes sign with
    ``mu_q``, and the parameters do not, so pass ``mu_q`` with the sign its Gaussian has. The
    second-order error is relative ``O(|dq|^2)``: for rotation spreads of a few degrees, well
    below the sampling error of any estimate of the covariance (checked against Monte Carlo in
    ``tests/test_baselines.py``).
    """
    covs = _float_array(state_covariances, "state_covariances")
    if covs.ndim != 3 or covs.shape[1:] != (7, 7) or covs.shape[0] < 1:
        raise ValueError(f"state_covariances: expected shape (m, 7, 7), got {covs.shape}")
    _check_finite(covs, "state_covariances")
    m = covs.shape[0]
    ref = _check_reference(reference_quats, m)
    out = np.zeros((6 * m, 6 * m))
    T = np.zeros((6, 7))
    T[:3, :3] = np.eye(3)
    for k in range(m):
        T[3:, 3:] = _quat_to_rotvec_jacobian(ref[k])
        block = T @ covs[k] @ T.T
        out[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = 0.5 * (block + block.T)
    return out


@dataclass(frozen=True)
class SearchStart:
    """Where a baseline search starts (see :func:`search_start`).

    Attributes
    ----------
    reference_quats : ndarray, shape (m, 4)
        Unit reference orientations (the mean keyframes' quaternions), for
        :func:`params_to_keyframes`.
    mean : ndarray, shape (6 m,)
        The parameters of the model's ``optimalPath`` (rotation vectors zero).
    covariance : ndarray, shape (6 m, 6 m)
        The exploration covariance (:func:`exploration_covariance`).
    path : tuple of int
        The state path the keyframes come from.
    """

    reference_quats: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    path: tuple[int, ...]


def search_start(action_model: ActionModel) -> SearchStart:
    """The start of a baseline search: an action model's ``optimalPath`` and its spreads.

    Parameters
    ----------
    action_model : ActionModel
        The (bad) model Algorithm 1 would start from.

    Returns
    -------
    SearchStart
        Mean at :meth:`ActionModel.mean_keyframes`; covariance from the emission covariances of
        the states on :meth:`ActionModel.path`, linearised at their quaternion means.
    """
    path = tuple(int(s) for s in action_model.path())
    keyframes = action_model.mean_keyframes()
    ref = keyframes[:, 3:].copy()
    hmm = action_model.hmm
    means = np.asarray(hmm.means_)[list(path)]
    covs = np.asarray(hmm.covars_)[list(path)]
    return SearchStart(
        reference_quats=ref,
        mean=keyframes_to_params(keyframes, ref),
        covariance=exploration_covariance(covs, means[:, 3:]),
        path=path,
    )


# ---------------------------------------------------------------------------------------------
# reward
# ---------------------------------------------------------------------------------------------


def goal_reward(
    log_likelihoods: ArrayLike, threshold: float, kind: str = "binary", floor: float = -math.inf
) -> np.ndarray:
    """The baselines' reward from the goal model: its verdict, or its clipped log-likelihood.

    Parameters
    ----------
    log_likelihoods : array_like, shape (n,)
        ``log p(Q; theta_G)`` of each execution (``-inf`` where the goal model finds it
        impossible, e.g. the object was not seen).
    threshold : float
        ``tau_s``.
    kind : {"binary", "clipped"}
        ``"binary"``: 1 if ``log p > tau_s`` else 0, exactly
        :meth:`keyframe_lfd.models.GoalModel.monitor`. ``"clipped"``: ``min(log p, tau_s)``: a
        graded reward below the threshold and the same reward for every success, so the search
        gains nothing from pushing an execution deeper into the goal model than monitoring
        requires.
    floor : float
        ``"clipped"`` only: log-likelihoods below ``floor`` count as ``floor``. The default
        (none) lets ``-inf`` through, which the optimisers refuse.

    Returns
    -------
    rewards : ndarray, shape (n,)

    Raises
    ------
    ValueError
        An unknown ``kind``, a NaN log-likelihood or threshold, or (``"clipped"``) a ``-inf``
        log-likelihood with no finite ``floor``.
    """
    ll = np.atleast_1d(_float_array(log_likelihoods, "log_likelihoods"))
    if ll.ndim != 1:
        raise ValueError(f"log_likelihoods: expected shape (n,), got {ll.shape}")
    if np.any(np.isnan(ll)):
        first = int(np.flatnonzero(np.isnan(ll))[0])
        raise ValueError(f"log_likelihoods: expected no NaN, got NaN at index {first}")
    if not math.isfinite(threshold):
        raise ValueError(f"threshold: expected a finite tau_s, got {threshold!r}")
    if kind == "binary":
        return (ll > threshold).astype(float)
    if kind == "clipped":
        if math.isnan(floor) or floor >= threshold:
            raise ValueError(f"floor: expected a value below threshold {threshold}, got {floor!r}")
        out = np.clip(ll, floor, threshold)
        _check_finite(out, "clipped log-likelihood rewards (pass a finite floor)")
        return out
    raise ValueError(f"kind: expected 'binary' or 'clipped', got {kind!r}")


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

    @property
    def initial_mean(self) -> np.ndarray:
        return self._mean0.copy()

    @property
    def initial_covariance(self) -> np.ndarray:
        return self._cov0.copy()

    def ask(self, rng: np.random.Generator) -> np.ndarray:
        """Propose ``n_rollouts`` candidates.

        Parameters
        ----------
        rng : numpy.random.Generator
            The only source of randomness.

        Returns
        -------
        candidates : ndarray, shape (n_rollouts, d)
            A new ask replaces candidates not yet told.
        """
        X = np.array(self._ask(_check_rng(rng)), dtype=float)
        if X.shape != (self.n_rollouts, self.dim):  # pragma: no cover - a subclass bug
            raise RuntimeError(f"ask: produced shape {X.shape}, not {(self.n_rollouts, self.dim)}")
        self._pending = X.copy()
        return X

    def tell(self, candidates: ArrayLike, rewards: ArrayLike) -> None:
        """Update from the rewards of the candidates of the last :meth:`ask`.

        Parameters
        ----------
        candidates : array_like, shape (n_rollouts, d)
            Exactly the batch the last :meth:`ask` returned.
        rewards : array_like, shape (n_rollouts,)
            Finite; higher is better.

        Raises
        ------
        ValueError
            No pending ask, candidates that are not the asked batch, rewards of the wrong shape
            or not finite (a NaN reward is named with its index).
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
        ``x0``, the start (the bad model's ``optimalPath``).
    covariance : array_like, shape (d, d)
        The exploration covariance; its standard deviations ``s = sqrt(diag(covariance))``
        scale the coordinates through pycma's ``CMA_stds`` option ("multipliers for sigma0 in
        each coordinate"), so the initial search distribution is
        ``N(x0, sigma0^2 diag(s)^2)``. Its correlations are not used (pycma takes per-coordinate
        scalings; the position and rotation blocks of one keyframe are correlated only through
        the linearisation of the quaternion spread, and keyframes not at all).
    n_rollouts : int
        pycma's ``popsize`` (lambda), >= 2; 5 as Algorithm 1's ``n_r``.
    sigma0 : float
        pycma's initial step size, in units of ``s``. pycma's documentation of
        ``CMAEvolutionStrategy`` (https://cma-es.github.io/apidocs-pycma/
        cma.evolution_strategy.CMAEvolutionStrategy.html, argument ``sigma0``) recommends that
        "the problem variables should have been scaled, such that a single standard deviation
        on all variables is useful and the optimum is expected to lie within about
        ``x0 +- 3*sigma0``". The scaling is ``CMA_stds = s``, and the successes the search is
        after are expected within about three of the action model's standard deviations of its
        ``optimalPath`` (where the model's own samples, at Algorithm 1's step sizes 1 to 1.5,
        find them), hence the default ``sigma0 = 1``: a keyframe coordinate with a 1 cm spread
        starts with a 1 cm step (optimum expected within +-3 cm), a rotation coordinate with a
        0.05 rad spread with 0.05 rad.
    options : dict, optional
        More pycma options. They may override ``CMA_stds`` and the silencing defaults set here
        (``verbose=-9``, ``verb_disp=0``, ``verb_log=0``: no output, no files), not
        ``popsize``, ``randn`` or ``seed`` (ValueError). Everything else is pycma's default,
        including active CMA (negative weights for the worst candidates) and, because
        ``popsize < 6``, selective mirrored sampling with delay (``CMA_mirrors``,
        ``CMA_mirrormethod=2``: one candidate of each batch mirrors one of the previous batch's
        worst through the new mean).

    Notes
    -----
    pycma minimises; :meth:`tell` passes it ``-rewards``. With a binary reward most ranks are
    ties, which pycma's sort orders arbitrarily (not by quality): an update with no success
    moves the mean by a random recombination of failures, and active CMA weights some of them
    negatively. On the synthetic problems of ``benchmarks/baselines_synthetic.py`` this makes
    CMA-ES lose a success region it had found more often than the other two, most in 24-D
    (turning active CMA off did not change that); it is left at pycma's defaults so that the
    baseline is the reference implementation as published.

    Determinism: pycma draws its normal deviates through the ``randn`` option; here that is the
    generator passed to :meth:`ask`, so the run depends on that generator only (pycma's
    ``seed`` option is unused and set to NaN, which also stops pycma from reseeding the global
    numpy generator).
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

    Diagonal covariances: each standard deviation is kept within ``[lo, hi]`` times its initial
    value (dmpbbo's ``diagonal_min`` / ``diagonal_max``, made relative so they are unit-free:
    the parameters mix metres and radians). Full covariances: the same bounds on the
    eigenvalues of the covariance whitened by the initial one, ``L^-1 C L^-T`` with
    ``L L^T = C_0`` (in the old dmpbbo the floor was relative to the largest eigenvalue, which
    mixes units).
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

    One update (Stulp & Sigaud 2012/2013; the options are those of dmpbbo's
    ``UpdaterCovarAdaptation`` with PI-BB weighting):

    1. sample ``theta_k ~ N(theta, Sigma)``, ``k = 1..K``;
    2. weights ``P_k = exp(-h (R_max - R_k) / (R_max - R_min))``, normalised to sum 1 (the
       exponentiated, range-normalised cost of PI^2 with cost ``-R``); all equal when every
       reward is the same, as with a binary reward and no success;
    3. ``theta' = sum_k P_k theta_k``;
    4. ``Sigma_new = sum_k P_k (theta_k - theta)(theta_k - theta)^T`` about the *old* mean
       (PI^2-CMA's covariance update: a step that moved the mean far widens the search);
       ``Sigma' = (1 - lr) Sigma + lr Sigma_new``, then bounded (see below).

    Parameters
    ----------
    mean : array_like, shape (d,)
    covariance : array_like, shape (d, d)
        Initial exploration covariance ``Sigma_0``.
    n_rollouts : int
        ``K``.
    eliteness : float
        ``h``; 10 as in Stulp & Sigaud and dmpbbo's default.
    covariance_update : {"diagonal", "full", "none"}
        ``"diagonal"`` (default) keeps only the diagonal of ``Sigma_new``, dmpbbo's
        ``diag_only`` (the default of its Matlab ``UpdaterPIBB``): with ``K = 5`` samples in
        ``d = 6 m`` (24 and more) dimensions, the full weighted scatter has rank <= 5 and would
        leave all but five directions at the floor after one update. ``"full"`` keeps it all;
        ``"none"`` keeps ``Sigma_0`` (PI^BB without adaptation).
    learning_rate : float
        ``lr`` in (0, 1], dmpbbo's low-pass filter on covariance updates; default 1 (no filter,
        dmpbbo's default).
    min_std_ratio : float
        Floor against collapse: every standard deviation (``"diagonal"``) or whitened eigenvalue
        (``"full"``) is kept at least ``min_std_ratio`` times its initial value (default 0.1,
        the 0.01 relative eigenvalue bound of dmpbbo's Matlab ``UpdaterPIBB`` as a ratio of
        standard deviations). With binary rewards the weights of an update with one success
        sit on that one sample, and ``Sigma_new`` is then its single squared deviation.
    max_std_ratio : float or None
        Optional cap, likewise relative to the start (dmpbbo's ``diagonal_max``); default none.

    Notes
    -----
    dmpbbo bounds the diagonal in absolute units (``diagonal_min``, ``diagonal_max``); here
    the bounds are relative to the initial exploration because the parameters mix metres and
    radians. On the synthetic problems of ``tests/test_baselines.py`` (16 seeds),
    ``learning_rate=0.5`` and ``covariance_update="full"`` gave results within the spread over
    seeds, and ``"none"`` (no adaptation) clearly worse ones: the adaptation is what
    concentrates the rollouts on a success region once one is found.

    PI^BB keeps no memory: after an update whose rollouts all fail a binary verdict, the
    weights are uniform and the mean moves to the average of five failures, so a success
    region found once can be lost again.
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

    Kober & Peters derive an EM update of the policy parameters; with exploration
    ``theta_j = theta + eps_j``, ``eps_j ~ N(0, Sigma)``, held constant over an episode, it is
    ``theta' = theta + sum_j R_j eps_j / sum_j R_j``, the returns acting as improper
    probabilities (hence ``R_j >= 0``), and they use importance sampling over the best
    ``sigma`` rollouts seen so far instead of only the last batch. Here:

    * after each batch, the ``n_best`` rollouts with the highest rewards among all rollouts so
      far (this batch included) are kept; ties go to the more recent rollout, so the memory
      follows the search when many rollouts tie (a binary reward);
    * ``eps_j = theta_j - theta`` is measured from the current mean, so
      ``theta' = sum_j R_j theta_j / sum_j R_j``, the reward-weighted average of the kept
      parameter vectors;
    * when every kept reward is 0 (a binary reward before any success) the mean stays.

    Parameters
    ----------
    mean : array_like, shape (d,)
    covariance : array_like, shape (d, d)
        The exploration covariance ``Sigma``.
    n_rollouts : int
        Rollouts per update.
    n_best : int
        ``sigma``, how many of the best rollouts the update uses (default 10, two batches).
    reward_transform : {"identity", "exp"}
        ``"identity"``: the rewards are the returns and must be >= 0 (the goal model's binary
        verdict is); a negative reward raises ValueError. ``"exp"``: returns
        ``exp(-h (R_max - R) / (R_max - R_min))`` over the kept rollouts (the PI^BB weighting),
        for rewards of any sign such as the clipped log-likelihood; all ones if the kept
        rewards are all equal.
    eliteness : float
        ``h`` of ``"exp"`` (default 10).
    adapt_covariance : bool
        False (default): ``Sigma`` stays fixed. True: ``Sigma`` becomes the reward-weighted
        second moment of the kept ``eps_j`` about the current mean, ``sum_j R_j eps_j eps_j^T /
        sum_j R_j`` (the same EM weighting applied to the exploration), diagonal only and
        floored at ``min_std_ratio`` times the initial standard deviations, for the reasons
        given at :class:`PIBB`.
    min_std_ratio : float
        See ``adapt_covariance``.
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
# a synthetic problem with a known optimum
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SuccessRegion:
    """A synthetic success region with a known optimum, to check the optimisers.

    An execution "succeeds" iff ``q(x) = sum_i ((x_i - optimum_i) / radii_i)^2 < 1``; its
    "log-likelihood" is ``-q(x) / 2`` and the threshold ``-1/2``, so :func:`goal_reward` turns
    it into the baselines' binary or clipped reward exactly as it does a goal model's. Not a
    model of any task.

    Attributes
    ----------
    optimum : ndarray, shape (d,)
    radii : ndarray, shape (d,)
        Half-axes of the region, > 0.
    """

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
        """A region whose optimum is ``offset`` exploration standard deviations from a start.

        Parameters
        ----------
        start : array_like, shape (d,)
        stds : array_like, shape (d,)
            The initial exploration's standard deviations; every length below is in them.
        rng : numpy.random.Generator
            Draws the direction of the offset.
        offset : float
            Mahalanobis distance of the optimum from ``start``, along a random direction of the
            first ``n_tight`` coordinates (the others' optimum is the start).
        n_tight : int, optional
            How many coordinates (the first ones) the task is sensitive to; all by default.
        tight_radius, loose_radius : float
            Radii of the tight and the other coordinates.
        """
        x0 = _float_array(start, "start")
        s = _float_array(stds, "stds")
        if x0.ndim != 1 or s.shape != x0.shape or np.any(s <= 0):
            raise ValueError(f"start, stds: expected two (d,) arrays, stds > 0; got {x0.shape}")
        d = x0.size
        k = d if n_tight is None else _check_positive_int(n_tight, "n_tight")
        if k > d:
            raise ValueError(f"n_tight: expected at most d = {d}, got {k}")
        u = rng.standard_normal(k)
        a = np.zeros(d)
        a[:k] = offset * u / np.linalg.norm(u)
        radii = s * np.where(np.arange(d) < k, tight_radius, loose_radius)
        return cls(optimum=x0 + s * a, radii=radii)

    def q(self, X: ArrayLike) -> np.ndarray:
        """Squared scaled distance to the optimum, shape (n,) for X (n, d) or (d,)."""
        z = (np.atleast_2d(_float_array(X, "X")) - self.optimum) / self.radii
        return np.sum(z**2, axis=-1)

    def log_likelihood(self, X: ArrayLike) -> np.ndarray:
        """``-q / 2``, shape (n,)."""
        return -0.5 * self.q(X)

    def success(self, X: ArrayLike) -> np.ndarray:
        """``log_likelihood > threshold``, shape (n,) of bool."""
        return self.log_likelihood(X) > self.threshold


# ---------------------------------------------------------------------------------------------
# construction, budget, loop
# ---------------------------------------------------------------------------------------------


def make_optimizer(
    method: str,
    mean: ArrayLike,
    covariance: ArrayLike,
    n_rollouts: int = 5,
    **options: Any,
) -> CMAES | PIBB | PoWER:
    """Build a baseline optimiser by name.

    Parameters
    ----------
    method : {"cma-es", "pi-bb", "power"}
    mean : array_like, shape (d,)
        The start.
    covariance : array_like, shape (d, d)
        The initial exploration covariance.
    n_rollouts : int
        Candidates per update (Algorithm 1's ``n_r``).
    **options
        Passed to the optimiser's constructor (e.g. ``sigma0`` for CMA-ES,
        ``reward_transform="exp"`` for PoWER with the clipped log-likelihood).

    Returns
    -------
    CMAES, PIBB or PoWER
        Randomness comes only from the generator given to ``ask``, so no seed is taken here.

    Raises
    ------
    ValueError
        An unknown method (the message names it), or bad arguments.
    """
    classes: dict[str, type[CMAES] | type[PIBB] | type[PoWER]] = {
        "cma-es": CMAES,
        "pi-bb": PIBB,
        "power": PoWER,
    }
    if not isinstance(method, str) or method.lower() not in classes:
        raise ValueError(f"method: expected one of {METHODS}, got unknown method {method!r}")
    return classes[method.lower()](mean, covariance, n_rollouts, **options)


@dataclass(frozen=True)
class BudgetConfig:
    """How much a baseline may execute: the protocol of Algorithm 1.

    Attributes
    ----------
    n_updates : int
        Updates (Algorithm 1's episodes, ``n_e``), >= 1.
    n_rollouts : int
        Executions per update (``n_r``), >= 1; 5 as in the paper.
    """

    n_updates: int
    n_rollouts: int = 5

    def __post_init__(self) -> None:
        _check_positive_int(self.n_updates, "n_updates", 1, " (a budget of at least one update)")
        _check_positive_int(self.n_rollouts, "n_rollouts", 1, " (executions per update)")

    @property
    def n_executions(self) -> int:
        """Total executions, ``n_updates * n_rollouts``."""
        return self.n_updates * self.n_rollouts


#: Algorithm 1's budgets in the experiments: fig7 (close the box) 20 episodes, fig8 (close the
#: box and pour) 10, each of ``n_r = 5`` executions.
BUDGETS: Mapping[str, BudgetConfig] = MappingProxyType(
    {"fig7": BudgetConfig(n_updates=20), "fig8": BudgetConfig(n_updates=10)}
)


@dataclass(frozen=True)
class SearchHistory:
    """What :func:`run_search` did.

    Attributes
    ----------
    means : ndarray, shape (n_updates + 1, d)
        The optimiser's mean before the first update and after each.
    candidates : ndarray, shape (n_updates, n_rollouts, d)
    rewards : ndarray, shape (n_updates, n_rollouts)
    """

    means: np.ndarray
    candidates: np.ndarray
    rewards: np.ndarray


def run_search(
    optimizer: Optimizer,
    reward: Callable[[np.ndarray], ArrayLike],
    budget: BudgetConfig,
    rng: np.random.Generator,
    callback: Callable[[int, Optimizer], None] | None = None,
) -> SearchHistory:
    """Run ``budget.n_updates`` ask/execute/tell updates.

    Parameters
    ----------
    optimizer : Optimizer
        Its ``n_rollouts`` must equal ``budget.n_rollouts``.
    reward : callable
        ``reward(candidates (n_rollouts, d)) -> (n_rollouts,)``, e.g. execute each candidate's
        keyframes and score them with :func:`goal_reward`.
    budget : BudgetConfig
    rng : numpy.random.Generator
        Passed to every ``ask``.
    callback : callable, optional
        ``callback(update_index, optimizer)`` after each update (e.g. to evaluate the mean).

    Returns
    -------
    SearchHistory
    """
    if not isinstance(budget, BudgetConfig):
        raise TypeError(f"budget: expected a BudgetConfig, got {type(budget).__name__}")
    if optimizer.n_rollouts != budget.n_rollouts:
        raise ValueError(
            f"budget.n_rollouts: expected the optimizer's {optimizer.n_rollouts}, "
            f"got {budget.n_rollouts}"
        )
    _check_rng(rng)
    means = [optimizer.mean]
    cands, rews = [], []
    for i in range(budget.n_updates):
        X = optimizer.ask(rng)
        r = _float_array(reward(X.copy()), "rewards")
        optimizer.tell(X, r)
        cands.append(X)
        rews.append(r)
        means.append(optimizer.mean)
        if callback is not None:
            callback(i, optimizer)
    return SearchHistory(np.array(means), np.array(cands), np.array(rews))


# ---------------------------------------------------------------------------------------------
# a baseline run in an environment: Algorithm 1's protocol, a run folder
# ---------------------------------------------------------------------------------------------

#: The rewards :class:`BaselineConfig` accepts (see :func:`goal_reward`).
REWARDS = ("binary", "clipped")


@dataclass(frozen=True)
class BaselineConfig:
    """One baseline run: the optimiser, its reward, Algorithm 1's budget and evaluation.

    Attributes
    ----------
    method : {"cma-es", "pi-bb", "power"}
        See :func:`make_optimizer`.
    reward : {"binary", "clipped"}
        The goal model's verdict, or its log-likelihood clipped at ``tau_s``
        (:func:`goal_reward`; an execution the goal model cannot score, ``-inf``, gets one nat
        less than the worst finite reward of its batch, so it ranks last and does not stretch
        the reward range of PI^BB's and PoWER's weights).
    n_updates : int
        Updates, >= 1 (Algorithm 1's episodes ``n_e``).
    n_rollouts : int
        Executions per update (``n_r``), >= 2 for CMA-ES.
    n_eval : int
        Executions of the current mean after each update (and of the start), >= 0; they
        measure, they are not told to the optimiser and do not count as its budget.
    options : dict
        Passed to :func:`make_optimizer` (e.g. ``{"sigma0": 1.0}``). With ``reward="clipped"``,
        PoWER gets ``reward_transform="exp"`` unless given (its identity transform needs
        rewards >= 0).
    """

    method: str = "cma-es"
    reward: str = "binary"
    n_updates: int = 10
    n_rollouts: int = 5
    n_eval: int = 10
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.method, str) or self.method.lower() not in METHODS:
            raise ValueError(
                f"method: expected one of {METHODS}, got unknown method {self.method!r}"
            )
        if self.reward not in REWARDS:
            raise ValueError(f"reward: expected one of {REWARDS}, got {self.reward!r}")
        self.budget  # noqa: B018 - validates n_updates and n_rollouts
        _check_positive_int(self.n_eval, "n_eval", 0)
        if not isinstance(self.options, Mapping) or not all(
            isinstance(k, str) for k in self.options
        ):
            raise ValueError(f"options: expected a dict with str keys, got {self.options!r}")

    @property
    def budget(self) -> BudgetConfig:
        """The executions the optimiser may use."""
        return BudgetConfig(n_updates=self.n_updates, n_rollouts=self.n_rollouts)

    def optimizer_options(self) -> dict[str, Any]:
        """The options :func:`make_optimizer` gets."""
        opts = dict(self.options)
        if self.method.lower() == "power" and self.reward == "clipped":
            opts.setdefault("reward_transform", "exp")
        return opts

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method.lower(),
            "reward": self.reward,
            "n_updates": self.n_updates,
            "n_rollouts": self.n_rollouts,
            "n_eval": self.n_eval,
            "options": dict(self.options),
        }


def rollout_rewards(
    log_likelihoods: ArrayLike, threshold: float, kind: str = "binary"
) -> np.ndarray:
    """The rewards of one batch of executions (see :attr:`BaselineConfig.reward`).

    Parameters
    ----------
    log_likelihoods : array_like, shape (n,)
        ``log p(Q; theta_G)`` of each execution; ``-inf`` where the goal model cannot score it
        (a crashed execution, the object not seen).
    threshold : float
        ``tau_s``.
    kind : {"binary", "clipped"}

    Returns
    -------
    rewards : ndarray, shape (n,)
        Finite.

    Raises
    ------
    ValueError
        A NaN log-likelihood (named with its index), an unknown kind.
    """
    ll = np.atleast_1d(_float_array(log_likelihoods, "log_likelihoods"))
    if kind != "clipped":
        return goal_reward(ll, threshold, kind)
    finite = ll[np.isfinite(ll)]
    floor = min(float(finite.min()) if finite.size else math.inf, float(threshold)) - 1.0
    return goal_reward(ll, threshold, "clipped", floor=floor)


@dataclass(frozen=True)
class BaselineResult:
    """What :func:`run_baseline` did.

    Attributes
    ----------
    start : SearchStart
    means : ndarray, shape (n_updates + 1, d)
        The optimiser's mean at the start and after each update.
    episodes : list of dict
        The start's evaluation (``episode`` 0), then one record per update, with the fields of
        :class:`keyframe_lfd.improve.EpisodeRecord` (``coverage``, ``mean_lambda`` None) and
        ``rewards``, ``mean_reward``, ``step_size`` (CMA-ES's sigma, else None).
    iterations : list of dict
        One record per rollout (``type`` ``"iteration"``, ``episode`` = update, ``params``, and
        :meth:`keyframe_lfd.environment.Attempt.record`'s fields).
    """

    start: SearchStart
    means: np.ndarray
    episodes: list[dict[str, Any]]
    iterations: list[dict[str, Any]]

    @property
    def final_keyframes(self) -> np.ndarray:
        """The last mean as keyframes, shape (m, 7), object frame."""
        return params_to_keyframes(self.means[-1], self.start.reference_quats)


def run_baseline(
    goal_model: GoalModel,
    action_model: ActionModel | None,
    env: Environment,
    config: BaselineConfig | None = None,
    rng: np.random.Generator | int | None = 0,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    progress: Callable[[str, dict[str, Any]], None] | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> BaselineResult:
    """A black-box search over the keyframes, rewarded by the goal model, as Algorithm 1 runs.

    Start at ``action_model``'s ``optimalPath`` with its exploration covariance
    (:func:`search_start`); evaluate the start; then ``n_updates`` times: ask ``n_rollouts``
    candidates, execute each at a new object pose and monitor it
    (:func:`keyframe_lfd.environment.execute_keyframes`: a crashed execution is a failed
    rollout), tell the optimiser the rewards (:func:`rollout_rewards`), and evaluate the new
    mean with ``n_eval`` executions at new object poses. The oracle is recorded, never used.

    Parameters
    ----------
    goal_model : GoalModel
        The only reward.
    action_model : ActionModel or None
        The (bad) initial model; None when resuming (the saved start is used).
    env : Environment
    config : BaselineConfig, optional
        When resuming, the saved config is used and a given one must equal it.
    rng : Generator or int
        The run's one source of randomness: object poses here, and one draw that seeds the
        optimiser's own generator (so that a resumed run can rebuild the optimiser by replaying
        its asks and tells from the log, without executing anything). Ignored when resuming.
    out_dir : path, optional
        Run folder: ``config.json``, ``log.jsonl`` (one ``"iteration"`` record per rollout, one
        ``"episode"`` record per update with its evaluation), ``state.json`` (after every
        update), ``summary.json``, ``models/`` (``action_initial.json``, ``goal.json``), all
        written atomically; the records have the fields of :func:`keyframe_lfd.improve.
        self_improve`'s, so the report and the experiment tables read both.
    resume : bool
        Continue the run in ``out_dir`` from its last complete update.
    progress : callable(kind, record), optional
        ``("iteration", record)`` after each rollout, ``("episode", record)`` after each update.
    metadata : dict, optional
        JSON-able facts about the run, written into ``config.json`` and ``summary.json``.

    Returns
    -------
    BaselineResult

    Raises
    ------
    ValueError
        Bad config (unknown method, a budget below one update), a NaN log-likelihood from the
        goal model (the reward would be NaN), resuming without a run or with another config.
    """
    store = _BaselineStore(out_dir)
    if resume:
        state = store.resume(config)
        start = state.start
        opt = _rebuild(state, store.read_log())
    else:
        if action_model is None:
            raise ValueError("action_model: expected the initial ActionModel, got None")
        cfg = config or BaselineConfig()
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        own = np.random.default_rng()  # a private copy: the caller's generator is not advanced
        own.bit_generator.state = gen.bit_generator.state
        start = search_start(action_model)
        state = _BaselineState(
            config=cfg,
            rng=own,
            optimizer_seed=int(own.integers(2**63 - 1)),
            start=start,
            metadata=dict(metadata or {}),
        )
        opt = _make(state)
        store.start(state, action_model, goal_model)
    cfg = state.config
    if state.update == 0 and not state.episodes:
        rec = _evaluate(state, store, opt, goal_model, env, [], None)
        if progress:
            progress("episode", rec)
    while state.update < cfg.n_updates:
        X = opt.ask(state.opt_rng)
        batch = []
        for j, x in enumerate(X):
            a = execute_keyframes(
                params_to_keyframes(x, start.reference_quats), goal_model, env, state.rng
            )
            record = {
                "type": "iteration",
                "episode": state.update + 1,
                "iteration": j + 1,
                "method": cfg.method.lower(),
                "params": x.tolist(),
                **a.record(),
            }
            store.log(state, record)
            batch.append(a)
            if progress:
                progress("iteration", record)
        lls = [-math.inf if a.log_likelihood is None else a.log_likelihood for a in batch]
        rewards = rollout_rewards(lls, goal_model.threshold, cfg.reward)
        opt.tell(X, rewards)
        state.update += 1
        rec = _evaluate(state, store, opt, goal_model, env, batch, rewards)
        if progress:
            progress("episode", rec)
    return store.result(state)


@dataclass(eq=False)
class _BaselineState:
    """What :func:`run_baseline` saves after every update (the optimiser is rebuilt by replay)."""

    config: BaselineConfig
    rng: np.random.Generator
    optimizer_seed: int
    start: SearchStart
    update: int = 0
    episodes: list[dict[str, Any]] = field(default_factory=list)
    means: list[list[float]] = field(default_factory=list)
    n_log_lines: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)
    done: bool = False
    opt_rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.opt_rng = np.random.default_rng(self.optimizer_seed)

    def to_json(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "rng": self.rng.bit_generator.state,
            "optimizer_seed": self.optimizer_seed,
            "start": {
                "reference_quats": self.start.reference_quats.tolist(),
                "mean": self.start.mean.tolist(),
                "covariance": self.start.covariance.tolist(),
                "path": list(self.start.path),
            },
            "update": self.update,
            "episodes": self.episodes,
            "means": self.means,
            "n_log_lines": self.n_log_lines,
            "metadata": self.metadata,
            "done": self.done,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> _BaselineState:
        rng = np.random.default_rng()
        rng.bit_generator.state = d["rng"]
        s = d["start"]
        start = SearchStart(
            reference_quats=np.array(s["reference_quats"], dtype=float),
            mean=np.array(s["mean"], dtype=float),
            covariance=np.array(s["covariance"], dtype=float),
            path=tuple(s["path"]),
        )
        return cls(
            config=BaselineConfig(**d["config"]),
            rng=rng,
            optimizer_seed=int(d["optimizer_seed"]),
            start=start,
            update=int(d["update"]),
            episodes=list(d["episodes"]),
            means=list(d["means"]),
            n_log_lines=int(d["n_log_lines"]),
            metadata=dict(d["metadata"]),
            done=bool(d["done"]),
        )


def _make(state: _BaselineState) -> Optimizer:
    cfg = state.config
    return make_optimizer(
        cfg.method,
        state.start.mean,
        state.start.covariance,
        cfg.n_rollouts,
        **cfg.optimizer_options(),
    )


def _rebuild(state: _BaselineState, log: list[dict[str, Any]]) -> Optimizer:
    """The optimiser after ``state.update`` updates: its asks replayed, the logged rewards told."""
    opt = _make(state)
    rollouts = [r for r in log if r["type"] == "iteration"]
    for u in range(1, state.update + 1):
        X = opt.ask(state.opt_rng)
        logged = np.array([r["params"] for r in rollouts if r["episode"] == u], dtype=float)
        if logged.shape != X.shape or not np.array_equal(logged, X):
            raise ValueError(
                f"resume: the replayed candidates of update {u} differ from the log; the run "
                "cannot be continued exactly (was it written by other code?)"
            )
        opt.tell(X, state.episodes[u]["rewards"])
    return opt


def _evaluate(
    state: _BaselineState,
    store: _BaselineStore,
    opt: Optimizer,
    goal_model: GoalModel,
    env: Environment,
    batch: list[Attempt],
    rewards: np.ndarray | None,
) -> dict[str, Any]:
    """Evaluate the current mean (``n_eval`` executions), record the update, save the state."""
    cfg = state.config
    mean = opt.mean
    keyframes = params_to_keyframes(mean, state.start.reference_quats)
    evaluation = [
        execute_keyframes(keyframes, goal_model, env, state.rng) for _ in range(cfg.n_eval)
    ]
    goal_rate = oracle_rate = None
    if evaluation:
        goal_rate = float(np.mean([a.g for a in evaluation]))
        oracle = [a.oracle for a in evaluation]
        oracle_rate = None if None in oracle else float(np.mean(oracle))
    rec: dict[str, Any] = {
        "episode": state.update,
        "oracle_success_rate": oracle_rate,
        "goal_acceptance_rate": goal_rate,
        "coverage": None,
        "accepted_samples": (state.episodes[-1]["accepted_samples"] if state.episodes else 0)
        + sum(int(a.g or 0) for a in batch),
        "forgotten": False,
        "n_states": len(state.start.path),
        "sample_acceptance_rate": float(np.mean([a.g or 0 for a in batch])) if batch else None,
        "mean_lambda": None,
        "rewards": None if rewards is None else [float(r) for r in rewards],
        "mean_reward": None if rewards is None else float(np.mean(rewards)),
        "step_size": float(opt.sigma) if isinstance(opt, CMAES) else None,
    }
    store.log(state, {"type": "episode", **rec, "evaluation": [a.record() for a in evaluation]})
    state.episodes.append(rec)
    state.means.append(mean.tolist())
    state.done = state.update >= cfg.n_updates
    store.save_state(state)
    store.write_summary(state)
    return rec


class _BaselineStore:
    """A baseline's run folder (or nothing, for ``out_dir=None``); see :func:`run_baseline`."""

    def __init__(self, out_dir: str | os.PathLike | None) -> None:
        self.out = Path(out_dir) if out_dir is not None else None
        self._log: list[dict[str, Any]] = []

    def start(self, state: _BaselineState, action: ActionModel, goal: GoalModel) -> None:
        if self.out is None:
            return
        (self.out / "models").mkdir(parents=True, exist_ok=True)
        config = {"baseline": state.config.to_dict(), **state.metadata}
        write_json(self.out / "config.json", {**config, "environment": environment()})
        (self.out / "log.jsonl").write_text("")
        action.save(self.out / "models" / "action_initial.json")
        goal.save(self.out / "models" / "goal.json")
        self.save_state(state)

    def resume(self, config: BaselineConfig | None) -> _BaselineState:
        if self.out is None:
            raise ValueError("resume=True needs the out_dir of the run to resume")
        path = self.out / "state.json"
        if not path.exists():
            raise ValueError(f"resume: no run to resume in {self.out} (no state.json)")
        state = _BaselineState.from_json(read_json(path))
        if config is not None and config != state.config:
            raise ValueError(f"resume: the run was started with {state.config}, not {config}")
        truncate_jsonl(self.out / "log.jsonl", state.n_log_lines)
        return state

    def read_log(self) -> list[dict[str, Any]]:
        return read_jsonl(self.out / "log.jsonl") if self.out is not None else []

    def log(self, state: _BaselineState, record: dict[str, Any]) -> None:
        self._log.append(record)
        if self.out is not None:
            append_jsonl(self.out / "log.jsonl", record)
        state.n_log_lines += 1

    def save_state(self, state: _BaselineState) -> None:
        if self.out is not None:
            write_json(self.out / "state.json", state.to_json())

    def write_summary(self, state: _BaselineState) -> None:
        if self.out is None:
            return
        cfg = state.config
        stds = np.sqrt(np.diag(state.start.covariance)).reshape(-1, 6)
        search = {
            "dim": int(state.start.mean.size),
            "n_keyframes": len(state.start.path),
            "position_std_mm": _spread(1000 * stds[:, :3]),
            "rotation_std_deg": _spread(np.degrees(stds[:, 3:])),
        }
        if cfg.method.lower() == "cma-es":
            search["sigma0"] = float(cfg.options.get("sigma0", 1.0))
        write_json(
            self.out / "summary.json",
            {
                **state.metadata,
                "config": cfg.to_dict(),
                "method": cfg.method.lower(),
                "reward": cfg.reward,
                "search": search,
                "initial": state.episodes[0] if state.episodes else None,
                "episodes": state.episodes[1:],
                "stopped_early": False,
                "done": state.done,
            },
        )

    def result(self, state: _BaselineState) -> BaselineResult:
        log = self.read_log() if self.out is not None else self._log
        return BaselineResult(
            start=state.start,
            means=np.array(state.means, dtype=float),
            episodes=list(state.episodes),
            iterations=[r for r in log if r["type"] == "iteration"],
        )


def _spread(x: np.ndarray) -> dict[str, float]:
    """min, median and max of an array's entries."""
    return {"min": float(x.min()), "median": float(np.median(x)), "max": float(x.max())}
