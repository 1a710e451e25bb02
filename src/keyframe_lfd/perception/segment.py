"""Colour segmentation: connected components of the pixels that match a known target colour.

Two 4-neighbouring pixels belong to one segment when both match the target colour and their 3-D
points are closer than a distance threshold; segments are the connected components of that
pixel graph. This is not the method the paper cites: Trevor et al. (2013), its reference [10],
find spatial clusters of *similar* colour (neighbours compared with each other, no colour given)
in an organised cloud. Here the colour of the object is given (``target_rgb``), which is simpler
and, in a scene with one object of a solid colour (the paper's assumption 2), picks the same
segment.

Colour rule (robust to brightness)
----------------------------------
Shading by lighting scales a surface's RGB (and specular highlights add white), which leaves
HSV hue unchanged and saturation unchanged or lower. A pixel therefore *matches* the target
colour ``target_rgb`` when

- its HSV saturation is at least ``sat_min`` (default 0.2): hue is meaningless for greys, so the
  white/grey/black robot arm and a grey table never match;
- its HSV value (max of R, G, B) is at least ``val_min`` (default 0.08): very dark pixels have
  noisy hue;
- the circular distance between its hue and the target's hue, in turns (1 = 360 deg), is at
  most ``hue_tol`` (default 0.06, about 22 deg).

The target colour itself must have saturation of at least ``sat_min`` (else ``ValueError``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from . import _kernel
from ._arith import dot3, rotate3, scratch
from .plane import Plane, plane_frame

__all__ = [
    "Segment",
    "colour_match",
    "connected_components",
    "hue_distance",
    "rgb_to_hsv",
    "rgb_to_hue",
    "select_segment",
]


def rgb_to_hsv(
    rgb: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """HSV of RGB colours.

    Parameters
    ----------
    rgb : array, shape (..., 3)
        Colours in [0, 1].

    Returns
    -------
    hue, saturation, value : arrays, shape (...)
        Hue in turns, [0, 1) (0 red, 1/3 green, 2/3 blue; 0 for greys), saturation and value in
        [0, 1].
    """
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx = np.maximum(np.maximum(r, g), b)
    delta = mx - np.minimum(np.minimum(r, g), b)
    s = np.where(mx > 0.0, delta / np.where(mx > 0.0, mx, 1.0), 0.0)
    return _hue(r, g, b, mx, delta), s, mx


def rgb_to_hue(rgb: NDArray[np.float64]) -> NDArray[np.float64]:
    """The hue of :func:`rgb_to_hsv` alone (the same numbers), shape (...), in turns."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx = np.maximum(np.maximum(r, g), b)
    return _hue(r, g, b, mx, mx - np.minimum(np.minimum(r, g), b))


def _hue(
    r: NDArray[np.float64],
    g: NDArray[np.float64],
    b: NDArray[np.float64],
    mx: NDArray[np.float64],
    delta: NDArray[np.float64],
) -> NDArray[np.float64]:
    return _hue_turns(r, g, b, mx, delta) % 1.0


def _hue_turns(
    r: NDArray[np.float64],
    g: NDArray[np.float64],
    b: NDArray[np.float64],
    mx: NDArray[np.float64],
    delta: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The hue of finite colours in [0, 1) (the ``% 1.0`` of :func:`_hue` changes none)."""
    safe = np.where(delta > 0.0, delta, 1.0)
    h = np.where(
        mx == r,
        ((g - b) / safe) % 6.0,
        np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0),
    )
    return np.where(delta > 0.0, h / 6.0, 0.0)


def target_hue_saturation(target_rgb: NDArray[np.float64]) -> tuple[float, float]:
    """The HSV hue and saturation of one colour (shape (3,), in [0, 1]), by :func:`rgb_to_hsv`
    (kept for recent colours: a target keeps its colour from frame to frame)."""
    t = np.asarray(target_rgb, dtype=np.float64)
    if t.shape != (3,):
        h, s, _ = rgb_to_hsv(t)
        return h, s  # type: ignore[return-value]
    return _hue_saturation(t.tobytes())


@lru_cache(maxsize=16)
def _hue_saturation(rgb_bytes: bytes) -> tuple[float, float]:
    h, s, _ = rgb_to_hsv(np.frombuffer(rgb_bytes, dtype=np.float64))
    return float(h), float(s)


def hue_distance(h1: NDArray[np.float64] | float, h2: float) -> NDArray[np.float64]:
    """Circular distance between hues in turns, in [0, 1/2]."""
    d = np.abs(np.asarray(h1) - h2) % 1.0
    return np.minimum(d, 1.0 - d)


def colour_match(
    rgb: NDArray[np.uint8] | NDArray[np.float64],
    target_rgb: NDArray[np.float64],
    *,
    hue_tol: float = 0.06,
    sat_min: float = 0.2,
    val_min: float = 0.08,
    where: NDArray[np.bool_] | None = None,
) -> NDArray[np.bool_]:
    """Pixels whose colour matches ``target_rgb`` by the module's hue/saturation rule.

    Parameters
    ----------
    rgb : array, shape (H, W, 3)
        ``uint8`` colours (0..255) or floats in [0, 1].
    target_rgb : array, shape (3,)
        Nominal colour of the target in [0, 1].
    hue_tol, sat_min, val_min : float
        Thresholds of the rule (see the module docstring).
    where : array, shape (H, W), bool, optional
        Only these pixels are considered (the others are False); saves time.

    Returns
    -------
    array, shape (H, W), bool

    Raises
    ------
    ValueError
        If the target colour is too grey (saturation < ``sat_min``) to be matched by hue.
    """
    flat, _ = colour_candidates(
        rgb, target_rgb, hue_tol=hue_tol, sat_min=sat_min, val_min=val_min, where=where
    )
    out = np.zeros(rgb.shape[:2], dtype=bool)
    out.ravel()[flat] = True
    return out


def colour_candidates(
    rgb: NDArray[np.uint8] | NDArray[np.float64],
    target_rgb: NDArray[np.float64],
    *,
    hue_tol: float = 0.06,
    sat_min: float = 0.2,
    val_min: float = 0.08,
    where: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`colour_match` as the flat (row-major) indices of its pixels, increasing, with their
    hues (``rgb_to_hue`` of their colours in [0, 1]).

    Raises
    ------
    ValueError
        As :func:`colour_match`.
    """
    flat, key, _, hue = colour_table(
        rgb, target_rgb, hue_tol=hue_tol, sat_min=sat_min, val_min=val_min, where=where
    )
    return flat, hue[key]


def colour_table(
    rgb: NDArray[np.uint8] | NDArray[np.float64],
    target_rgb: NDArray[np.float64],
    *,
    hue_tol: float = 0.06,
    sat_min: float = 0.2,
    val_min: float = 0.08,
    where: NDArray[np.bool_] | None = None,
    compiled: bool = False,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`colour_candidates` with the colours: the flat indices of the matching pixels, and
    for each its row ``key`` in a table of colours in [0, 1] (shape (U, 3)) and of their hues
    (shape (U,)). A ``uint8`` image's table holds each distinct colour of the pixels once
    (the same numbers per pixel, computed once per colour); a float image's, each pixel's.
    ``compiled``: a ``uint8`` image's saturation test and colour table in the kernel (the same
    pixels and table) when it can be built.

    Raises
    ------
    ValueError
        As :func:`colour_match`.
    """
    th, ts = target_hue_saturation(target_rgb)
    if ts < sat_min:
        raise ValueError(
            f"target_rgb: expected a coloured target (HSV saturation >= sat_min = {sat_min:g}), "
            f"got {np.round(target_rgb, 3).tolist()} with saturation {float(ts):.3f}"
        )
    if rgb.dtype == np.uint8 and compiled and _kernel.available():
        flat, key, codes = _kernel.colour_keys(rgb, sat_min, val_min, where)
        if codes is None:  # many colours: sorted here
            code = rgb.reshape(-1, 3)[flat].astype(np.int32)
            key, codes = _colour_keys(code[:, 0] << 16 | code[:, 1] << 8 | code[:, 2])
        c = [((codes >> s) & 255).astype(np.float64) / 255.0 for s in (16, 8, 0)]
    elif rgb.dtype == np.uint8:
        flat, planes = _saturated(rgb, sat_min, val_min, where)
        picked = [planes[i][flat] for i in range(3)]
        code = picked[0].astype(np.int32) << 16
        code |= picked[1].astype(np.int32) << 8
        code |= picked[2]
        key, codes = _colour_keys(code)
        c = [((codes >> s) & 255).astype(np.float64) / 255.0 for s in (16, 8, 0)]
    else:
        flat, planes = _saturated(rgb, sat_min, val_min, where)
        key = np.arange(flat.size)
        c = [planes[i][flat].astype(np.float64) for i in range(3)]
    mx = np.maximum(np.maximum(c[0], c[1]), c[2])
    # the hues in [0, 1) before _hue's (here idle) "% 1.0"; hue_distance(h, th) <= hue_tol
    # likewise without its "% 1.0"
    h = _hue_turns(c[0], c[1], c[2], mx, mx - np.minimum(np.minimum(c[0], c[1]), c[2]))
    d = np.abs(h - float(th))
    keep = (np.minimum(d, 1.0 - d) <= hue_tol)[key]
    table = np.empty((h.size, 3), dtype=np.float64)
    for i in range(3):
        table[:, i] = c[i]
    return flat[keep], key[keep], table, h


def _colour_keys(code: NDArray[np.int32]) -> tuple[NDArray[np.intp], NDArray[np.int32]]:
    """Each pixel's row (shape (M,)) in the increasing table of the distinct 24-bit colour
    codes ``code`` holds (shape (U,))."""
    ordered = np.sort(code)
    first = np.ones(ordered.size, dtype=bool)
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    codes = ordered[first]
    return np.searchsorted(codes, code), codes


def _saturated(
    rgb: NDArray[np.uint8] | NDArray[np.float64],
    sat_min: float,
    val_min: float,
    where: NDArray[np.bool_] | None,
) -> tuple[NDArray[np.intp], NDArray]:
    """The flat indices of the pixels (of ``where``) that pass the saturation and value tests,
    and the image's channels as planes of shape (3, H W) (a ``uint8`` image's lent scratch)."""
    scale = 255.0 if rgb.dtype == np.uint8 else 1.0
    # saturation (mx - mn) / mx >= sat_min and value mx >= val_min in float32, without
    # dividing; on uint8, on the channels as contiguous planes (one transposing copy, then
    # SIMD loops: faster than the interleaved channels)
    if rgb.dtype == np.uint8:
        planes = scratch("colour_planes", (3, rgb.shape[0] * rgb.shape[1]), np.uint8)
        np.copyto(planes, rgb.reshape(-1, 3).T)
        r, g, b = planes
        mx = np.maximum(np.maximum(r, g), b)
        delta = mx - np.minimum(np.minimum(r, g), b)  # exact in uint8, so in float32
        mx = mx.astype(np.float32)
    else:
        planes = rgb.reshape(-1, 3).T
        r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
        mx = np.maximum(np.maximum(r, g), b).astype(np.float32).reshape(-1)
        delta = mx - np.minimum(np.minimum(r, g), b).astype(np.float32).reshape(-1)
    out = mx >= np.float32(val_min * scale)
    out &= delta >= np.float32(sat_min) * mx
    if where is not None:
        out &= where.reshape(-1)
    return np.flatnonzero(out), planes


def connected_components(
    points: NDArray[np.float64], index: NDArray[np.int64], max_dist: float
) -> tuple[NDArray[np.int64], int]:
    """Connected components of candidate pixels over the organised cloud.

    Two 4-neighbouring candidate pixels are linked when their 3-D points are less than
    ``max_dist`` apart.

    Parameters
    ----------
    points : array, shape (M, 3)
        Points of the M candidate pixels.
    index : array, shape (H, W), int
        ``index[v, u]`` is the row of pixel (v, u) in ``points``, or -1 if it is no candidate.
    max_dist : float
        Largest 3-D distance between linked neighbours, metres.

    Returns
    -------
    labels : array, shape (M,), int
        Component of each candidate, 0..n-1.
    n : int
        Number of components.
    """
    M = points.shape[0]
    if M == 0:
        return np.zeros(0, dtype=np.int64), 0
    d2 = max_dist * max_dist
    nbr = np.full((M, 2), -1, dtype=np.int64)
    for k, (a, b) in enumerate(((index[:, :-1], index[:, 1:]), (index[:-1, :], index[1:, :]))):
        both = (a >= 0) & (b >= 0)
        i, j = a[both], b[both]
        diff = [points[i, c] - points[j, c] for c in range(3)]
        close = dot3(*diff, *diff) < d2
        nbr[i[close], k] = j[close]
    return _label(nbr)


def grid_components(
    flat: NDArray[np.intp],
    width: int,
    xyz: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    max_dist: float,
    compiled: bool = False,
) -> tuple[NDArray[np.int64], int]:
    """:func:`connected_components` of pixels given by increasing flat (row-major) indices into
    an image ``width`` pixels wide, their points by coordinate columns ``xyz``.

    ``compiled``: by union-find in the kernel (:mod:`~keyframe_lfd.perception._kernel`, the same
    links and numbering) when it can be built. Else, when every pair of 4-neighbouring pixels
    is linked (the usual case), the components are those of the pixels' 4-connectivity:
    ``scipy.ndimage.label`` of their bounding box, which numbers them in row-major order of
    their first pixel, as the graph search does."""
    M = flat.size
    if M == 0:
        return np.zeros(0, dtype=np.int64), 0
    if compiled and _kernel.available():
        return _kernel.components(flat, width, xyz, max_dist)
    d2 = max_dist * max_dist
    row, col = np.divmod(flat, width)
    r0, c0, c1 = int(row[0]), int(col.min()), int(col.max())
    h, w = int(row[-1]) - r0 + 1, c1 - c0 + 1
    at = (row - r0) * w + (col - c0)  # in the bounding box, in the same order
    index = np.full(h * w + w, -1, dtype=np.intp)  # a row of padding below
    index[at] = np.arange(M)
    # right neighbours are the next candidates (not across a row's end); the ones below are
    # read from the index image
    right = np.flatnonzero((flat[1:] - flat[:-1] == 1) & (col[1:] != 0))
    below_of = index[at + w]
    below = np.flatnonzero(below_of >= 0)
    pairs = ((right, right + 1), (below, below_of[below]))
    # each candidate against the next one (contiguous, no gathers), kept for the right pairs
    diff = [c[:-1] - c[1:] for c in xyz]
    close = [(dot3(*diff, *diff) < d2)[right]]
    i, j = pairs[1]
    diff = [c[i] - c[j] for c in xyz]
    close.append(dot3(*diff, *diff) < d2)
    if all(bool(k.all()) for k in close):
        image, n = ndimage.label(index[: h * w].reshape(h, w) >= 0)
        labels = image.ravel()[at].astype(np.int64)
        labels -= 1
        return labels, int(n)
    nbr = np.full((M, 2), -1, dtype=np.int64)
    for k, ((i, j), ok) in enumerate(zip(pairs, close, strict=True)):
        nbr[i[ok], k] = j[ok]
    return _label(nbr)


def _label(nbr: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """Components of the undirected graph whose node ``k`` links to ``nbr[k]`` (-1: none),
    numbered by their first node, as ``csgraph.connected_components`` numbers them."""
    M = nbr.shape[0]
    linked = nbr >= 0
    indptr = np.zeros(M + 1, dtype=np.int32)
    np.cumsum(linked[:, 0].astype(np.int32) + linked[:, 1], out=indptr[1:])
    indices = nbr[linked].astype(np.int32)
    graph = sparse.csr_matrix((np.ones(indices.size), indices, indptr), shape=(M, M))
    n, comp = csgraph.connected_components(graph, directed=False)
    return comp.astype(np.int64), int(n)


@dataclass(frozen=True)
class Segment:
    """The chosen component and a summary of the candidates it was chosen from.

    Attributes
    ----------
    label : int
        The chosen component (index into the labels of :func:`connected_components`).
    n_components : int
        Colour-matching components above the table.
    sizes : tuple of int
        Pixel counts of all components, largest first.
    """

    label: int
    n_components: int
    sizes: tuple[int, ...]


def select_segment(
    labels: NDArray[np.int64],
    n: int,
    points: NDArray[np.float64],
    plane: Plane,
    *,
    min_points: int = 30,
    extent_range: tuple[float, float] = (0.02, 0.6),
) -> Segment:
    """Choose the target among the components by the size prior.

    A component is plausible when it has at least ``min_points`` pixels and the diagonal of its
    axis-aligned extent in the table plane lies within ``extent_range`` (metres). The plausible
    component with the most pixels is the target.

    Parameters
    ----------
    labels : array, shape (M,), int
        Output of :func:`connected_components`.
    n : int
        Number of components.
    points : array, shape (M, 3)
        Candidate points.
    plane : Plane
    min_points : int
    extent_range : (float, float)

    Returns
    -------
    Segment

    Raises
    ------
    ValueError
        If no component is plausible; the message lists what was found.
    """
    return select_component(
        labels,
        n,
        (points[:, 0], points[:, 1], points[:, 2]),
        plane,
        min_points=min_points,
        extent_range=extent_range,
    )


def select_component(
    labels: NDArray[np.int64],
    n: int,
    xyz: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    plane: Plane,
    *,
    min_points: int = 30,
    extent_range: tuple[float, float] = (0.02, 0.6),
) -> Segment:
    """:func:`select_segment` of candidate points given by their coordinate columns ``xyz``.

    Raises
    ------
    ValueError
        As :func:`select_segment`.
    """
    if n == 0:
        raise ValueError(
            "no object of the target colour: expected a segment of matching colour above the "
            "table, got no matching pixels (check target_rgb, hue_tol, sat_min)"
        )
    counts = np.bincount(labels, minlength=n)
    frame = plane_frame(plane.normal)
    u, v = rotate3(*xyz, frame, 0), rotate3(*xyz, frame, 1)
    if n == 1:
        umin, umax = u.min(keepdims=True), u.max(keepdims=True)
        vmin, vmax = v.min(keepdims=True), v.max(keepdims=True)
    else:  # per-component extremes: points grouped by label (every label 0..n-1 has points)
        order = np.argsort(labels, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        u, v = u[order], v[order]
        umin, umax = np.minimum.reduceat(u, starts), np.maximum.reduceat(u, starts)
        vmin, vmax = np.minimum.reduceat(v, starts), np.maximum.reduceat(v, starts)
    extent = np.hypot(umax - umin, vmax - vmin)
    lo, hi = extent_range
    plausible = (counts >= min_points) & (extent >= lo) & (extent <= hi)
    order = np.argsort(-counts, kind="stable")
    sizes = tuple(int(c) for c in counts[order])
    if not plausible.any():
        top = ", ".join(f"{int(counts[k])} px / {extent[k] * 100:.1f} cm" for k in order[:5])
        raise ValueError(
            "no plausible object of the target colour: expected a segment with >= "
            f"{min_points} pixels and extent in [{lo:g}, {hi:g}] m, got {n} component(s) "
            f"(largest: {top})"
        )
    best = int(np.argmax(np.where(plausible, counts, -1)))
    return Segment(label=best, n_components=n, sizes=sizes)
