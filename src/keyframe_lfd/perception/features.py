"""The rotated bounding box of a segment and the 26 generic object features.

Feature order (indices into the 71-D goal keyframe; all lengths in metres, robot frame)
-------------------------------------------------------------------------------------
====== ===================================================================================
0-2    bounding-box centre x, y, z (the box spans table plane .. segment top)
3      bounding-box orientation, radians in (-pi/4, pi/4]: the yaw of the box (angle of its
       length axis from robot x, projected on the table, about the table normal) folded modulo
       pi/2, i.e. the orientation of the rectangle regardless of which side is longer
       (``fold_yaw=False``: the length axis's yaw in (-pi/2, pi/2], as ``Box.yaw``)
4-6    cluster centroid x, y, z (mean of the segment points)
7-9    minimum x, y, z of the segment points
10-12  maximum x, y, z of the segment points
13-15  mean R, G, B in [0, 1]
16     mean hue in turns, circular mean, written in [h_t - 1/2, h_t + 1/2) around the target's
       hue h_t so it does not jump at the red 0/1 wrap
17     point count N
18-20  bounding-box size: length >= width (in the table plane), height (above the plane)
21     volume = length * width * height
22     area = length * width (footprint seen from above)
23     aspect ratio = length / width (>= 1)
24     area-to-volume ratio = area / volume
25     volume-to-point-count ratio = volume / N
====== ===================================================================================

The orientation is folded because the goal model fits Gaussians to these features, and the
length-axis yaw jumps by pi or pi/2 between demonstrations of one scene
(docs/decisions/perception.md, "Box orientation folded modulo pi/2"); which side is longer
is still told by features 18-20 with the points' extents (7-12).

Degenerate segments: denominators are floored so every feature is finite: width at 1 mm in the
aspect ratio, volume at 1 mm^3 (1e-9 m^3) in the area-to-volume ratio; N >= 1 always holds for
a segment. A flat (zero-height) segment therefore gets volume 0, area/volume = area * 1e9. A
segment whose points are collinear or coincide gets a zero-width (or zero-size) rectangle along
its principal direction, plus the pixel-footprint correction described in :func:`fit_box`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from . import _kernel
from ._arith import mean_rows, rotate3
from .plane import Plane, plane_frame
from .segment import rgb_to_hue

__all__ = [
    "N_GENERIC",
    "Box",
    "fit_box",
    "fold_yaw",
    "generic_features",
    "min_area_rectangle",
]

N_GENERIC = 26
_MIN_WIDTH = 1e-3
_MIN_VOLUME = 1e-9
#: The compiled hull (min_area_rectangle): a point less than this, relative to the largest
#: coordinate, outside the line through its neighbours is no vertex (Qhull merges it) ...
_HULL_MERGED = 1e-16
#: ... and the hull is Qhull's when each vertex is farther than this from that line.
_HULL_KEPT = 1e-13


@dataclass(frozen=True, eq=False)
class Box:
    """A bounding box standing on the table plane.

    Attributes
    ----------
    center : array, shape (3,)
        Centre, robot frame.
    yaw : float
        Angle of the length axis, radians in (-pi/2, pi/2] (see the module docstring).
    size : array, shape (3,)
        Length >= width (in the plane) and height (along the plane normal).
    axes : array, shape (3, 3)
        Columns: length axis, width axis, plane normal (a rotation matrix, robot frame).
    """

    center: NDArray[np.float64]
    yaw: float
    size: NDArray[np.float64]
    axes: NDArray[np.float64]

    def corners(self) -> NDArray[np.float64]:
        """The 8 corners, shape (8, 3); bottom face first (counter-clockwise), then the top."""
        signs = np.array(
            [
                [-1, -1, -1],
                [1, -1, -1],
                [1, 1, -1],
                [-1, 1, -1],
                [-1, -1, 1],
                [1, -1, 1],
                [1, 1, 1],
                [-1, 1, 1],
            ],
            dtype=np.float64,
        )
        return self.center + (signs * (0.5 * self.size)) @ self.axes.T


def _wrap_half_pi(angle: float) -> float:
    """Wrap to (-pi/2, pi/2]."""
    a = (angle + np.pi / 2) % np.pi - np.pi / 2
    return float(np.pi / 2) if a <= -np.pi / 2 + 1e-15 else float(a)


def min_area_rectangle(
    uv: NDArray[np.float64], *, compiled: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Minimum-area enclosing rectangle of 2-D points (rotating calipers over the convex hull).

    Parameters
    ----------
    uv : array, shape (N, 2)
        Points, N >= 1.
    compiled : bool
        Take the hull in the compiled kernel (:mod:`~keyframe_lfd.perception._kernel`: a
        monotone chain, the vertices Qhull finds) when it can be built; False: Qhull's
        (``scipy.spatial.ConvexHull``), the reference implementation.

    Returns
    -------
    center : array, shape (2,)
    size : array, shape (2,)
        Length >= width.
    angle : float
        Direction of the length side, radians in (-pi/2, pi/2].
    """
    keep = None
    if compiled and uv.shape[0] >= 3 and _kernel.available():
        # Qhull merges a vertex into its neighbours' edge where it is out of line by a rounding
        # distance: the chain's vertices are Qhull's when none is nearly in line (decisions:
        # speed.md, "Perception's inner loops in C"); else Qhull decides, on the points that
        # may be vertices
        scale = float(np.abs(uv).max())
        hull, clear, keep = _kernel.hull(uv, _HULL_MERGED * scale, _HULL_KEPT * scale)
        if clear and hull.shape[0] >= 3:
            edges = np.roll(hull, -1, axis=0) - hull
            rect, tied = _calipers(hull, np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))
            if not tied:  # else the winner depends on Qhull's first vertex: Qhull's then
                return rect
    return _min_area_rectangle(uv, keep)


def _min_area_rectangle(
    uv: NDArray[np.float64], keep: NDArray[np.bool_] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """:func:`min_area_rectangle` by Qhull, on the points ``keep`` if given (a superset of the
    hull's vertices), else on those :func:`_outline` keeps."""
    if keep is None:
        keep = _outline(uv)
    hull = _hull(uv, keep)
    if keep is not None and (hull is None or hull.shape[0] < 3):
        hull = _hull(uv, None)  # as flat as all the points seem only from all of them
    if hull is None or hull.shape[0] < 3:
        # Collinear or coincident points: the rectangle along the principal direction.
        centred = uv - uv.mean(axis=0)
        if uv.shape[0] > 1 and np.any(centred):
            _, _, vt = np.linalg.svd(centred, full_matrices=False)
            angles = np.array([np.arctan2(vt[0, 1], vt[0, 0])])
        else:
            angles = np.array([0.0])
        hull = uv
        return _calipers(hull, angles)[0]
    edges = np.roll(hull, -1, axis=0) - hull
    rect, tied = _calipers(hull, np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))
    if tied and keep is not None:
        # which edge wins then depends on where Qhull starts its vertices: theirs on all points
        hull = _hull(uv, None)
        edges = np.roll(hull, -1, axis=0) - hull
        rect, _ = _calipers(hull, np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))
    return rect


def _outline(uv: NDArray[np.float64], sectors: int = 64) -> NDArray[np.bool_] | None:
    """The points that may be vertices of the convex hull, a superset of them: all but those
    more than 1 nm inside a star-shaped polygon of input points (the farthest point from the
    mean in each of ``sectors`` angular sectors), which lie inside the hull, so no vertex can.
    None when there are few points or the polygon is not star-shaped about the mean."""
    if uv.shape[0] < 4 * sectors:
        return None
    u, v = uv[:, 0], uv[:, 1]
    du, dv = u - u.mean(), v - v.mean()
    theta = np.arctan2(dv, du)
    r2 = du * du + dv * dv
    sector = np.minimum((theta + np.pi) * (sectors / (2.0 * np.pi)), sectors - 1).astype(np.intp)
    far = np.full(sectors, -1.0)
    np.maximum.at(far, sector, r2)
    at = np.flatnonzero(r2 == far[sector])
    _, first = np.unique(sector[at], return_index=True)
    vert = at[first]  # one per non-empty sector, by increasing angle
    angle = theta[vert]
    gaps = np.diff(angle, append=angle[0] + 2.0 * np.pi)
    if vert.size < 3 or not np.all((gaps > 0.0) & (gaps < 0.99 * np.pi)):
        return None
    # each point against the polygon's edge across its wedge (from the mean): from the last
    # vertex at or before its angle (-1: the last, the wedge across the -pi/pi cut) to the next
    latest = np.cumsum(np.isin(np.arange(sectors), sector[vert])) - 1
    j = latest[sector]
    j = np.where(j >= 0, j - (theta < angle[np.maximum(j, 0)]), -1)
    a, b = vert[j], vert[(j + 1) % vert.size]
    eu, ev = u[b] - u[a], v[b] - v[a]
    left = eu * (v - v[a]) - ev * (u - u[a])
    inside = (left > 0.0) & (left * left > 1e-18 * (eu * eu + ev * ev))
    if not inside.any():
        return None
    return ~inside


def _hull(uv: NDArray[np.float64], keep: NDArray[np.bool_] | None) -> NDArray[np.float64] | None:
    """The convex hull's vertices (counter-clockwise, from Qhull) of ``uv`` (``uv[keep]`` if
    given: the same vertices), or None if Qhull finds the points flat."""
    pts = uv if keep is None else uv[keep]
    try:
        return pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        return None


def _calipers(
    hull: NDArray[np.float64], angles: NDArray[np.float64]
) -> tuple[tuple[NDArray[np.float64], NDArray[np.float64], float], bool]:
    """The smallest of the rectangles of ``hull`` along ``angles`` (the first one), and whether
    another angle gives the same area."""
    c, s = np.cos(angles), np.sin(angles)
    # (V, K) coordinates along each candidate axis (einsum, not BLAS: see plane.py)
    a = np.einsum("vi,ik->vk", hull, np.stack([c, s]))
    b = np.einsum("vi,ik->vk", hull, np.stack([-s, c]))
    lo_a, hi_a = a.min(axis=0), a.max(axis=0)
    lo_b, hi_b = b.min(axis=0), b.max(axis=0)
    area = (hi_a - lo_a) * (hi_b - lo_b)
    k = int(np.argmin(area))
    tied = bool(np.any((area == area[k]) & (angles != angles[k])))
    ca, cb = 0.5 * (lo_a[k] + hi_a[k]), 0.5 * (lo_b[k] + hi_b[k])
    ax = np.array([c[k], s[k]])
    bx = np.array([-s[k], c[k]])
    center = ca * ax + cb * bx
    la, lb = hi_a[k] - lo_a[k], hi_b[k] - lo_b[k]
    if la >= lb:
        return (center, np.array([la, lb]), _wrap_half_pi(float(angles[k]))), tied
    return (center, np.array([lb, la]), _wrap_half_pi(float(angles[k]) + np.pi / 2)), tied


def fit_box(
    points: NDArray[np.float64],
    plane: Plane,
    *,
    pixel_size: float = 0.0,
    height_quantile: float = 0.99,
    compiled: bool = True,
) -> Box:
    """Fit a rotated bounding box standing on the table plane to a segment.

    The points are projected on the plane (frame of :func:`plane_frame`); the orientation and
    footprint come from their minimum-area rectangle; the height is the ``height_quantile``
    quantile of the points' heights above the plane (a robust maximum: depth noise biases a
    plain maximum upwards). The box spans from the plane to that height.

    A depth image samples a surface at pixel centres, so the outermost samples lie on average
    half a pixel inside the object's outline: length and width are each increased by
    ``pixel_size`` (the caller passes the segment's median depth / focal length, the footprint
    of one pixel) so that the rectangle encloses the pixels' areas rather than their centres.

    Parameters
    ----------
    points : array, shape (N, 3)
        Segment points, N >= 1.
    plane : Plane
    pixel_size : float
        Metres added to length and width.
    height_quantile : float
        In (0, 1].
    compiled : bool
        The plane coordinates and the hull in the compiled kernel (the same numbers, see
        :func:`min_area_rectangle`) when it can be built; False: in numpy and Qhull.

    Returns
    -------
    Box
    """
    frame = plane_frame(plane.normal)
    origin = -plane.offset * plane.normal
    if compiled and _kernel.available():
        uv, heights = _kernel.plane_coordinates(points, origin, frame)
    else:
        compiled = False
        q = tuple(points[:, i] - origin[i] for i in range(3))
        uv = np.empty((points.shape[0], 2), dtype=np.float64)
        for j in range(2):
            uv[:, j] = rotate3(*q, frame, j)
        heights = rotate3(*q, frame, 2)
    center2, size2, angle = min_area_rectangle(uv, compiled=compiled)
    height = float(max(np.quantile(heights, height_quantile), 0.0))
    length, width = size2 + pixel_size
    ca, sa = np.cos(angle), np.sin(angle)
    axes = frame @ np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    center = origin + frame @ np.array([center2[0], center2[1], 0.5 * height])
    size = np.array([length, width, height])
    for arr in (center, size, axes):
        arr.setflags(write=False)
    return Box(center=center, yaw=angle, size=size, axes=axes)


def fold_yaw(yaw: float) -> float:
    """The yaw modulo pi/2, in (-pi/4, pi/4]: a rectangle's orientation up to its symmetry."""
    a = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    return float(np.pi / 4) if a <= -np.pi / 4 + 1e-15 else float(a)


def generic_features(
    points: NDArray[np.float64],
    colors: NDArray[np.float64],
    box: Box,
    target_hue: float,
    *,
    fold: bool = True,
) -> NDArray[np.float64]:
    """The 26 generic features, in the order of the module docstring.

    Parameters
    ----------
    points : array, shape (N, 3)
        Segment points, N >= 1.
    colors : array, shape (N, 3)
        Their colours in [0, 1].
    box : Box
    target_hue : float
        Hue of the target colour in turns; centre of the window the mean hue is written in.
    fold : bool
        Feature 3 is the yaw folded modulo pi/2 (default) or the length axis's yaw.

    Returns
    -------
    array, shape (26,)
    """
    ang = 2.0 * np.pi * rgb_to_hue(colors)
    return _generic(points, colors, box, target_hue, fold, (np.cos(ang), np.sin(ang)), None)


def _generic(
    points: NDArray[np.float64],
    colors: NDArray[np.float64],
    box: Box,
    target_hue: float,
    fold: bool,
    trig: tuple[NDArray[np.float64], NDArray[np.float64]],
    means: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """:func:`generic_features` given the cosines and sines of the colours' hue angles
    (``2 pi hue``) and, if the caller has them, the means
    ``[points.mean(axis=0), colors.mean(axis=0)]`` (shape (6,))."""
    n = points.shape[0]
    if means is None:
        means = np.concatenate([mean_rows(points), mean_rows(colors)])
    cs, sn = trig[0].mean(), trig[1].mean()
    if np.hypot(cs, sn) < 1e-9:
        mean_hue = target_hue
    else:
        mean_hue = (np.arctan2(sn, cs) / (2.0 * np.pi)) % 1.0
    mean_hue = target_hue + ((mean_hue - target_hue + 0.5) % 1.0) - 0.5
    length, width, height = (float(x) for x in box.size)
    volume = length * width * height
    area = length * width
    lo = [points[:, i].min() for i in range(3)]
    hi = [points[:, i].max() for i in range(3)]
    f = np.concatenate(
        [
            box.center,
            [fold_yaw(box.yaw) if fold else box.yaw],
            means[:3],
            lo,
            hi,
            means[3:],
            [mean_hue, float(n)],
            box.size,
            [
                volume,
                area,
                length / max(width, _MIN_WIDTH),
                area / max(volume, _MIN_VOLUME),
                volume / max(n, 1),
            ],
        ]
    )
    assert f.shape == (N_GENERIC,)
    return f
