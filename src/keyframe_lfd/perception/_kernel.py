"""Build and load perception's compiled inner loops (``_perception.c``) and call them on arrays.

The C file does the arithmetic of the numpy stages it stands in for, operation for operation,
so the floats are the same (``tests/test_perception_kernel.py`` checks them bit for bit):
the RANSAC scores and the plane's refinement sums, the connected components, the normals'
box filters and closed-form eigenvectors, the box fit's plane coordinates and convex hull
(Qhull's vertices, or Qhull itself where rounding decides them), the VFH's pair features and
histograms. Transcendental functions stay in numpy. It is built as the arms' kernel is
(:mod:`keyframe_lfd._cbuild`: once per source, by ``make install`` or on first use, no library
but libm). Without a C compiler :func:`available` warns once and the pipeline runs its numpy
stages, the reference implementation (``PerceptionConfig.compiled=False`` asks for them).
Why: docs/decisions/speed.md, "Perception's inner loops in C".
"""

from __future__ import annotations

import ctypes
import sys
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import _cbuild
from .._cbuild import KernelBuildError
from ._arith import scratch

__all__ = [
    "KernelBuildError",
    "available",
    "build",
    "candidates",
    "colour_keys",
    "components",
    "hull",
    "load",
    "normals",
    "plane_coordinates",
    "plane_moments",
    "plane_near",
    "ransac_best",
    "vfh_histograms",
]

_SOURCE = Path(__file__).with_name("_perception.c")
#: No fast-math and no fused multiply-adds: numpy's floats, on every machine.
_FLAGS = ("-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-math-errno")
_WHAT = "keyframe_lfd's perception kernel is compiled C"
_LIB: ctypes.CDLL | None = None
_UNAVAILABLE: str | None = None  # why the kernel could not be built, once it failed

Columns = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _target() -> Path:
    """Where the build of this source lives."""
    return _cbuild.target(_SOURCE, "_perception", _FLAGS)


def build(force: bool = False) -> Path:
    """Compile ``_perception.c`` (if not built already); return the library's path.

    Raises
    ------
    KernelBuildError
        No C compiler, or the compilation failed (its output is in the message).
    """
    target = _target()
    if target.exists() and not force:
        return target
    return _cbuild.build(_SOURCE, target, _FLAGS, what=_WHAT, after=["-lm"])


def load() -> ctypes.CDLL:
    """The compiled kernel (built first if needed), its functions' signatures declared.

    Raises
    ------
    KernelBuildError
        As :func:`build`.
    """
    global _LIB
    if _LIB is not None:
        return _LIB
    _LIB = _declare(ctypes.CDLL(str(build())))
    return _LIB


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    """``lib`` (a build of ``_perception.c``) with its functions' signatures declared."""
    if lib.kp_abi() != 1:
        raise KernelBuildError(f"expected the perception kernel's interface 1, got {lib.kp_abi()}")
    p, i, d = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    signatures = {  # name: (argument types, result type)
        "kp_ransac_best": ([p, p, p, i, p, p, i, d, p], i),
        "kp_plane_near": ([p, p, p, i, p, d, d, p], i),
        "kp_plane_moments": ([p, p, p, i, p, p, p], i),
        "kp_components": ([p, i, i, p, p, p, d, i, i, i, i, p, p], i),
        "kp_crop": ([p, i, i, p], None),
        "kp_normals_moments": ([p, p, i, i, p, i, p, p, p, p, p, p], None),
        "kp_normals_vectors": ([p, i, p, p, p, p, p, p], None),
        "kp_plane_coordinates": ([p, i, p, p, p, p], None),
        "kp_hull": ([p, i, d, d, p, p, p], i),
        "kp_vfh_cosines": ([p, p, i, p, p, p, p], None),
        "kp_vfh_features": ([p, p, i, p, p, p, p, p, p, p, p], None),
        "kp_vfh_histograms": ([p, p, p, p, i, i, d, d, p], i),
        "kp_saturated": ([p, i, p, ctypes.c_float, ctypes.c_float, p], None),
        "kp_colour_keys": ([p, p, i, p, p, p, i, p], i),
        "kp_candidates": ([p, p, i, p, ctypes.c_int, p, i, p, p, d, d, p, p, p, p, p], i),
    }
    for name, (args, result) in signatures.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, result
    return lib


def available() -> bool:
    """Whether the kernel can be used: built and loaded (now or before). If it cannot (no C
    compiler, a failed build), a ``RuntimeWarning`` says why, once, and False is returned."""
    global _UNAVAILABLE
    if _LIB is not None:
        return True
    if _UNAVAILABLE is not None:
        return False
    try:
        load()
    except (KernelBuildError, OSError) as exc:
        _UNAVAILABLE = str(exc)
        warnings.warn(
            f"perception runs its numpy stages (the same numbers, slower): {exc}",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    return True


def _ptr(a: NDArray) -> int:
    """The address of ``a``'s data: the caller holds ``a`` until the C call returns (an
    array made in the call's argument list may be freed before the call)."""
    return a.ctypes.data


def _f64(a: NDArray) -> NDArray[np.float64]:
    return np.ascontiguousarray(a, dtype=np.float64)


def ransac_best(
    cols: Columns, nrm: NDArray[np.float64], off: NDArray[np.float64], threshold: float
) -> int:
    """The first hypothesis with the most inliers: ``argmax`` of ``plane._count_inliers``.

    Parameters
    ----------
    cols : 3 arrays, shape (M,)
        The points' contiguous coordinate columns.
    nrm : array, shape (K, 3)
        Hypothesis normals.
    off : array, shape (K,)
        Their offsets.
    threshold : float
        Inlier distance.
    """
    x, y, z = (_f64(c) for c in cols)
    nrm, off = _f64(nrm), _f64(off)
    counts = scratch("kernel_counts", (max(nrm.shape[0], 1),), np.int64)
    lib = load()
    return int(
        lib.kp_ransac_best(
            _ptr(x), _ptr(y), _ptr(z), x.size, _ptr(nrm), _ptr(off), nrm.shape[0],
            threshold, _ptr(counts),
        )
    )  # fmt: skip


def plane_near(
    cols: Columns, n: NDArray[np.float64], d: float, threshold: float
) -> tuple[NDArray[np.bool_], int]:
    """The points within ``threshold`` of ``n . p + d = 0`` (``plane._polish``'s test): a
    fresh mask of shape (M,) and its count."""
    x, y, z = (_f64(c) for c in cols)
    n = _f64(n)
    near = np.empty(x.size, dtype=np.bool_)
    count = load().kp_plane_near(_ptr(x), _ptr(y), _ptr(z), x.size, _ptr(n), d, threshold,
                                 _ptr(near))  # fmt: skip
    return near, int(count)


def plane_moments(
    cols: Columns, keep: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The mean (shape (3,)) of the points ``keep`` (at least one) and their scatter's sums
    ``q0q0, q0q1, q0q2, q1q1, q1q2, q2q2`` (shape (6,)): ``plane._refine``'s numbers."""
    x, y, z = (_f64(c) for c in cols)
    keep = np.ascontiguousarray(keep, dtype=np.bool_)
    centre, sums = np.empty(3), np.empty(6)
    load().kp_plane_moments(_ptr(x), _ptr(y), _ptr(z), x.size, _ptr(keep), _ptr(centre),
                            _ptr(sums))  # fmt: skip
    return centre, sums


def colour_keys(
    rgb: NDArray[np.uint8], sat_min: float, val_min: float, where: NDArray[np.bool_] | None
) -> tuple[NDArray[np.int64], NDArray[np.int64] | None, NDArray[np.int32] | None]:
    """``segment._saturated``'s pixels of an (H, W, 3) ``uint8`` image (of ``where``, if given)
    as increasing flat indices, with their colours' rows in the increasing table of their
    distinct 24-bit codes ``r << 16 | g << 8 | b`` and that table; both None when there are
    more than 256 distinct colours (then the caller sorts)."""
    rgb = np.ascontiguousarray(rgb)
    n = rgb.shape[0] * rgb.shape[1]
    lib = load()
    passed = scratch("kernel_passed", (n,), np.uint8)
    mask = None if where is None else np.ascontiguousarray(where, dtype=np.bool_)
    val, sat = np.float32(val_min * 255.0), np.float32(sat_min)  # as _saturated's
    lib.kp_saturated(_ptr(rgb), n, None if mask is None else _ptr(mask), val, sat, _ptr(passed))
    flat = scratch("kernel_flat", (n,), np.int64)
    key = scratch("kernel_key", (n,), np.int64)
    codes = np.empty(256, dtype=np.int32)
    n_codes = np.zeros(1, dtype=np.int64)
    m = lib.kp_colour_keys(_ptr(rgb), _ptr(passed), n, _ptr(flat), _ptr(key), _ptr(codes),
                           codes.size, _ptr(n_codes))  # fmt: skip
    if n_codes[0] < 0:
        return flat[:m].copy(), None, None
    return flat[:m].copy(), key[:m].copy(), codes[: int(n_codes[0])]


def candidates(
    flat: NDArray[np.intp],
    key: NDArray[np.intp],
    depth: NDArray[np.floating],
    rays: NDArray[np.float64],
    t: NDArray[np.float64],
    normal: NDArray[np.float64],
    offset: float,
    tol: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64], Columns]:
    """``pipeline._candidates``'s points: of the pixels ``flat`` (keys ``key``), those whose
    robot-frame points ``rays[:, p] * depth[p] + t`` lie more than ``tol`` above the plane
    ``normal . p + offset = 0``, with their keys and coordinates (depth float32 or float64,
    shape (H, W); rays shape (3, H, W))."""
    flat = np.ascontiguousarray(flat, dtype=np.int64)
    key = np.ascontiguousarray(key, dtype=np.int64)
    depth = np.ascontiguousarray(depth)
    if depth.dtype not in (np.float32, np.float64):
        raise TypeError(f"candidates: expected float32 or float64 depth, got {depth.dtype}")
    rays, t, normal = _f64(rays), _f64(t), _f64(normal)  # kept alive through the call
    m = flat.size
    flat_out, key_out = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    x, y, z = np.empty(m), np.empty(m), np.empty(m)
    k = load().kp_candidates(
        _ptr(flat), _ptr(key), m, _ptr(depth), int(depth.dtype == np.float32), _ptr(rays),
        depth.size, _ptr(t), _ptr(normal), offset, tol, _ptr(flat_out),
        _ptr(key_out), _ptr(x), _ptr(y), _ptr(z),
    )  # fmt: skip
    return flat_out[:k], key_out[:k], (x[:k], y[:k], z[:k])


def components(
    flat: NDArray[np.intp], width: int, xyz: Columns, max_dist: float
) -> tuple[NDArray[np.int64], int]:
    """``segment.grid_components``'s labels (shape (M,), numbered by first pixel) and count."""
    flat = np.ascontiguousarray(flat, dtype=np.int64)
    m = flat.size
    labels = np.empty(m, dtype=np.int64)
    if m == 0:
        return labels, 0
    x, y, z = (_f64(c) for c in xyz)
    lib = load()
    box = np.empty(4, dtype=np.int64)
    lib.kp_crop(_ptr(flat), m, width, _ptr(box))
    r0, c0, h, w = (int(v) for v in box)
    index = scratch("kernel_index", ((h + 1) * w,), np.int64)
    n = lib.kp_components(
        _ptr(flat), m, width, _ptr(x), _ptr(y), _ptr(z), max_dist * max_dist, r0, c0, h, w,
        _ptr(index), _ptr(labels),
    )  # fmt: skip
    return labels, int(n)


def normals(
    points: NDArray[np.float64],
    flat: NDArray[np.intp],
    width: int,
    centre: NDArray[np.float64],
    viewpoint: NDArray[np.float64],
    radius: int,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """``cloud._normals``'s normals (shape (N, 3), NaN rows where undefined) and where they
    are defined (shape (N,)), of the points of the pixels ``flat`` (increasing flat indices
    into an image ``width`` wide, N >= 1) about their mean ``centre``."""
    pts, centre, viewpoint = _f64(points), _f64(centre), _f64(viewpoint)
    flat = np.ascontiguousarray(flat, dtype=np.int64)
    n = flat.size
    lib = load()
    box = np.empty(4, dtype=np.int64)
    lib.kp_crop(_ptr(flat), n, width, _ptr(box))
    h, w = int(box[2]), int(box[3])
    index = scratch("kernel_index", (n + h + 1,), np.int64)
    work = scratch("kernel_normals", ((2 * n + 3 * w + 2 * radius + 1) * 10,))
    cov = scratch("kernel_cov", (6, n))
    eig = scratch("kernel_eig", (4, n))
    ok = np.empty(n, dtype=np.bool_)
    lib.kp_normals_moments(
        _ptr(pts), _ptr(flat), n, width, _ptr(centre), radius, _ptr(box), _ptr(index),
        _ptr(work), _ptr(cov), _ptr(eig), _ptr(ok),
    )  # fmt: skip
    q, p, safe_p, det = eig
    # cloud._smallest_eigenvalue's transcendental part, in numpy
    r = np.minimum(np.maximum(det / (2.0 * safe_p**3), -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    out = np.empty((n, 3), dtype=np.float64)
    lib.kp_normals_vectors(_ptr(pts), n, _ptr(cov), _ptr(lam), _ptr(viewpoint),
                           _ptr(ok), _ptr(work), _ptr(out))  # fmt: skip
    return out, ok


def plane_coordinates(
    points: NDArray[np.float64], origin: NDArray[np.float64], frame: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The points' in-plane coordinates (shape (N, 2)) and heights (shape (N,)) in ``frame``
    (3x3, columns e1, e2, normal) about ``origin``: ``_arith.rotate3``'s numbers."""
    pts, origin, frame = _f64(points), _f64(origin), _f64(frame)
    n = pts.shape[0]
    uv, height = np.empty((n, 2)), np.empty(n)
    load().kp_plane_coordinates(_ptr(pts), n, _ptr(origin), _ptr(frame), _ptr(uv),
                                _ptr(height))  # fmt: skip
    return uv, height


def hull(
    uv: NDArray[np.float64], lo: float, hi: float
) -> tuple[NDArray[np.float64], bool, NDArray[np.bool_]]:
    """The convex hull of 2-D points by a monotone chain.

    Parameters
    ----------
    uv : array, shape (N, 2)
        The points.
    lo : float
        A point no farther than this outside the line through its neighbours is on it.
    hi : float
        A vertex nearer than this to the line through its neighbours makes the hull unclear.

    Returns
    -------
    vertices : array, shape (V, 2)
        Counter-clockwise; V < 3 when the points are collinear.
    clear : bool
        Every vertex is farther than ``hi`` from the line through its neighbours (else which
        points are vertices where the boundary almost goes straight on is a matter of rounding).
    keep : array of bool, shape (N,)
        The points that may be vertices: all but those more than 1 nm inside a polygon of the
        points (their hull is the hull of all).
    """
    uv = _f64(uv)
    n = uv.shape[0]
    out = np.empty((n + 1, 2))
    keep = np.empty(n, dtype=np.bool_)
    work = scratch("kernel_hull", (4 * n + 2,))
    k = int(load().kp_hull(_ptr(uv), n, lo, hi, _ptr(out), _ptr(keep), _ptr(work)))
    return out[: abs(k)], k >= 0, keep


def vfh_histograms(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    centroid: NDArray[np.float64],
    mean_normal: NDArray[np.float64],
    n_bins: int,
) -> tuple[NDArray[np.int64], int]:
    """``vfh._vfh``'s counts of the pair features of ``(centroid, mean_normal)`` and each point
    (``points``, ``normals``: shape (N, 3), finite), f1, f2, f3 histograms of ``n_bins`` each
    (shape (3 n_bins,)), and the number of valid pairs they count."""
    pts, nrm = _f64(points), _f64(normals)
    c, nc = _f64(centroid), _f64(mean_normal)
    n = pts.shape[0]
    lib = load()
    work = scratch("kernel_vfh", (6, n))
    flags = scratch("kernel_vfh_flags", (2, n), np.bool_)
    x1, x2, f2, f3, y, x = work
    swap, valid = flags
    lib.kp_vfh_cosines(_ptr(pts), _ptr(nrm), n, _ptr(c), _ptr(nc), _ptr(x1), _ptr(x2))
    # vfh._pair_features's arccos and arctan2, in numpy
    np.greater(np.arccos(x1), np.arccos(x2), out=swap)
    lib.kp_vfh_features(
        _ptr(pts), _ptr(nrm), n, _ptr(c), _ptr(nc), _ptr(swap), _ptr(f2), _ptr(f3), _ptr(y),
        _ptr(x), _ptr(valid),
    )  # fmt: skip
    f1 = np.arctan2(y, x)
    hist = np.empty(3 * n_bins, dtype=np.int64)
    count = lib.kp_vfh_histograms(
        _ptr(f1), _ptr(f2), _ptr(f3), _ptr(valid), n, n_bins, -np.pi, np.pi - -np.pi, _ptr(hist)
    )
    return hist, int(count)


def main(argv: list[str] | None = None) -> None:
    """``make install``'s build: ``python -c 'from keyframe_lfd.perception import _kernel;
    _kernel.main()' [--force]``."""
    path = build(force="--force" in (sys.argv[1:] if argv is None else argv))
    load()
    print(f"keyframe_lfd perception kernel: {path}")
