"""Poses of the project, on top of :class:`scipy.spatial.transform.Rotation`.

The convention, written down once for the whole project
--------------------------------------------------------
* A pose is a 7-vector ``[x, y, z, qw, qx, qy, qz]``: a position in metres and a rotation
  quaternion in **scalar-first** order, MuJoCo's order, which scipy reads and writes with
  ``Rotation.from_quat(q, scalar_first=True)`` / ``as_quat(scalar_first=True)``.
* A quaternion is a rotation only once normalised. A 7-vector is *projected* onto SE(3) by
  normalising its quaternion (:func:`project_pose`); the sign is kept.
* ``q`` and ``-q`` are one rotation. Before a Gaussian is fitted to quaternions they are put on
  one hemisphere (:func:`align_sequences`): the mean of ``q`` and ``-q`` is zero.
* Composition: ``compose_poses(a, b)`` is the pose whose homogeneous matrix is ``T_a @ T_b``
  (``b`` expressed in ``a``'s frame). A keyframe in an object's frame is ``inv(object) o ee``
  (:func:`to_object_frame`) and returns to the robot frame as ``object o keyframe``
  (:func:`to_robot_frame`). Rotation products are Hamilton products, as scipy's.
* Functions that produce rotations return unit quaternions with the sign the algebra gives (no
  canonicalisation), so ``to_robot_frame(to_object_frame(p, o), o)`` gives back ``p``'s own
  sign.

Everything else about rotations (matrices, rotation vectors, Euler angles, means) is scipy's;
this module holds what is particular to the project: the validation at the door (``check_*``),
the projection, the frame changes and the hemisphere alignment, and the few quaternion
operations on the path from a sampled keyframe to the simulated robot (:func:`quat_multiply`,
:func:`quat_from_axis_angle`, :func:`rotation_distance`, :func:`slerp`).

Those few are not scipy's so that they compute with the arithmetic every published result was
computed with: scipy agrees to within 1e-15, not bit for bit, and the contact simulation
amplifies such differences (docs/decisions/reproducibility.md, "Own quaternion arithmetic on the
execution path"). The tests check each of them against scipy.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

__all__ = [
    "align_hemisphere",
    "align_sequences",
    "check_pose",
    "check_poses",
    "check_quaternion",
    "compose_poses",
    "invert_pose",
    "project_pose",
    "quat_from_axis_angle",
    "quat_multiply",
    "rotation",
    "rotation_distance",
    "slerp",
    "to_object_frame",
    "to_robot_frame",
]

#: Quaternion norms below this are treated as zero (no rotation can be recovered from them).
QUAT_NORM_EPS = 1e-12


# ---------------------------------------------------------------------------------------------
# validation at the door
# ---------------------------------------------------------------------------------------------


def _as_float(x: ArrayLike, name: str) -> np.ndarray:
    try:
        return np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name}: expected a numeric array, got {type(x).__name__} ({exc})"
        ) from exc


def _check_finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{name}: expected finite values, got {len(bad)} non-finite entr"
            f"{'y' if len(bad) == 1 else 'ies'} (first at index {first}: {arr[first]!r})"
        )


def _check_quat_norms(quats: np.ndarray, name: str) -> None:
    norms = np.linalg.norm(quats, axis=-1)
    if np.any(norms < QUAT_NORM_EPS):
        idx = np.argwhere(norms < QUAT_NORM_EPS)
        first = tuple(int(i) for i in idx[0]) if idx.size else ()
        raise ValueError(
            f"{name}: expected non-zero quaternions, got {len(idx)} with norm < {QUAT_NORM_EPS:g}"
            + (f" (first at index {first})" if first else "")
        )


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
    ndarray of float, shape (..., 4)
        The input as floats (not normalised).

    Raises
    ------
    ValueError
        If the last axis is not 4, a value is NaN/inf, or a quaternion has (near) zero norm.
    """
    arr = _as_float(q, name)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(f"{name}: expected quaternions of shape (..., 4), got shape {arr.shape}")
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
    ndarray of float, shape (7,)
        The pose as floats (quaternion not normalised).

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
    ndarray of float, shape (m, 7)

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


# ---------------------------------------------------------------------------------------------
# projection and frames (inputs are trusted: validated at the door)
# ---------------------------------------------------------------------------------------------


def rotation(q: ArrayLike) -> Rotation:
    """The scipy ``Rotation`` of scalar-first quaternions ``q`` of shape (..., 4)."""
    return Rotation.from_quat(q, scalar_first=True)


def project_pose(p: ArrayLike) -> np.ndarray:
    """Project 7-vectors onto SE(3) by normalising the quaternion part.

    Parameters
    ----------
    p : array_like, shape (..., 7)
        Non-zero quaternion parts (not checked here: see :func:`check_poses`).

    Returns
    -------
    ndarray, shape (..., 7)
        Same positions, unit quaternions (sign kept); a new array.
    """
    out = np.array(p, dtype=float)
    out[..., 3:] /= np.linalg.norm(out[..., 3:], axis=-1, keepdims=True)
    return out


def _normalized(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _conjugate(q: np.ndarray) -> np.ndarray:
    out = np.array(q, dtype=float)
    out[..., 1:] *= -1.0
    return out


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for quaternions (..., 4) (normalised here) and vectors (..., 3)."""
    u = _normalized(q)
    w = u[..., :1]
    xyz = u[..., 1:]
    t = 2.0 * np.cross(xyz, v)
    return v + w * t + np.cross(xyz, t)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a b`` (rotation ``b`` first, then ``a``: ``R_a R_b``).

    Parameters
    ----------
    a, b : array_like, shape (..., 4)
        Broadcast against each other; not normalised (the product of unit quaternions is unit).

    Returns
    -------
    ndarray, shape (..., 4)
    """
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Quaternions of rotations by ``angle`` (rad, right-handed) about ``axis``.

    Parameters
    ----------
    axis : array_like, shape (..., 3)
        Non-zero rotation axes (normalised here).
    angle : array_like, shape (...)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * angle[..., None]
    vec = np.sin(half) * axis / n
    w = np.broadcast_to(np.cos(half), vec.shape[:-1] + (1,))
    return np.concatenate([w, vec], axis=-1)


def rotation_distance(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Angle of the rotation taking ``q1`` to ``q2``, in ``[0, pi]``; ``q`` and ``-q`` are equal.

    ``2 atan2(|vec(q1^-1 q2)|, |w(q1^-1 q2)|)``, accurate for small angles too.

    Parameters
    ----------
    q1, q2 : array_like, shape (..., 4)
        Broadcast against each other; normalised here.

    Returns
    -------
    ndarray, shape (...)
    """
    q1 = np.asarray(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    d = quat_multiply(_conjugate(_normalized(q1)), _normalized(q2))
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Spherical linear interpolation along the shortest path, returning unit quaternions.

    ``slerp(q0, q1, 0)`` is ``q0`` (normalised) and ``slerp(q0, q1, 1)`` is ``q1`` with the sign
    of ``q0``'s hemisphere; between them the rotation turns at a constant rate about a fixed
    axis.

    Parameters
    ----------
    q0, q1 : array_like, shape (..., 4)
        End rotations (normalised here); broadcast against each other.
    t : float or array_like, shape (...)
        Interpolation parameters; a trailing axis is added (``t`` of shape ``(n,)`` with ``q0``
        of shape ``(n, 4)`` interpolates row by row).

    Returns
    -------
    ndarray, shape broadcast(t.shape + (1,), q0.shape, q1.shape)
    """
    a = _normalized(np.asarray(q0, dtype=float))
    b = _normalized(np.asarray(q1, dtype=float))
    t = np.asarray(t, dtype=float)[..., None]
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


def compose_poses(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Compose poses: ``a`` then ``b`` (``b`` expressed in ``a``'s frame), i.e. ``T_a @ T_b``.

    Parameters
    ----------
    a, b : array_like, shape (..., 7)
        Broadcast against each other; quaternions normalised here.

    Returns
    -------
    ndarray, shape (..., 7)
        Position ``p_a + R_a p_b``; unit quaternion ``q_a q_b`` (sign from the product).
    """
    a = project_pose(a)
    b = project_pose(b)
    pos = a[..., :3] + _rotate(a[..., 3:], b[..., :3])
    q = quat_multiply(a[..., 3:], b[..., 3:])
    return np.concatenate([pos, _normalized(q)], axis=-1)


def invert_pose(p: ArrayLike) -> np.ndarray:
    """Inverse poses (``inv(T)``): position ``-R^T t``, quaternion ``conj(q)`` (unit).

    Parameters
    ----------
    p : array_like, shape (..., 7)

    Returns
    -------
    ndarray, shape (..., 7)
    """
    arr = project_pose(p)
    q_inv = _conjugate(arr[..., 3:])
    return np.concatenate([-_rotate(q_inv, arr[..., :3]), q_inv], axis=-1)


def to_object_frame(ee_pose: ArrayLike, object_pose: ArrayLike) -> np.ndarray:
    """Express end-effector poses in an object's frame: ``inv(object) o ee``.

    This makes the paper's *action keyframe* (Sec. III-A) of an end-effector pose.

    Parameters
    ----------
    ee_pose : array_like, shape (7,) or (m, 7)
        End-effector poses, robot frame.
    object_pose : array_like, shape (7,)
        The object's pose, robot frame.

    Returns
    -------
    ndarray, shape like ``ee_pose``
        Unit quaternions.
    """
    return compose_poses(invert_pose(object_pose), ee_pose)


def to_robot_frame(keyframe: ArrayLike, object_pose: ArrayLike) -> np.ndarray:
    """Express object-frame keyframes in the robot frame: ``object o keyframe``.

    This makes the paper's *execution keyframes* (Sec. III-C) of action keyframes and the
    current object pose; the inverse of :func:`to_object_frame` for the same ``object_pose``.

    Parameters
    ----------
    keyframe : array_like, shape (7,) or (m, 7)
        Poses in the object frame (quaternions need not be unit).
    object_pose : array_like, shape (7,)
        The object's pose, robot frame.

    Returns
    -------
    ndarray, shape like ``keyframe``
        Unit quaternions.
    """
    return compose_poses(object_pose, keyframe)


# ---------------------------------------------------------------------------------------------
# hemisphere alignment
# ---------------------------------------------------------------------------------------------


def align_hemisphere(quats: ArrayLike, reference: ArrayLike) -> np.ndarray:
    """Flip quaternion signs so that every quaternion has a non-negative dot with ``reference``.

    Only signs change (never the rotation, never the norm).

    Parameters
    ----------
    quats : array_like, shape (..., 4)
    reference : array_like, shape (4,) or broadcastable to ``quats``

    Returns
    -------
    ndarray, shape (..., 4)
        A new array.
    """
    q = np.asarray(quats, dtype=float)
    dot = np.sum(q * np.asarray(reference, dtype=float), axis=-1, keepdims=True)
    return np.where(dot < 0.0, -q, q)


def align_sequences(sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Put the quaternions of several pose sequences on one hemisphere, for fitting Gaussians.

    Rule: the reference is the chordal L2 mean rotation of *all* quaternions of all sequences
    (Markley et al., "Averaging Quaternions", JGCD 2007; scipy's ``Rotation.mean``), with
    ``w >= 0``; every quaternion is flipped to a non-negative dot with it. Positions and
    rotations are unchanged.

    Properties:

    * Sign-invariant and deterministic: the reference does not depend on the input signs, so
      sign-flipped copies of the same demonstrations give identical outputs (except for a
      quaternion exactly 180 degrees from the reference, where the dot is 0 and the sign kept).
    * Consistent for keyframe skills: a rotation at angle ``a`` from the reference has its
      aligned quaternion at angle ``a / 2`` from it on S^3, so two rotations with
      ``a1 + a2 < 180`` degrees end up with a positive dot with each other: all rotations within
      90 degrees of the mean are pairwise on one hemisphere, and the Euclidean mean of their
      quaternions (a Gaussian's mean) renormalises to a sensible rotation. The end-effector
      orientations of a table-top keyframe skill (a gripper pointing down that turns and tilts by
      up to ~90-120 degrees in total) lie well within 90 degrees of their overall mean.
    * Limit: rotations near 180 degrees from the global mean may be split between hemispheres
      even when close to each other.

    Parameters
    ----------
    sequences : sequence of array, each shape (m_d, 7)
        Validated poses (:func:`check_poses`); at least one sequence.

    Returns
    -------
    list of ndarray, each shape (m_d, 7)
        New arrays, in the input order; quaternions not normalised.
    """
    if not len(sequences):
        raise ValueError("sequences: expected at least one sequence, got none")
    mean = rotation(np.concatenate([s[:, 3:] for s in sequences], axis=0)).mean()
    reference = mean.as_quat(canonical=True, scalar_first=True)
    out = []
    for s in sequences:
        a = np.array(s, dtype=float)
        a[:, 3:] = align_hemisphere(s[:, 3:], reference)
        out.append(a)
    return out
