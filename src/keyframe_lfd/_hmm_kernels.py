"""Baum-Welch's E-step kernels, batched over restarts (private to :mod:`keyframe_lfd.hmm`).

The forward and backward recursions run in probability space, each step rescaled (Rabiner's
scaling): per time step one small matrix product for every restart and sequence at once, and
one exponential per emission instead of one per pair of states as a log-space recursion needs.
A restart whose rescaled recursion loses its numbers (a step where no state can emit what was
seen, to double precision) is flagged, and its caller runs the log-space recursion for it.

The numbers of a restart do not depend on the restarts batched with it: every product is one
matrix product per restart, of a shape set by the restart's own state count (padded with inert
states to a multiple of :data:`PAD`), and everything else is elementwise or reduces within one
restart. Decisions: docs/decisions/speed.md ("The action model's BIC search ...").
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "PAD",
    "log_posteriors",
    "padded_width",
    "rescaled_emissions",
    "scaled_posteriors",
]

#: State counts are padded to a multiple of this, so that a restart's matrix products have the
#: same shape alone and in a batch with other state counts (BLAS sums in another order for
#: another shape).
PAD = 8
_LOWEST = np.finfo(np.float64).min
#: A rescaling factor below this (a step whose emissions all but vanish) hands the restart to
#: the log-space recursion: further down, the subnormal numbers lose precision.
_TINY = 1e-280


def padded_width(n_states: int) -> int:
    """The padded state count of a model with ``n_states`` states (a multiple of :data:`PAD`)."""
    return -(-n_states // PAD) * PAD


def rescaled_emissions(logb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``exp(logb - m)`` and ``m``, ``m`` the largest log emission of each row (N, n) -> (N, n),
    (N,): every row's best state emits 1, so the recursions stay in range."""
    m = np.maximum(np.max(logb, axis=1), _LOWEST)
    return np.exp(logb - m[:, None]), m


def scaled_posteriors(
    b: np.ndarray,
    shift: np.ndarray,
    start: np.ndarray,
    trans: np.ndarray,
    end: np.ndarray,
    mask: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State and transition posteriors of R restarts by the rescaled forward-backward pass.

    Parameters
    ----------
    b : array, shape (T, R, S, P)
        Rescaled emissions (:func:`rescaled_emissions`), time-major: 0 for a
        padding state, 1 for every state at a padded step (after a sequence's end).
    shift : array, shape (R, S)
        The log of what the emissions were divided by, summed over each sequence's steps.
    start, end : array, shape (R, P)
        Start and end probabilities (0 for a padding state).
    trans : array, shape (R, P, P)
        Transition matrices (padding rows and columns 0).
    mask : array of bool, shape (S, T), or None
        Which steps are real; None when no sequence is padded.

    Returns
    -------
    gamma : array, shape (T, R, S, P)
        P(state at t | sequence); meaningless at padded steps.
    xi_sum : array, shape (R, P, P)
        The transition posteriors summed over sequences and real transitions.
    loglik : array, shape (R, S)
        log p(sequence), start and end probabilities included.
    ok : array of bool, shape (R,)
        False for a restart whose rescaled numbers were lost (its other outputs are not to be
        used).
    """
    T, R, S, P = b.shape
    # [A | 1] and [A^T | 1]: one product gives the propagated variable and the sum of the
    # previous one (the forward's rescaling factor, the backward's normaliser)
    fwd = np.ones((R, P, P + 1))
    fwd[:, :, :P] = trans
    bwd = np.ones((R, P, P + 1))
    bwd[:, :, :P] = trans.transpose(0, 2, 1)
    real = np.ones((T, 1, S), dtype=bool) if mask is None else mask.T[:, None, :]
    pads = [None if m.all() else ~m[0, :, None] for m in real]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        alpha, U = _forward(b, start, fwd, pads)
        beta, V, W = _backward(b, end, bwd, pads)
        gamma = alpha * beta
        norm = gamma.sum(axis=-1, keepdims=True)
        gamma /= norm
        # xi_t(i, j) = alpha_t(i) A_ij v_{t+1}(j) / K_t, K_t = sum_i alpha_t(i) W_t(i), summed
        # over t and the sequences by one product per restart (restart-major copies)
        coef = real[1:] / (norm[:-1, ..., 0] * W[:-1, ..., P])
        left = np.empty((R, T - 1, S, P))
        np.multiply(alpha[:-1], coef[..., None], out=left.transpose(1, 0, 2, 3))
        right = np.empty((R, T - 1, S, P))
        np.copyto(right.transpose(1, 0, 2, 3), V[1:])
        xi_sum = left.reshape(R, -1, P).transpose(0, 2, 1) @ right.reshape(R, -1, P)
        xi_sum *= trans
        c = U[1:, ..., P]  # c_t, t = 0..T-2: the sums of the forward variables
        steps = np.log(c) if mask is None else np.where(real[:-1], np.log(c), 0.0)
        loglik = steps.sum(axis=0) + shift + np.log(np.einsum("rsp,rp->rs", alpha[-1], end))
        small = ((c < _TINY) & real[:-1]) | ((W[:-1, ..., P] < _TINY) & real[1:])
        lost = small.any(axis=(0, 2)) | ((norm[..., 0] < _TINY) & real).any(axis=(0, 2))
        ok = ~lost & np.isfinite(loglik).all(axis=1)
        ok &= np.isfinite(xi_sum).all(axis=(1, 2))
    return gamma, xi_sum, loglik, ok


def _forward(
    b: np.ndarray, start: np.ndarray, fwd: np.ndarray, pads: list
) -> tuple[np.ndarray, np.ndarray]:
    """alpha_t (T, R, S, P), each step's variable propagated from the previous one divided by
    its sum; ``U[t, ..., P]`` is the sum of ``alpha_{t-1}``. A padded step carries the previous
    variable, divided by its sum (a factor 1 at each later step)."""
    T, R, S, P = b.shape
    alpha = np.empty(b.shape)
    U = np.empty((T, R, S, P + 1))
    np.multiply(start[:, None, :], b[0], out=alpha[0])
    for t in range(1, T):
        np.matmul(alpha[t - 1], fwd, out=U[t])
        np.multiply(U[t, ..., :P], b[t], out=alpha[t])
        alpha[t] /= U[t, ..., P:]
        if pads[t] is not None:
            np.copyto(alpha[t], alpha[t - 1] / U[t, ..., P:], where=pads[t])
    return alpha, U


def _backward(
    b: np.ndarray, end: np.ndarray, bwd: np.ndarray, pads: list
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """beta_t (T, R, S, P) divided at each step by ``W[t, ..., P]``, the sum of ``V[t + 1] =
    b_{t+1} beta_{t+1}``; a padded step carries ``end`` back to the sequence's last one."""
    T, R, S, P = b.shape
    beta = np.empty(b.shape)
    V = np.empty(b.shape)
    W = np.empty((T, R, S, P + 1))
    beta[-1] = end[:, None, :]
    for t in range(T - 2, -1, -1):
        np.multiply(b[t + 1], beta[t + 1], out=V[t + 1])
        np.matmul(V[t + 1], bwd, out=W[t])
        np.divide(W[t, ..., :P], W[t, ..., P:], out=beta[t])
        if pads[t + 1] is not None:
            np.copyto(beta[t], beta[t + 1], where=pads[t + 1])
    W[-1] = 1.0  # no transition after the last step
    return beta, V, W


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
