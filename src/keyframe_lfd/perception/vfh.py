"""The Viewpoint Feature Histogram (Rusu et al., IROS 2010) without its viewpoint component.

Steps 1 and 2 are those of PCL's ``VFHEstimation``; step 3 bins as the paper (and PCL up to
1.10.0) does, at 15 bins per angular component:

1. ``c`` = centroid of all segment points; ``n_c`` = mean of the (unit) point normals, *not*
   re-normalised (PCL divides the sum by the count and leaves it so).
2. For each point ``p_i`` with normal ``n_i``, the pair features of PCL's
   ``computePairFeatures(c, n_c, p_i, n_i)``: with ``d = p_i - c``, ``f4 = |d|``,
   ``a1 = n_c . d / f4``, ``a2 = n_i . d / f4``. If ``acos|a1| > acos|a2|`` the roles are swapped
   (``u = n_i``, the other normal ``n_c``, ``d -> -d``, ``f3 = -a2``), else ``u = n_c``, other
   ``n_i``, ``f3 = a1``. Then ``v = (d x u) / |d x u|``, ``w = u x v``, ``f2 = v . n_other``,
   ``f1 = atan2(w . n_other, u . n_other)``. A pair with ``f4 = 0`` or ``|d x u| = 0`` is skipped.
   This rule orders the pair itself, so ``computePairFeatures(p_i, n_i, c, n_c)`` gives the same
   features (except at exact ties ``acos|a1| = acos|a2|``).
3. Bins: f1 over [-pi, pi], ``floor(B (f1 + pi) / (2 pi))``; f2 and f3 (cosines) over [-1, 1],
   ``floor(B (f + 1) / 2)``; each clamped to ``[0, B - 1]``.
4. Each of the three histograms is divided by the number of pairs that were not skipped, so it
   sums to 1 (PCL scales to 100 instead). If no pair is valid (fewer than one usable point, or a
   zero mean normal) each histogram is uniform, ``1 / B`` per bin, so the feature stays finite.

PCL 1.10.1 and later bin f2 and f3 in ``VFHEstimation`` with f1's formula,
``floor(45 (f + pi) / (2 pi))``; we keep the paper's [-1, 1], so the signatures differ in f2 and
f3 only (docs/decisions/perception.md, "VFH: the paper's binning, not PCL 1.10.1's";
``tests/test_vfh_pcl.py`` checks the pair features against PCL 1.13).

The distance component (f4) and the viewpoint component of PCL's 308-bin signature are not
part of the paper's goal keyframe and are not computed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import _kernel
from ._arith import cross3, dot3, mean_rows

__all__ = ["N_BINS", "pair_features", "vfh"]

N_BINS = 15


def pair_features(
    p1: NDArray[np.float64],
    n1: NDArray[np.float64],
    p2: NDArray[np.float64],
    n2: NDArray[np.float64],
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.bool_],
]:
    """PCL's ``computePairFeatures`` between points ``p1`` and ``p2``, vectorised.

    Symmetric in the pair: swapping ``(p1, n1)`` and ``(p2, n2)`` gives the same features except
    where ``acos|n1 . d| = acos|n2 . d|`` exactly (see the module docstring).

    Parameters
    ----------
    p1, n1, p2, n2 : arrays, shape (3,) or (N, 3)
        Points and normals (broadcast against each other).

    Returns
    -------
    f1, f2, f3, f4 : arrays, shape (N,)
        The angle ``atan2(w . n2', u . n2')`` in [-pi, pi], the cosine ``v . n2'``, the cosine
        ``u . d / |d|`` and the distance ``|d|`` (see the module docstring); zeros where invalid.
    valid : array, shape (N,), bool
        False where PCL returns false (coincident points, or ``d`` parallel to ``u``).
    """
    p1, n1, p2, n2 = np.broadcast_arrays(
        *(np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (p1, n1, p2, n2))
    )
    return _pair_features(*(tuple(a[:, i] for i in range(3)) for a in (p1, n1, p2, n2)))


Columns = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _pair_features(
    p1: Columns, n1: Columns, p2: Columns, n2: Columns
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.bool_],
]:
    """:func:`pair_features` of points and normals given by their coordinate columns (arrays of
    shape (N,), or scalars broadcast against them; at least one an array)."""
    d = tuple(b - a for a, b in zip(p1, p2, strict=True))
    f4 = np.sqrt(dot3(*d, *d))
    valid = f4 > 0.0
    inv = 1.0 / np.where(valid, f4, 1.0)
    a1 = dot3(*n1, *d) * inv
    a2 = dot3(*n2, *d) * inv
    # np.clip(|a|, 0, 1)'s numbers
    swap = np.arccos(np.minimum(np.abs(a1), 1.0)) > np.arccos(np.minimum(np.abs(a2), 1.0))
    u = tuple(np.where(swap, b, a) for a, b in zip(n1, n2, strict=True))
    other = tuple(np.where(swap, a, b) for a, b in zip(n1, n2, strict=True))
    d = tuple(np.where(swap, -c, c) for c in d)
    f3 = np.where(swap, -a2, a1)
    v = cross3(d, u)
    v_norm = np.sqrt(dot3(*v, *v))
    valid &= v_norm > 0.0
    scale = np.where(valid, v_norm, 1.0)
    v = tuple(c / scale for c in v)
    w = cross3(u, v)
    f2 = dot3(*v, *other)
    f1 = np.arctan2(dot3(*w, *other), dot3(*u, *other))
    if not valid.all():
        zero = ~valid
        for f in (f1, f2, f3, f4):
            f[zero] = 0.0
    return f1, f2, f3, f4, valid


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise cross products of (N, 3) arrays: ``numpy.cross``'s arithmetic (each component
    one product less another), without its axis handling, which costs more than the products."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty(a.shape)
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def _bin(values: NDArray[np.float64], lo: float, hi: float, n_bins: int) -> NDArray[np.intp]:
    idx = np.floor(n_bins * (values - lo) / (hi - lo)).astype(np.intp)
    np.maximum(idx, 0, out=idx)  # np.clip's numbers, without its overhead
    return np.minimum(idx, n_bins - 1, out=idx)


def vfh(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    n_bins: int = N_BINS,
    *,
    compiled: bool = True,
) -> NDArray[np.float64]:
    """The three angular VFH histograms of a segment, each normalised to sum to 1.

    Parameters
    ----------
    points : array, shape (N, 3)
        Segment points.
    normals : array, shape (N, 3)
        Their unit normals; rows that are not finite are left out of the mean normal and of the
        pairs (the centroid still uses all points).
    n_bins : int
        Bins per component.
    compiled : bool
        Compute the pair features and the histograms in the compiled kernel
        (:mod:`~keyframe_lfd.perception._kernel`: the same numbers) when it can be built; False:
        in numpy, the reference implementation.

    Returns
    -------
    array, shape (3 * n_bins,)
        ``[hist_f1, hist_f2, hist_f3]``.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if points.shape != normals.shape:
        raise ValueError(
            f"vfh: expected points and normals of one shape, got {points.shape} and {normals.shape}"
        )
    return _vfh(points, normals, n_bins, None, compiled)


def _vfh(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    n_bins: int,
    centroid: NDArray[np.float64] | None,
    compiled: bool = False,
) -> NDArray[np.float64]:
    """:func:`vfh` of (N, 3) float64 arrays, given ``points.mean(axis=0)`` if the caller has it
    and every point is finite (``compiled``: the pairs and bins in the kernel if it can be
    built)."""
    uniform = np.full(3 * n_bins, 1.0 / n_bins)
    p = tuple(points[:, i] for i in range(3))
    nr = tuple(normals[:, i] for i in range(3))
    finite = np.isfinite(p[0]) & np.isfinite(p[1]) & np.isfinite(p[2])
    ok = np.isfinite(nr[0]) & np.isfinite(nr[1]) & np.isfinite(nr[2]) & finite
    if points.shape[0] == 0 or not ok.any():
        return uniform
    if ok.all():  # the usual case: no copies
        if centroid is None:
            centroid = mean_rows(points)
        ok_normals = normals
    else:
        centroid = mean_rows(points[finite])
        p = tuple(c[ok] for c in p)
        ok_normals = normals[ok]
    mean_normal = mean_rows(ok_normals)
    if compiled and _kernel.available():
        rows = points if ok_normals is normals else np.column_stack(p)
        counts, n_valid = _kernel.vfh_histograms(rows, ok_normals, centroid, mean_normal, n_bins)
        return uniform if n_valid == 0 else counts / n_valid
    nr = tuple(ok_normals[:, i] for i in range(3))
    f1, f2, f3, _, valid = _pair_features(tuple(centroid), tuple(mean_normal), p, nr)
    n_valid = int(np.count_nonzero(valid))
    if n_valid == 0:
        return uniform
    out = np.empty(3 * n_bins)
    all_valid = n_valid == valid.size
    for k, (f, lo, hi) in enumerate(((f1, -np.pi, np.pi), (f2, -1.0, 1.0), (f3, -1.0, 1.0))):
        out[k * n_bins : (k + 1) * n_bins] = (
            np.bincount(_bin(f if all_valid else f[valid], lo, hi, n_bins), minlength=n_bins)
            / n_valid
        )
    return out
