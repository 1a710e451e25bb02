"""Perception's compiled kernel (:mod:`keyframe_lfd.perception._kernel`) against the numpy stages.

The kernel's stages must give the numpy stages' numbers bit for bit (tolerance 0, zeros of the
same sign): on rendered frames (the simulation's overhead camera with and without the robot's
self-filter, and the ray-cast frames of ``test_perception``), and stage by stage on random
inputs. The stages are also checked against independent computations (Qhull's hull, a
per-pixel PCA, a breadth-first search), and the build and its fallback are tested.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
from collections import deque

import numpy as np
import pytest
from scipy.spatial import ConvexHull

import test_perception as tp
from keyframe_lfd import _cbuild
from keyframe_lfd.perception import _kernel, fit_box, min_area_rectangle, vfh
from keyframe_lfd.perception._arith import mean_rows
from keyframe_lfd.perception.cloud import _normals as normals_of
from keyframe_lfd.perception.cloud import estimate_normals
from keyframe_lfd.perception.pipeline import Percept, PerceptionConfig, run_pipeline
from keyframe_lfd.perception.plane import (
    Plane,
    _count_inliers,
    fit_table_plane,
    row_sums,
)
from keyframe_lfd.perception.segment import colour_table, grid_components

FIELDS = [f.name for f in dataclasses.fields(Percept)]


def assert_identical(a: np.ndarray, b: np.ndarray, what: str = "") -> None:
    """Equal bit for bit: tolerance 0, NaN where NaN, zeros of the same sign."""
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_array_equal(a, b, err_msg=what, strict=True)
    if a.dtype.kind == "f":
        np.testing.assert_array_equal(np.signbit(a), np.signbit(b), err_msg=f"{what}: signs")


def assert_same_percept(a: Percept | str, b: Percept | str, what: str) -> None:
    if isinstance(a, str) or isinstance(b, str):
        assert a == b, what  # the same refusal
        return
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, float):
            assert x == y and math.copysign(1, x) == math.copysign(1, y), f"{what}: {name}"
        else:
            assert_identical(x, y, f"{what}: {name}")


def both(frame, target, cfg: PerceptionConfig, mask=None) -> tuple[Percept | str, Percept | str]:
    out = []
    for compiled in (False, True):
        try:
            out.append(
                run_pipeline(
                    frame.rgb,
                    frame.depth,
                    frame.K,
                    frame.T_cam,
                    target,
                    dataclasses.replace(cfg, compiled=compiled),
                    exclude_mask=mask,
                )
            )
        except ValueError as exc:
            out.append(str(exc))
    return out[0], out[1]


# ---------------------------------------------------------------------------- rendered frames
@pytest.fixture(scope="module")
def sim_frames() -> list[tuple[str, object, np.ndarray]]:
    """The overhead frames of a reset and of every keyframe of a teacher's execution, of each
    skill, with the robot's conditions (the self-filter's robot mask)."""
    from keyframe_lfd.geometry import to_robot_frame
    from keyframe_lfd.run import ROBOT
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim import teacher as T

    out = []
    for skill in ("close-box", "pour"):
        env = make_env(skill, **ROBOT.env())
        try:
            rng = np.random.default_rng(50)
            for kind in ("good", "bad"):
                kf = T.demo_keyframes(skill, kind, rng)[kind == "bad"]
                start = env.reset(rng)
                out.append((f"{skill} {kind} reset", env.render_overhead(), env.target_rgb))
                ex = env.execute(to_robot_frame(kf, start), record_frames=True)
                for k, frame in enumerate(ex.info["frames"]):
                    out.append((f"{skill} {kind} keyframe {k}", frame, env.target_rgb))
        finally:
            env.close()
    return out


def test_the_kernel_is_built_here() -> None:
    # make install builds it; the tests must not pass on the numpy fallback alone
    assert _kernel.available()


@pytest.mark.parametrize(
    "cfg",
    [
        PerceptionConfig(),
        PerceptionConfig(normal_radius=1, seed=3),
        PerceptionConfig(normal_radius=3, plane_iterations=64, plane_threshold=0.003),
    ],
    ids=["default", "radius-1", "radius-3"],
)
def test_simulated_frames_give_the_numpy_stages_numbers(sim_frames, cfg) -> None:
    seen = 0
    for label, frame, target in sim_frames:
        for mask in (None, frame.robot_mask):
            a, b = both(frame, np.asarray(target), cfg, mask)
            assert_same_percept(a, b, label)
            seen += not isinstance(a, str)
    assert seen >= 10


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ray_cast_frames_give_the_numpy_stages_numbers(seed: int) -> None:
    # noisy depth (links cut between neighbours), a distractor, boxes and a bowl
    box = dataclasses.replace(tp.BOX, yaw=math.radians(25.0 + 31.0 * seed))
    for objects, target in (([box, tp.DISTRACTOR], tp.RED), ([tp.BOWL, tp.DISTRACTOR], tp.BLUE)):
        frame = tp.render(objects, seed=seed, depth_noise=0.001 * (1 + seed))
        depths = (frame.depth, frame.depth.astype(np.float32), frame.depth.astype(np.float16))
        for depth in depths:  # the candidates in C from float32 and float64, numpy's else
            frame = dataclasses.replace(frame, depth=depth)
            for cfg in (
                PerceptionConfig(),
                PerceptionConfig(fold_yaw=False, max_neighbor_dist=0.01),
            ):
                a, b = both(frame, target, cfg)
                assert not isinstance(a, str)
                assert_same_percept(a, b, f"seed {seed}, {depth.dtype}")


def test_the_baseline_build_gives_the_same_numbers(sim_frames, tmp_path, monkeypatch) -> None:
    # the loops built per instruction set (avx512f, avx2 where the machine has them) against
    # the baseline build alone
    path = _cbuild.build(
        _kernel._SOURCE,
        tmp_path / "baseline.so",
        (*_kernel._FLAGS, "-DKP_NO_CLONES"),
        what="test",
        after=["-lm"],
    )
    cfg = PerceptionConfig()
    frames = sim_frames[:6]
    clones = [run_pipeline(f.rgb, f.depth, f.K, f.T_cam, t, cfg) for _, f, t in frames]
    monkeypatch.setattr(_kernel, "_LIB", _kernel._declare(ctypes.CDLL(str(path))))
    for (label, f, t), a in zip(frames, clones, strict=True):
        assert_same_percept(a, run_pipeline(f.rgb, f.depth, f.K, f.T_cam, t, cfg), label)


# ----------------------------------------------------------------------- stage by stage: plane
def _table(rng: np.random.Generator, n: int, outliers: float) -> np.ndarray:
    tilt = rng.normal(0.0, 0.05, 2)
    xy = rng.uniform(-0.5, 0.5, (n, 2))
    z = 0.02 + xy @ tilt + rng.normal(0.0, 0.001, n)
    pts = np.column_stack([xy, z])
    bad = rng.random(n) < outliers
    pts[bad, 2] += rng.uniform(0.01, 0.2, int(bad.sum()))
    return pts


@pytest.mark.parametrize("seed", range(6))
def test_ransac_picks_numpys_hypothesis(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = _table(rng, int(rng.integers(50, 3000)), 0.3)
    cols = tuple(np.ascontiguousarray(pts[:, i]) for i in range(3))
    nrm = rng.normal(size=(int(rng.integers(1, 200)), 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[: len(nrm) // 4] = [0.0, 0.0, 1.0]  # ties: the first wins
    off = -rng.uniform(0.0, 0.05, len(nrm))
    for thr in (0.0, 0.002, 0.05):
        counts = _count_inliers(cols, nrm, off, thr)
        assert _kernel.ransac_best(cols, nrm, off, thr) == int(np.argmax(counts))


@pytest.mark.parametrize("seed", range(6))
def test_plane_tests_and_sums_are_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = _table(rng, int(rng.integers(3, 5000)), 0.2)
    cols = tuple(np.ascontiguousarray(pts[:, i]) for i in range(3))
    n, d = np.array([0.01, -0.02, 1.0]) / np.linalg.norm([0.01, -0.02, 1.0]), -0.02
    near, count = _kernel.plane_near(cols, n, d, 0.004)
    r = cols[0] * n[0]
    r += cols[1] * n[1]
    r += cols[2] * n[2]
    r += d
    assert_identical(near, np.abs(r) < 0.004)
    assert count == int(np.count_nonzero(near))
    keep = near if count else np.ones(len(pts), dtype=bool)
    centre, sums = _kernel.plane_moments(cols, keep)
    rows = np.ascontiguousarray(pts[keep])
    assert_identical(centre, mean_rows(rows))  # plane._refine's mean
    q = rows - centre
    prod = np.column_stack(
        [q[:, a] * q[:, b] for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    )
    assert_identical(sums, row_sums(np.ascontiguousarray(prod)))


@pytest.mark.parametrize("seed", range(8))
def test_table_plane_is_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = _table(rng, int(rng.integers(3, 20000)), float(rng.uniform(0.0, 0.6)))
    view = np.array([0.0, 0.0, 1.0])
    for kw in ({}, {"threshold": 0.002, "n_iter": 64}, {"seed": 7, "n_sample": 200}):
        a = fit_table_plane(pts, view, compiled=False, **kw)
        b = fit_table_plane(pts, view, compiled=True, **kw)
        assert_identical(a.normal, b.normal)
        assert a.offset == b.offset and a.inlier_fraction == b.inlier_fraction


# ---------------------------------------------------------------------- stage by stage: colour
@pytest.mark.parametrize("seed", range(6))
def test_colour_table_is_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    if seed % 2:  # a few flat colours, as rendered frames have
        palette = rng.integers(0, 256, (int(rng.integers(1, 20)), 3), dtype=np.uint8)
        rgb = palette[rng.integers(0, len(palette), (h, w))]
    else:  # noise: more than the kernel's 256 colours, sorted in numpy
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    target = np.array([0.8, 0.15, 0.15]) if seed < 3 else np.array([0.1, 0.3, 0.9])
    for where in (None, rng.random((h, w)) < 0.7):
        for sat, val, tol in ((0.2, 0.08, 0.06), (0.0, 0.0, 0.5), (0.5, 0.3, 0.02)):
            kw = {"hue_tol": tol, "sat_min": sat, "val_min": val, "where": where}
            a = colour_table(rgb, target, compiled=False, **kw)
            b = colour_table(rgb, target, compiled=True, **kw)
            for x, y in zip(a, b, strict=True):
                assert_identical(x, y)


# ------------------------------------------------------------------ stage by stage: components
def _random_candidates(rng: np.random.Generator, h: int, w: int, density: float):
    mask = rng.random((h, w)) < density
    flat = np.flatnonzero(mask)
    z = rng.choice([0.0, 0.05, 0.2], size=flat.size, p=[0.7, 0.2, 0.1])  # depth steps cut links
    row, col = np.divmod(flat, w)
    xyz = (col * 0.01, row * 0.01, z)
    return mask, flat, tuple(np.ascontiguousarray(c, dtype=float) for c in xyz)


def _bfs_labels(mask: np.ndarray, flat: np.ndarray, xyz, max_dist: float) -> np.ndarray:
    """Components by breadth-first search over linked 4-neighbours, numbered by first pixel."""
    h, w = mask.shape
    index = np.full(h * w, -1)
    index[flat] = np.arange(flat.size)
    labels = np.full(flat.size, -1)
    n = 0
    for start in range(flat.size):
        if labels[start] >= 0:
            continue
        labels[start] = n
        todo = deque([start])
        while todo:
            i = todo.popleft()
            r, c = divmod(int(flat[i]), w)
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                if 0 <= rr < h and 0 <= cc < w and (j := index[rr * w + cc]) >= 0:
                    d = [x[i] - x[j] for x in xyz]
                    if labels[j] < 0 and ((d[0] * d[0] + d[2] * d[2]) + d[1] * d[1]) < max_dist**2:
                        labels[j] = n
                        todo.append(j)
        n += 1
    return labels


@pytest.mark.parametrize("seed", range(8))
def test_components_are_numpys_and_a_graph_searchs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
    mask, flat, xyz = _random_candidates(rng, h, w, float(rng.uniform(0.2, 0.9)))
    for max_dist in (0.011, 0.03, 1.0):
        a, na = grid_components(flat, w, xyz, max_dist, compiled=False)
        b, nb = grid_components(flat, w, xyz, max_dist, compiled=True)
        assert na == nb
        assert_identical(a, b)
        if flat.size:
            assert_identical(b, _bfs_labels(mask, flat, xyz, max_dist).astype(np.int64))


# --------------------------------------------------------------------- stage by stage: normals
def _surface(rng: np.random.Generator, h: int, w: int, holes: float):
    """An organised cloud of a wavy surface seen from above, with holes, and its mask."""
    v, u = np.mgrid[0:h, 0:w].astype(float) * 0.002
    z = (
        0.05 * np.sin(8 * u + rng.uniform(0, 3))
        + 0.03 * np.cos(6 * v)
        + rng.normal(0, 1e-4, u.shape)
    )
    xyz = np.stack([u + 0.3, v - 0.1, z], axis=-1)
    mask = rng.random((h, w)) >= holes
    return xyz, mask


def _pca_normals(xyz: np.ndarray, mask: np.ndarray, view: np.ndarray, r: int) -> np.ndarray:
    """Each masked pixel's normal by eigh of the covariance of the masked points of its window,
    flipped towards the viewpoint; NaN where fewer than 3."""
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    out = np.full((rows.size, 3), np.nan)
    for k, (i, j) in enumerate(zip(rows, cols, strict=True)):
        win = mask[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1]
        pts = xyz[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1][win]
        if len(pts) < 3:
            continue
        _, vecs = np.linalg.eigh(np.cov(pts.T, bias=True))
        n = vecs[:, 0]
        out[k] = n if n @ (view - xyz[i, j]) >= 0 else -n
    return out


@pytest.mark.parametrize("seed", range(6))
def test_normals_are_numpys_and_a_per_pixel_pca(seed: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 30)), int(rng.integers(1, 30))
    xyz, mask = _surface(rng, h, w, float(rng.uniform(0.0, 0.6)))
    if not mask.any():
        mask[0, 0] = True
    pts = np.ascontiguousarray(xyz[mask])
    view = np.array([0.3, 0.0, 1.0])
    for r in (1, 2, 3):
        a, oka = normals_of(pts, mask, view, r, compiled=False)
        b, okb = normals_of(pts, mask, view, r, compiled=True)
        assert_identical(a, b, f"radius {r}")
        assert_identical(oka, okb)
        # independent: the same normals as a per-pixel PCA, to rounding
        np.testing.assert_allclose(b, _pca_normals(xyz, mask, view, r), atol=1e-6)
    public, _ = estimate_normals(pts, mask, view, 2)  # compiled by default
    assert_identical(public, normals_of(pts, mask, view, 2, compiled=False)[0])


# ------------------------------------------------------------------------ stage by stage: hull
def _point_sets(rng: np.random.Generator, n_sets: int):
    """Random sets of each kind: Gaussian, uniform, discs, rotated and float32-rounded pixel
    grids (collinear rows: Qhull merges what rounding bends), thin strips, repeated points,
    polygons with points along their edges far from the origin."""
    for t in range(n_sets):
        kind, n = t % 8, int(rng.integers(3, 2500))
        if kind == 0:
            uv = rng.normal(size=(n, 2))
        elif kind == 1:
            uv = rng.random((n, 2))
        elif kind == 2:
            r, th = np.sqrt(rng.random(n)), rng.random(n) * 2 * np.pi
            uv = np.column_stack([r * np.cos(th), r * np.sin(th)]) * 0.05 + rng.normal(size=2)
        elif kind in (3, 4):
            g, gh = int(np.sqrt(n)) + 2, int(rng.integers(2, 60))
            u, v = np.meshgrid(np.arange(g), np.arange(gh))
            uv = np.column_stack([u.ravel(), v.ravel()]) * 0.002
            a = rng.uniform(-np.pi, np.pi) if kind == 3 else rng.choice([0.0, np.pi / 2, 1e-9])
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            uv = uv @ R.T + rng.normal(size=2) * 0.3
            if kind == 4:
                uv = uv.astype(np.float32).astype(np.float64)
        elif kind == 5:
            uv = np.column_stack([rng.random(n), rng.random(n) * 10.0 ** rng.uniform(-12, -3)])
        elif kind == 6:
            base = rng.normal(size=(int(rng.integers(1, 6)), 2))
            uv = base[rng.integers(0, len(base), n)]
        else:
            m = int(rng.integers(3, 12))
            th = np.sort(rng.random(m)) * 2 * np.pi
            P = np.column_stack([np.cos(th), np.sin(th)]) * 0.1
            s, e = rng.random((n, 1)), rng.integers(0, m, n)
            uv = np.vstack([P[e] + s * (P[(e + 1) % m] - P[e]), P, rng.random((n // 3, 2)) * 0.01])
            uv = uv + rng.normal(size=2) * 10.0 ** rng.uniform(-2, 2)
        yield kind, uv


def test_the_hull_is_qhulls_where_clear_and_the_rectangle_always_the_same() -> None:
    rng = np.random.default_rng(0)
    unclear = 0
    for kind, uv in _point_sets(rng, 800):
        a = min_area_rectangle(uv, compiled=False)
        b = min_area_rectangle(uv, compiled=True)
        for x, y in zip(a, b, strict=True):
            assert_identical(x, y, f"kind {kind}")
        scale = float(np.abs(uv).max())
        hull, clear, keep = _kernel.hull(uv, 1e-16 * scale, 1e-13 * scale)
        unclear += not clear
        try:
            qhull = uv[ConvexHull(uv).vertices]
        except Exception:  # noqa: BLE001 - Qhull refuses flat sets: then so do we
            assert hull.shape[0] < 3 or not clear
            continue
        assert keep[ConvexHull(uv).vertices].all()  # every vertex survives the prefilter
        if clear:
            assert {tuple(p) for p in hull.tolist()} == {tuple(p) for p in qhull.tolist()}
            nxt, prev = np.roll(hull, -1, axis=0), np.roll(hull, 1, axis=0)
            turns = (hull[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1]) - (
                hull[:, 1] - prev[:, 1]
            ) * (nxt[:, 0] - prev[:, 0])
            assert (turns > 0).all()  # counter-clockwise, strictly convex
    assert 0 < unclear < 400  # Qhull's own path is exercised too


@pytest.mark.parametrize("seed", range(4))
def test_box_fit_is_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 6000))
    pts = np.column_stack(
        [rng.uniform(0.0, 0.2, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.02, 0.1, n)]
    )
    normal = np.array([0.02, -0.01, 1.0]) / np.linalg.norm([0.02, -0.01, 1.0])
    plane = Plane(normal, -0.02, 1.0)
    a = fit_box(pts, plane, pixel_size=0.001, compiled=False)
    b = fit_box(pts, plane, pixel_size=0.001, compiled=True)
    for name in ("center", "size", "axes"):
        assert_identical(getattr(a, name), getattr(b, name), name)
    assert a.yaw == b.yaw


# ------------------------------------------------------------------------- stage by stage: VFH
@pytest.mark.parametrize("seed", range(6))
def test_vfh_is_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4000))
    pts = rng.normal(size=(n, 3)) * 0.05
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    pts[: n // 10] = pts.mean(axis=0)  # pairs at the centroid: invalid
    nrm[n // 10 : n // 5] = np.nan  # undefined normals: left out
    if seed == 0:
        nrm[:] = [0.0, 0.0, 1.0]  # d parallel to u for some: invalid
    for bins in (10, 15):
        assert_identical(vfh(pts, nrm, bins, compiled=False), vfh(pts, nrm, bins, compiled=True))


# ------------------------------------------------------------------------- build and fallback
def test_build_makes_a_library_once(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    path = _kernel.build()
    assert path.parent == tmp_path and path.name.startswith("_perception-")
    assert ctypes.CDLL(str(path)).kp_abi() == 1
    assert _kernel.build() == path  # built once: the second call finds it
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left


def test_a_changed_source_is_built_under_a_new_name(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    first = _kernel._target()
    src = tmp_path / "_perception.c"
    src.write_text(_kernel._SOURCE.read_text() + "\n/* changed */\n")
    monkeypatch.setattr(_kernel, "_SOURCE", src)
    assert _kernel._target() != first


def test_a_failed_compilation_shows_the_compiler_output(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    src = tmp_path / "_perception.c"
    src.write_text("this is not C;\n")
    monkeypatch.setattr(_kernel, "_SOURCE", src)
    with pytest.raises(_kernel.KernelBuildError, match="compiling _perception.c failed"):
        _kernel.build()
    assert not list(tmp_path.glob("*.so"))  # the temporary is removed


def test_without_a_compiler_perception_warns_once_and_runs_numpy(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("KEYFRAME_LFD_KERNEL_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(_kernel.KernelBuildError, match="expected a C compiler.*no-such-compiler"):
        _kernel.build(force=True)
    frame = tp.render([tp.BOX, tp.DISTRACTOR])
    expected = run_pipeline(
        frame.rgb, frame.depth, frame.K, frame.T_cam, tp.RED, PerceptionConfig(compiled=False)
    )
    monkeypatch.setattr(_kernel, "_LIB", None)
    monkeypatch.setattr(_kernel, "_UNAVAILABLE", None)
    with pytest.warns(RuntimeWarning, match="numpy stages.*expected a C compiler"):
        got = run_pipeline(frame.rgb, frame.depth, frame.K, frame.T_cam, tp.RED, PerceptionConfig())
    assert_same_percept(expected, got, "fallback")
    assert not _kernel.available()  # remembered: no second warning, no second build


def test_the_arms_kernel_keeps_its_build_name() -> None:
    # the shared builder names the arms' kernel as its own builder did
    import hashlib

    import mujoco

    from keyframe_lfd.sim import _kernel as arms

    key = hashlib.sha256(arms._SOURCE.read_bytes() + " ".join(arms._FLAGS).encode()).hexdigest()
    name = f"_control-{mujoco.__version__}-{key[:12]}.so"
    if not os.environ.get("KEYFRAME_LFD_KERNEL_DIR"):
        assert arms._target().name == name
