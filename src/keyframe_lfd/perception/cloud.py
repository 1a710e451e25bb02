"""Organised point clouds: back-projection of a depth image and normals from image neighbourhoods.

The cloud stays *organised*: one 3-D point per pixel, shape (H, W, 3), with NaN where the depth
image had no return, so that neighbourhoods are pixel windows (fast, no k-d tree).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from . import _kernel
from ._arith import cross3, dot3, mean_rows, scratch

__all__ = ["back_project", "back_project_pixels", "estimate_normals", "smallest_eigenvector"]


def back_project(
    depth: NDArray[np.float64], K: NDArray[np.float64], T_cam: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Back-project a depth image into an organised cloud in the robot frame.

    Pixel (row ``v``, column ``u``) is the ray through image point ``(u, v)`` (pixel centres at
    integer coordinates, the OpenCV convention); its camera-frame point is
    ``depth[v, u] * K^-1 [u, v, 1]^T`` (depth is along the optical axis) and its robot-frame point
    ``R p_cam + t`` with ``T_cam = [[R, t], [0, 1]]``.

    Parameters
    ----------
    depth : array, shape (H, W)
        Metres along the optical axis. Entries that are not finite or not > 0 are "no return".
    K : array, shape (3, 3)
        Pinhole intrinsics (checked by the caller).
    T_cam : array, shape (4, 4)
        Camera-to-robot transform, OpenCV camera axes (x right, y down, z forward).

    Returns
    -------
    xyz : array, shape (H, W, 3)
        Robot-frame points; NaN at invalid pixels.
    valid : array, shape (H, W), bool
        True where the depth was a valid return.
    """
    H, W = depth.shape
    valid = np.isfinite(depth) & (depth > 0.0)
    z = np.where(valid, depth, np.nan)
    Kinv = np.linalg.inv(K)
    u = np.arange(W, dtype=np.float64)
    v = np.arange(H, dtype=np.float64)
    # Rays with z_cam = 1 (K is upper triangular, so its inverse is too).
    x_ray = Kinv[0, 0] * u[None, :] + Kinv[0, 1] * v[:, None] + Kinv[0, 2]
    y_ray = np.broadcast_to(Kinv[1, 1] * v[:, None] + Kinv[1, 2], (H, W))
    R = T_cam[:3, :3]
    t = T_cam[:3, 3]
    xyz = np.empty((H, W, 3), dtype=np.float64)
    for i in range(3):
        xyz[..., i] = (R[i, 0] * x_ray + R[i, 1] * y_ray + R[i, 2]) * z + t[i]
    return xyz, valid


def camera_rays(
    K: NDArray[np.float64], T_cam: NDArray[np.float64], shape: tuple[int, int]
) -> NDArray[np.float64]:
    """The robot-frame ray of every pixel, scaled to unit optical depth: shape (3, H, W).

    The robot-frame point of pixel (v, u) is ``rays[:, v, u] * depth[v, u] + T_cam[:3, 3]``, the
    numbers of :func:`back_project_pixels`. A camera keeps its intrinsics, pose and image size
    from frame to frame, so the rays are computed once per camera (a small cache of recent
    cameras) and returned read-only.
    """
    K = np.ascontiguousarray(K, dtype=np.float64)
    T_cam = np.ascontiguousarray(T_cam, dtype=np.float64)
    return _camera_rays(K.tobytes(), T_cam.tobytes(), int(shape[0]), int(shape[1]))


@lru_cache(maxsize=8)
def _camera_rays(K_bytes: bytes, T_bytes: bytes, H: int, W: int) -> NDArray[np.float64]:
    K = np.frombuffer(K_bytes).reshape(3, 3)
    R = np.frombuffer(T_bytes).reshape(4, 4)[:3, :3]
    Kinv = np.linalg.inv(K)
    u = np.arange(W, dtype=np.float64)[None, :]
    v = np.arange(H, dtype=np.float64)[:, None]
    # as back_project_pixels computes them, pixel by pixel
    x_ray = Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2]
    y_ray = np.broadcast_to(Kinv[1, 1] * v + Kinv[1, 2], (H, W))
    rays = np.empty((3, H, W), dtype=np.float64)
    for i in range(3):
        rays[i] = R[i, 0] * x_ray + R[i, 1] * y_ray + R[i, 2]
    rays.setflags(write=False)
    return rays


def grid_rays(
    K: NDArray[np.float64], T_cam: NDArray[np.float64], shape: tuple[int, int], step: int
) -> NDArray[np.float64]:
    """``camera_rays(K, T_cam, shape)[:, ::step, ::step]`` as a contiguous read-only array,
    shape (3, ceil(H / step), ceil(W / step)): the same numbers, kept per camera and step."""
    K = np.ascontiguousarray(K, dtype=np.float64)
    T_cam = np.ascontiguousarray(T_cam, dtype=np.float64)
    return _grid_rays(K.tobytes(), T_cam.tobytes(), int(shape[0]), int(shape[1]), int(step))


@lru_cache(maxsize=8)
def _grid_rays(K_bytes: bytes, T_bytes: bytes, H: int, W: int, step: int) -> NDArray[np.float64]:
    rays = np.ascontiguousarray(_camera_rays(K_bytes, T_bytes, H, W)[:, ::step, ::step])
    rays.setflags(write=False)
    return rays


def back_project_rays(
    rays: NDArray[np.float64],
    t: NDArray[np.float64],
    depth: NDArray[np.floating],
    where: NDArray[np.bool_] | NDArray[np.intp],
) -> NDArray[np.float64]:
    """Robot-frame points of some pixels from :func:`camera_rays`: shape (M, 3).

    ``where`` selects the pixels of the (H, W) images ``rays[i]`` and ``depth`` (a boolean mask,
    row-major order, or flat pixel indices); ``t`` is the camera centre ``T_cam[:3, 3]``. The
    numbers are those of :func:`back_project_pixels` for the same pixels.
    """
    if where.dtype == np.bool_:
        z = depth[where].astype(np.float64)
        out = np.empty((z.size, 3), dtype=np.float64)
        for i in range(3):
            np.multiply(rays[i][where], z, out=out[:, i])
    else:
        z = depth.ravel()[where].astype(np.float64)
        out = np.empty((z.size, 3), dtype=np.float64)
        for i in range(3):
            np.multiply(rays[i].ravel()[where], z, out=out[:, i])
    out += t
    return out


def back_project_pixels(
    depth: NDArray[np.float64],
    K: NDArray[np.float64],
    T_cam: NDArray[np.float64],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
) -> NDArray[np.float64]:
    """Back-project selected pixels only (same convention as :func:`back_project`).

    Parameters
    ----------
    depth : array, shape (H, W)
    K : array, shape (3, 3)
    T_cam : array, shape (4, 4)
    rows, cols : arrays of int, shape (M,)
        Pixel rows ``v`` and columns ``u`` (their depth should be valid).

    Returns
    -------
    array, shape (M, 3)
        Robot-frame points.
    """
    Kinv = np.linalg.inv(K)
    u = cols.astype(np.float64)
    v = rows.astype(np.float64)
    z = depth[rows, cols]
    x_ray = Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2]
    y_ray = Kinv[1, 1] * v + Kinv[1, 2]
    R = T_cam[:3, :3]
    t = T_cam[:3, 3]
    out = np.empty((rows.size, 3), dtype=np.float64)
    for i in range(3):
        out[:, i] = (R[i, 0] * x_ray + R[i, 1] * y_ray + R[i, 2]) * z + t[i]
    return out


def estimate_normals(
    points: NDArray[np.float64],
    mask: NDArray[np.bool_],
    viewpoint: NDArray[np.float64],
    radius: int = 2,
    *,
    compiled: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Surface normals of the masked pixels by PCA over their image neighbourhoods.

    For each pixel of ``mask`` the covariance of the masked points inside the
    ``(2 radius + 1)^2`` pixel window around it is formed (window sums by box filters over the
    cropped image, coordinates centred on the segment mean for accuracy); the normal is the
    eigenvector of its smallest eigenvalue, flipped to point towards ``viewpoint`` (the camera
    centre), as PCL's ``flipNormalTowardsViewpoint``.

    Parameters
    ----------
    points : array, shape (N, 3)
        The points of the ``mask`` pixels in row-major pixel order (``xyz[mask]`` of an
        organised cloud), finite.
    mask : array, shape (H, W), bool
        Pixels whose normals are wanted; only these pixels serve as neighbours.
    viewpoint : array, shape (3,)
        Camera centre in the cloud's frame.
    radius : int
        Half-size of the pixel window (2 gives 5x5).
    compiled : bool
        Filter and solve in the compiled kernel (:mod:`~keyframe_lfd.perception._kernel`: the
        same numbers) when it can be built; False: in numpy and scipy, the reference
        implementation.

    Returns
    -------
    normals : array, shape (N, 3)
        Unit normals of ``xyz[mask]`` in row-major pixel order; NaN where fewer than 3 neighbours.
    ok : array, shape (N,), bool
        True where the normal is defined.
    """
    return _normals(points, mask, viewpoint, radius, compiled=compiled)


def _normals(
    points: NDArray[np.float64],
    mask: NDArray[np.bool_],
    viewpoint: NDArray[np.float64],
    radius: int = 2,
    centre: NDArray[np.float64] | None = None,
    flat: NDArray[np.intp] | None = None,
    compiled: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """:func:`estimate_normals`, given the points' mean ``centre`` and the mask's pixels as
    increasing flat indices ``flat`` if the caller has them (``compiled``: in the kernel, the
    same numbers, when it can be built).

    The box filters run over the mask's bounding box: their zero padding outside it (``mode=
    "constant"``) is what a margin of zeros around it would give, and their running sums add
    and subtract the same numbers, so the sums at the mask's pixels are the same."""
    n_pts = int(np.count_nonzero(mask)) if flat is None else flat.size
    if points.shape != (n_pts, 3):
        raise ValueError(
            f"estimate_normals: expected points of shape ({n_pts}, 3) for the mask's pixels, "
            f"got {points.shape}"
        )
    if n_pts == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=bool)
    if compiled and _kernel.available():
        if flat is None:
            flat = np.flatnonzero(mask)
        if centre is None:
            centre = mean_rows(points)
        return _kernel.normals(points, flat, mask.shape[1], centre, viewpoint, radius)
    if flat is None:
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        m = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
        crop = m.shape
        at = np.flatnonzero(m)  # row-major order of the crop is that of the whole mask
    else:
        row, col = np.divmod(flat, mask.shape[1])
        c0 = int(col.min())
        crop = (int(row[-1] - row[0]) + 1, int(col.max()) - c0 + 1)
        at = (row - row[0]) * crop[1] + (col - c0)
    pts = points
    if centre is None:
        centre = mean_rows(pts)
    q0, q1, q2 = pts[:, 0] - centre[0], pts[:, 1] - centre[1], pts[:, 2] - centre[2]
    # channels first: 1, x, y, z, xx, xy, xz, yy, yz, zz (box filters along contiguous rows;
    # each filtered line, so each sum, is that of the channels-last layout)
    chan = scratch("normals_in", (10, crop[0] * crop[1]))
    chan.fill(0.0)
    chan[0, at] = 1.0
    for k, c in enumerate((q0, q1, q2, q0 * q0, q0 * q1, q0 * q2, q1 * q1, q1 * q2, q2 * q2)):
        chan[k + 1, at] = c
    k = 2 * radius + 1
    box = scratch("normals_box", (10, *crop))
    ndimage.uniform_filter(
        chan.reshape((10, *crop)), size=(1, k, k), output=box, mode="constant", cval=0.0
    )
    sums = np.take(
        box.reshape(10, -1), at, axis=1, out=scratch("normals_sums", (10, n_pts)), mode="clip"
    )
    count = sums[0] * (k * k)
    ok = count > 2.5  # at least 3 neighbours (the filter returns means; allow for rounding)
    bad = ~ok
    any_bad = bool(bad.any())
    safe = np.where(ok, sums[0], 1.0) if any_bad else sums[0]
    mx, my, mz = sums[1] / safe, sums[2] / safe, sums[3] / safe
    # the covariance's six entries, second moments less the mean's outer product; identity
    # where undefined
    cov = [
        sums[4] / safe - mx * mx,
        sums[7] / safe - my * my,
        sums[9] / safe - mz * mz,
        sums[5] / safe - mx * my,
        sums[6] / safe - mx * mz,
        sums[8] / safe - my * mz,
    ]
    if any_bad:
        for i, c in enumerate(cov):
            c[bad] = 1.0 if i < 3 else 0.0
    n0, n1, n2 = _smallest_eigenvector_sym(*cov)
    ok &= np.isfinite(n0) & np.isfinite(n1) & np.isfinite(n2)
    view = np.asarray(viewpoint, dtype=np.float64)
    w = (view[0] - pts[:, 0], view[1] - pts[:, 1], view[2] - pts[:, 2])
    flip = dot3(n0, n1, n2, *w) < 0.0
    normals = np.empty((n_pts, 3), dtype=np.float64)
    for i, c in enumerate((n0, n1, n2)):
        np.negative(c, out=c, where=flip)
        normals[:, i] = c
    normals[~ok] = np.nan
    return normals, ok


def _smallest_eigenvalue(
    a00: NDArray[np.float64],
    a11: NDArray[np.float64],
    a22: NDArray[np.float64],
    a01: NDArray[np.float64],
    a02: NDArray[np.float64],
    a12: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The smallest eigenvalues of symmetric 3x3 matrices given by their six entries (each shape
    (N,)): the trigonometric solution of the characteristic cubic."""
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt(
        (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    )
    safe_p = np.where(p > 0.0, p, 1.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = np.minimum(np.maximum(det / (2.0 * safe_p**3), -1.0), 1.0)  # np.clip's numbers
    phi = np.arccos(r) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return lam


def _smallest_eigenvector_sym(
    a00: NDArray[np.float64],
    a11: NDArray[np.float64],
    a22: NDArray[np.float64],
    a01: NDArray[np.float64],
    a02: NDArray[np.float64],
    a12: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`smallest_eigenvector` of exactly symmetric matrices given by their six entries
    (each shape (N,)): the same arithmetic on contiguous arrays, the same vectors, returned as
    their three components."""
    lam = _smallest_eigenvalue(a00, a11, a22, a01, a02, a12)
    # cov - lam I, entry by entry as the matrix expression computes it (off the diagonal
    # a - lam * 0, which keeps the sign of a zero as there)
    zero = lam * 0.0
    m00, m11, m22 = a00 - lam, a11 - lam, a22 - lam
    m01, m02, m12 = a01 - zero, a02 - zero, a12 - zero
    rows = ((m00, m01, m02), (m01, m11, m12), (m02, m12, m22))
    # the rows' cross products, and the largest as numpy.argmax picks it (the first largest;
    # the first NaN if any)
    cands = [cross3(rows[i], rows[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    norms = [dot3(*c, *c) for c in cands]
    top, vec = norms[0], cands[0]
    for k in (1, 2):
        take = ~(norms[k] <= top) & ~np.isnan(top)
        top = np.where(take, norms[k], top)
        vec = tuple(np.where(take, c, v) for c, v in zip(cands[k], vec, strict=True))
    length = np.sqrt(top)
    inv = np.where(length > 0.0, length, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        return tuple(v / inv for v in vec)  # type: ignore[return-value]


def smallest_eigenvector(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit eigenvectors of the smallest eigenvalues of symmetric 3x3 matrices, closed form.

    The eigenvalue by the trigonometric solution of the characteristic cubic, the vector as the
    largest cross product of two rows of ``cov - lambda I`` (faster than a batched
    ``numpy.linalg.eigh``). Where the smallest eigenvalue is not simple (isotropic or line-like
    neighbourhoods) the normal is ill defined and any unit vector of the eigenspace may come back;
    an exactly isotropic matrix gives NaN.

    Parameters
    ----------
    cov : array, shape (N, 3, 3)
        Symmetric matrices.

    Returns
    -------
    array, shape (N, 3)
        Unit vectors (sign arbitrary).
    """
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    lam = _smallest_eigenvalue(a00, a11, a22, a01, a02, a12)
    m = cov - lam[:, None, None] * np.eye(3)
    r0, r1, r2 = m[:, 0], m[:, 1], m[:, 2]
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], axis=1)
    norms = np.einsum("nki,nki->nk", cands, cands)
    best = np.argmax(norms, axis=1)
    v = cands[np.arange(cov.shape[0]), best]
    length = np.sqrt(norms[np.arange(cov.shape[0]), best])
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.where(length > 0.0, length, np.nan)[:, None]
