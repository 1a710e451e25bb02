"""The supporting table plane, found by RANSAC and refined by least squares.

Performance note for the whole package: products of large arrays are written with
``numpy.einsum`` or element-wise arithmetic, not ``@``, which wakes BLAS's worker threads at a
cost of milliseconds per call (docs/decisions/perception.md, "Perception: no BLAS products,
closed-form normals").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from . import _kernel
from ._arith import mean_rows, row_sums, scratch

__all__ = ["Plane", "fit_table_plane", "plane_frame"]

Columns = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``normal . p + offset = 0``.

    Attributes
    ----------
    normal : array, shape (3,)
        Unit normal, oriented towards the camera (for a table seen from above: up).
    offset : float
        Signed offset, so that ``normal . p + offset`` is the signed distance (positive above).
    inlier_fraction : float
        Fraction of the cloud's valid points within the fit threshold of the plane.
    """

    normal: NDArray[np.float64]
    offset: float
    inlier_fraction: float

    def distance(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed distances of ``points`` (shape (..., 3)) to the plane, positive above.

        NaN points give NaN. (Element-wise arithmetic rather than a BLAS product: faster for
        large organised clouds and free of thread start-up cost.)
        """
        n = self.normal
        return points[..., 0] * n[0] + points[..., 1] * n[1] + points[..., 2] * n[2] + self.offset


def _refine(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Total least squares: the normal of least scatter through the centroid of ``points``
    (C-ordered, shape (M, 3)), and its offset."""
    centre = mean_rows(points)
    # the scatter matrix's six sums in one pass over the rows, each added in row order from a
    # zero, as einsum("ni,nj->ij", q, q) adds them
    prod = scratch("plane_scatter", (points.shape[0], 6))
    q0, q1, q2 = points[:, 0] - centre[0], points[:, 1] - centre[1], points[:, 2] - centre[2]
    for k, (a, b) in enumerate(((q0, q0), (q0, q1), (q0, q2), (q1, q1), (q1, q2), (q2, q2))):
        np.multiply(a, b, out=prod[:, k])
    return _plane_of(centre, row_sums(prod))


def _plane_of(
    centre: NDArray[np.float64], s: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """The plane through ``centre`` (shape (3,)) normal to the direction of least scatter, the
    scatter given by its six sums ``s`` (shape (6,): xx, xy, xz, yy, yz, zz)."""
    scatter = np.array([[s[0], s[1], s[2]], [s[1], s[3], s[4]], [s[2], s[4], s[5]]])
    _, vecs = np.linalg.eigh(scatter)
    n = vecs[:, 0]
    return n, float(-n @ centre)


def _count_inliers(
    sub: Columns, nrm: NDArray[np.float64], off: NDArray[np.float64], threshold: float
) -> NDArray[np.intp]:
    """For each hypothesis ``nrm[k] . p + off[k] = 0``, the points ``sub`` (contiguous coordinate
    columns) within ``threshold`` of it: the counts of
    ``|einsum("ni,ki->nk", points, nrm) + off| < threshold``, by whole rows of hypotheses at a
    time."""
    x, y, z = sub
    n_hyp, n_pts = nrm.shape[0], x.size
    counts = np.empty(n_hyp, dtype=np.intp)
    step = max(1, min(n_hyp, 32768 // max(n_pts, 1)))  # blocks that stay in cache
    r_buf, t_buf = scratch("plane_r", (step, n_pts)), scratch("plane_t", (step, n_pts))
    # the inlier flags as bytes in rows of whole 8-byte words (the padding False): a row's
    # count is the sum of its words' bytes, added as words (no byte lane reaches 256 in rows
    # of fewer than 256 words, no carry) and then byte by byte: the same integers, faster than
    # count_nonzero along an axis
    width = -(-n_pts // 8) * 8
    near = scratch("plane_near", (step, width), np.bool_)
    near[:, n_pts:] = False
    lanes_ok = width // 8 < 256
    for k0 in range(0, n_hyp, step):
        blk = slice(k0, min(k0 + step, n_hyp))
        m = blk.stop - k0
        r, t = r_buf[:m], t_buf[:m]
        np.multiply.outer(nrm[blk, 0], x, out=r)
        r += np.multiply.outer(nrm[blk, 2], z, out=t)
        r += np.multiply.outer(nrm[blk, 1], y, out=t)
        r += off[blk, None]
        np.abs(r, out=r)
        if lanes_ok:
            np.less(r, threshold, out=near[:m, :n_pts])
            words = near[:m].view(np.uint64).sum(axis=1)
            counts[blk] = words.view(np.uint8).reshape(m, 8).sum(axis=1)
        else:
            counts[blk] = np.count_nonzero(r < threshold, axis=1)
    return counts


@lru_cache(maxsize=32)
def _draws(
    seed: int, M: int, n_sample: int, n_iter: int
) -> tuple[NDArray[np.intp] | None, NDArray]:
    """The random draws of :func:`fit_table_plane` for an integer ``seed``: the subset's point
    indices (None when all ``M`` points are used) and the hypotheses' (n_iter, 3) indices into
    it, read-only (the same draws, made once per seed and size)."""
    return _draw(np.random.default_rng(seed), M, n_sample, n_iter)


def _draw(
    rng: np.random.Generator, M: int, n_sample: int, n_iter: int
) -> tuple[NDArray[np.intp] | None, NDArray]:
    pick = None if M <= n_sample else rng.integers(0, M, size=n_sample)
    idx = rng.integers(0, M if pick is None else n_sample, size=(n_iter, 3))
    for a in (pick, idx):
        if a is not None:
            a.setflags(write=False)
    return pick, idx


def fit_table_plane(
    points: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    *,
    threshold: float = 0.005,
    n_iter: int = 128,
    n_sample: int = 1000,
    up: NDArray[np.float64] | None = None,
    max_tilt: float = np.deg2rad(30.0),
    seed: int = 0,
    compiled: bool = True,
) -> Plane:
    """Find the dominant (table) plane by RANSAC, then refine it by least squares on its inliers.

    ``n_iter`` three-point hypotheses are drawn from a random subset of ``n_sample`` points
    (drawn with replacement; deterministic for a given ``seed``); hypotheses whose normal is
    more than ``max_tilt`` from ``up`` are rejected (the table is horizontal: robot z up); the
    one with the most inliers (distance < ``threshold``) wins and is refined twice by a
    total-least-squares fit to all points within ``threshold``. The normal is oriented towards
    ``viewpoint``.

    Parameters
    ----------
    points : array, shape (M, 3)
        Valid cloud points (robot frame). The refinement uses all of them, so pass a regular
        subsample of a large cloud (``perceive`` passes about 20000 points of a pixel grid).
    viewpoint : array, shape (3,)
        Camera centre.
    threshold : float
        Inlier distance, metres.
    n_iter, n_sample : int
        RANSAC hypotheses and subset size.
    up : array, shape (3,), optional
        Expected plane normal direction; ``None`` means robot +z. Pass ``max_tilt=np.pi`` to
        accept planes of any orientation.
    max_tilt : float
        Largest accepted angle between a hypothesis normal and ``up``, radians.
    seed : int
        Seed of the subset and hypothesis draws.
    compiled : bool
        Score the hypotheses and sum the refinements in the compiled kernel
        (:mod:`~keyframe_lfd.perception._kernel`: the same numbers) when it can be built; False:
        in numpy, the reference implementation.

    Returns
    -------
    Plane

    Raises
    ------
    ValueError
        Fewer than 3 points, or no hypothesis within ``max_tilt`` of ``up`` had 3 inliers.
    """
    cols = tuple(np.ascontiguousarray(points[:, i]) for i in range(3))
    return _fit_plane(
        cols,  # type: ignore[arg-type]
        viewpoint,
        threshold=threshold,
        n_iter=n_iter,
        n_sample=n_sample,
        up=up,
        max_tilt=max_tilt,
        seed=seed,
        compiled=compiled,
    )


def _fit_plane(
    points: Columns,
    viewpoint: NDArray[np.float64],
    *,
    threshold: float,
    n_iter: int,
    n_sample: int,
    up: NDArray[np.float64] | None,
    max_tilt: float,
    seed: int,
    compiled: bool = False,
) -> Plane:
    """:func:`fit_table_plane` of points given by their contiguous coordinate columns
    (``compiled``: in the kernel if it can be built)."""
    compiled = compiled and _kernel.available()
    M = points[0].size
    if M < 3:
        raise ValueError(f"table plane: expected at least 3 valid depth points, got {M}")
    up_v = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        pick, idx = _draws(int(seed), M, n_sample, n_iter)
    else:  # a seed sequence or generator: drawn afresh
        pick, idx = _draw(np.random.default_rng(seed), M, n_sample, n_iter)
    sub_cols = points if pick is None else tuple(c[pick] for c in points)
    sub = np.empty((sub_cols[0].size, 3), dtype=np.float64)
    for i, c in enumerate(sub_cols):
        sub[:, i] = c
    a, b, c = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    length = np.linalg.norm(nrm, axis=1)
    good = length > 1e-12
    nrm = nrm[good] / length[good, None]
    a = a[good]
    cos_tilt = np.abs(nrm @ up_v)
    keep = cos_tilt >= np.cos(max_tilt) - 1e-12
    nrm, a = nrm[keep], a[keep]
    if nrm.shape[0] == 0:
        raise ValueError(
            "table plane: expected a plane within "
            f"{np.rad2deg(max_tilt):.0f} deg of horizontal, got no such RANSAC hypothesis"
        )
    off = -np.einsum("ij,ij->i", nrm, a)
    if compiled:
        best = _kernel.ransac_best(sub_cols, nrm, off, threshold)  # type: ignore[arg-type]
    else:
        best = int(np.argmax(_count_inliers(sub_cols, nrm, off, threshold)))  # type: ignore[arg-type]
    n, d, inl = _polish(points, nrm[best], float(off[best]), threshold, up_v, max_tilt, compiled)
    if n @ np.asarray(viewpoint, dtype=np.float64) + d < 0.0:
        n, d = -n, -d  # the same inliers: the distances change sign exactly
    n.setflags(write=False)
    return Plane(normal=n, offset=d, inlier_fraction=np.count_nonzero(inl) / inl.size)


def _polish(
    points: Columns,
    n: NDArray[np.float64],
    d: float,
    threshold: float,
    up_v: NDArray[np.float64],
    max_tilt: float,
    compiled: bool = False,
) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """The RANSAC plane ``n . p + d = 0`` refined twice on the points within ``threshold`` of
    it (a refit within ``max_tilt`` of ``up_v`` replaces it), and the final plane's inliers
    (``points``: contiguous coordinate columns; ``compiled``: the tests and sums in the
    kernel)."""
    x, y, z = points

    def near(n: NDArray[np.float64], d: float) -> NDArray[np.bool_]:
        if compiled:
            return _kernel.plane_near(points, n, d, threshold)[0]
        r = x * n[0]
        r += y * n[1]
        r += z * n[2]
        r += d
        return np.abs(r, out=r) < threshold

    fitted = None  # (inliers, their plane): a refit on the same inliers gives that plane again
    for _ in range(2):
        inl, tested = near(n, d), n
        if np.count_nonzero(inl) < 3:
            break
        if fitted is not None and np.array_equal(inl, fitted[0]):
            n_new, d_new = fitted[1]
        else:
            if compiled:
                n_new, d_new = _plane_of(*_kernel.plane_moments(points, inl))
            else:
                n_new, d_new = _refine(_rows(points, inl))
            fitted = inl, (n_new, d_new)
        if abs(n_new @ up_v) < np.cos(max_tilt):
            break
        n, d = n_new, d_new
    if n is not tested:  # else the last inliers are the final plane's
        inl = near(n, d)
    return n, d, inl


def _rows(points: Columns, keep: NDArray[np.bool_]) -> NDArray[np.float64]:
    """The (n, 3) rows of the points ``keep`` of coordinate columns ``points``."""
    out = np.empty((int(np.count_nonzero(keep)), 3), dtype=np.float64)
    for i, c in enumerate(points):
        out[:, i] = c[keep]
    return out


def plane_frame(normal: NDArray[np.float64]) -> NDArray[np.float64]:
    """An orthonormal frame whose third axis is ``normal``.

    The first axis is robot x projected onto the plane (robot y if x is nearly normal to it),
    so that for a horizontal table yaw angles are measured from robot x about robot z.

    Parameters
    ----------
    normal : array, shape (3,)
        Unit plane normal.

    Returns
    -------
    array, shape (3, 3)
        Columns ``e1, e2, normal``, a rotation matrix (det +1).
    """
    n = np.asarray(normal, dtype=np.float64)
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0.0, 1.0, 0.0]) - n[1] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.column_stack([e1, e2, n])
