"""Black-box policy search over the keyframes of the executed path: baselines for Algorithm 1.

Instead of sampling and relearning the action model, a baseline searches, episodically, over one
fixed-length vector, the object-frame keyframes of the executed state path, rewarded by the goal
model only (its verdict, or its log-likelihood clipped at ``tau_s``: :func:`goal_reward`). The
optimiser core is independent of the simulator.

- Parameters (:func:`keyframes_to_params`): per keyframe its position and the rotation vector of
  its rotation relative to a reference (the action model's mean orientation),
  ``R = R_ref @ exp([r]_x)``; unconstrained, so every vector is a valid keyframe sequence. A
  keyframe layout with extra dimensions (:class:`keyframe_lfd.layout.KeyframeLayout`) adds them
  (and its frame weights) as they are; without orientation the parameters are the positions and
  those dimensions.
- Start (:func:`search_start`): the model's ``optimalPath``, explored with the model's own state
  covariances (:func:`exploration_covariance`).
- Optimisers (:func:`make_optimizer`, one ask/tell :class:`Optimizer` protocol, maximising):
  ``"cma-es"`` (:class:`CMAES`, pycma), ``"pi-bb"`` (:class:`PIBB`) and ``"power"``
  (:class:`PoWER`).
- Runs (:class:`BaselineConfig`, :func:`run_baseline`): Algorithm 1's protocol and budget,
  ``n_rollouts`` executions per update, each at a new object pose and monitored by the goal model
  (:func:`keyframe_lfd.environment.execute_keyframes`), then the updated mean evaluated with
  ``n_eval`` executions (the oracle recorded, never rewarded). Run folders and records are those
  of :func:`keyframe_lfd.improve.self_improve`; a run resumes from its last complete update.

Every optimiser draws only from the ``numpy.random.Generator`` handed to :meth:`Optimizer.ask`
(neither pycma's ``seed`` option nor the global numpy generator is used).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from keyframe_lfd.environment import Attempt, Environment, execute_keyframes
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.runfolder import RunWriter

if TYPE_CHECKING:  # pragma: no cover
    import cma

    from keyframe_lfd.models import ActionModel, GoalModel

__all__ = [
    "CMAES",
    "METHODS",
    "PIBB",
    "REWARDS",
    "BaselineConfig",
    "BaselineResult",
    "BaselineState",
    "Optimizer",
    "PoWER",
    "SearchStart",
    "exploration_covariance",
    "goal_reward",
    "keyframes_to_params",
    "make_optimizer",
    "params_to_keyframes",
    "resume_state",
    "rollout_rewards",
    "run_baseline",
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


def _param_dim(layout: KeyframeLayout) -> int:
    """Search parameters per keyframe: a quaternion becomes a rotation vector (one fewer)."""
    return layout.dim - 1 if layout.orientation else layout.dim


def keyframes_to_params(
    keyframes: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """Keyframes -> search parameters: positions and rotation vectors about the references.

    Parameters
    ----------
    keyframes : array_like, shape (..., m, D)
        Object-frame keyframes (D = 7 for poses); quaternions need not be unit, their sign does
        not matter.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
        Each keyframe's reference orientation ``[w, x, y, z]`` (normalised here, sign irrelevant).
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).

    Returns
    -------
    params : ndarray, shape (..., P m)
        Per keyframe ``[x, y, z, r]`` (P = 6), ``r`` the rotation vector of ``R_ref^T
        R_keyframe`` (angle in ``[0, pi]``), then the layout's frame weights and extra
        dimensions; without orientation the keyframe itself (P = D). Wrong shapes, non-finite
        values or zero quaternions raise ``ValueError``.
    """
    if not layout.is_pose:
        return _layout_to_params(keyframes, reference_quats, layout)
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


def _layout_to_params(
    keyframes: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout
) -> np.ndarray:
    kf = _float_array(keyframes, "keyframes")
    if kf.ndim < 2 or kf.shape[-1] != layout.dim:
        raise ValueError(
            f"keyframes: expected shape (..., m, {layout.dim}) ({', '.join(layout.names)}), "
            f"got {kf.shape}"
        )
    _check_finite(kf, "keyframes")
    m = kf.shape[-2]
    if not layout.orientation:
        _check_no_reference(reference_quats, m)
        return kf.reshape(*kf.shape[:-2], m * layout.dim)
    rot = keyframes_to_params(kf[..., :7], reference_quats).reshape(*kf.shape[:-1], 6)
    return np.concatenate([rot, kf[..., 7:]], axis=-1).reshape(*kf.shape[:-2], m * (layout.dim - 1))


def _check_no_reference(reference_quats: ArrayLike, m: int) -> None:
    ref = np.asarray(reference_quats, dtype=float)
    if ref.shape != (m, 0):
        raise ValueError(
            f"reference_quats: expected shape ({m}, 0) for keyframes without orientation, "
            f"got {ref.shape}"
        )


def params_to_keyframes(
    params: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """Search parameters -> keyframes; the inverse of :func:`keyframes_to_params`.

    Parameters
    ----------
    params : array_like, shape (..., P m)
        Any rotation vectors are valid.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).

    Returns
    -------
    keyframes : ndarray, shape (..., m, D)
        Unit quaternions, each on its reference's hemisphere (``q . ref >= 0``), as an action model
        aligned to it has them. Round trips are exact for rotation vectors of norm ``< pi`` and
        for unit quaternions on those hemispheres.
    """
    if not layout.is_pose:
        return _params_to_layout(params, reference_quats, layout)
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


def _params_to_layout(
    params: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout
) -> np.ndarray:
    p = _float_array(params, "params")
    n_p = _param_dim(layout)
    if p.ndim < 1 or p.shape[-1] % n_p != 0 or p.shape[-1] == 0:
        raise ValueError(f"params: expected shape (..., {n_p} m) with m >= 1, got {p.shape}")
    _check_finite(p, "params")
    m = p.shape[-1] // n_p
    flat = p.reshape(*p.shape[:-1], m, n_p)
    if not layout.orientation:
        _check_no_reference(reference_quats, m)
        return flat
    pose = params_to_keyframes(flat[..., :6].reshape(*p.shape[:-1], 6 * m), reference_quats)
    return np.concatenate([pose, flat[..., 6:]], axis=-1)


def _quat_to_rotvec_jacobian(mu: np.ndarray) -> np.ndarray:
    """``d rotvec / d q`` at ``q = mu`` (4,), shape (3, 4); see :func:`exploration_covariance`."""
    norm = float(np.linalg.norm(mu))
    w, v = mu[0] / norm, mu[1:] / norm
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    # vec(r^* (x) dq) = -dq_w v + w dq_v - v x dq_v  for r = (w, v)
    M = np.hstack([-v[:, None], w * np.eye(3) - cross])
    return (2.0 / norm) * M


def exploration_covariance(
    state_covariances: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """The action model's keyframe covariances in the search parameters, to first order.

    Parameters
    ----------
    state_covariances : array_like, shape (m, D, D)
        Emission covariances of the states along the executed path.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
        The quaternion parts ``mu_q`` of the same states' means, as the Gaussians have them (not
        quite unit): the linearisation points; the references are ``mu_q / |mu_q|``.
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose); its frame weights and extra
        dimensions keep their covariances.

    Returns
    -------
    covariance : ndarray, shape (P m, P m)
        Block diagonal; per keyframe ``T S T^T``, ``T = blockdiag(I_3, J)`` with
        ``J = (2 / |mu_q|) [-v | w I_3 - [v]_x]`` for ``mu_q / |mu_q| = [w, v]``: the linearised map
        from a quaternion deviation to a rotation vector. ``J`` changes sign with ``mu_q``, so pass
        ``mu_q`` with its Gaussian's sign (derivation: docs/decisions.md, "Exploration covariance of
        the keyframe search").
    """
    covs = _float_array(state_covariances, "state_covariances")
    D = layout.dim
    if covs.ndim != 3 or covs.shape[1:] != (D, D) or covs.shape[0] < 1:
        raise ValueError(f"state_covariances: expected shape (m, {D}, {D}), got {covs.shape}")
    _check_finite(covs, "state_covariances")
    m = covs.shape[0]
    if layout.orientation:
        ref = _check_reference(reference_quats, m)
    else:
        _check_no_reference(reference_quats, m)
    n_p = _param_dim(layout)
    out = np.zeros((n_p * m, n_p * m))
    T = np.zeros((n_p, D))
    T[:3, :3] = np.eye(3)
    if layout.orientation:
        T[6:, 7:] = np.eye(D - 7)
    else:
        T[3:, 3:] = np.eye(D - 3)
    for k in range(m):
        if layout.orientation:
            T[3:6, 3:7] = _quat_to_rotvec_jacobian(ref[k])
        block = T @ covs[k] @ T.T
        out[n_p * k : n_p * k + n_p, n_p * k : n_p * k + n_p] = 0.5 * (block + block.T)
    return out


@dataclass(frozen=True)
class SearchStart:
    """Where a baseline search starts (see :func:`search_start`).

    Attributes
    ----------
    reference_quats : ndarray, shape (m, 4), or (m, 0) without orientation
        Unit reference orientations (the mean keyframes' quaternions).
    mean : ndarray, shape (P m,)
        The parameters of the model's ``optimalPath`` (rotation vectors zero).
    covariance : ndarray, shape (P m, P m)
        The exploration covariance (:func:`exploration_covariance`).
    path : tuple of int
        The state path the keyframes come from.
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).
    """

    reference_quats: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    path: tuple[int, ...]
    layout: KeyframeLayout = POSE

    def keyframes(self, params: ArrayLike) -> np.ndarray:
        """The keyframes (..., m, D) of parameters (..., P m) of this search."""
        return params_to_keyframes(params, self.reference_quats, self.layout)


def search_start(action_model: ActionModel) -> SearchStart:
    """The start of a baseline search: an action model's ``optimalPath`` and its spreads.

    The mean is :meth:`ActionModel.mean_keyframes`, the covariance that of the states on
    :meth:`ActionModel.path`, linearised at their quaternion means.
    """
    path = tuple(int(s) for s in action_model.path())
    layout = action_model.layout
    keyframes = action_model.mean_keyframes()
    hmm = action_model.hmm
    means = np.asarray(hmm.means_)[list(path)]
    covs = np.asarray(hmm.covars_)[list(path)]
    if layout.is_pose:
        ref, mean_quats = keyframes[:, 3:].copy(), means[:, 3:]
    else:
        ref, mean_quats = layout.quaternions(keyframes).copy(), layout.quaternions(means)
    return SearchStart(
        reference_quats=ref,
        mean=keyframes_to_params(keyframes, ref, layout),
        covariance=exploration_covariance(covs, mean_quats, layout),
        path=path,
        layout=layout,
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
        ``log p(Q; theta_G)`` of each execution (``-inf``: impossible under the goal model).
    threshold : float
        ``tau_s``.
    kind : {"binary", "clipped"}
        ``"binary"``: 1 if ``log p > tau_s`` else 0, :meth:`GoalModel.monitor`. ``"clipped"``:
        ``min(log p, tau_s)``, graded below the threshold, equal for every success.
    floor : float
        ``"clipped"``: the smallest reward (default none: a ``-inf`` raises ``ValueError``, as do an
        unknown kind and NaNs).

    Returns
    -------
    rewards : ndarray, shape (n,)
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
        ``x0 +- 3 s`` (docs/decisions.md, "CMA-ES: sigma0 = 1 and pycma's defaults").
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
        multiples of its initial value (docs/decisions.md, "PI^BB: diagonal covariance update,
        bounds relative to the start").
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
# construction, budget, loop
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
    reward : {"binary", "clipped"}
        See :func:`goal_reward` and :func:`rollout_rewards`.
    n_updates, n_rollouts : int
        Algorithm 1's ``n_e`` (>= 1) and ``n_r`` (>= 2 for CMA-ES).
    n_eval : int
        Executions of the current mean after each update (and of the start), >= 0: measured, not
        told to the optimiser, not counted as its budget.
    options : dict
        For :func:`make_optimizer`; PoWER gets ``reward_transform="exp"`` with ``"clipped"``.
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
        _check_positive_int(self.n_updates, "n_updates", 1, " (a budget of at least one update)")
        _check_positive_int(self.n_rollouts, "n_rollouts", 1, " (executions per update)")
        _check_positive_int(self.n_eval, "n_eval", 0)
        if not isinstance(self.options, Mapping) or not all(
            isinstance(k, str) for k in self.options
        ):
            raise ValueError(f"options: expected a dict with str keys, got {self.options!r}")

    @property
    def n_executions(self) -> int:
        """The executions the optimiser may use, ``n_updates * n_rollouts``."""
        return self.n_updates * self.n_rollouts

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
    """The rewards of one batch of executions (see :attr:`BaselineConfig.reward`), finite.

    ``log_likelihoods`` (n,) are ``log p(Q; theta_G)``, ``-inf`` where the goal model cannot
    score an execution; with ``kind="clipped"`` those get one nat less than the batch's worst
    finite reward (than ``threshold`` if none is finite), so they rank last without stretching
    the reward range. A NaN (named with its index) or an unknown kind raises ``ValueError``.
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
    episodes, iterations : list of dict
        One record per update (0: the start's evaluation), with the fields of
        :class:`keyframe_lfd.improve.EpisodeRecord`, ``rewards``, ``mean_reward`` and ``step_size``;
        one per rollout, with ``params`` and :meth:`keyframe_lfd.environment.Attempt.record`'s.
    """

    start: SearchStart
    means: np.ndarray
    episodes: list[dict[str, Any]]
    iterations: list[dict[str, Any]]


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

    Start at ``action_model``'s ``optimalPath`` (:func:`search_start`) and evaluate it; then
    ``n_updates`` times: ask ``n_rollouts`` candidates, execute and monitor each at a new object
    pose (a crash is a failed rollout), tell their rewards (:func:`rollout_rewards`), evaluate the
    new mean with ``n_eval`` executions. The oracle is recorded, never used.

    Parameters
    ----------
    goal_model : GoalModel
    action_model : ActionModel or None
        The (bad) initial model; None when resuming.
    env : Environment
    config : BaselineConfig, optional
        When resuming, a given config must equal the saved one.
    rng : Generator or int
        Object poses, and one draw that seeds the optimiser's generator (a resumed run rebuilds the
        optimiser by replaying the log). Ignored when resuming.
    out_dir : path, optional
        Run folder, written atomically, with the records of
        :func:`keyframe_lfd.improve.self_improve`.
    resume : bool
        Continue the run in ``out_dir`` from its last complete update.
    progress : callable(kind, record), optional
        ``("iteration", record)`` after each rollout, ``("episode", record)`` after each update.
    metadata : dict, optional
        JSON-able facts for ``config.json`` and ``summary.json``.

    Returns
    -------
    BaselineResult
        ``ValueError`` for a bad config, a NaN log-likelihood, or resuming without a run or
        with another config.
    """
    store = RunWriter(out_dir)
    if resume:
        state = resume_state(store, config)
        start = state.start
        opt = _rebuild(state, store.iterations())
    else:
        if action_model is None:
            raise ValueError("action_model: expected the initial ActionModel, got None")
        cfg = config or BaselineConfig()
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        own = np.random.default_rng()  # a private copy: the caller's generator is not advanced
        own.bit_generator.state = gen.bit_generator.state
        start = search_start(action_model)
        state = BaselineState(
            config=cfg,
            rng=own,
            optimizer_seed=int(own.integers(2**63 - 1)),
            start=start,
            metadata=dict(metadata or {}),
        )
        opt = _make(state)
        store.start(state, "baseline", {"action_initial": action_model, "goal": goal_model})
        store.save_state(state)
    cfg = state.config
    if state.update == 0 and not state.episodes:
        rec = _evaluate(state, store, opt, goal_model, env, [], None)
        if progress:
            progress("episode", rec)
    while state.update < cfg.n_updates:
        X = opt.ask(state.opt_rng)
        batch = []
        for j, x in enumerate(X):
            a = execute_keyframes(start.keyframes(x), goal_model, env, state.rng)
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
    return BaselineResult(
        start=state.start,
        means=np.array(state.means, dtype=float),
        episodes=list(state.episodes),
        iterations=store.iterations(),
    )


@dataclass(eq=False)
class BaselineState:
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
                "layout": self.start.layout.to_dict(),
            },
            "update": self.update,
            "episodes": self.episodes,
            "means": self.means,
            "n_log_lines": self.n_log_lines,
            "metadata": self.metadata,
            "done": self.done,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> BaselineState:
        rng = np.random.default_rng()
        rng.bit_generator.state = d["rng"]
        s = d["start"]
        start = SearchStart(
            reference_quats=np.array(s["reference_quats"], dtype=float),
            mean=np.array(s["mean"], dtype=float),
            covariance=np.array(s["covariance"], dtype=float),
            path=tuple(s["path"]),
            layout=KeyframeLayout.from_dict(s.get("layout")),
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


def resume_state(
    store: RunWriter | str | os.PathLike, config: BaselineConfig | None
) -> BaselineState:
    """The saved state of the search in a run folder (or a :class:`RunWriter` of it), the folder
    brought back to it; ``config``, if given, must be the saved one (else a ``ValueError``)."""
    writer = store if isinstance(store, RunWriter) else RunWriter(store)
    state = writer.resume(BaselineState.from_json, config)
    writer.write_summary(state, **_summary_extra(state))
    return state


def _make(state: BaselineState) -> Optimizer:
    cfg = state.config
    return make_optimizer(
        cfg.method,
        state.start.mean,
        state.start.covariance,
        cfg.n_rollouts,
        **cfg.optimizer_options(),
    )


def _rebuild(state: BaselineState, rollouts: list[dict[str, Any]]) -> Optimizer:
    """The optimiser after ``state.update`` updates: its asks replayed, the logged rewards told."""
    opt = _make(state)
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
    state: BaselineState,
    store: RunWriter,
    opt: Optimizer,
    goal_model: GoalModel,
    env: Environment,
    batch: list[Attempt],
    rewards: np.ndarray | None,
) -> dict[str, Any]:
    """Evaluate the current mean (``n_eval`` executions), record the update, save the state."""
    cfg = state.config
    mean = opt.mean
    keyframes = state.start.keyframes(mean)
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
    store.write_summary(state, **_summary_extra(state))
    return rec


def _summary_extra(state: BaselineState) -> dict[str, Any]:
    """What a baseline's summary says beside the episodes: the method, the reward and the
    search's start (dimension, exploration standard deviations, CMA-ES's sigma0)."""
    cfg = state.config
    layout = state.start.layout
    stds = np.sqrt(np.diag(state.start.covariance)).reshape(-1, _param_dim(layout))
    search = {
        "dim": int(state.start.mean.size),
        "n_keyframes": len(state.start.path),
        "position_std_mm": _spread(1000 * stds[:, :3]),
    }
    if layout.is_pose:
        search["rotation_std_deg"] = _spread(np.degrees(stds[:, 3:]))
    elif layout.orientation:
        search["rotation_std_deg"] = _spread(np.degrees(stds[:, 3:6]))
    if cfg.method.lower() == "cma-es":
        search["sigma0"] = float(cfg.options.get("sigma0", 1.0))
    return {"method": cfg.method.lower(), "reward": cfg.reward, "search": search}


def _spread(x: np.ndarray) -> dict[str, float]:
    """min, median and max of an array's entries."""
    return {"min": float(x.min()), "median": float(np.median(x)), "max": float(x.max())}
