"""The perception's fast paths give the numbers of the numpy formulations they replace, exactly.

Each test compares with ``np.array_equal`` (and the signs of zeros where they can matter), not a
tolerance: the goal keyframes are published results and a rewrite for speed must not move them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull

from keyframe_lfd.perception._arith import cross3, dot3, mean_rows, rotate3, row_sums, scratch
from keyframe_lfd.perception._checks import check_extrinsics, check_intrinsics
from keyframe_lfd.perception.cloud import (
    _normals,
    back_project_pixels,
    back_project_rays,
    camera_rays,
    grid_rays,
)
from keyframe_lfd.perception.features import _calipers, _outline, min_area_rectangle
from keyframe_lfd.perception.pipeline import _grid_pixels, _table_points
from keyframe_lfd.perception.plane import _count_inliers, fit_table_plane
from keyframe_lfd.perception.segment import (
    colour_candidates,
    colour_match,
    colour_table,
    connected_components,
    grid_components,
    hue_distance,
    rgb_to_hue,
    target_hue_saturation,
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


@pytest.mark.parametrize("k", [2, 3, 6, 9, 10])
def test_row_sums_add_row_after_row_from_a_zero(k: int) -> None:
    # row_sums's einsum against the order it stands for, one row at a time from +0.0, on
    # sums where any other order would show (magnitudes of 1e-8 to 1e8, cancellations,
    # signed zeros), contiguous arrays at any offset into a buffer
    rng = np.random.default_rng(k)
    for n in (1, 2, 3, 4, 17, 255, 1001, 4099):
        a = rng.normal(size=(n + 1, k)) * 10.0 ** rng.integers(-8, 9, size=(n + 1, k))
        a[::7] = -0.0
        a[1::5, 0] = -a[0::5, 0][: a[1::5, 0].size]
        ref = np.zeros(k)
        for row in a[1:]:
            ref = ref + row
        assert _same(row_sums(np.ascontiguousarray(a[1:])), ref)
        buf = np.empty(a.size + 1)
        view = buf[1 : 1 + n * k].reshape(n, k)  # 8 bytes past the buffer's start
        view[:] = a[1:]
        assert _same(row_sums(view), ref)
    assert _same(row_sums(np.full((5, k), -0.0)), np.zeros(k))  # from a zero: +0.0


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


def _camera(a: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    K = np.array([[30.0, 0.2, 15.5], [0.0, 31.0, 11.5], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    T[:3, 3] = [0.1, -0.2, 0.9]
    return K, T


@pytest.mark.parametrize("shape", [(24, 32), (240, 320), (241, 319)])
def test_table_points_are_back_project_pixels_of_the_grid(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0])
    K, T = _camera()
    depth = rng.uniform(0.5, 1.5, size=shape).astype(np.float32)
    rays = camera_rays(K, T, shape)
    step = max(1, int(np.ceil(np.sqrt(depth.size / 20000))))
    assert _same(grid_rays(K, T, shape, step), rays[:, ::step, ::step])
    assert grid_rays(K.copy(), T.copy(), shape, step) is grid_rays(K, T, shape, step)
    for fraction in (1.0, 0.7, 1e-4):  # the whole grid, some of it (a robot), nearly none
        valid = rng.random(shape) < fraction
        valid.ravel()[:3] = True
        rows, cols = _grid_pixels(valid)
        ref = back_project_pixels(depth.astype(np.float64), K, T, rows, cols)
        cols3 = _table_points(depth, valid, rays, K, T)
        assert all(c.flags.c_contiguous for c in cols3)
        assert _same(np.stack(cols3, axis=1), ref)


@pytest.mark.parametrize("n_pts", [3, 8, 1000, 1003, 2040, 2041, 2048, 3001])
def test_count_inliers_byte_sums_are_the_counts(n_pts: int) -> None:
    rng = np.random.default_rng(n_pts)
    sub = rng.normal(0.0, 0.01, size=(n_pts, 3))
    nrm = rng.normal(size=(70, 3)) * 0.1 + [0.0, 0.0, 1.0]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    off = rng.normal(0.0, 0.01, size=70)
    cols = tuple(np.ascontiguousarray(sub[:, i]) for i in range(3))
    ref = np.count_nonzero(
        np.abs(
            (np.multiply.outer(nrm[:, 0], cols[0]) + np.multiply.outer(nrm[:, 2], cols[2]))
            + np.multiply.outer(nrm[:, 1], cols[1])
            + off[:, None]
        )
        < 0.005,
        axis=1,
    )
    assert np.array_equal(_count_inliers(cols, nrm, off, 0.005), ref)
    assert np.array_equal(_count_inliers(cols, nrm, off, 1.0), np.full(70, n_pts))


def test_calibration_checks_remember_only_what_passed() -> None:
    K, T = _camera(0.25)
    assert _same(check_intrinsics(K), K) and _same(check_intrinsics(K), K)
    assert _same(check_extrinsics(T), T) and _same(check_extrinsics(T), T)
    out = check_intrinsics(K)
    out[0, 0] = 99.0  # a fresh array each time
    assert check_intrinsics(K)[0, 0] == 30.0
    for _ in range(2):
        with pytest.raises(ValueError, match="fx > 0"):
            check_intrinsics(np.where(np.eye(3, dtype=bool), [[-30.0], [31.0], [1.0]], K))
        bad = T.copy()
        bad[:3, :3] *= 1.01
        with pytest.raises(ValueError, match="rotation block"):
            check_extrinsics(bad)


def test_colour_table_holds_the_pixels_colours_and_hues() -> None:
    rng = np.random.default_rng(9)
    palette = rng.integers(0, 256, size=(40, 3)).astype(np.uint8)
    palette[:10] = [200, 30, 30]  # many pixels of a few colours, as a flat-shaded object
    rgb = palette[rng.integers(0, 40, size=(30, 50))]
    target = np.array([0.8, 0.15, 0.15])
    for image, scale in ((rgb, 255.0), (rgb / 255.0, 1.0)):
        for kw in ({}, {"hue_tol": 0.5, "sat_min": 0.0, "val_min": 0.0}):
            flat, key, table, hue = colour_table(image, target, **kw)
            assert np.array_equal(flat, np.flatnonzero(colour_match(image, target, **kw)))
            pixels = image.reshape(-1, 3)[flat].astype(np.float64) / scale
            assert _same(table[key], pixels)
            assert _same(hue[key], rgb_to_hue(pixels))
            if image.dtype == np.uint8 and kw:  # every pixel matches: one row per colour
                assert table.shape[0] == np.unique(pixels, axis=0).shape[0] < flat.size
    h, s = target_hue_saturation(target)
    assert (h, s) == target_hue_saturation(target.copy())
    assert _same(np.array([h]), rgb_to_hue(target)[None])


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


@pytest.mark.parametrize("seed", range(4))
def test_grid_components_of_linked_pixels_are_the_labels_of_the_graph(seed: int) -> None:
    # every neighbour within max_dist: scipy.ndimage.label's components, numbered as the graph's
    rng = np.random.default_rng(seed)
    H, W = 30, 41
    cand = rng.random((H, W)) < (0.45 + 0.05 * seed)
    cand[:, 7] = False  # touching the bounding box's edges, several components
    flat = np.flatnonzero(cand)
    points = np.column_stack([flat % W, flat // W, rng.normal(0, 0.6, flat.size)]) * 0.01
    index = np.full((H, W), -1, dtype=np.int64)
    index.ravel()[flat] = np.arange(flat.size)
    ref = _csgraph_labels(points, index, 1.0)
    labels, n = grid_components(flat, W, tuple(points.T), 1.0)
    assert n > 1 and labels.dtype == np.int64
    assert np.array_equal(labels, ref) and n == ref.max() + 1
    one = flat[flat % W > 20][:1]  # a single pixel
    labels, n = grid_components(one, W, tuple(points[: one.size].T), 1.0)
    assert np.array_equal(labels, [0]) and n == 1


@pytest.mark.parametrize("radius", [1, 2, 3])
def test_box_filter_sums_at_the_mask_do_not_depend_on_the_margin(radius: int) -> None:
    # the normals' window sums over the mask's bounding box, with a margin of zeros and over
    # the whole image: the same numbers at the mask's pixels; and _normals given the flat
    # indices is _normals given the mask
    rng = np.random.default_rng(radius)
    H, W = 40, 50
    mask = np.zeros((H, W), dtype=bool)
    mask[9:31, 12:41] = rng.random((22, 29)) < 0.8
    k = 2 * radius + 1
    values = np.where(mask, rng.normal(size=(3, H, W)) * 10.0 ** rng.integers(-3, 3), 0.0)
    rows, cols = np.nonzero(mask)
    sums = []
    for margin in (0, radius, 100):
        r0, c0 = max(rows.min() - margin, 0), max(cols.min() - margin, 0)
        r1, c1 = rows.max() + margin + 1, cols.max() + margin + 1
        box = ndimage.uniform_filter(
            values[:, r0:r1, c0:c1], size=(1, k, k), mode="constant", cval=0.0
        )
        sums.append(box[:, rows - r0, cols - c0])
    assert _same(sums[0], sums[1]) and _same(sums[0], sums[2])
    points = rng.normal(size=(rows.size, 3)) * 0.01 + [0.5, 0.0, 0.1]
    view = np.array([0.5, 0.0, 1.0])
    a = _normals(points, mask, view, radius)
    b = _normals(points, mask, view, radius, None, np.flatnonzero(mask))
    assert _same(a[0], b[0]) and np.array_equal(a[1], b[1])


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
