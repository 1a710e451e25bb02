"""Element-wise forms of the few small products the perception needs, on column arrays.

numpy's ``einsum`` over a length-3 axis and its axis-0 reductions of ``(N, 3)`` arrays run one
short inner loop per row, which costs several times the arithmetic. The helpers here compute
the same numbers on whole columns (contiguous or not):

- ``einsum("ij,ij->i", a, b)`` sums its three products as ``(a0 b0 + a2 b2) + a1 b1`` into a
  zero, so a zero result is ``+0.0``: :func:`dot3`;
- ``einsum("ni,ij->nj", p, F)`` sums ``(p0 F0j + p1 F1j) + p2 F2j`` into a zero: :func:`rotate3`;
- ``a.mean(axis=0)`` of a C-ordered ``(N, k)`` array adds the rows one after another, and
  ``einsum("ni,nj->ij", q, q)`` adds its products likewise from a zero: ``numpy.bincount`` with
  weights adds in that order too, in one tight loop, and ``einsum("ij->j", a)`` faster still:
  :func:`row_sums`, :func:`mean_rows` (pairwise summation, as of a 1-D ``sum``, would change
  the last bits).

``tests/test_perception_arith.py`` checks each against its numpy original.

:func:`scratch` lends work arrays that are kept between frames: a fresh large array costs a page
fault per 4 KiB the first time it is written, which for the few large temporaries of a frame
adds up to more than their arithmetic.
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import NDArray

__all__ = ["cross3", "dot3", "mean_rows", "rotate3", "row_sums", "scratch"]

_work = threading.local()

Column = NDArray[np.float64] | float


def dot3(
    a0: Column, a1: Column, a2: Column, b0: Column, b1: Column, b2: Column
) -> NDArray[np.float64]:
    """Row-wise dot products, the numbers of ``einsum("ij,ij->i", a, b)``."""
    return ((a0 * b0 + a2 * b2) + a1 * b1) + 0.0


def rotate3(p0: Column, p1: Column, p2: Column, F: NDArray[np.float64], j: int) -> NDArray:
    """Column ``j`` of ``einsum("ni,ij->nj", p, F)`` for points given by their columns."""
    return ((p0 * F[0, j] + p1 * F[1, j]) + p2 * F[2, j]) + 0.0


def cross3(
    a: tuple[Column, Column, Column], b: tuple[Column, Column, Column]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Row-wise cross products by columns, ``numpy.cross``'s arithmetic."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def row_sums(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """The column sums of a C-ordered (N, k) float64 array, each added row after row from a zero
    (``einsum("ni,nj->ij", q, q)``'s order), in one pass: shape (k,).

    For k >= 2, ``einsum("ij->j", a)``: its single-operand loop runs over the rows, adding each
    row's k entries into the k sums (``out[j] = a[i, j] + out[j]``), twice as fast as the
    ``bincount``; a single column would be summed with several accumulators instead, so it
    goes through ``bincount``."""
    n, k = a.shape
    if k >= 2 and a.flags.c_contiguous:
        return np.einsum("ij->j", a)
    return np.bincount(_column_labels(k, n), weights=a.reshape(-1), minlength=k)


def mean_rows(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a.mean(axis=0)`` of a C-ordered (N, k) float64 array, the same numbers."""
    if a.shape[0] == 0 or not a.flags.c_contiguous:
        return a.mean(axis=0)
    s = row_sums(a)
    if not s.all():  # a zero sum may be -0.0 there (when every term is -0.0): theirs
        return a.mean(axis=0)
    return s / a.shape[0]


def _column_labels(k: int, n: int) -> NDArray[np.intp]:
    """``[0, 1, ..., k - 1]`` repeated n times (the bin of each entry of a raveled (n, k))."""
    labels = getattr(_work, f"labels_{k}", None)
    if labels is None or labels.size < k * n:
        labels = np.tile(np.arange(k, dtype=np.intp), max(n, 4096))
        labels.setflags(write=False)
        setattr(_work, f"labels_{k}", labels)
    return labels[: k * n]


def scratch(name: str, shape: tuple[int, ...], dtype: type = np.float64) -> NDArray:
    """A work array of ``shape`` and ``dtype`` (float64 unless told), of undefined content, lent
    to the calling thread.

    The memory under one ``name`` is reused by the next call with that name in the thread (it
    grows as needed), so the array must not outlive the caller's use of it, nor be returned.
    """
    dt = np.dtype(dtype)
    size = int(np.prod(shape)) * dt.itemsize
    buf = getattr(_work, name, None)
    if buf is None or buf.size < size:
        buf = np.empty(max(size, 8), dtype=np.uint8)
        setattr(_work, name, buf)
    return buf[:size].view(dt).reshape(shape)
