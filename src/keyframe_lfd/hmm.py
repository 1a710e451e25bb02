"""Gaussian hidden Markov models with prior (start) AND terminal (end) probabilities.

Both models of Akgun & Thomaz (Sec. III-B, Fig. 4) are HMMs ``theta = {pi, zeta, A, Phi}``: a prior
probability vector ``pi`` (:attr:`GaussianHMM.startprob_`), a terminal probability vector ``zeta``
(:attr:`GaussianHMM.endprob_`), a transition matrix ``A`` (:attr:`GaussianHMM.transmat_`) and
Gaussian emissions ``Phi`` (:attr:`GaussianHMM.means_`, :attr:`GaussianHMM.covars_`). They are
trained with the Baum-Welch algorithm, restarted ``n_restarts`` times (the paper: 10) and the number
of states is chosen by the Bayesian Information Criterion (:func:`select_by_bic`).

The likelihood of a sequence ``q_1..q_T`` is::

    p(q) = sum_{s_1..s_T} start[s_1] b_{s_1}(q_1) prod_{t>1} A[s_{t-1}, s_t] b_{s_t}(q_t) end[s_T]

so a sequence that stops in a state that is never last in the training data is unlikely; this is
what lets the goal model tell an unfinished skill from a finished one.

Conventions and choices (the forward-backward padding, the M-step's diagonal loading, the
k-means initialisation, ``covars_``): :class:`GaussianHMM` (Notes).

Missing entries
---------------
An entry of an observation may be NaN: not observed (a goal feature the robot's own arm hid from
the camera). It is integrated out: the emission of a row is the marginal density of its observed
entries, ``N(x_o; mu_o, Sigma_oo)``, and a row with nothing observed contributes a factor 1. This
is exact for the likelihood, the forward-backward pass and everything built on it (``score``,
``bic``). With ``missing="expected"`` each state's emission is instead completed with the
expected log-density of the missing entries under that state, ``E[log p(x_m | x_o)] =
-1/2 (|m| log 2 pi + log det Sigma_m|o + |m|)``, so that a row scores on average what a fully
observed row from that state would; :class:`keyframe_lfd.models.GoalModel` uses it to keep its
threshold comparable (see there). Baum-Welch accepts missing entries with diagonal covariances:
its E-step uses the marginal emissions, and each state's mean and variance of a feature are
weighted over the observations in which that feature was seen (a state that never saw a feature
keeps its previous estimate); k-means initialisation fills missing entries with the feature's
mean. Infinite values are never accepted.

Decisions: docs/decisions/hmm.md (Baum-Welch's convergence test, its BLAS threads).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from keyframe_lfd import _hmm_kernels as _kernels
from keyframe_lfd._hmm_kernels import (  # logsumexp: this module's, moved there
    _backward_pass,
    _forward_pass,
    _padding,
    logsumexp,  # noqa: F401
)
from keyframe_lfd.io import read_json, write_json
from keyframe_lfd.paths import most_likely_path

__all__ = ["GaussianHMM", "select_by_bic", "check_sequences", "FORMAT_VERSION"]

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
_FORMAT_NAME = "keyframe_lfd.GaussianHMM"
_COVARIANCE_TYPES = ("full", "diag")
#: The transition structures of :class:`GaussianHMM`.
TOPOLOGIES = ("ergodic", "left-right")
#: How missing entries are scored (see the module docstring, "Missing entries").
_MISSING_RULES = ("marginalise", "expected")


_LOWEST = np.finfo(np.float64).min
_LOG_2PI = math.log(2 * math.pi)  # equal to np.log(2 * np.pi), bit for bit


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Run BLAS on one thread (with threadpoolctl, where it is installed; else unchanged).

    Baum-Welch's BLAS products are small, and waking a second BLAS thread for each costs more
    than the product; for the experiments' data sizes the numbers are the same on one thread as
    on two (docs/decisions/hmm.md, "Baum-Welch's BLAS on one thread").
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with the test extras
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def check_sequences(
    sequences: object, n_features: int | None = None, allow_missing: bool = False
) -> list[np.ndarray]:
    """Validate a list of observation sequences.

    Parameters
    ----------
    sequences : list of array, each shape (T_i, D)
        The sequences; ``T_i >= 1`` may differ, ``D`` must not. A single 2-D array is *not* accepted
        (wrap it in a list) so that a sequence is never mistaken for a set of 1-long sequences.
    n_features : int, optional
        The expected ``D``.
    allow_missing : bool
        Accept NaN entries (missing, see the module docstring); infinities are still an error.

    Returns
    -------
    list of array, each shape (T_i, D), dtype float64

    Raises
    ------
    ValueError
        No sequences, a sequence that is not 2-D, an empty sequence, a wrong dimension, NaN or inf,
        each naming the sequence (and the index of the first bad value).
    """
    if isinstance(sequences, np.ndarray):
        raise ValueError(
            f"expected a list of sequences, each of shape (T_i, D); got one array of shape "
            f"{sequences.shape} (wrap a single sequence in a list)"
        )
    try:
        seqs = list(sequences)  # type: ignore[call-overload]
    except TypeError:
        raise ValueError(
            f"expected a list of sequences, each of shape (T_i, D); got {type(sequences).__name__}"
        ) from None
    if not seqs:
        raise ValueError("expected at least one sequence, got none")
    out = []
    for i, s in enumerate(seqs):
        try:
            a = np.asarray(s, dtype=float)
        except (TypeError, ValueError) as exc:  # ragged rows, strings, objects
            raise ValueError(
                f"sequence {i}: expected an array of numbers of shape (T, D), got {exc}"
            ) from None
        if a.ndim != 2:
            raise ValueError(f"sequence {i}: expected shape (T, D), got shape {a.shape}")
        if a.shape[0] == 0:
            raise ValueError(f"sequence {i} is empty: expected at least 1 observation")
        if n_features is None:
            n_features = a.shape[1]
        if a.shape[1] != n_features:
            raise ValueError(
                f"sequence {i}: expected {n_features} features per observation, got {a.shape[1]}"
            )
        bad = np.isinf(a) if allow_missing else ~np.isfinite(a)
        if bad.any():
            t, d = np.argwhere(bad)[0]
            raise ValueError(
                f"sequence {i} has a non-finite value {a[t, d]} at observation {t}, feature {d}"
            )
        out.append(a)
    return out


def _kmeans(X: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` k-means centres of ``X`` (N, D): k-means++ seeding and 10 Lloyd iterations.

    scipy's ``kmeans2(minit="++")``; a cluster that loses all its points keeps its centre.
    With fewer distinct points than ``n`` (k-means++ has no distance left to draw by), the
    centres are distinct points followed by uniformly drawn repeats.
    """
    if _n_distinct_rows(X, n) < n:
        distinct = np.unique(X, axis=0)
        extra = distinct[rng.integers(len(distinct), size=n - len(distinct))]
        return np.concatenate([distinct, extra])
    # X is finite (missing entries were filled, infinities refused): scipy's numbers, lean
    return _kernels.kmeans(X, n, rng)


def _n_distinct_rows(X: np.ndarray, enough: int) -> int:
    """The number of distinct rows of a finite ``X`` (N, D), or ``enough`` once that many are
    found (``np.unique(X, axis=0)`` sorts every row: 100x slower on keyframe data)."""
    seen: set[bytes] = set()
    for row in X + 0.0:  # + 0.0 turns -0.0 into 0.0: rows equal as numbers, equal as bytes
        seen.add(row.tobytes())
        if len(seen) >= enough:
            return enough
    return len(seen)


def _check_stochastic(p: np.ndarray, name: str, shape: tuple[int, ...]) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{name}: expected finite non-negative probabilities, got {p}")
    sums = p.sum(axis=-1)
    if not np.allclose(sums, 1.0, atol=1e-6):
        raise ValueError(f"{name}: expected rows summing to 1, got sums {sums}")
    return p / p.sum(axis=-1, keepdims=True)


def _cholesky_or_raise(covars: np.ndarray) -> np.ndarray:
    chol = np.empty_like(covars)
    for i, c in enumerate(covars):
        if not np.allclose(c, c.T, rtol=1e-8, atol=1e-12):
            raise ValueError(f"covars[{i}] is not symmetric")
        try:
            chol[i] = np.linalg.cholesky(c)
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(c).min()
            raise ValueError(
                f"covars[{i}] is not positive definite (smallest eigenvalue {eig:.3g})"
            ) from None
    return chol


class _Data:
    """The training data as Baum-Welch uses it, derived once per fit: the rows ``X`` (N, D),
    the sequences' ``lengths`` (S,) and validity ``mask`` (S, Tmax), and whether every entry
    was observed."""

    def __init__(self, X: np.ndarray, lengths: np.ndarray, mask: np.ndarray) -> None:
        self.X, self.lengths, self.mask = X, lengths, mask
        self.complete = not np.isnan(X).any()


class GaussianHMM:
    """HMM with Gaussian emissions, start and end probabilities, trained by Baum-Welch.

    Parameters
    ----------
    n_states : int
        Number of hidden states ``n``.
    covariance_type : {"full", "diag"}
        Full or diagonal emission covariances.
    reg_covar : float
        Added to the diagonal of every covariance in every M-step (and at initialisation).
    n_iter : int
        Maximum number of Baum-Welch iterations per restart.
    tol : float
        Convergence when the total log-likelihood improves by less than ``tol``.
    random_state : int, numpy.random.Generator or None
        Seeds the initialisations.
    tol_per_observation : float, optional
        If given, convergence when the total log-likelihood improves by less than this times
        the number of observations (instead of ``tol``, which asks more of a larger data set).
        A training setting: not saved with the model (docs/decisions/hmm.md, "Baum-Welch
        convergence per observation").
    topology : {"ergodic", "left-right"}
        ``"ergodic"`` (the paper's; any transition): initialised by k-means. ``"left-right"``
        (Bakis): a state leads only to itself or a later one, ``transmat_`` upper triangular;
        initialised by cutting each sequence into ``n`` equal runs in time, so that a place
        the skill visits twice (down to a handle and back up) is two states, not a loop
        (docs/decisions/metaworld.md, "Meta-World: left-right models").

    Attributes
    ----------
    startprob_ : array, shape (n,)
        Prior probabilities ``pi``.
    endprob_ : array, shape (n,)
        Terminal probabilities ``zeta``; ``endprob_[i]`` is P(the last state is i).
    transmat_ : array, shape (n, n)
        Transition matrix ``A``; rows sum to 1.
    means_ : array, shape (n, D)
    covars_ : array, shape (n, D, D)
    log_likelihood_ : float
        Total training log-likelihood of the kept restart.
    n_iter_ : int
        Iterations run by the kept restart.
    converged_ : bool
    history_ : list of float
        Total log-likelihood after each E-step of the kept restart (non-decreasing).

    Notes
    -----
    - Forward-backward runs in log space over all sequences at once: sequences of different lengths
      are padded at the end, and a padded step uses the identity transition and a unit emission, so
      the forward variable of a finished sequence is carried unchanged to the last column and its
      backward variable starts from ``log end`` at its own last observation.
    - The end probabilities are re-estimated as the mean posterior of the last state over the
      sequences, the start probabilities as the mean posterior of the first state.
    - Every M-step adds ``reg_covar`` to the diagonal of each covariance (diagonal loading), so a
      71-D model fit on a few dozen observations stays positive definite. A state with (numerically)
      no posterior mass keeps its previous emission and transition row instead of collapsing.
    - Initialisation is scipy's k-means (``kmeans2``, k-means++ seeding, 10 Lloyd iterations); the
      hard assignment gives the initial means, covariances, and (with add-one smoothing) start, end
      and transition probabilities. Each restart uses its own seed drawn from ``random_state``.
    - The most likely state path (the paper's executed path) is searched over ``(start, transmat,
      end)`` by :mod:`keyframe_lfd.paths`; this module knows only the HMM.
    - ``covars_`` always holds full ``(n, D, D)`` matrices; for ``covariance_type="diag"`` they are
      diagonal.
    """

    def __init__(
        self,
        n_states: int = 3,
        covariance_type: str = "full",
        reg_covar: float = 1e-6,
        n_iter: int = 100,
        tol: float = 1e-4,
        random_state: np.random.Generator | int | None = None,
        tol_per_observation: float | None = None,
        topology: str = "ergodic",
    ) -> None:
        if int(n_states) != n_states or n_states < 1:
            raise ValueError(f"n_states: expected a positive integer, got {n_states!r}")
        if covariance_type not in _COVARIANCE_TYPES:
            raise ValueError(
                f"covariance_type: expected one of {_COVARIANCE_TYPES}, got {covariance_type!r}"
            )
        if not (reg_covar >= 0 and math.isfinite(reg_covar)):
            raise ValueError(f"reg_covar: expected a finite value >= 0, got {reg_covar!r}")
        if n_iter < 1:
            raise ValueError(f"n_iter: expected >= 1, got {n_iter!r}")
        self.n_states = int(n_states)
        self.covariance_type = covariance_type
        self.reg_covar = float(reg_covar)
        self.n_iter = int(n_iter)
        self.tol = float(tol)
        self.random_state = random_state
        if tol_per_observation is not None and not tol_per_observation > 0:
            raise ValueError(
                f"tol_per_observation: expected > 0 or None, got {tol_per_observation}"
            )
        self.tol_per_observation = tol_per_observation
        if topology not in TOPOLOGIES:
            raise ValueError(f"topology: expected one of {TOPOLOGIES}, got {topology!r}")
        self.topology = topology

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_params(
        cls,
        startprob: np.ndarray,
        transmat: np.ndarray,
        endprob: np.ndarray,
        means: np.ndarray,
        covars: np.ndarray,
        covariance_type: str | None = None,
        reg_covar: float = 1e-6,
    ) -> GaussianHMM:
        """Build a model from its parameters, validating them.

        Parameters
        ----------
        startprob : array, shape (n,)
        transmat : array, shape (n, n)
        endprob : array, shape (n,)
        means : array, shape (n, D)
        covars : array, shape (n, D, D) or (n, D) (diagonal variances)
        covariance_type : {"full", "diag"}, optional
            Defaults to "diag" when ``covars`` is (n, D), else "full".

        Raises
        ------
        ValueError
            Wrong shapes, probabilities that are negative or do not sum to 1, non-finite means,
            covariances that are not symmetric positive definite.
        """
        means = np.asarray(means, dtype=float)
        if means.ndim != 2:
            raise ValueError(f"means: expected shape (n, D), got {means.shape}")
        n, d = means.shape
        if not np.all(np.isfinite(means)):
            raise ValueError("means: expected finite values")
        covars = np.asarray(covars, dtype=float)
        if covars.shape == (n, d):
            if np.any(covars <= 0):
                raise ValueError("covars: diagonal variances must be > 0 (positive definite)")
            covars = np.stack([np.diag(c) for c in covars])
            covariance_type = covariance_type or "diag"
        elif covars.shape != (n, d, d):
            raise ValueError(f"covars: expected shape {(n, d, d)} or {(n, d)}, got {covars.shape}")
        covariance_type = covariance_type or "full"
        _cholesky_or_raise(covars)
        model = cls(n_states=n, covariance_type=covariance_type, reg_covar=reg_covar)
        model.startprob_ = _check_stochastic(startprob, "startprob", (n,))
        model.endprob_ = _check_stochastic(endprob, "endprob", (n,))
        model.transmat_ = _check_stochastic(transmat, "transmat", (n, n))
        model.means_ = means.copy()
        model.covars_ = covars.copy()
        model._freeze()
        model.log_likelihood_ = float("nan")
        model.n_iter_ = 0
        model.converged_ = True
        model.history_ = []
        return model

    # ------------------------------------------------------------------ basic properties
    @property
    def n_features(self) -> int:
        self._check_fitted()
        return int(self.means_.shape[1])

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise RuntimeError("this GaussianHMM is not fitted yet: call fit() or from_params()")

    def n_free_parameters(self) -> int:
        """Free parameters: start n-1, end n-1, transitions n(n-1) (left-right: n(n-1)/2),
        means nD, covariances nD(D+1)/2 (full) or nD (diag)."""
        n, d = self.n_states, self.n_features
        cov = n * d * (d + 1) // 2 if self.covariance_type == "full" else n * d
        trans = n * (n - 1) // 2 if self.topology == "left-right" else n * (n - 1)
        return (n - 1) + (n - 1) + trans + n * d + cov

    # ------------------------------------------------------------------ emissions
    def _emission_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """What the complete-row emissions need of the covariances: ``1 / var`` (diag) or the
        inverse Cholesky factors (full), and the log-determinants (n,)."""
        if self.covariance_type == "diag":
            var = np.einsum("nii->ni", self.covars_)
            return 1.0 / var, np.log(var).sum(axis=1)
        chol = np.linalg.cholesky(self.covars_)
        inv_chol = np.linalg.inv(chol)  # lower triangular (n, D, D)
        return inv_chol, 2.0 * np.log(np.einsum("nii->ni", chol)).sum(axis=1)

    def _log_emission(
        self,
        X: np.ndarray,
        missing: str = "marginalise",
        terms: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """log N(x; mu_i, Sigma_i) for every row of X (N, D) and state i -> (N, n).

        NaN entries are integrated out (see the module docstring, "Missing entries").
        ``terms``: :meth:`_emission_terms` if the caller has them (:meth:`_scoring_terms`).
        """
        gaps = np.isnan(X)
        if gaps.any():
            return self._log_emission_missing(X, gaps, missing)
        d = self.means_.shape[1]
        diff = X[:, None, :] - self.means_[None]  # (N, n, D)
        inv, logdet = self._emission_terms() if terms is None else terms
        if self.covariance_type == "diag":
            maha = np.einsum("Nnd,nd->Nn", diff**2, inv)
        else:
            z = np.einsum("nij,Nnj->Nni", inv, diff)
            maha = np.einsum("Nni,Nni->Nn", z, z)
        return -0.5 * (d * _LOG_2PI + logdet[None] + maha)

    def _log_emission_missing(self, X: np.ndarray, gaps: np.ndarray, missing: str) -> np.ndarray:
        """The emissions of rows with missing entries: the marginal density of what was seen,
        plus (``missing="expected"``) the expected log-density of what was not."""
        if missing not in _MISSING_RULES:
            raise ValueError(f"missing: expected one of {_MISSING_RULES}, got {missing!r}")
        n, log2pi = self.n_states, np.log(2 * np.pi)
        out = np.zeros((len(X), n))
        if self.covariance_type == "diag":
            var = np.einsum("nii->ni", self.covars_)  # (n, D)
            seen = ~gaps
            diff2 = np.where(seen[:, None, :], (np.nan_to_num(X)[:, None, :] - self.means_) ** 2, 0)
            out = -0.5 * (
                seen.sum(axis=1)[:, None] * log2pi
                + seen.astype(float) @ np.log(var).T
                + np.einsum("Nnd,nd->Nn", diff2, 1.0 / var)
            )
            if missing == "expected":
                out -= 0.5 * (gaps.astype(float) @ (np.log(var) + log2pi + 1.0).T)
            return out
        patterns, inverse = np.unique(gaps, axis=0, return_inverse=True)
        for p, pattern in enumerate(patterns):
            rows = np.flatnonzero(inverse.ravel() == p)
            o, m = ~pattern, pattern
            for i in range(n):
                if o.any():
                    cov_oo = self.covars_[i][np.ix_(o, o)]
                    chol = np.linalg.cholesky(cov_oo)
                    z = np.linalg.solve(chol, (X[np.ix_(rows, o)] - self.means_[i, o]).T)
                    logdet = 2.0 * np.log(np.diag(chol)).sum()
                    out[rows, i] = -0.5 * (o.sum() * log2pi + logdet + (z * z).sum(axis=0))
                if missing == "expected" and m.any():
                    cond = self.covars_[i][np.ix_(m, m)]
                    if o.any():
                        cross = self.covars_[i][np.ix_(m, o)]
                        cond = cond - cross @ np.linalg.solve(cov_oo, cross.T)
                    _, logdet_m = np.linalg.slogdet(cond)
                    out[rows, i] -= 0.5 * (m.sum() * (log2pi + 1.0) + logdet_m)
        return out

    def _chol(self) -> np.ndarray:
        if self.covariance_type == "diag":
            return np.sqrt(np.einsum("nii->ni", self.covars_))[:, :, None] * np.eye(
                self.covars_.shape[1]
            )
        return np.linalg.cholesky(self.covars_)

    # ------------------------------------------------------------------ forward-backward
    def _pad(
        self,
        seqs: list[np.ndarray],
        missing: str = "marginalise",
        X: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log emissions padded to (S, Tmax, n), lengths (S,), and the (S, Tmax) validity mask.

        ``X`` is ``np.concatenate(seqs)`` if the caller has it (Baum-Welch does: one copy per
        fit instead of one per restart and iteration). Sequences of one length need no padding:
        the emissions are reshaped, the same numbers without the masked copy.
        """
        if len(seqs) == 1:  # nothing to pad
            logb = self._log_emission(seqs[0], missing)[None]
            return logb, np.array([len(seqs[0])]), np.ones(logb.shape[:2], dtype=bool)
        lengths = np.array([len(s) for s in seqs])
        logb_flat = self._log_emission(np.concatenate(seqs) if X is None else X, missing)
        S, tmax, n = len(seqs), int(lengths.max()), self.n_states
        mask = np.arange(tmax)[None, :] < lengths[:, None]
        if lengths.min() == tmax:
            return logb_flat.reshape(S, tmax, n), lengths, mask
        logb = np.zeros((S, tmax, n))
        logb[mask] = logb_flat
        return logb, lengths, mask

    def _log_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """log startprob_, log transmat_, log endprob_ (-inf where a probability is 0)."""
        with np.errstate(divide="ignore"):
            return np.log(self.startprob_), np.log(self.transmat_), np.log(self.endprob_)

    def _freeze(self) -> None:
        """Make the parameter arrays read-only: a fitted, built or loaded model's parameters
        are replaced, never changed in place, and :meth:`_scoring_terms` keeps what it derives
        from read-only parameters."""
        for k in self._PARAMS:
            getattr(self, k).setflags(write=False)

    def _scoring_terms(self) -> tuple:
        """``(log start, log transmat, log end, emission terms)`` of the present parameters.

        Scoring one sequence after another with one model (the goal model's monitor) derives
        these anew each time; they are kept while the parameters are the same read-only arrays
        (:meth:`_freeze`; a new array assigned to a parameter is derived again), the same
        numbers either way.
        """
        arrays = tuple(getattr(self, k) for k in self._PARAMS)
        cache = self.__dict__.get("_terms_cache")
        if cache is not None and all(a is b for a, b in zip(cache[0], arrays, strict=True)):
            return cache[1]
        terms = (*self._log_parameters(), self._emission_terms())
        if not any(a.flags.writeable for a in arrays):
            self._terms_cache = (arrays, terms)
        return terms

    def _forward(
        self,
        logb: np.ndarray,
        lengths: np.ndarray | None,
        mask: np.ndarray | None,
        log_parameters: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Log forward variables (S, Tmax, n) and log-likelihoods (S,) of padded emissions
        (``lengths`` and ``mask`` None: nothing is padded; when all sequences have one length
        the mask is not applied either, which changes no number)."""
        if log_parameters is None:
            log_parameters = self._log_parameters()
        log_start, log_a, log_end = log_parameters
        return _forward_pass(log_start, log_a, log_end, logb, _padding(lengths, mask))

    def _forward_backward(
        self, seqs: list[np.ndarray], missing: str = "marginalise"
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Log forward and backward variables over all sequences.

        Returns log_alpha, log_beta (S, Tmax, n), log-likelihoods (S,), logb, lengths, mask.
        """
        logb, lengths, mask = self._pad(seqs, missing)
        log_alpha, loglik = self._forward(logb, lengths, mask)
        _, log_a, log_end = self._log_parameters()
        log_beta = _backward_pass(log_a, log_end, logb, _padding(lengths, mask))
        return log_alpha, log_beta, loglik, logb, lengths, mask

    def log_likelihood(self, seq: np.ndarray, missing: str = "marginalise") -> float:
        """log p(seq), including the start AND the end probabilities.

        Parameters
        ----------
        seq : array, shape (T, D)
            NaN entries are missing and integrated out (a row with nothing observed contributes
            a factor 1).
        missing : {"marginalise", "expected"}
            ``"expected"`` completes each state's emission with the expected log-density of the
            missing entries (see the module docstring, "Missing entries").
        """
        self._check_fitted()
        (a,) = check_sequences([seq], self.n_features, allow_missing=True)
        return self._log_likelihood_checked(a, missing)

    def _log_likelihood_checked(self, a: np.ndarray, missing: str = "marginalise") -> float:
        """:meth:`log_likelihood` of a sequence already checked (float, (T, D), no inf)."""
        *log_parameters, terms = self._scoring_terms()
        logb = self._log_emission(a, missing, terms)[None]
        # one sequence: no padding, no mask (the numbers of log_likelihoods([seq]))
        return float(self._forward(logb, None, None, tuple(log_parameters))[1][0])

    def log_likelihoods(
        self, sequences: Sequence[np.ndarray], missing: str = "marginalise"
    ) -> np.ndarray:
        """log p(seq) of each sequence, shape (S,) (NaN entries as in :meth:`log_likelihood`)."""
        self._check_fitted()
        seqs = check_sequences(sequences, self.n_features, allow_missing=True)
        logb, lengths, mask = self._pad(seqs, missing)
        return self._forward(logb, lengths, mask)[1]  # the likelihood needs no backward pass

    def score(self, sequences: Sequence[np.ndarray]) -> float:
        """Total log-likelihood of the sequences (missing entries integrated out)."""
        return float(self.log_likelihoods(sequences).sum())

    # ------------------------------------------------------------------ training
    def fit(self, sequences: Sequence[np.ndarray], n_restarts: int = 10) -> GaussianHMM:
        """Baum-Welch from ``n_restarts`` initialisations; keep the most likely.

        Parameters
        ----------
        sequences : list of array, each shape (T_i, D)
        n_restarts : int

        Raises
        ------
        ValueError
            Bad sequences (see :func:`check_sequences`), fewer observations than states, or
            missing (NaN) entries with ``covariance_type="full"`` (only diagonal covariances are
            estimated from incomplete observations).
        """
        seqs = self._check_fit(sequences, n_restarts)
        _fit_models([(self, self._restart_seeds(n_restarts))], seqs)
        return self

    def _check_fit(self, sequences: Sequence[np.ndarray], n_restarts: int) -> list[np.ndarray]:
        """The checked sequences :meth:`fit` trains on (raising as it documents)."""
        seqs = check_sequences(sequences, allow_missing=True)
        if self.covariance_type == "full" and any(np.isnan(s).any() for s in seqs):
            raise ValueError(
                "missing (NaN) entries: Baum-Welch estimates them with covariance_type='diag' "
                "only; got covariance_type='full'"
            )
        n_obs = sum(len(s) for s in seqs)
        if n_obs < self.n_states:
            raise ValueError(
                f"{self.n_states} states need at least {self.n_states} observations, "
                f"got {n_obs} in {len(seqs)} sequences"
            )
        if n_restarts < 1:
            raise ValueError(f"n_restarts: expected >= 1, got {n_restarts}")
        return seqs

    def _restart_seeds(self, n_restarts: int) -> np.ndarray:
        """One seed per restart, integers in [0, 2**63 - 1) drawn from ``random_state``."""
        return _as_rng(self.random_state).integers(0, 2**63 - 1, size=n_restarts)

    def _init_params(self, X: np.ndarray, seqs: list[np.ndarray], rng: np.random.Generator) -> None:
        n, d = self.n_states, X.shape[1]
        gaps = np.isnan(X)
        if gaps.any():  # k-means needs complete rows: a missing entry takes its feature's mean
            fill = np.nanmean(np.where(gaps.all(axis=0), 0.0, X), axis=0)
            X = np.where(gaps, fill, X)
        if self.topology == "left-right":  # each sequence cut into n equal runs in time
            labels = np.concatenate([np.arange(len(s)) * n // len(s) for s in seqs])
            c = np.array(
                [
                    X[labels == k].mean(axis=0) if np.any(labels == k) else X.mean(axis=0)
                    for k in range(n)
                ]
            )
            # restarts differ by a jitter of the means, a tenth of each feature's spread
            c = c + 0.1 * rng.normal(size=c.shape) * np.sqrt(X.var(axis=0) + self.reg_covar)
        else:
            c = _kmeans(X, n, rng)
            labels = np.argmin(((X[:, None, :] - c[None]) ** 2).sum(-1), axis=1)
        global_var = X.var(axis=0) + self.reg_covar
        share, loading = 0.5 * np.diag(global_var) / n, self.reg_covar * np.eye(d)
        covars = np.empty((n, d, d))
        for k in range(n):
            pts = X[labels == k]
            if len(pts) > 1:
                cov = _kernels.scatter(pts)  # np.cov(pts, rowvar=False, bias=True)
                if self.covariance_type == "diag":
                    cov = np.diag(np.diag(cov))
                # blend with a share of the global spread: a cluster of fewer than D points
                # would otherwise start near-singular and dominate the first E-step
                covars[k] = 0.5 * cov + share
            else:
                covars[k] = np.diag(global_var)
            covars[k] += loading
        # start, end, transitions from the hard assignment, add-one smoothed (counts: exact)
        lasts = np.cumsum([len(s) for s in seqs]) - 1
        start = 1.0 + np.bincount(labels[np.r_[0, lasts[:-1] + 1]], minlength=n)
        end = 1.0 + np.bincount(labels[lasts], minlength=n)
        within = np.ones(len(labels) - 1, dtype=bool)
        within[lasts[:-1]] = False  # the step from one sequence's end to the next one's start
        pairs = labels[:-1][within] * n + labels[1:][within]
        trans = 1.0 + np.bincount(pairs, minlength=n * n).reshape(n, n)
        if self.topology == "left-right":  # zeros that Baum-Welch keeps
            trans = np.triu(trans)
        self.means_ = c
        self.covars_ = covars
        self.startprob_ = start / start.sum()
        self.endprob_ = end / end.sum()
        self.transmat_ = trans / trans.sum(axis=1, keepdims=True)

    _PARAMS = ("startprob_", "endprob_", "transmat_", "means_", "covars_")

    def _fit_restarts(self, seqs: list[np.ndarray], rngs: list[np.random.Generator]) -> list[dict]:
        """Baum-Welch from one initialisation per generator, all restarts in step.

        Each restart runs exactly as it would alone (its own initialisation, E- and M-steps and
        convergence test, the same numbers: see :mod:`keyframe_lfd._hmm_kernels`); the E-steps
        (and the diagonal M-steps) are computed together. Returns one result per restart, in
        order.
        """
        return _baum_welch([(self, rng) for rng in rngs], seqs)

    def _m_step(
        self,
        X: np.ndarray,
        la: np.ndarray,
        lb: np.ndarray,
        ll: np.ndarray,
        logb: np.ndarray,
        lengths: np.ndarray,
        mask: np.ndarray,
    ) -> None:
        """The M-step from :meth:`_forward_backward`'s log-space output."""
        with np.errstate(divide="ignore"):
            log_a = np.log(self.transmat_)
        self._m_step_from(
            _Data(X, lengths, mask), *_kernels.log_posteriors(la, lb, ll, logb, log_a, mask)
        )

    def _m_step_from(
        self,
        data: _Data,
        g: np.ndarray,
        first: np.ndarray,
        last: np.ndarray,
        xi_sum: np.ndarray,
    ) -> None:
        """Re-estimate every parameter from the posteriors: ``g`` (N, n) of the rows of
        ``data.X``, ``first`` and ``last`` (S, n) of each sequence's first and last step,
        ``xi_sum`` (n, n) the transitions' summed over sequences and steps."""
        S, X = len(data.lengths), data.X
        start = first.sum(axis=0) / S
        end = last.sum(axis=0) / S
        self.startprob_ = start / start.sum()
        self.endprob_ = end / end.sum()
        rows = xi_sum.sum(axis=1)
        trans = self.transmat_.copy()
        ok = rows > 1e-12
        trans[ok] = xi_sum[ok] / rows[ok, None]
        self.transmat_ = trans
        weights = g.sum(axis=0)
        if not data.complete:  # diagonal only (fit refuses missing entries with full covariances)
            self._m_step_missing(X, ~np.isnan(X), g, weights)
        elif self.covariance_type == "diag":
            self._m_step_diag(X, g, weights)
        else:
            self._m_step_full(X, g, weights)

    def _m_step_diag(self, X: np.ndarray, g: np.ndarray, weights: np.ndarray) -> None:
        """Diagonal means and variances, all states at once (two passes: the mean, then the
        spread about it); a state with no posterior mass keeps its estimate."""
        keep = (weights >= 1e-10)[:, None]
        w = np.where(keep, weights[:, None], 1.0)
        mu = (g.T @ X) / w
        diff = X[:, None, :] - mu[None]
        var = np.einsum("Nn,Nnd->nd", g, diff * diff) / w + self.reg_covar
        d = X.shape[1]
        var = np.where(keep, var, np.einsum("nii->ni", self.covars_))
        self.means_ = np.where(keep, mu, self.means_)
        covars = np.zeros((self.n_states, d, d))
        covars[:, np.arange(d), np.arange(d)] = var
        self.covars_ = covars

    def _m_step_full(self, X: np.ndarray, g: np.ndarray, weights: np.ndarray) -> None:
        """Full means and covariances, state by state (two passes: mean, then spread)."""
        means = self.means_.copy()
        covars = self.covars_.copy()
        eye = np.eye(X.shape[1])
        for i in range(self.n_states):
            if weights[i] < 1e-10:
                continue
            w = g[:, i] / weights[i]
            mu = w @ X
            diff = X - mu
            means[i] = mu
            cov = (diff * w[:, None]).T @ diff
            cov = 0.5 * (cov + cov.T)
            covars[i] = cov + self.reg_covar * eye
        self.means_ = means
        self.covars_ = covars

    def _m_step_missing(
        self, X: np.ndarray, seen: np.ndarray, g: np.ndarray, weights: np.ndarray
    ) -> None:
        """Diagonal means and variances from incomplete rows: each feature weighted over the
        rows in which it was seen; a state that never saw a feature keeps its estimate."""
        x0 = np.where(seen, X, 0.0)
        w_seen = g.T @ seen.astype(float)  # (n, D): posterior mass that saw each feature
        means = self.means_.copy()
        var = np.einsum("nii->ni", self.covars_).copy()
        for i in range(self.n_states):
            if weights[i] < 1e-10:
                continue
            ok = w_seen[i] > 1e-10
            mu = (g[:, i] @ x0)[ok] / w_seen[i, ok]
            d2 = np.where(seen[:, ok], (x0[:, ok] - mu) ** 2, 0.0)
            var[i, ok] = (g[:, i] @ d2) / w_seen[i, ok] + self.reg_covar
            means[i, ok] = mu
        self.means_ = means
        self.covars_ = np.stack([np.diag(v) for v in var])

    # ------------------------------------------------------------------ model selection
    def bic(self, sequences: Sequence[np.ndarray]) -> float:
        """Bayesian Information Criterion ``-2 log L + p log N`` (lower is better).

        ``p`` is :meth:`n_free_parameters` and ``N`` the total number of observations.
        """
        seqs = check_sequences(sequences, self.n_features, allow_missing=True)
        n_obs = sum(len(s) for s in seqs)
        return -2.0 * self.score(seqs) + self.n_free_parameters() * math.log(n_obs)

    # ------------------------------------------------------------------ paths and sampling
    def most_likely_path(self, min_length: int = 1) -> list[int]:
        """The most probable state path from a prior state to a terminal state.

        See :func:`keyframe_lfd.paths.most_likely_path` (``min_length`` included).

        Returns
        -------
        list of int
        """
        self._check_fitted()
        return most_likely_path(self.startprob_, self.transmat_, self.endprob_, min_length)

    def _path(self, path: Iterable[int] | None) -> list[int]:
        if path is None:
            return self.most_likely_path()
        p = [int(s) for s in path]
        if not p or min(p) < 0 or max(p) >= self.n_states:
            raise ValueError(f"path: expected a non-empty list of states in [0, {self.n_states})")
        return p

    def sample(
        self,
        scale: float = 1.0,
        rng: np.random.Generator | int | None = None,
        path: Iterable[int] | None = None,
    ) -> np.ndarray:
        """Draw emissions along a state path from N(mu_i, scale * Sigma_i).

        Parameters
        ----------
        scale : float
            The covariance multiplier (the paper's step size lambda), > 0.
        rng : numpy.random.Generator or int, optional
            Source of randomness; ``None`` draws fresh OS entropy (not reproducible).
        path : list of int, optional
            Defaults to :meth:`most_likely_path`.

        Returns
        -------
        array, shape (len(path), D)
        """
        self._check_fitted()
        if not (scale > 0 and math.isfinite(scale)):
            raise ValueError(f"scale: expected a finite value > 0, got {scale!r}")
        p = self._path(path)
        rng = _as_rng(rng)
        chol = self._chol()
        z = rng.standard_normal((len(p), self.n_features))
        return self.means_[p] + math.sqrt(scale) * np.einsum("tij,tj->ti", chol[p], z)

    def mean_path(self, path: Iterable[int] | None = None) -> np.ndarray:
        """The emission means along a path (the paper's ``optimalPath``), shape (len(path), D)."""
        self._check_fitted()
        return self.means_[self._path(path)].copy()

    def coverage(self) -> float:
        """Sum of the determinants of the emission covariances (the paper's coverage, Sec. V-A)."""
        self._check_fitted()
        return float(np.sum(np.linalg.det(self.covars_)))

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        """A JSON-serialisable description that :meth:`from_dict` restores exactly."""
        self._check_fitted()
        return {
            "format": _FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "n_states": self.n_states,
            "covariance_type": self.covariance_type,
            "reg_covar": self.reg_covar,
            "n_iter": self.n_iter,
            "tol": self.tol,
            "topology": self.topology,
            "startprob": self.startprob_.tolist(),
            "endprob": self.endprob_.tolist(),
            "transmat": self.transmat_.tolist(),
            "means": self.means_.tolist(),
            "covars": self.covars_.tolist(),
            "log_likelihood": self.log_likelihood_,
            "n_iter_run": self.n_iter_,
            "converged": self.converged_,
        }

    @classmethod
    def from_dict(cls, d: dict) -> GaussianHMM:
        if d.get("format") != _FORMAT_NAME:
            raise ValueError(
                f"expected a {_FORMAT_NAME} description, got format {d.get('format')!r}"
            )
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"expected format_version {FORMAT_VERSION}, got {d.get('format_version')!r}"
            )
        model = cls(
            n_states=d["n_states"],
            covariance_type=d["covariance_type"],
            reg_covar=d["reg_covar"],
            n_iter=d["n_iter"],
            tol=d["tol"],
            topology=d.get("topology", "ergodic"),
        )
        model.startprob_ = np.array(d["startprob"], dtype=float)
        model.endprob_ = np.array(d["endprob"], dtype=float)
        model.transmat_ = np.array(d["transmat"], dtype=float)
        model.means_ = np.array(d["means"], dtype=float)
        model.covars_ = np.array(d["covars"], dtype=float)
        model._freeze()
        ll = d.get("log_likelihood")
        model.log_likelihood_ = float("nan") if ll is None else float(ll)
        model.n_iter_ = int(d.get("n_iter_run", 0))
        model.converged_ = bool(d.get("converged", True))
        model.history_ = []
        return model

    def save(self, path: str | os.PathLike) -> None:
        """Write the model as versioned JSON, atomically (temporary file, then rename)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> GaussianHMM:
        return cls.from_dict(read_json(path))

    def __repr__(self) -> str:
        fitted = "fitted" if hasattr(self, "means_") else "not fitted"
        return (
            f"GaussianHMM(n_states={self.n_states}, covariance_type={self.covariance_type!r}, "
            f"reg_covar={self.reg_covar}, {fitted})"
        )


def _fit_models(entries: list[tuple[GaussianHMM, np.ndarray]], seqs: list[np.ndarray]) -> None:
    """Fit each model from one restart per seed, all restarts of all models in step
    (:func:`_baum_welch`), and keep each model's most likely restart (the first on a tie)."""
    jobs = [(model, np.random.default_rng(s)) for model, seeds in entries for s in seeds]
    with _one_blas_thread():
        results = iter(_baum_welch(jobs, seqs))
    for model, seeds in entries:
        best: dict | None = None
        for _ in seeds:
            params = next(results)
            if best is None or params["log_likelihood_"] > best["log_likelihood_"]:
                best = params
        assert best is not None
        for k, v in best.items():
            setattr(model, k, v)
        model._freeze()


def _baum_welch(
    jobs: list[tuple[GaussianHMM, np.random.Generator]], seqs: list[np.ndarray]
) -> list[dict]:
    """Baum-Welch of each (model, generator): its initialisation, then E- and M-steps until
    its own convergence test or iteration cap. The restarts of one padded width run in step
    (:class:`_Restarts`); each restart's numbers are those it has alone. One result per job."""
    X = np.concatenate(seqs)
    lengths = np.array([len(s) for s in seqs])
    data = _Data(X, lengths, np.arange(lengths.max())[None, :] < lengths[:, None])
    groups: dict[int, list[int]] = {}
    for r, (model, _) in enumerate(jobs):
        groups.setdefault(_kernels.padded_width(model.n_states), []).append(r)
    results: list[dict] = [{} for _ in jobs]
    for P, rs in groups.items():
        for r, result in zip(
            rs, _Restarts([jobs[r] for r in rs], seqs, data, P).run(), strict=True
        ):
            results[r] = result
    return results


class _Restarts:
    """Restarts of one padded width ``P`` in step: their parameters stacked, padded with inert
    states (R, P, ...), every E-step batched (:mod:`keyframe_lfd._hmm_kernels`), the M-step
    batched for diagonal models of complete data and model by model otherwise."""

    def __init__(self, jobs: list, seqs: list[np.ndarray], data: _Data, P: int) -> None:
        self.models, self.data, self.P = [m for m, _ in jobs], data, P
        R, D = len(jobs), data.X.shape[1]
        # the kernels' rows run time step after time step: row k is data.X's row order[k]
        index = np.zeros(data.mask.shape, dtype=np.intp)
        index[data.mask] = np.arange(len(data.X))
        self.order = index.T[data.mask.T]
        self.at = np.argsort(self.order)  # where data.X's rows are
        self.X = data.X[self.order]
        self.X_T = np.ascontiguousarray(self.X.T)
        self.n = np.array([m.n_states for m in self.models])
        self.fast = np.array([m.covariance_type == "diag" and data.complete for m in self.models])
        self.reg = np.array([m.reg_covar for m in self.models])
        self.start, self.end, self.trans = np.zeros((R, P)), np.zeros((R, P)), np.zeros((R, P, P))
        self.means, self.var, self.covars = np.zeros((R, P, D)), np.ones((R, P, D)), [None] * R
        for r, (model, rng) in enumerate(jobs):
            model._init_params(data.X, seqs, rng)
            self._store(r, model)
        ends = np.cumsum(data.lengths)
        self.ends = self.at[ends - data.lengths], self.at[ends - 1]  # first and last rows
        self.padded = None if data.lengths.min() == data.mask.shape[1] else data.mask
        self.work, self.emitted = _kernels.Workspace(), None  # emitted: see _e_step

    def _store(self, r: int, model: GaussianHMM) -> None:
        n = model.n_states
        self.start[r, :n], self.end[r, :n] = model.startprob_, model.endprob_
        self.trans[r, :n, :n], self.means[r, :n] = model.transmat_, model.means_
        self.covars[r], self.var[r, :n] = model.covars_, np.einsum("nii->ni", model.covars_)

    def _params(self, r: int) -> dict:
        n, covars = self.n[r], self.covars[r]
        if self.fast[r]:  # the diagonal variances, as matrices
            d = self.means.shape[2]
            covars = np.zeros((n, d, d))
            covars[:, np.arange(d), np.arange(d)] = self.var[r, :n]
        return {
            "startprob_": self.start[r, :n].copy(),
            "endprob_": self.end[r, :n].copy(),
            "transmat_": self.trans[r, :n, :n].copy(),
            "means_": self.means[r, :n].copy(),
            "covars_": covars,
        }

    def run(self) -> list[dict]:
        """Baum-Welch to each restart's convergence or iteration cap; one result each."""
        models, N = self.models, len(self.data.X)
        tols = [
            m.tol if m.tol_per_observation is None else m.tol_per_observation * N for m in models
        ]
        history: list[list[float]] = [[] for _ in models]
        converged, m_steps = [False] * len(models), [0] * len(models)
        active = np.arange(len(models))
        while active.size:
            ll, g, xi = self._e_step(active)
            go = []
            for j, (r, total) in enumerate(zip(active, ll.sum(axis=1), strict=True)):
                h = history[r]
                h.append(float(total))
                if m_steps[r] == models[r].n_iter:  # the last M-step's parameters, scored
                    continue
                if len(h) > 1 and abs(h[-1] - h[-2]) < tols[r]:
                    converged[r] = True
                    continue
                m_steps[r] += 1
                go.append(j)
            active = active[go]
            if active.size:
                self._m_step(active, g[go], xi[go])
        return [
            {
                **self._params(r),
                "log_likelihood_": history[r][-1],
                "n_iter_": len(history[r]) - 1,
                "converged_": converged[r],
                "history_": history[r],
            }
            for r in range(len(models))
        ]

    def _e_step(self, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log-likelihoods (R, S), state posteriors of the rows (R, P, N) and summed transition
        posteriors (R, P, P) of the restarts ``active``; one whose rescaled numbers are lost
        is redone in log space (:func:`_log_space_e_step`)."""
        data, fast, work = self.data, self.fast[active], self.work
        rs, logb = active[fast], self.emitted  # the M-step's emissions of the diagonal ones
        if logb is None and rs.size:  # the first E-step
            logb = _kernels.diag_log_emissions(self.X_T, self.means[rs], self.var[rs], self.n[rs])
        self.emitted = None
        if not fast.all():  # the others' model by model, beside them
            every = np.full((len(active), self.P, len(data.X)), -np.inf)
            every[fast] = logb if rs.size else 0.0
            for j in np.flatnonzero(~fast):
                r = active[j]
                self.models[r].__dict__.update(self._params(r))
                every[j, : self.n[r]] = self.models[r]._log_emission(self.X).T
            logb = every
        b, shift = _kernels.rescaled_rows(logb, data.lengths, self.padded, work, self.n[active])
        probs = self.start[active], self.trans[active], self.end[active]
        gamma, xi, ll, ok = _kernels.scaled_posteriors(b, shift, *probs, self.padded, work)
        g = gamma.reshape(*gamma.shape[:2], -1) if self.padded is None else gamma[:, :, data.mask.T]
        for j in np.flatnonzero(~ok):
            r, n = active[j], self.n[active[j]]
            ll[j], g_r, _, _, xi_r = _log_space_e_step(
                self.models[r], self._params(r), logb[j, :n][:, self.at].T, data
            )
            g[j], xi[j] = 0.0, 0.0
            g[j, :n], xi[j, :n, :n] = g_r[self.order].T, xi_r
        return ll, g, xi

    def _m_step(self, rows: np.ndarray, g: np.ndarray, xi: np.ndarray) -> None:
        """Re-estimate the parameters of the restarts ``rows`` from their E-step."""
        # (R, S, P), contiguous: the start and end sums in their order of sequences
        first, last = (np.ascontiguousarray(g[..., i].transpose(0, 2, 1)) for i in self.ends)
        fast = self.fast[rows]
        start, end, trans = _kernels.transitions_m_step(first, last, xi, self.trans[rows])
        self.start[rows], self.end[rows], self.trans[rows] = start, end, trans
        if fast.any():
            rs = rows[fast]
            out = self.work.get("emitted", (len(rs), self.P, 1, len(self.X)))
            state = self.means[rs], self.var[rs], self.n[rs], self.reg[rs]
            self.means[rs], self.var[rs], self.emitted = _kernels.diag_m_step(
                self.X, self.X_T, g[fast], *state, out
            )
        for j in np.flatnonzero(~fast):
            r, n = rows[j], self.n[rows[j]]
            model = self.models[r]
            model.__dict__.update(self._params(r))
            g_r = g[j, :n].T[self.at]  # data.X's rows, in order
            model._m_step_from(self.data, g_r, first[j, :, :n], last[j, :, :n], xi[j, :n, :n])
            self._store(r, model)


def _log_space_e_step(model: GaussianHMM, params: dict, logb_flat: np.ndarray, data: _Data):
    """:meth:`_Restarts._e_step`'s output for one restart by the log-space recursions."""
    model.__dict__.update(params)
    S, T = data.mask.shape
    if data.lengths.min() == T:
        logb = logb_flat.reshape(S, T, -1)
    else:
        logb = np.zeros((S, T, model.n_states))
        logb[data.mask] = logb_flat
    la, ll = model._forward(logb, data.lengths, data.mask)
    _, log_a, log_end = model._log_parameters()
    lb = _backward_pass(log_a, log_end, logb, _padding(data.lengths, data.mask))
    return (ll, *_kernels.log_posteriors(la, lb, ll, logb, log_a, data.mask))


def select_by_bic(
    sequences: Sequence[np.ndarray],
    n_states: Iterable[int] = range(1, 9),
    n_restarts: int = 10,
    random_state: np.random.Generator | int | None = 0,
    **kwargs: object,
) -> GaussianHMM:
    """Fit one model per state count (best of ``n_restarts``) and keep the lowest BIC.

    State counts the data cannot support (more states than observations) are skipped with a
    logged reason. The returned model carries ``bic_scores_``: ``{n_states: bic}`` of the fitted
    candidates.

    Parameters
    ----------
    sequences : list of array, each shape (T_i, D)
    n_states : iterable of int
    n_restarts : int
    random_state : int, Generator or None
    **kwargs
        Passed to :class:`GaussianHMM` (``covariance_type``, ``reg_covar``, ``n_iter``, ``tol``,
        ``tol_per_observation``).

    Raises
    ------
    ValueError
        If no state count can be fitted.
    """
    seqs = check_sequences(sequences, allow_missing=True)
    n_obs = sum(len(s) for s in seqs)
    rng = _as_rng(random_state)
    # the candidates in turn, each seeded as its fit would be; then all their restarts in step
    candidates: list[tuple[int, GaussianHMM | None]] = []
    entries: list[tuple[GaussianHMM, np.ndarray]] = []
    for n in n_states:
        if n > n_obs:
            candidates.append((n, None))
            continue
        model = GaussianHMM(n_states=n, random_state=rng, **kwargs)  # type: ignore[arg-type]
        model._check_fit(seqs, n_restarts)
        entries.append((model, model._restart_seeds(n_restarts)))
        candidates.append((n, model))
    _fit_models(entries, seqs)
    best: GaussianHMM | None = None
    scores: dict[int, float] = {}
    for n, model in candidates:
        if model is None:
            logger.info("select_by_bic: skipping %d states: only %d observations", n, n_obs)
            continue
        scores[n] = model.bic(seqs)
        logger.debug("select_by_bic: %d states, BIC %.3f", n, scores[n])
        if best is None or scores[n] < scores[best.n_states]:
            best = model
    if best is None:
        raise ValueError(f"no state count in the range can be fitted with {n_obs} observations")
    best.bic_scores_ = scores
    return best
