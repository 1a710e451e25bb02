"""The search parameters of a baseline: keyframes <-> one unconstrained vector, and its start.

Per keyframe its position and the rotation vector of its rotation relative to a reference (the
action model's mean orientation), ``R = R_ref @ exp([r]_x)`` (:func:`keyframes_to_params`,
:func:`params_to_keyframes`); unconstrained, so every vector is a valid keyframe sequence. A
keyframe layout with extra dimensions (:class:`keyframe_lfd.layout.KeyframeLayout`) adds them
(and its frame weights) as they are; without orientation the parameters are the positions and
those dimensions. A search starts (:func:`search_start`) at the model's ``optimalPath``, explored
with the model's own state covariances carried into the parameters
(:func:`exploration_covariance`; docs/decisions/baselines.md, "Exploration covariance of the
keyframe search").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from keyframe_lfd.baselines.validation import (
    _check_finite,
    _check_quats,
    _check_reference,
    _float_array,
)
from keyframe_lfd.layout import POSE, KeyframeLayout

if TYPE_CHECKING:  # pragma: no cover
    from keyframe_lfd.models import ActionModel


def _rotations(quats: np.ndarray) -> Rotation:
    """scipy rotations of quaternions ``(n, 4)`` ``[w, x, y, z]`` (normalised by scipy)."""
    return Rotation.from_quat(quats, scalar_first=True)


def _param_dim(layout: KeyframeLayout) -> int:
    """Search parameters per keyframe: a quaternion becomes a rotation vector (one fewer)."""
    return layout.dim - 1 if layout.orientation else layout.dim


def keyframes_to_params(
    keyframes: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """Keyframes -> search parameters: positions and rotation vectors about the references.

    Parameters
    ----------
    keyframes : array_like, shape (..., m, D)
        Object-frame keyframes (D = 7 for poses); quaternions need not be unit, their sign does
        not matter.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
        Each keyframe's reference orientation ``[w, x, y, z]`` (normalised here, sign irrelevant).
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).

    Returns
    -------
    params : ndarray, shape (..., P m)
        Per keyframe ``[x, y, z, r]`` (P = 6), ``r`` the rotation vector of ``R_ref^T
        R_keyframe`` (angle in ``[0, pi]``), then the layout's frame weights and extra
        dimensions; without orientation the keyframe itself (P = D). Wrong shapes, non-finite
        values or zero quaternions raise ``ValueError``.
    """
    if not layout.is_pose:
        return _layout_to_params(keyframes, reference_quats, layout)
    kf = _float_array(keyframes, "keyframes")
    if kf.ndim < 2 or kf.shape[-1] != 7:
        raise ValueError(f"keyframes: expected shape (..., m, 7), got {kf.shape}")
    m = kf.shape[-2]
    ref = _check_reference(reference_quats, m)
    _check_finite(kf, "keyframes")
    _check_quats(kf[..., 3:], "keyframes quaternions")
    lead = kf.shape[:-2]
    flat = kf.reshape(-1, m, 7)
    n = flat.shape[0]
    ref_rot = _rotations(np.tile(ref, (n, 1)))
    rel = ref_rot.inv() * _rotations(flat[:, :, 3:].reshape(-1, 4))
    rotvec = rel.as_rotvec().reshape(n, m, 3)
    params = np.concatenate([flat[:, :, :3], rotvec], axis=-1)
    return params.reshape(*lead, 6 * m)


def _layout_to_params(
    keyframes: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout
) -> np.ndarray:
    kf = _float_array(keyframes, "keyframes")
    if kf.ndim < 2 or kf.shape[-1] != layout.dim:
        raise ValueError(
            f"keyframes: expected shape (..., m, {layout.dim}) ({', '.join(layout.names)}), "
            f"got {kf.shape}"
        )
    _check_finite(kf, "keyframes")
    m = kf.shape[-2]
    if not layout.orientation:
        _check_no_reference(reference_quats, m)
        return kf.reshape(*kf.shape[:-2], m * layout.dim)
    rot = keyframes_to_params(kf[..., :7], reference_quats).reshape(*kf.shape[:-1], 6)
    return np.concatenate([rot, kf[..., 7:]], axis=-1).reshape(*kf.shape[:-2], m * (layout.dim - 1))


def _check_no_reference(reference_quats: ArrayLike, m: int) -> None:
    ref = np.asarray(reference_quats, dtype=float)
    if ref.shape != (m, 0):
        raise ValueError(
            f"reference_quats: expected shape ({m}, 0) for keyframes without orientation, "
            f"got {ref.shape}"
        )


def params_to_keyframes(
    params: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """Search parameters -> keyframes; the inverse of :func:`keyframes_to_params`.

    Parameters
    ----------
    params : array_like, shape (..., P m)
        Any rotation vectors are valid.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).

    Returns
    -------
    keyframes : ndarray, shape (..., m, D)
        Unit quaternions, each on its reference's hemisphere (``q . ref >= 0``), as an action model
        aligned to it has them. Round trips are exact for rotation vectors of norm ``< pi`` and
        for unit quaternions on those hemispheres.
    """
    if not layout.is_pose:
        return _params_to_layout(params, reference_quats, layout)
    p = _float_array(params, "params")
    if p.ndim < 1 or p.shape[-1] % 6 != 0 or p.shape[-1] == 0:
        raise ValueError(f"params: expected shape (..., 6 m) with m >= 1, got {p.shape}")
    m = p.shape[-1] // 6
    ref = _check_reference(reference_quats, m)
    _check_finite(p, "params")
    lead = p.shape[:-1]
    flat = p.reshape(-1, m, 6)
    n = flat.shape[0]
    ref_tiled = np.tile(ref, (n, 1))
    rot = _rotations(ref_tiled) * Rotation.from_rotvec(flat[:, :, 3:].reshape(-1, 3))
    quats = rot.as_quat(scalar_first=True)
    flip = np.sum(quats * ref_tiled, axis=-1) < 0.0
    quats[flip] *= -1.0
    keyframes = np.concatenate([flat[:, :, :3], quats.reshape(n, m, 4)], axis=-1)
    return keyframes.reshape(*lead, m, 7)


def _params_to_layout(
    params: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout
) -> np.ndarray:
    p = _float_array(params, "params")
    n_p = _param_dim(layout)
    if p.ndim < 1 or p.shape[-1] % n_p != 0 or p.shape[-1] == 0:
        raise ValueError(f"params: expected shape (..., {n_p} m) with m >= 1, got {p.shape}")
    _check_finite(p, "params")
    m = p.shape[-1] // n_p
    flat = p.reshape(*p.shape[:-1], m, n_p)
    if not layout.orientation:
        _check_no_reference(reference_quats, m)
        return flat
    pose = params_to_keyframes(flat[..., :6].reshape(*p.shape[:-1], 6 * m), reference_quats)
    return np.concatenate([pose, flat[..., 6:]], axis=-1)


def _quat_to_rotvec_jacobian(mu: np.ndarray) -> np.ndarray:
    """``d rotvec / d q`` at ``q = mu`` (4,), shape (3, 4); see :func:`exploration_covariance`."""
    norm = float(np.linalg.norm(mu))
    w, v = mu[0] / norm, mu[1:] / norm
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    # vec(r^* (x) dq) = -dq_w v + w dq_v - v x dq_v  for r = (w, v)
    M = np.hstack([-v[:, None], w * np.eye(3) - cross])
    return (2.0 / norm) * M


def exploration_covariance(
    state_covariances: ArrayLike, reference_quats: ArrayLike, layout: KeyframeLayout = POSE
) -> np.ndarray:
    """The action model's keyframe covariances in the search parameters, to first order.

    Parameters
    ----------
    state_covariances : array_like, shape (m, D, D)
        Emission covariances of the states along the executed path.
    reference_quats : array_like, shape (m, 4), or (m, 0) without orientation
        The quaternion parts ``mu_q`` of the same states' means, as the Gaussians have them (not
        quite unit): the linearisation points; the references are ``mu_q / |mu_q|``.
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose); its frame weights and extra
        dimensions keep their covariances.

    Returns
    -------
    covariance : ndarray, shape (P m, P m)
        Block diagonal; per keyframe ``T S T^T``, ``T = blockdiag(I_3, J)`` with
        ``J = (2 / |mu_q|) [-v | w I_3 - [v]_x]`` for ``mu_q / |mu_q| = [w, v]``: the linearised map
        from a quaternion deviation to a rotation vector. ``J`` changes sign with ``mu_q``, so pass
        ``mu_q`` with its Gaussian's sign (derivation: docs/decisions/baselines.md, "Exploration
        covariance of the keyframe search").
    """
    covs = _float_array(state_covariances, "state_covariances")
    D = layout.dim
    if covs.ndim != 3 or covs.shape[1:] != (D, D) or covs.shape[0] < 1:
        raise ValueError(f"state_covariances: expected shape (m, {D}, {D}), got {covs.shape}")
    _check_finite(covs, "state_covariances")
    m = covs.shape[0]
    if layout.orientation:
        ref = _check_reference(reference_quats, m)
    else:
        _check_no_reference(reference_quats, m)
    n_p = _param_dim(layout)
    out = np.zeros((n_p * m, n_p * m))
    T = np.zeros((n_p, D))
    T[:3, :3] = np.eye(3)
    if layout.orientation:
        T[6:, 7:] = np.eye(D - 7)
    else:
        T[3:, 3:] = np.eye(D - 3)
    for k in range(m):
        if layout.orientation:
            T[3:6, 3:7] = _quat_to_rotvec_jacobian(ref[k])
        block = T @ covs[k] @ T.T
        out[n_p * k : n_p * k + n_p, n_p * k : n_p * k + n_p] = 0.5 * (block + block.T)
    return out


@dataclass(frozen=True)
class SearchStart:
    """Where a baseline search starts (see :func:`search_start`).

    Attributes
    ----------
    reference_quats : ndarray, shape (m, 4), or (m, 0) without orientation
        Unit reference orientations (the mean keyframes' quaternions).
    mean : ndarray, shape (P m,)
        The parameters of the model's ``optimalPath`` (rotation vectors zero).
    covariance : ndarray, shape (P m, P m)
        The exploration covariance (:func:`exploration_covariance`).
    path : tuple of int
        The state path the keyframes come from.
    layout : KeyframeLayout
        The columns of the keyframes (default: the 7-D pose).
    """

    reference_quats: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    path: tuple[int, ...]
    layout: KeyframeLayout = POSE

    def keyframes(self, params: ArrayLike) -> np.ndarray:
        """The keyframes (..., m, D) of parameters (..., P m) of this search."""
        return params_to_keyframes(params, self.reference_quats, self.layout)


def search_start(action_model: ActionModel) -> SearchStart:
    """The start of a baseline search: an action model's ``optimalPath`` and its spreads.

    The mean is :meth:`ActionModel.mean_keyframes`, the covariance that of the states on
    :meth:`ActionModel.path`, linearised at their quaternion means.
    """
    path = tuple(int(s) for s in action_model.path())
    layout = action_model.layout
    keyframes = action_model.mean_keyframes()
    hmm = action_model.hmm
    means = np.asarray(hmm.means_)[list(path)]
    covs = np.asarray(hmm.covars_)[list(path)]
    if layout.is_pose:
        ref, mean_quats = keyframes[:, 3:].copy(), means[:, 3:]
    else:
        ref, mean_quats = layout.quaternions(keyframes).copy(), layout.quaternions(means)
    return SearchStart(
        reference_quats=ref,
        mean=keyframes_to_params(keyframes, ref, layout),
        covariance=exploration_covariance(covs, mean_quats, layout),
        path=path,
        layout=layout,
    )
