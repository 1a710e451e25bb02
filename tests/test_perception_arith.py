"""The perception's fast paths give the numbers of the numpy formulations they replace, exactly.

Each test compares with ``np.array_equal`` (and the signs of zeros where they can matter), not a
tolerance: the goal keyframes are published results and a rewrite for speed must not move them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull

from keyframe_lfd.perception._arith import cross3, dot3, mean_rows, rotate3, row_sums, scratch
from keyframe_lfd.perception.cloud import back_project_pixels, back_project_rays, camera_rays
from keyframe_lfd.perception.features import _calipers, _outline, min_area_rectangle
from keyframe_lfd.perception.plane import fit_table_plane
from keyframe_lfd.perception.segment import (
    colour_candidates,
    colour_match,
    connected_components,
    grid_components,
    hue_distance,
    rgb_to_hue,
)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal values, NaNs in the same places and zeros of the same sign."""
    a, b = np.asarray(a), np.asarray(b)
    return (
        a.shape == b.shape
        and np.array_equal(a, b, equal_nan=True)
        and np.array_equal(np.signbit(a), np.signbit(b))
    )


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 17, 1000, 6001])
def test_dot3_rotate3_cross3_match_einsum_and_cross(n: int) -> None:
    rng = np.random.default_rng(n)
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    a[::3] = -0.0  # signed zeros: einsum's sums start from +0.0
    F = rng.normal(size=(3, 3))
    assert _same(dot3(*a.T, *b.T), np.einsum("ij,ij->i", a, b))
    m = rng.normal(size=3)  # one operand broadcast, as the VFH's mean normal
    assert _same(dot3(*m, *b.T), np.einsum("ij,ij->i", np.broadcast_to(m, b.shape), b))
    for j in range(3):
        assert _same(rotate3(*a.T, F, j), np.einsum("ni,ij->nj", a, F)[:, j])
    assert _same(np.stack(cross3(tuple(a.T), tuple(b.T)), axis=1), np.cross(a, b))


@pytest.mark.parametrize("n", [1, 2, 7, 4096, 4097, 17001])
def test_row_sums_and_mean_rows_match_einsum_and_mean(n: int) -> None:
    rng = np.random.default_rng(n)
    q = rng.normal(size=(n, 3)) * rng.uniform(1e-3, 10.0)
    prod = np.stack([q[:, i] * q[:, j] for i in range(3) for j in range(3)], axis=1)
    assert _same(row_sums(prod).reshape(3, 3), np.einsum("ni,nj->ij", q, q))
    assert _same(mean_rows(q), q.mean(axis=0))
    zeros = np.full((n, 2), -0.0)  # a sum of -0.0 terms is -0.0 for mean, +0.0 from a zero
    assert _same(mean_rows(zeros), zeros.mean(axis=0))
    assert _same(mean_rows(q[:, ::2]), q[:, ::2].mean(axis=0))  # not C-ordered


def test_scratch_reuses_and_grows() -> None:
    a = scratch("test_buffer", (4, 5))
    a[:] = 1.0
    b = scratch("test_buffer", (2, 3))
    assert b.shape == (2, 3) and np.shares_memory(a, b)
    c = scratch("test_buffer", (50, 50))
    assert c.shape == (50, 50)


def test_camera_rays_back_project_as_back_project_pixels() -> None:
    rng = np.random.default_rng(3)
    H, W = 24, 32
    K = np.array([[30.0, 0.2, 15.5], [0.0, 31.0, 11.5], [0.0, 0.0, 1.0]])
    a = 0.3
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    T[:3, 3] = [0.1, -0.2, 0.9]
    depth = rng.uniform(0.5, 1.5, size=(H, W)).astype(np.float32)
    rays = camera_rays(K, T, (H, W))
    assert camera_rays(K.copy(), T.copy(), (H, W)) is rays  # once per camera
    mask = rng.random((H, W)) < 0.4
    rows, cols = np.nonzero(mask)
    ref = back_project_pixels(depth.astype(np.float64), K, T, rows, cols)
    assert _same(back_project_rays(rays, T[:3, 3], depth, mask), ref)
    assert _same(back_project_rays(rays, T[:3, 3], depth, np.flatnonzero(mask)), ref)


def test_colour_candidates_match_colour_match_on_every_uint8_colour() -> None:
    levels = np.arange(0, 256, 3, dtype=np.uint8)
    rgb = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    target = np.array([0.8, 0.15, 0.15])
    for sat_min, val_min, hue_tol in ((0.2, 0.08, 0.06), (0.5, 0.3, 0.2), (0.0, 0.0, 0.5)):
        kw = {"sat_min": sat_min, "val_min": val_min, "hue_tol": hue_tol}
        flat, hue = colour_candidates(rgb, target, **kw)
        # the float32 rule and hue test as colour_match wrote them before its integer table
        r, g, b = (rgb[..., i] for i in range(3))
        mx = np.maximum(np.maximum(r, g), b).astype(np.float32)
        mn = np.minimum(np.minimum(r, g), b).astype(np.float32)
        ok = (mx >= np.float32(val_min * 255.0)) & ((mx - mn) >= np.float32(sat_min) * mx)
        h_all = rgb_to_hue(rgb.astype(np.float64) / 255.0)
        ok &= hue_distance(h_all, float(rgb_to_hue(target))) <= hue_tol
        assert np.array_equal(flat, np.flatnonzero(ok))
        assert _same(hue, h_all.ravel()[flat])
        assert np.array_equal(colour_match(rgb, target, **kw), ok)


def _csgraph_labels(points: np.ndarray, index: np.ndarray, max_dist: float) -> np.ndarray:
    """The components as connected_components first computed them (a COO graph)."""
    src, dst = [], []
    for a, b in ((index[:, :-1], index[:, 1:]), (index[:-1, :], index[1:, :])):
        both = (a >= 0) & (b >= 0)
        i, j = a[both], b[both]
        diff = points[i] - points[j]
        close = np.einsum("ij,ij->i", diff, diff) < max_dist**2
        src.append(i[close])
        dst.append(j[close])
    i, j = np.concatenate(src), np.concatenate(dst)
    M = points.shape[0]
    graph = sparse.coo_matrix((np.ones(i.size, dtype=np.int8), (i, j)), shape=(M, M)).tocsr()
    return csgraph.connected_components(graph, directed=False)[1]


@pytest.mark.parametrize("seed", range(4))
def test_grid_components_match_the_graph_of_the_index_image(seed: int) -> None:
    rng = np.random.default_rng(seed)
    H, W = 30, 41
    cand = rng.random((H, W)) < 0.6
    flat = np.flatnonzero(cand)
    points = np.column_stack([flat % W, flat // W, rng.normal(0, 0.6, flat.size)]) * 0.01
    index = np.full((H, W), -1, dtype=np.int64)
    index.ravel()[flat] = np.arange(flat.size)
    ref = _csgraph_labels(points, index, 0.015)
    labels, n = connected_components(points, index, 0.015)
    assert np.array_equal(labels, ref) and n == ref.max() + 1
    labels, n = grid_components(flat, W, tuple(points.T), 0.015)
    assert np.array_equal(labels, ref) and n == ref.max() + 1


def _rectangle_of_all_points(uv: np.ndarray) -> tuple:
    """min_area_rectangle's rotating calipers over Qhull's hull of every point."""
    hull = uv[ConvexHull(uv).vertices]
    edges = np.roll(hull, -1, axis=0) - hull
    return _calipers(hull, np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2))[0]


@pytest.mark.parametrize("seed", range(6))
def test_min_area_rectangle_of_the_outline_is_that_of_all_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(300, 5000))
    if seed % 3 == 0:  # a disc (the bowl from above)
        r, t = np.sqrt(rng.uniform(0, 1, n)) * 0.05, rng.uniform(0, 2 * np.pi, n)
        uv = np.column_stack([r * np.cos(t), r * np.sin(t)])
    elif seed % 3 == 1:  # a rotated pixel grid with noise (the box from above)
        k = int(math.sqrt(n))
        g = np.arange(k) * 0.001
        uv = np.array(np.meshgrid(g, 0.6 * g)).reshape(2, -1).T + rng.normal(0, 1e-5, (k * k, 2))
        a = rng.uniform(0, np.pi)
        uv = uv @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T
    else:  # an exact grid: collinear points on every side
        k = int(math.sqrt(n))
        g = np.arange(k) * 0.002
        uv = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    keep = _outline(uv)
    assert keep is not None and keep.sum() < uv.shape[0]
    hull_all = set(ConvexHull(uv).vertices.tolist())
    assert hull_all <= set(np.flatnonzero(keep).tolist())  # no vertex left out
    centre, size, angle = min_area_rectangle(uv)
    ref = _rectangle_of_all_points(uv)
    assert _same(centre, ref[0]) and _same(size, ref[1]) and angle == ref[2]


def test_plane_refit_on_the_same_inliers_is_skipped_not_changed() -> None:
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(-0.4, 0.4, (2, 5000)).T, rng.normal(0.02, 0.0005, 5000)])
    pts[:400, 2] += rng.uniform(0.02, 0.1, 400)  # objects on the table
    plane = fit_table_plane(pts, np.array([0.0, 0.0, 1.0]))
    # the refinement written out: twice, total least squares on the inliers of the last plane
    rng2 = np.random.default_rng(0)
    sub = pts[rng2.integers(0, pts.shape[0], size=1000)]
    idx = rng2.integers(0, 1000, size=(128, 3))
    a, b, c = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    length = np.linalg.norm(nrm, axis=1)
    good = length > 1e-12
    nrm, a = nrm[good] / length[good, None], a[good]
    keep = np.abs(nrm[:, 2]) >= np.cos(np.deg2rad(30.0)) - 1e-12
    nrm, a = nrm[keep], a[keep]
    off = -np.einsum("ij,ij->i", nrm, a)
    best = np.argmax((np.abs(np.einsum("ni,ki->nk", sub, nrm) + off) < 0.005).sum(axis=0))
    n, d = nrm[best], off[best]
    for _ in range(2):
        inl = pts[np.abs(pts[:, 0] * n[0] + pts[:, 1] * n[1] + pts[:, 2] * n[2] + d) < 0.005]
        centre = inl.mean(axis=0)
        n = np.linalg.eigh(np.einsum("ni,nj->ij", inl - centre, inl - centre))[1][:, 0]
        d = float(-n @ centre)
    if n[2] + d < 0.0:
        n, d = -n, -d
    assert _same(plane.normal, n) and plane.offset == d
