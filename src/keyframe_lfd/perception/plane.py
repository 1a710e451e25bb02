"""The supporting table plane, found by RANSAC and refined by least squares.

Performance note for the whole package: products of large arrays are written with
``numpy.einsum`` or element-wise arithmetic, not ``@``, which wakes BLAS's worker threads at a
cost of milliseconds per call (docs/decisions/perception.md, "Perception: no BLAS products,
closed-form normals").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Plane", "fit_table_plane", "plane_frame"]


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
    centre = points.mean(axis=0)
    q = points - centre
    _, vecs = np.linalg.eigh(np.einsum("ni,nj->ij", q, q))
    n = vecs[:, 0]
    return n, float(-n @ centre)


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

    Returns
    -------
    Plane

    Raises
    ------
    ValueError
        Fewer than 3 points, or no hypothesis within ``max_tilt`` of ``up`` had 3 inliers.
    """
    M = points.shape[0]
    if M < 3:
        raise ValueError(f"table plane: expected at least 3 valid depth points, got {M}")
    up_v = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    rng = np.random.default_rng(seed)
    sub = points if M <= n_sample else points[rng.integers(0, M, size=n_sample)]
    idx = rng.integers(0, sub.shape[0], size=(n_iter, 3))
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
    resid = np.abs(np.einsum("ni,ki->nk", sub, nrm) + off[None, :])
    counts = (resid < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = nrm[best], float(off[best])

    def dist(p: NDArray[np.float64], n: NDArray[np.float64], d: float) -> NDArray[np.float64]:
        return p[:, 0] * n[0] + p[:, 1] * n[1] + p[:, 2] * n[2] + d

    for _ in range(2):
        inl = np.abs(dist(points, n, d)) < threshold
        if inl.sum() < 3:
            break
        n_new, d_new = _refine(points[inl])
        if abs(n_new @ up_v) < np.cos(max_tilt):
            break
        n, d = n_new, d_new
    if n @ np.asarray(viewpoint, dtype=np.float64) + d < 0.0:
        n, d = -n, -d
    inl = np.abs(dist(points, n, d)) < threshold
    n.setflags(write=False)
    return Plane(normal=n, offset=d, inlier_fraction=float(inl.mean()))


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
