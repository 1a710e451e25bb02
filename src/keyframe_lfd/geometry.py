"""Poses, quaternions, object-frame transforms and quaternion sign alignment.

Conventions (see ``DESIGN.md``)
-------------------------------
* A pose is a 7-vector ``[x, y, z, qw, qx, qy, qz]``: a position in metres and a quaternion in
  MuJoCo's scalar-first order. A quaternion ``q`` is a rotation only after normalisation; a 7-vector
  is *projected* onto SE(3) by normalising its quaternion part (:func:`project_pose`).
* Quaternions use the Hamilton product; ``quat_to_matrix(quat_multiply(a, b)) ==
  quat_to_matrix(a) @ quat_to_matrix(b)``.  ``q`` and ``-q`` are the same rotation.
* Composition: ``compose_poses(a, b)`` is "a then b expressed in a's frame", i.e. the pose whose
  matrix is ``T_a @ T_b``.  A keyframe in the object frame is ``inv(object) o ee``
  (:func:`to_object_frame`) and goes back to the robot frame by ``object o keyframe``
  (:func:`to_robot_frame`).
* All functions are vectorised over leading axes: poses ``(..., 7)``, quaternions ``(..., 4)``,
  rotation matrices ``(..., 3, 3)``, homogeneous matrices ``(..., 4, 4)``; arguments broadcast
  like numpy arrays.
* Functions that produce rotations return unit quaternions.  They keep the sign that the algebra
  gives (no canonicalisation), so ``to_robot_frame(to_object_frame(p, o), o)`` returns ``p``'s
  quaternion with ``p``'s own sign; only :func:`matrix_to_quat`, :func:`quaternion_mean` and
  :func:`canonical_quaternion` choose a sign (``w >= 0``).

Why sign alignment matters
--------------------------
The action model fits Gaussians to 7-vectors.  A Gaussian over quaternions is meaningful only if
the quaternions of one cluster lie on one hemisphere of S^3: ``q`` and ``-q`` are the same rotation
but opposite points in R^4, and a mean of the two is zero.  :func:`align_hemisphere`,
:func:`align_sequences` and :func:`align_to_states` flip signs (never the rotation) before fitting.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "IDENTITY_POSE",
    "IDENTITY_QUAT",
    "align_hemisphere",
    "align_sequences",
    "align_to_states",
    "canonical_quaternion",
    "check_pose",
    "check_poses",
    "check_quaternion",
    "compose_poses",
    "invert_pose",
    "matrix_to_pose",
    "matrix_to_quat",
    "normalize_quaternion",
    "pose_distance",
    "pose_to_matrix",
    "project_pose",
    "quat_conjugate",
    "quat_from_axis_angle",
    "quat_from_yaw",
    "quat_multiply",
    "quat_to_matrix",
    "quat_to_rotvec",
    "quaternion_mean",
    "rotate_vector",
    "rotation_distance",
    "rotvec_to_quat",
    "slerp",
    "to_object_frame",
    "to_robot_frame",
    "yaw_from_quat",
]

#: Quaternion norms below this are treated as zero (no rotation can be recovered from them).
QUAT_NORM_EPS = 1e-12

#: The identity rotation ``[1, 0, 0, 0]`` (scalar first).
IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY_QUAT.flags.writeable = False

#: The identity pose ``[0, 0, 0, 1, 0, 0, 0]``.
IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
IDENTITY_POSE.flags.writeable = False


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def _as_float(x: ArrayLike, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name}: expected a numeric array, got {type(x).__name__} ({exc})"
        ) from exc
    return arr


def _check_finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0]) if bad.size else ()
        raise ValueError(
            f"{name}: expected finite values, got {len(bad)} non-finite entr"
            f"{'y' if len(bad) == 1 else 'ies'} (first at index {first}: {arr[first]!r})"
        )


def _check_last_dim(arr: np.ndarray, size: int, name: str, what: str) -> None:
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise ValueError(f"{name}: expected {what} of shape (..., {size}), got shape {arr.shape}")


def _check_quat_norms(quats: np.ndarray, name: str) -> np.ndarray:
    """Return the norms of ``quats (..., 4)``; raise if any is (near) zero."""
    norms = np.linalg.norm(quats, axis=-1)
    if np.any(norms < QUAT_NORM_EPS):
        idx = np.argwhere(norms < QUAT_NORM_EPS)
        first = tuple(int(i) for i in idx[0]) if idx.size else ()
        raise ValueError(
            f"{name}: expected non-zero quaternions, got {len(idx)} with norm < {QUAT_NORM_EPS:g}"
            + (f" (first at index {first})" if first else "")
        )
    return norms


def check_quaternion(q: ArrayLike, name: str = "q") -> np.ndarray:
    """Validate one or many quaternions.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Quaternions ``[w, x, y, z]``; need not be unit.
    name : str
        Name used in error messages.

    Returns
    -------
    q : ndarray of float, shape (..., 4)
        A float copy-free view of the input (not normalised).

    Raises
    ------
    ValueError
        If the last axis is not 4, a value is NaN/inf, or a quaternion has (near) zero norm.
    """
    arr = _as_float(q, name)
    _check_last_dim(arr, 4, name, "quaternion")
    _check_finite(arr, name)
    _check_quat_norms(arr, name)
    return arr


def check_pose(pose: ArrayLike, name: str = "pose") -> np.ndarray:
    """Validate a single pose.

    Parameters
    ----------
    pose : array_like, shape (7,)
        ``[x, y, z, qw, qx, qy, qz]``.
    name : str
        Name used in error messages.

    Returns
    -------
    pose : ndarray of float, shape (7,)
        The pose as a float array (quaternion not normalised).

    Raises
    ------
    ValueError
        If the shape is not ``(7,)``, a value is NaN/inf, or the quaternion is zero.
    """
    arr = _as_float(pose, name)
    if arr.shape != (7,):
        raise ValueError(f"{name}: expected a pose of shape (7,), got shape {arr.shape}")
    _check_finite(arr, name)
    _check_quat_norms(arr[3:], name)
    return arr


def check_poses(X: ArrayLike, name: str = "X", min_length: int = 1) -> np.ndarray:
    """Validate a sequence of poses.

    Parameters
    ----------
    X : array_like, shape (m, 7)
        Poses ``[x, y, z, qw, qx, qy, qz]``, one per row.
    name : str
        Name used in error messages.
    min_length : int
        Minimum number of rows ``m`` (default 1: an empty sequence is an error).

    Returns
    -------
    X : ndarray of float, shape (m, 7)

    Raises
    ------
    ValueError
        If ``X`` is not 2-D with 7 columns, has fewer than ``min_length`` rows, contains NaN/inf,
        or has a zero quaternion.
    """
    arr = _as_float(X, name)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(f"{name}: expected poses of shape (m, 7), got shape {arr.shape}")
    if arr.shape[0] < min_length:
        raise ValueError(
            f"{name}: expected at least {min_length} pose(s), got {arr.shape[0]}"
            f" (shape {arr.shape})"
        )
    _check_finite(arr, name)
    _check_quat_norms(arr[:, 3:], name)
    return arr


def _poses(p: ArrayLike, name: str) -> np.ndarray:
    arr = _as_float(p, name)
    _check_last_dim(arr, 7, name, "poses")
    _check_finite(arr, name)
    _check_quat_norms(arr[..., 3:], name)
    return arr


def _vectors(v: ArrayLike, name: str) -> np.ndarray:
    arr = _as_float(v, name)
    _check_last_dim(arr, 3, name, "vectors")
    _check_finite(arr, name)
    return arr


# ---------------------------------------------------------------------------------------------
# quaternions
# ---------------------------------------------------------------------------------------------


def normalize_quaternion(q: ArrayLike) -> np.ndarray:
    """Return unit quaternions.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    q_unit : ndarray, shape (..., 4)
        ``q / |q|`` (sign kept).

    Raises
    ------
    ValueError
        For a zero or non-finite quaternion or a wrong shape.
    """
    arr = check_quaternion(q)
    return arr / np.linalg.norm(arr, axis=-1, keepdims=True)


def canonical_quaternion(q: ArrayLike) -> np.ndarray:
    """Return unit quaternions with the sign chosen so that ``w >= 0``.

    Ties (``w == 0``, 180-degree rotations) are broken by the first non-zero of ``x, y, z``
    being positive, so the representative is unique.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    q_canon : ndarray, shape (..., 4)
    """
    u = normalize_quaternion(q)
    tol = 1e-15
    sign = np.ones(u.shape[:-1])
    decided = np.zeros(u.shape[:-1], dtype=bool)
    for k in range(4):
        c = u[..., k]
        here = ~decided & (np.abs(c) > tol)
        sign = np.where(here & (c < 0), -1.0, sign)
        decided |= here
    return u * sign[..., None]


def project_pose(p: ArrayLike) -> np.ndarray:
    """Project 7-vectors onto SE(3) by normalising the quaternion part.

    Parameters
    ----------
    p : array_like, shape (..., 7)

    Returns
    -------
    p_proj : ndarray, shape (..., 7)
        Same positions, unit quaternions (sign kept).
    """
    arr = _poses(p, "p")
    out = arr.copy()
    out[..., 3:] = arr[..., 3:] / np.linalg.norm(arr[..., 3:], axis=-1, keepdims=True)
    return out


def quat_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``, as matrices ``R_a @ R_b``).

    Parameters
    ----------
    a, b : array_like, shape (..., 4)
        Broadcast against each other. Not normalised (the product of unit quaternions is unit).

    Returns
    -------
    ab : ndarray, shape (..., 4)
    """
    a = _as_float(a, "a")
    b = _as_float(b, "b")
    _check_last_dim(a, 4, "a", "quaternions")
    _check_last_dim(b, 4, "b", "quaternions")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> np.ndarray:
    """Conjugate ``[w, -x, -y, -z]`` (the inverse rotation for a unit quaternion).

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    q_conj : ndarray, shape (..., 4)
    """
    arr = _as_float(q, "q")
    _check_last_dim(arr, 4, "q", "quaternions")
    out = arr.copy()
    out[..., 1:] *= -1.0
    return out


def quat_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrices of quaternions (normalised first).

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
        ``R @ v`` rotates a vector ``v`` expressed in the rotated frame into the reference frame.
    """
    w, x, y, z = np.moveaxis(normalize_quaternion(q), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R = np.stack(
        [
            1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy),
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(w.shape + (3, 3))


def matrix_to_quat(R: ArrayLike, atol: float = 1e-6) -> np.ndarray:
    """Unit quaternions of rotation matrices (Shepperd's method, numerically stable everywhere).

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)
        Rotation matrices; must be orthonormal with determinant +1 to within ``atol``.
    atol : float
        Tolerance for the orthonormality check.

    Returns
    -------
    q : ndarray, shape (..., 4)
        Canonical sign (``w >= 0``, see :func:`canonical_quaternion`).

    Raises
    ------
    ValueError
        For a wrong shape, non-finite entries, or a matrix that is not a rotation.
    """
    R = _as_float(R, "R")
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected rotation matrices of shape (..., 3, 3), got shape {R.shape}")
    _check_finite(R, "R")
    eye_err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(R)
    if np.any(eye_err > atol) or np.any(det <= 0):
        raise ValueError(
            "R: expected rotation matrices (R^T R = I, det R = +1), got max |R^T R - I| = "
            f"{float(np.max(eye_err)):.3g} and min det = {float(np.min(det)):.3g}"
        )
    r = {(i, j): R[..., i, j] for i in range(3) for j in range(3)}
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    # Each candidate is 4*c*q for c the component on its diagonal; pick the largest diagonal.
    cands = np.stack(
        [
            np.stack([1 + trace, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]], -1),
            np.stack(
                [r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0],
                 r[0, 2] + r[2, 0]], -1),
            np.stack(
                [r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2],
                 r[1, 2] + r[2, 1]], -1),
            np.stack(
                [r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1],
                 1 - r[0, 0] - r[1, 1] + r[2, 2]], -1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4)  # fmt: skip
    diag = np.stack([cands[..., k, k] for k in range(4)], axis=-1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return canonical_quaternion(q)


def quat_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Quaternion of a rotation by ``angle`` (radians, right-handed) about ``axis``.

    Parameters
    ----------
    axis : array_like, shape (..., 3)
        Rotation axes (normalised here; must be non-zero).
    angle : array_like, shape (...)
        Angles in radians; broadcast against ``axis[..., 0]``.

    Returns
    -------
    q : ndarray, shape (..., 4)
    """
    axis = _vectors(axis, "axis")
    angle = _as_float(angle, "angle")
    _check_finite(angle, "angle")
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n < QUAT_NORM_EPS):
        raise ValueError(f"axis: expected non-zero rotation axes, got norm {float(np.min(n)):.3g}")
    half = 0.5 * angle[..., None]
    vec = np.sin(half) * axis / n
    w = np.broadcast_to(np.cos(half), vec.shape[:-1] + (1,))
    return np.concatenate([w, vec], axis=-1)


def quat_from_yaw(yaw: ArrayLike) -> np.ndarray:
    """Quaternion of a rotation by ``yaw`` radians about +z.

    Parameters
    ----------
    yaw : array_like, shape (...)

    Returns
    -------
    q : ndarray, shape (..., 4)
        ``[cos(yaw/2), 0, 0, sin(yaw/2)]``.
    """
    yaw = _as_float(yaw, "yaw")
    _check_finite(yaw, "yaw")
    zero = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), zero, zero, np.sin(0.5 * yaw)], axis=-1)


def yaw_from_quat(q: ArrayLike) -> np.ndarray:
    """Yaw (heading about +z) of a rotation, in ``(-pi, pi]``.

    The yaw of a ZYX (yaw-pitch-roll) decomposition: the heading of the rotated x axis projected
    onto the xy plane. For a pure rotation about z it is that rotation's angle.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    yaw : ndarray, shape (...)
    """
    w, x, y, z = np.moveaxis(normalize_quaternion(q), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotate_vector(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Rotate vectors by quaternions (``R(q) @ v``), broadcasting.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Normalised here.
    v : array_like, shape (..., 3)

    Returns
    -------
    v_rot : ndarray, shape (..., 3)
    """
    u = normalize_quaternion(q)
    v = _vectors(v, "v")
    w = u[..., :1]
    xyz = u[..., 1:]
    t = 2.0 * np.cross(xyz, v)
    return v + w * t + np.cross(xyz, t)


def quat_to_rotvec(q: ArrayLike) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of quaternions; the shortest rotation.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    rotvec : ndarray, shape (..., 3)
    """
    u = normalize_quaternion(q)
    u = np.where(u[..., :1] < 0, -u, u)  # w >= 0 -> angle in [0, pi]
    s = np.linalg.norm(u[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, u[..., 0])
    # angle / sin(angle / 2); -> 2 as s -> 0 (series 2 + angle^2 / 12)
    small = s < 1e-8
    scale = np.where(small, 2.0 + angle**2 / 12.0, angle / np.where(small, 1.0, s))
    return u[..., 1:] * scale[..., None]


def rotvec_to_quat(rotvec: ArrayLike) -> np.ndarray:
    """Unit quaternions of rotation vectors (axis * angle).

    Parameters
    ----------
    rotvec : array_like, shape (..., 3)

    Returns
    -------
    q : ndarray, shape (..., 4)
    """
    v = _vectors(rotvec, "rotvec")
    angle = np.linalg.norm(v, axis=-1)
    half = 0.5 * angle
    small = angle < 1e-8
    # sin(angle/2) / angle -> 1/2 - angle^2/48
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half)[..., None], v * k[..., None]], axis=-1)


def rotation_distance(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Angle of the rotation taking ``q1`` to ``q2``, in ``[0, pi]``; ``q`` and ``-q`` are equal.

    Computed as ``2 atan2(|vec(q1^-1 q2)|, |w(q1^-1 q2)|)``, accurate for small angles too.

    Parameters
    ----------
    q1, q2 : array_like, shape (..., 4)
        Broadcast against each other; normalised here.

    Returns
    -------
    angle : ndarray, shape (...)
        Radians.
    """
    d = quat_multiply(quat_conjugate(normalize_quaternion(q1)), normalize_quaternion(q2))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Spherical linear interpolation along the shortest path, returning unit quaternions.

    ``slerp(q0, q1, 0)`` is ``q0`` (normalised) and ``slerp(q0, q1, 1)`` is ``q1`` with the sign
    of the hemisphere of ``q0`` (the same rotation as ``q1``). Between them, the rotation turns
    at a constant rate about a fixed axis through the angle ``rotation_distance(q0, q1)``.

    Parameters
    ----------
    q0, q1 : array_like, shape (..., 4)
        End rotations (normalised here); broadcast against each other.
    t : float or array_like, shape (...)
        Interpolation parameters (typically in [0, 1]; values outside extrapolate along the same
        great circle); a trailing axis is added, so ``t`` of shape ``(k,)`` with single ``q0``,
        ``q1`` of shape ``(4,)`` gives ``(k, 4)``, and ``t`` of shape ``(n,)`` with ``q0`` of shape
        ``(n, 4)`` interpolates row by row.

    Returns
    -------
    q : ndarray, shape broadcast(t.shape + (1,), q0.shape, q1.shape)
    """
    a = normalize_quaternion(q0)
    b = normalize_quaternion(q1)
    t = _as_float(t, "t")
    _check_finite(t, "t")
    t = t[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    # angle between a and b on S^3 (half the rotation angle), accurate near 0
    theta = np.arctan2(np.linalg.norm(b - dot * a, axis=-1, keepdims=True), dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    q = wa * a + wb * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# poses
# ---------------------------------------------------------------------------------------------


def pose_to_matrix(p: ArrayLike) -> np.ndarray:
    """Homogeneous matrices of poses (quaternions normalised first).

    Parameters
    ----------
    p : array_like, shape (..., 7)

    Returns
    -------
    T : ndarray, shape (..., 4, 4)
    """
    arr = _poses(p, "p")
    T = np.zeros(arr.shape[:-1] + (4, 4))
    T[..., :3, :3] = quat_to_matrix(arr[..., 3:])
    T[..., :3, 3] = arr[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: ArrayLike, atol: float = 1e-6) -> np.ndarray:
    """Poses of homogeneous matrices.

    Parameters
    ----------
    T : array_like, shape (..., 4, 4)
        Last row must be ``[0, 0, 0, 1]`` and the rotation block a rotation (to ``atol``).
    atol : float
        Tolerance of the rotation and last-row checks.

    Returns
    -------
    p : ndarray, shape (..., 7)
        Unit quaternion with canonical sign (``w >= 0``).
    """
    T = _as_float(T, "T")
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"T: expected homogeneous matrices of shape (..., 4, 4), got {T.shape}")
    _check_finite(T, "T")
    last = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    if last > atol:
        raise ValueError(f"T: expected last row [0, 0, 0, 1], got deviation {last:.3g}")
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3], atol=atol)], axis=-1)


def compose_poses(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Compose poses: ``a`` then ``b`` (``b`` expressed in ``a``'s frame), i.e. ``T_a @ T_b``.

    Parameters
    ----------
    a, b : array_like, shape (..., 7)
        Broadcast against each other; quaternions normalised here.

    Returns
    -------
    ab : ndarray, shape (..., 7)
        Position ``p_a + R_a p_b``, unit quaternion ``q_a * q_b`` (sign from the product).
    """
    a = project_pose(a)
    b = project_pose(b)
    pos = a[..., :3] + rotate_vector(a[..., 3:], b[..., :3])
    q = quat_multiply(a[..., 3:], b[..., 3:])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.concatenate([pos, q], axis=-1)


def invert_pose(p: ArrayLike) -> np.ndarray:
    """Inverse poses (``inv(T)``).

    Parameters
    ----------
    p : array_like, shape (..., 7)

    Returns
    -------
    p_inv : ndarray, shape (..., 7)
        Position ``-R^T t``, quaternion ``conj(q)`` (unit).
    """
    arr = project_pose(p)
    q_inv = quat_conjugate(arr[..., 3:])
    return np.concatenate([-rotate_vector(q_inv, arr[..., :3]), q_inv], axis=-1)


def _pose_or_poses(x: ArrayLike, name: str) -> np.ndarray:
    arr = _as_float(x, name)
    if arr.ndim == 1:
        return check_pose(arr, name)
    if arr.ndim == 2:
        return check_poses(arr, name, min_length=0)
    raise ValueError(f"{name}: expected a pose (7,) or poses (m, 7), got shape {arr.shape}")


def to_object_frame(ee_pose: ArrayLike, object_pose: ArrayLike) -> np.ndarray:
    """Express end-effector poses in an object's frame: ``inv(object) o ee``.

    This makes the "action keyframe" of the paper (Sec. III-A) from an end-effector pose in the
    robot frame.

    Parameters
    ----------
    ee_pose : array_like, shape (7,) or (m, 7)
        End-effector poses, robot frame.
    object_pose : array_like, shape (7,)
        The object's pose, robot frame.

    Returns
    -------
    keyframe : ndarray, shape like ``ee_pose``
        Unit quaternions.
    """
    ee = _pose_or_poses(ee_pose, "ee_pose")
    obj = check_pose(object_pose, "object_pose")
    return compose_poses(invert_pose(obj), ee)


def to_robot_frame(keyframe: ArrayLike, object_pose: ArrayLike) -> np.ndarray:
    """Express object-frame keyframes in the robot frame: ``object o keyframe``.

    This makes the "execution keyframes" of the paper (Sec. III-C) from action keyframes and the
    current object pose. Inverse of :func:`to_object_frame` for the same ``object_pose``.

    Parameters
    ----------
    keyframe : array_like, shape (7,) or (m, 7)
        Poses in the object frame (quaternions need not be unit; they are projected).
    object_pose : array_like, shape (7,)
        The object's pose, robot frame.

    Returns
    -------
    pose : ndarray, shape like ``keyframe``
        Unit quaternions.
    """
    kf = _pose_or_poses(keyframe, "keyframe")
    obj = check_pose(object_pose, "object_pose")
    return compose_poses(obj, kf)


def pose_distance(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation distances between poses.

    Parameters
    ----------
    a, b : array_like, shape (..., 7)
        Broadcast against each other.

    Returns
    -------
    translation : ndarray, shape (...)
        Euclidean distance between positions, metres.
    rotation : ndarray, shape (...)
        :func:`rotation_distance` between the quaternions, radians in ``[0, pi]``.
    """
    a = _poses(a, "a")
    b = _poses(b, "b")
    return (
        np.linalg.norm(a[..., :3] - b[..., :3], axis=-1),
        rotation_distance(a[..., 3:], b[..., 3:]),
    )


# ---------------------------------------------------------------------------------------------
# sign alignment and averaging
# ---------------------------------------------------------------------------------------------


def align_hemisphere(quats: ArrayLike, reference: ArrayLike) -> np.ndarray:
    """Flip quaternion signs so that every quaternion has a non-negative dot with ``reference``.

    Only signs change (never the rotation, never the norm).

    Parameters
    ----------
    quats : array_like, shape (..., 4)
    reference : array_like, shape (4,) or broadcastable to ``quats``
        Reference quaternions (need not be unit).

    Returns
    -------
    aligned : ndarray, shape (..., 4)
        A new array.
    """
    q = check_quaternion(quats, "quats")
    ref = check_quaternion(reference, "reference")
    dot = np.sum(q * ref, axis=-1, keepdims=True)
    return np.where(dot < 0.0, -q, q)


def quaternion_mean(quats: ArrayLike, weights: ArrayLike | None = None) -> np.ndarray:
    """Average rotation by Markley's method, independent of the signs of the inputs.

    The mean is the eigenvector of the largest eigenvalue of ``M = sum_i w_i u_i u_i^T`` (``u_i``
    the normalised inputs); it maximises ``sum_i w_i (u_i . q)^2``, the chordal L2 mean on SO(3)
    (F. L. Markley et al., "Averaging Quaternions", JGCD 2007). Because ``u u^T`` is the same for
    ``u`` and ``-u``, the result does not depend on input signs.

    Parameters
    ----------
    quats : array_like, shape (n, 4)
        ``n >= 1`` quaternions.
    weights : array_like, shape (n,), optional
        Non-negative weights with positive sum; uniform if omitted.

    Returns
    -------
    mean : ndarray, shape (4,)
        Unit quaternion with canonical sign (``w >= 0``). If the largest eigenvalue is repeated
        (e.g. two rotations 180 degrees apart) the mean is not unique and one of them is returned.
    """
    q = check_quaternion(quats, "quats")
    if q.ndim != 2 or q.shape[0] < 1:
        raise ValueError(f"quats: expected shape (n, 4) with n >= 1, got shape {q.shape}")
    u = q / np.linalg.norm(q, axis=-1, keepdims=True)
    if weights is None:
        w = np.full(len(u), 1.0 / len(u))
    else:
        w = _as_float(weights, "weights")
        if w.shape != (len(u),):
            raise ValueError(f"weights: expected shape ({len(u)},), got shape {w.shape}")
        _check_finite(w, "weights")
        if np.any(w < 0) or w.sum() <= 0:
            raise ValueError(
                f"weights: expected non-negative weights with positive sum, got min {w.min():.3g}"
                f" and sum {w.sum():.3g}"
            )
    M = (u * w[:, None]).T @ u
    _, vecs = np.linalg.eigh(M)
    return canonical_quaternion(vecs[:, -1])


def align_sequences(sequences: Sequence[ArrayLike]) -> list[np.ndarray]:
    """Put the quaternions of several pose sequences on one hemisphere, for fitting Gaussians.

    Rule: the reference is the Markley mean (:func:`quaternion_mean`) of *all* quaternions of all
    sequences, canonicalised to ``w >= 0``; every quaternion is flipped to a non-negative dot
    with it. Positions and rotations are unchanged.

    Properties:

    * Sign-invariant and deterministic: the reference does not depend on the input signs, so
      sign-flipped copies of the same demonstrations give identical outputs (except for a
      quaternion exactly 180 degrees from the reference, where the dot is 0 and the sign kept).
    * Consistent for keyframe skills: if a rotation is at angle ``a`` from the reference, its
      aligned quaternion is at angle ``a / 2`` from the reference on S^3.  Two rotations with
      ``a1 + a2 < 180`` degrees therefore end up with a positive dot with each other; in
      particular all rotations within 90 degrees of the mean are pairwise on one hemisphere, and
      the Euclidean mean of their quaternions (a Gaussian's mean) renormalises to a sensible
      rotation.  The end-effector orientations of a table-top keyframe skill (closing a box,
      pouring: a gripper pointing down that turns and tilts by up to ~90-120 degrees in total)
      lie well within 90 degrees of their overall mean, which is why one global reference is
      enough here.
    * Limit: rotations near 180 degrees from the global mean may be split between hemispheres
      even when close to each other.  If a skill's orientations span more than that, align per
      keyframe/state with :func:`align_to_states` (reference = that state's mean).

    Parameters
    ----------
    sequences : sequence of array_like, each shape (m_d, 7)
        Demonstrations (``m_d >= 1`` may differ between them); at least one sequence.

    Returns
    -------
    aligned : list of ndarray, each shape (m_d, 7)
        New arrays (inputs not modified), in the input order; quaternions not normalised.
    """
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        raise ValueError(
            f"sequences: expected a list of (m_d, 7) arrays, got one array of shape "
            f"{sequences.shape} (wrap it in a list)"
        )
    seqs = [check_poses(s, name=f"sequences[{i}]") for i, s in enumerate(sequences)]
    if not seqs:
        raise ValueError("sequences: expected at least one sequence, got none")
    reference = quaternion_mean(np.concatenate([s[:, 3:] for s in seqs], axis=0))
    out = []
    for s in seqs:
        a = s.copy()
        a[:, 3:] = align_hemisphere(s[:, 3:], reference)
        out.append(a)
    return out


def align_to_states(
    X: ArrayLike, state_quats: ArrayLike, states: ArrayLike | None = None
) -> np.ndarray:
    """Align the quaternions of poses to per-row (per-HMM-state) reference quaternions.

    Use after an HMM has assigned keyframes to states: the reference of a keyframe is the mean
    quaternion of its state, so each state's Gaussian is fitted on one hemisphere even when
    different states' orientations are far apart.

    Parameters
    ----------
    X : array_like, shape (m, 7)
        Poses.
    state_quats : array_like, shape (m, 4), (4,) or (n_states, 4)
        References: one per row of ``X`` (or one for all rows); with ``states``, one per state.
    states : array_like of int, shape (m,), optional
        State index of each row; then row ``i`` uses ``state_quats[states[i]]``.

    Returns
    -------
    X_aligned : ndarray, shape (m, 7)
        A new array; only quaternion signs differ from ``X``.
    """
    X = check_poses(X, "X", min_length=0)
    refs = check_quaternion(state_quats, "state_quats")
    if states is not None:
        idx = np.asarray(states)
        if idx.shape != (len(X),) or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise ValueError(
                f"states: expected integer array of shape ({len(X)},), got {idx.dtype} {idx.shape}"
            )
        if refs.ndim != 2:
            raise ValueError(f"state_quats: expected shape (n_states, 4), got shape {refs.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(refs)):
            raise ValueError(
                f"states: expected indices in [0, {len(refs)}), got range "
                f"[{idx.min()}, {idx.max()}]"
            )
        refs = refs[idx]
    elif refs.shape not in ((4,), (len(X), 4)):
        raise ValueError(
            f"state_quats: expected shape (4,) or ({len(X)}, 4), got shape {refs.shape}"
        )
    out = X.copy()
    out[:, 3:] = align_hemisphere(X[:, 3:], refs)
    return out
