"""Input checks for the perception pipeline.

Every ``check_*`` helper returns a clean float64 (or bool/uint8) array and raises ``ValueError``
whose message names the argument, what was expected and what came.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "check_depth",
    "check_extrinsics",
    "check_intrinsics",
    "check_rgb",
    "check_target_rgb",
]


def _as_array(value: ArrayLike, name: str) -> np.ndarray:
    try:
        return np.asarray(value)
    except Exception as exc:  # pragma: no cover - numpy accepts nearly everything
        raise ValueError(f"{name}: expected an array, got {type(value).__name__}") from exc


def check_rgb(rgb: ArrayLike) -> NDArray[np.uint8] | NDArray[np.float64]:
    """Check a colour image.

    Parameters
    ----------
    rgb : array, shape (H, W, 3)
        ``uint8`` (0..255), or floating point already in [0, 1].

    Returns
    -------
    array, shape (H, W, 3)
        The ``uint8`` image unchanged, or the floating-point image as float64 in [0, 1].
    """
    a = _as_array(rgb, "rgb")
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb: expected shape (H, W, 3), got {a.shape}")
    if a.shape[0] < 2 or a.shape[1] < 2:
        raise ValueError(f"rgb: expected an image of at least 2x2 pixels, got {a.shape}")
    if a.dtype == np.uint8:
        return a
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise ValueError("rgb: expected finite values, got NaN or inf")
        if a.min() < 0.0 or a.max() > 1.0:
            raise ValueError(
                f"rgb: floating-point images must lie in [0, 1], got [{a.min():g}, {a.max():g}]"
            )
        return a.astype(np.float64)
    raise ValueError(f"rgb: expected dtype uint8 (or float in [0, 1]), got {a.dtype}")


def check_depth(depth: ArrayLike, shape: tuple[int, int]) -> NDArray[np.float64]:
    """Check a depth image against the colour image's size.

    Parameters
    ----------
    depth : array, shape (H, W)
        Metres along the optical axis; 0, negative, NaN or inf mark "no return".
    shape : (H, W)
        The colour image's size.

    Returns
    -------
    array, shape (H, W), float64 (invalid entries are left as they are)
    """
    return check_depth_valid(depth, shape)[0].astype(np.float64)


def check_depth_valid(
    depth: ArrayLike, shape: tuple[int, int]
) -> tuple[NDArray[np.floating], NDArray[np.bool_]]:
    """:func:`check_depth` without its float64 copy of the whole image: the depth in its own
    floating dtype when that converts to float64 exactly (float16, float32, float64), else as
    float64, and its valid pixels (finite, > 0)."""
    a = _as_array(depth, "depth")
    if a.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), got {a.shape}")
    if a.shape != tuple(shape):
        raise ValueError(
            f"image sizes differ: rgb is {shape[0]}x{shape[1]} (HxW) but depth is "
            f"{a.shape[0]}x{a.shape[1]}; expected depth of shape {tuple(shape)}"
        )
    if not np.issubdtype(a.dtype, np.floating):
        hint = (
            " (integer depth is usually millimetres: convert to metres)"
            if np.issubdtype(a.dtype, np.integer)
            else ""
        )
        raise ValueError(f"depth: expected floating-point metres, got dtype {a.dtype}{hint}")
    if a.dtype.itemsize > 8:
        a = a.astype(np.float64)
    valid = np.isfinite(a)
    valid &= a > 0.0
    if not valid.any():
        raise ValueError(
            "depth: all-invalid depth image, expected some pixels with finite depth > 0, "
            f"got none of {a.size} (all 0, negative, NaN or inf)"
        )
    return a, valid


_PASSED: dict[tuple[str, bytes], None] = {}  # recent calibrations that passed, by value


def _passed(kind: str, a: NDArray[np.float64]) -> bool:
    """Whether these exact float64 values of ``kind`` passed their check before (a camera keeps
    its calibration from frame to frame: its checks run once)."""
    return (kind, a.tobytes()) in _PASSED


def _remember(kind: str, a: NDArray[np.float64]) -> None:
    if len(_PASSED) >= 64:  # many cameras: start again (clear is atomic across threads)
        _PASSED.clear()
    _PASSED[(kind, a.tobytes())] = None


def check_intrinsics(K: ArrayLike) -> NDArray[np.float64]:
    """Check a pinhole intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Returns
    -------
    array, shape (3, 3), float64
    """
    a = _as_array(K, "K")
    if a.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {a.shape}")
    a = a.astype(np.float64)
    if _passed("K", a):
        return a
    if not np.all(np.isfinite(a)):
        raise ValueError("K: expected finite entries, got NaN or inf")
    if not np.allclose(a[2], [0.0, 0.0, 1.0]) or abs(a[1, 0]) > 1e-12:
        raise ValueError(
            f"K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows 2-3 "
            f"{a[1].tolist()}, {a[2].tolist()}"
        )
    if a[0, 0] <= 0 or a[1, 1] <= 0:
        raise ValueError(f"K: expected fx > 0 and fy > 0, got fx={a[0, 0]:g}, fy={a[1, 1]:g}")
    _remember("K", a)
    return a


def check_extrinsics(T_cam: ArrayLike) -> NDArray[np.float64]:
    """Check a 4x4 rigid camera-to-robot transform.

    Returns
    -------
    array, shape (4, 4), float64
    """
    a = _as_array(T_cam, "T_cam")
    if a.shape != (4, 4):
        raise ValueError(f"T_cam: expected shape (4, 4), got {a.shape}")
    a = a.astype(np.float64)
    if _passed("T_cam", a):
        return a
    if not np.all(np.isfinite(a)):
        raise ValueError("T_cam: expected finite entries, got NaN or inf")
    if not np.allclose(a[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"T_cam: expected last row [0, 0, 0, 1], got {a[3].tolist()}")
    R = a[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-5 or np.linalg.det(R) < 0:
        raise ValueError(
            "T_cam: expected a rotation block (orthonormal, det +1), got "
            f"max |R^T R - I| = {err:.2g}, det = {np.linalg.det(R):.4g}"
        )
    _remember("T_cam", a)
    return a


def check_target_rgb(target_rgb: ArrayLike) -> NDArray[np.float64]:
    """Check the target's nominal colour.

    Returns
    -------
    array, shape (3,), float64 in [0, 1]
    """
    a = _as_array(target_rgb, "target_rgb")
    if a.shape != (3,):
        raise ValueError(f"target_rgb: expected shape (3,), got {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"target_rgb: expected numbers in [0, 1], got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)) or a.min() < 0.0 or a.max() > 1.0:
        raise ValueError(f"target_rgb: expected three values in [0, 1], got {a.tolist()}")
    return a
