"""Baum-Welch's kernels, batched over restarts (private to :mod:`keyframe_lfd.hmm`), and the
log-space recursions.

The forward and backward recursions run in probability space, each step rescaled (Rabiner's
scaling), in one loop: per time step one small matrix product for every restart, sequence and
direction at once, and one exponential per emission instead of one per pair of states as a
log-space recursion needs. The diagonal emissions and M-step are batched too, in their exact
form (squared differences, never ``x^2 - 2 x mu + mu^2``).
A restart whose rescaled recursion loses its numbers (a step where no state can emit what was
seen, to double precision) is flagged, and its caller runs the log-space recursion for it.

The numbers of a restart do not depend on the restarts batched with it: every product is one
matrix product per restart, of a shape set by the restart's own state count (padded with inert
states to a multiple of :data:`PAD`), and everything else is elementwise or reduces within one
restart (the emissions' and the spreads' squares are one (n, D, N) array per restart).
Decisions: docs/decisions/speed.md ("The action model's BIC search ...").
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.distance import cdist

try:  # scipy's own k-means kernels (private; the pinned scipy has them): see kmeans()
    from scipy.cluster import _vq
except ImportError:  # pragma: no cover - a scipy without them: its public kmeans2
    _vq = None

__all__ = [
    "PAD",
    "Workspace",
    "diag_log_emissions",
    "diag_m_step",
    "kmeans",
    "log_posteriors",
    "logsumexp",
    "padded_width",
    "rescaled_rows",
    "scaled_posteriors",
    "scatter",
    "transitions_m_step",
]

#: State counts are padded to a multiple of this, so that a restart's matrix products have the
#: same shape alone and in a batch with other state counts (BLAS sums in another order for
#: another shape).
PAD = 8
_LOWEST = np.finfo(np.float64).min
_LOG_2PI = math.log(2 * math.pi)
#: A rescaling factor below this (a step whose emissions all but vanish) hands the restart to
#: the log-space recursion: further down, the subnormal numbers lose precision.
_TINY = 1e-280


def logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """log(sum(exp(a), axis)), stable, and -inf (not NaN) where every term is -inf.

    A lean replacement for scipy.special.logsumexp, whose input checks dominate the run time of
    forward-backward on keyframe-sized data. Call it inside ``np.errstate(divide="ignore")``
    (``log 0`` is the intended ``-inf``); the ufunc reductions are called directly, without
    the wrappers of ``np.max`` / ``np.sum`` (the same reductions: the same numbers).
    """
    m = np.maximum.reduce(a, axis=axis, keepdims=True)
    # where every term is -inf, shift by the lowest finite number instead of 0: the result is
    # -inf either way, and one operation replaces finding and zeroing the -inf entries (log
    # probabilities are never +inf; a NaN stays a NaN either way)
    np.maximum(m, _LOWEST, out=m)
    out = np.log(np.add.reduce(np.exp(a - m), axis=axis, keepdims=True))
    out += m
    return out.squeeze(axis=axis)


def _forward_pass(
    log_start: np.ndarray,
    log_a: np.ndarray,
    log_end: np.ndarray,
    logb: np.ndarray,
    mask: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The forward recursion in log space, for one parameter set or a batch of them.

    Parameters
    ----------
    log_start, log_end : array, broadcastable to (..., S, n)
    log_a : array, broadcastable to (..., S, n, n)
    logb : array, shape (..., S, Tmax, n)
        Padded log emissions.
    mask : array of bool, shape (S, Tmax), or None
        Which steps are real; None when no sequence is padded. A padded step carries the
        forward variable of a finished sequence unchanged.

    Returns
    -------
    log_alpha : array, shape (..., S, Tmax, n)
    loglik : array, shape (..., S)
    """
    with np.errstate(divide="ignore"):
        log_alpha = np.empty(logb.shape)
        log_alpha[..., 0, :] = log_start + logb[..., 0, :]
        for t in range(1, logb.shape[-2]):
            step = logsumexp(log_alpha[..., t - 1, :, None] + log_a, axis=-2)
            if mask is None:
                np.add(step, logb[..., t, :], out=log_alpha[..., t, :])
            else:
                step += logb[..., t, :]
                log_alpha[..., t, :] = np.where(mask[:, t, None], step, log_alpha[..., t - 1, :])
        loglik = logsumexp(log_alpha[..., -1, :] + log_end, axis=-1)
    return log_alpha, loglik


def _backward_pass(
    log_a: np.ndarray, log_end: np.ndarray, logb: np.ndarray, mask: np.ndarray | None
) -> np.ndarray:
    """The backward recursion in log space (arguments as :func:`_forward_pass`): log_beta, shape
    (..., S, Tmax, n); a padded step carries the finished sequence's variable unchanged."""
    with np.errstate(divide="ignore"):
        log_beta = np.empty(logb.shape)
        log_beta[..., -1, :] = log_end
        for t in range(logb.shape[-2] - 2, -1, -1):
            emitted = (logb[..., t + 1, :] + log_beta[..., t + 1, :])[..., None, :]
            step = logsumexp(log_a + emitted, axis=-1)
            if mask is not None:
                step = np.where(mask[:, t + 1, None], step, log_beta[..., t + 1, :])
            log_beta[..., t, :] = step
    return log_beta


def _padding(lengths: np.ndarray | None, mask: np.ndarray | None) -> np.ndarray | None:
    """The mask the recursions apply: ``mask`` where some sequence is padded, else None (a mask
    of all True would change no number; skipping it saves a ``where`` per step)."""
    if lengths is None or mask is None or lengths.min() == mask.shape[1]:
        return None
    return mask


def padded_width(n_states: int) -> int:
    """The padded state count of a model with ``n_states`` states (a multiple of :data:`PAD`)."""
    return -(-n_states // PAD) * PAD


class Workspace:
    """Buffers kept from one E-step to the next (a restart's arrays of tens of MB, taken fresh
    each time, cost a page fault per 4 kB): ``get(name, shape)`` is an uninitialised
    C-contiguous view of the buffer ``name``, grown when too small."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        size = math.prod(shape)
        buf = self._buffers.get(name)
        if buf is None or buf.size < size:
            buf = self._buffers[name] = np.empty(size)
        return buf[:size].reshape(shape)


def scaled_posteriors(
    b: np.ndarray,
    shift: np.ndarray,
    start: np.ndarray,
    trans: np.ndarray,
    end: np.ndarray,
    mask: np.ndarray | None,
    work: Workspace | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State and transition posteriors of R restarts by the rescaled forward-backward pass.

    The forward and the backward recursion run in one loop over the steps, stacked: each step
    is a multiplication by the emissions (one per direction), one matrix product (one per
    restart and direction) and one division for both.

    Parameters
    ----------
    b : array, shape (T, R, P, S)
        Rescaled emissions (:func:`rescaled_rows`), time-major, the sequences last: 0 for a
        padding state, 1 for every state at a padded step (after a sequence's end).
    shift : array, shape (R, S)
        The log of what the emissions were divided by, summed over each sequence's steps.
    start, end : array, shape (R, P)
        Start and end probabilities (0 for a padding state).
    trans : array, shape (R, P, P)
        Transition matrices (padding rows and columns 0).
    mask : array of bool, shape (S, T), or None
        Which steps are real; None when no sequence is padded.
    work : Workspace, optional
        Where the large arrays are kept (``gamma`` among them: valid until its next use).

    Returns
    -------
    gamma : array, shape (R, P, T, S)
        P(state at t | sequence), restart-major, the states before the steps (as the M-step
        takes them: its rows time step after time step); meaningless at padded steps.
    xi_sum : array, shape (R, P, P)
        The transition posteriors summed over sequences and real transitions.
    loglik : array, shape (R, S)
        log p(sequence), start and end probabilities included.
    ok : array of bool, shape (R,)
        False for a restart whose rescaled numbers were lost (its other outputs are not to be
        used).
    """
    T, R, P, S = b.shape
    work = Workspace() if work is None else work
    real = np.ones((S, T), dtype=bool) if mask is None else mask
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        Z, Y, sums = _recursions(b, start, trans, end, None if mask is None else ~real, work)
        # alpha_t beta_t, time-major (contiguous: 3x faster than a product in restart-major
        # order; into the forward half of Z, spent), then restart-major
        prod = np.multiply(Y[:, 0], Z[::-1, 1], out=Z[:, 0])
        gamma = work.get("gamma", (R, P, T, S))
        np.copyto(gamma, prod.transpose(1, 2, 0, 3))
        norm = _state_sums(gamma.reshape(R, P, -1), work.get("norm", (R, T * S)))
        gamma /= norm.reshape(R, 1, T, S)
        # xi_t(i, j) = alpha_t(i) A_ij V_{t+1}(j) / K_t, K_t = norm_t times the normaliser of
        # beta_t, summed over t and the sequences by one product per restart
        c, w = sums[:, 0], sums[::-1, 1]  # (T-1, R, S): sums of alpha_t, V_{t+1}
        norm = norm.reshape(R, T, S)
        coef = np.divide(real[:, 1:].T[:, None], norm[:, :-1].transpose(1, 0, 2) * w)
        lengths = real.sum(axis=1)
        last = Y[lengths - 1, 0, :, :, np.arange(S)]  # (S, R, P): alpha at each sequence's end
        # alpha_t coef_t, time-major (in place: alpha is spent), then restart-major
        np.multiply(Y[:-1, 0], coef[:, :, None], out=Y[:-1, 0])
        left = work.get("left", (R, P, T - 1, S))
        np.copyto(left, Y[:-1, 0].transpose(1, 2, 0, 3))
        right = work.get("right", (R, P, T - 1, S))
        np.copyto(right, Y[: T - 1][::-1, 1].transpose(1, 2, 0, 3))  # V_{t+1}, t = 0..T-2
        xi_sum = left.reshape(R, P, -1) @ right.reshape(R, P, -1).transpose(0, 2, 1)
        xi_sum *= trans
        logc = np.log(c)
        small = (c < _TINY) | (w < _TINY)
        low = norm < _TINY
        if mask is not None:  # only the real steps count
            np.copyto(logc, 0.0, where=~real[:, 1:].T[:, None])
            small &= real[:, 1:].T[:, None]
            low &= real.T
        loglik = logc.sum(axis=0) + shift + np.log((last * end).sum(axis=-1)).T
        lost = small.any(axis=(0, 2)) | low.any(axis=(1, 2))
        ok = ~lost & np.isfinite(loglik).all(axis=1)
        ok &= np.isfinite(xi_sum).all(axis=(1, 2))
    return gamma, xi_sum, loglik, ok


def _state_sums(a: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``a`` (R, P, K) summed over its states into ``out`` (R, K), state after state (one order
    of the sums whatever the shape: a restart's numbers alone and in a batch)."""
    np.copyto(out, a[:, 0])
    for i in range(1, a.shape[1]):
        out += a[:, i]
    return out


def _recursions(
    b: np.ndarray,
    start: np.ndarray,
    trans: np.ndarray,
    end: np.ndarray,
    pad: np.ndarray | None,
    work: Workspace,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both rescaled recursions in one loop, the backward one in reversed time.

    The states come before the sequences (a step's variables are one (P, S) block per
    restart and direction). With ``M = [A^T; J]`` forward and ``[A; J]`` backward (``J`` a
    P x P block of ones: every row below P holds the sum), one step of either direction is
    ``Y = Z b``, ``W = M Y``, ``Z' = W[:P] / W[P:]`` (an elementwise division of two
    contiguous blocks): forward, ``Z`` the predicted variable (``alpha_{t-1} A`` over the sum
    of ``alpha_{t-1}``, ``start`` at t = 0) and ``Y = alpha_t``; backward, ``Z = beta_{t+1}``,
    ``Y = V_{t+1} = b_{t+1} beta_{t+1}`` and ``Z' = beta_t``. Returns ``Z``, ``Y``
    (T, 2, R, P, S) and the sums ``W[P]`` (T-1, 2, R, S), index k holding step k of the
    forward and step T-1-k of the backward recursion. Past a sequence's end (``pad``,
    (S, T)) the backward variable is ``end``; the forward one runs on (through emissions of
    1) and is not used there.
    """
    T, R, P, S = b.shape
    M = np.ones((2, R, 2 * P, P))
    M[0, :, :P] = trans.transpose(0, 2, 1)
    M[1, :, :P] = trans
    Z, Y = work.get("Z", (T, 2, R, P, S)), work.get("Y", (T, 2, R, P, S))
    W, sums = work.get("W", (2, R, 2 * P, S)), work.get("sums", (T - 1, 2, R, S))
    above, below, total = W[:, :, :P], W[:, :, P:], W[:, :, P]  # one step's, in cache
    Z[0, 0], Z[0, 1] = start[..., None], end[..., None]
    ends = end[..., None]
    for k, (z, e, y, z_next, s) in enumerate(zip(Z[:-1], b, Y, Z[1:], sums, strict=False)):
        np.multiply(z[0], e, out=y[0])  # (two products: b is not kept in reversed time)
        np.multiply(z[1], b[T - 1 - k], out=y[1])
        np.matmul(M, y, out=W)
        np.divide(above, below, out=z_next)
        np.copyto(s, total)
        if pad is not None and pad[:, T - 1 - k].any():  # beta_t = end past the end
            np.copyto(z_next[1], ends, where=pad[:, T - 1 - k])
    np.multiply(Z[T - 1, 0], b[T - 1], out=Y[T - 1, 0])
    np.multiply(Z[T - 1, 1], b[0], out=Y[T - 1, 1])
    return Z, Y, sums


def rescaled_rows(
    logb: np.ndarray,
    lengths: np.ndarray,
    mask: np.ndarray | None,
    work: Workspace | None = None,
    n_states: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Log emissions (R, P, N) of the rows, time step after time step (the sequences' rows
    of step t in order, those of the sequences still running), as :func:`scaled_posteriors`
    takes them: ``exp(logb - m)`` time-major (T, R, P, S), 1 at a padded step, and ``shift``
    (R, S), the sum of ``m`` (the largest log emission of each row) over each sequence. With
    ``n_states`` (R,), restart r's states from ``n_states[r]`` on are padding (log emissions
    -inf): their 0 is written, not taken through the exponential (whose path for -inf is 2.5x
    slower)."""
    R, P, N = logb.shape
    work = Workspace() if work is None else work
    S = len(lengths)
    T = N // S if mask is None else mask.shape[1]
    m = np.maximum(np.max(logb, axis=1), _LOWEST)  # (R, N)
    rows = np.subtract(logb, m[:, None, :], out=work.get("rows", (R, P, N)))
    _exp(rows, n_states)  # contiguous: faster than into the time-major layout
    if mask is None:
        full = rows.reshape(R, P, T, S)
        shift = m.reshape(R, T, S).sum(axis=1)
    else:
        full = work.get("full", (R, P, T, S))
        full.fill(1.0)
        full[:, :, mask.T] = rows
        spread = np.zeros((R, T, S))
        spread[:, mask.T] = m
        shift = spread.sum(axis=1)
    b = work.get("b", (T, R, P, S))
    np.copyto(b, full.transpose(2, 0, 1, 3))
    return b, shift


def _exp(rows: np.ndarray, n_states: np.ndarray | None) -> None:
    """``exp`` in place of ``rows`` (R, P, ...), 0 for the padding states (``n_states``) of
    each run of restarts with one state count."""
    if n_states is None:
        np.exp(rows, out=rows)
        return
    cuts = np.r_[0, np.flatnonzero(np.diff(n_states)) + 1, len(n_states)]
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        n = n_states[lo]
        np.exp(rows[lo:hi, :n], out=rows[lo:hi, :n])
        rows[lo:hi, n:] = 0.0


def diag_log_emissions(
    X_T: np.ndarray, means: np.ndarray, var: np.ndarray, n_states: np.ndarray
) -> np.ndarray:
    """log N(x; mu_i, diag var_i) (R, P, N) of the rows ``X_T`` (D, N) for R restarts' states
    (``means``, ``var`` (R, P, D)), -inf for a padding state (i >= ``n_states[r]``).

    The exact form, ``sum_d (x_d - mu_d)^2 / var_d`` (no expansion into ``x^2``, ``x mu``
    and ``mu^2`` terms: no cancellation), each restart's squares one (n, D, N) array that
    stays in cache, summed over the features by one matrix product per state.
    """
    N = X_T.shape[1]
    R, P, _ = means.shape
    inv = 1.0 / var
    maha = np.zeros((R, P, 1, N))
    for r in range(R):
        n = n_states[r]
        diff = X_T - means[r, :n, :, None]
        np.multiply(diff, diff, out=diff)
        np.matmul(inv[r, :n, None, :], diff, out=maha[r, :n])
    return _log_densities(maha, var, n_states)


def _log_densities(maha: np.ndarray, var: np.ndarray, n_states: np.ndarray) -> np.ndarray:
    """The log densities (R, P, N), ``-0.5 (D log 2 pi + log det + maha)``, in place of the
    Mahalanobis terms ``maha`` (R, P, 1, N)."""
    P, D = var.shape[1:]
    logb = maha[:, :, 0]
    logb += (D * _LOG_2PI + np.log(var).sum(axis=-1))[..., None]
    logb *= -0.5
    logb[np.arange(P)[None, :] >= n_states[:, None]] = -np.inf
    return logb


def diag_m_step(
    X: np.ndarray,
    X_T: np.ndarray,
    g_T: np.ndarray,
    means: np.ndarray,
    var: np.ndarray,
    n_states: np.ndarray,
    reg_covar: np.ndarray,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonal means and variances of R restarts from the state posteriors ``g_T`` (R, P, N)
    of the rows ``X`` (N, D) (``X_T``, its transpose, contiguous): the mean, then the spread
    about it, ``sum_N g (x - mu)^2`` (exact, as :func:`diag_log_emissions`). A state with no
    posterior mass (every padding state) keeps ``means`` and ``var`` (R, P, D).

    The third output is :func:`diag_log_emissions` of the new parameters, the same numbers,
    from the squares the spread was summed from (while they are in cache); ``out`` (R, P, 1,
    N), if given, is where it is computed (its view (R, P, N) is returned).
    """
    weights = g_T.sum(axis=-1)  # (R, P)
    keep = (weights >= 1e-10)[..., None]
    w = np.where(keep, weights[..., None], 1.0)
    mu = np.where(keep, (g_T @ X) / w, means)
    new_var = var.copy()
    spread = np.zeros((mu.shape[1], mu.shape[2], 1))
    maha = np.empty((*mu.shape[:2], 1, X_T.shape[1])) if out is None else out
    for r in range(len(mu)):
        n = n_states[r]
        maha[r, n:] = 0.0
        diff = X_T - mu[r, :n, :, None]
        np.multiply(diff, diff, out=diff)
        np.matmul(diff, g_T[r, :n, :, None], out=spread[:n])
        v = spread[:n, :, 0] / w[r, :n] + reg_covar[r]
        new_var[r, :n] = np.where(keep[r, :n], v, var[r, :n])
        np.matmul((1.0 / new_var[r, :n])[:, None, :], diff, out=maha[r, :n])
    return mu, new_var, _log_densities(maha, new_var, n_states)


def transitions_m_step(
    first: np.ndarray, last: np.ndarray, xi_sum: np.ndarray, trans: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start, end probabilities and transition matrices of R restarts from the posteriors of
    each sequence's first and last step (R, S, P) and the summed transitions ``xi_sum``
    (R, P, P); a row with no transition mass keeps ``trans``'s."""
    S = first.shape[1]
    start = first.sum(axis=1) / S
    end = last.sum(axis=1) / S
    rows = xi_sum.sum(axis=-1, keepdims=True)
    ok = rows > 1e-12
    new = np.where(ok, xi_sum / np.where(ok, rows, 1.0), trans)
    return start / start.sum(-1, keepdims=True), end / end.sum(-1, keepdims=True), new


def log_posteriors(
    la: np.ndarray,
    lb: np.ndarray,
    ll: np.ndarray,
    logb: np.ndarray,
    log_a: np.ndarray,
    mask: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The posteriors of one parameter set from log-space forward and backward variables.

    Parameters
    ----------
    la, lb, logb : array, shape (S, T, n)
        Log forward and backward variables and the padded log emissions.
    ll : array, shape (S,)
    log_a : array, shape (n, n)
    mask : array of bool, shape (S, T)

    Returns
    -------
    g : array, shape (N, n)
        State posteriors of the real steps, sequence after sequence.
    first, last : array, shape (S, n)
        Those of each sequence's first and last step.
    xi_sum : array, shape (n, n)
        Transition posteriors summed over sequences and real transitions.
    """
    S, T, n = la.shape
    gamma = np.exp(la + lb - ll[:, None, None]) * mask[:, :, None]
    if T > 1:
        log_xi = (
            la[:, :-1, :, None]
            + log_a[None, None]
            + (logb[:, 1:] + lb[:, 1:])[:, :, None, :]
            - ll[:, None, None, None]
        )
        xi_sum = (np.exp(log_xi) * mask[:, 1:, None, None]).sum(axis=(0, 1))
    else:
        xi_sum = np.zeros((n, n))
    last = gamma[np.arange(S), mask.sum(axis=1) - 1]
    return gamma[mask], gamma[:, 0], last, xi_sum


def kmeans(X: np.ndarray, n: int, rng: np.random.Generator, n_iter: int = 10) -> np.ndarray:
    """The centres of scipy's ``kmeans2(X, n, iter=n_iter, minit="++", seed=rng)``, the same
    numbers: its k-means++ seeding (the same draws from ``rng``) and its own distance and mean
    kernels (``scipy.cluster._vq``), without its per-call checks and array-namespace dispatch
    (a third of its time on keyframe data), and without the iterations after the labels stop
    changing (they repeat the same centres). ``X`` (N, D) is finite with at least ``n``
    distinct rows; a cluster that loses all its points keeps its centre."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    if _vq is None:  # pragma: no cover
        from scipy.cluster.vq import kmeans2

        return kmeans2(X, n, iter=n_iter, minit="++", seed=rng)[0]
    code = np.empty((n, X.shape[1]))
    for i in range(n):
        if i == 0:
            pick = rng.integers(len(X))
        else:
            d2 = cdist(code[:i], X, metric="sqeuclidean").min(axis=0)
            with np.errstate(divide="ignore", invalid="ignore"):  # all 0 (underflow): as scipy
                pick = int(np.searchsorted((d2 / d2.sum()).cumsum(), rng.uniform()))
        code[i] = X[pick]
    labels = None
    for _ in range(n_iter):
        again = _vq.vq(X, code)[0]
        if labels is not None and np.array_equal(again, labels):
            break  # the same labels give the same centres: every later iteration repeats
        labels = again
        new, members = _vq.update_cluster_means(X, labels, n)
        new[~members] = code[~members]
        code = new
    return code


def scatter(pts: np.ndarray) -> np.ndarray:
    """``np.cov(pts, rowvar=False, bias=True)`` (d, d) of the rows ``pts`` (m, d), m > 1, a
    fresh C-contiguous array (overwritten): its operations in its order (the same product of
    the centred points with their transpose), without its argument handling (a few hundred
    calls per BIC search)."""
    X = pts.T
    X -= X.mean(axis=1)[:, None]
    c = np.dot(X, X.T)
    c *= np.true_divide(1, X.shape[1])
    return c
