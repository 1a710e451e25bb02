"""How much of the object the robot's own body hides from the camera (the robot self-filter).

A real robot knows which pixels of its camera image show itself: it renders its own model at its
joint angles (the self-filter of a URDF robot). In simulation the renderer's segmentation gives
the same mask. The *object* is never taken from the simulator: where it should be is the box that
the perception fitted to it when the robot was out of the way (at the start of a trial, the
*reference*).

Definitions
-----------
* ``box_region(box, K, T_cam, shape)``: the pixels inside the image of a 3-D box (the convex hull
  of its 8 projected corners), shape (H, W) bool: where the object can appear.
* ``visible_fraction(robot_mask, region) = 1 - |robot_mask & region| / |region|``: the share of
  that region the robot leaves uncovered. 1 when the robot is nowhere in front of the object, 0
  when it covers it all. The region is the box's whole silhouette, so the fraction is a
  conservative (low) estimate for objects that do not fill their box.
* When the visible fraction is below a threshold (``PerceptionConfig.min_visible_fraction``), the
  features that depend on how much of the object is seen cannot be trusted: positions, extents,
  the point count and the VFH. They are *hidden* (:data:`HIDDEN_WHEN_OCCLUDED`); only the
  colour statistics (mean RGB and hue, features 13-16) are kept, since the visible part of a
  solidly coloured object has the object's colour. Why so many: recall, accepting the successes
  Algorithm 1 learns from, decides (docs/decisions/perception.md, "Features hidden when the robot
  occludes the object").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from .features import N_GENERIC, Box
from .vfh import N_BINS

__all__ = [
    "COLOUR_FEATURES",
    "HIDDEN_WHEN_OCCLUDED",
    "box_region",
    "check_mask",
    "visible_fraction",
]

#: Goal-keyframe indices of the colour statistics (mean R, G, B and hue): trusted under occlusion.
COLOUR_FEATURES = (13, 14, 15, 16)
#: Goal-keyframe entries that are hidden when the robot hides too much of the object.
HIDDEN_WHEN_OCCLUDED: NDArray[np.bool_] = np.ones(N_GENERIC + 3 * N_BINS, dtype=bool)
HIDDEN_WHEN_OCCLUDED[list(COLOUR_FEATURES)] = False
HIDDEN_WHEN_OCCLUDED.setflags(write=False)


def check_mask(mask: ArrayLike, shape: tuple[int, int], name: str = "exclude_mask") -> np.ndarray:
    """Validate a pixel mask: a boolean array of the image's shape (H, W).

    Raises
    ------
    ValueError
        Naming ``name``, the expected shape and dtype, and what came.
    """
    a = np.asarray(mask)
    if a.dtype != np.bool_:
        raise ValueError(
            f"{name}: expected a boolean mask of shape {tuple(shape)}, got dtype {a.dtype}"
        )
    if a.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)} (the image's), got {a.shape}")
    return a


def box_region(
    box: Box, K: NDArray[np.float64], T_cam: NDArray[np.float64], shape: tuple[int, int]
) -> NDArray[np.bool_]:
    """The pixels inside the image of a box: the convex hull of its projected corners.

    Parameters
    ----------
    box : Box
        Robot frame.
    K : array, shape (3, 3)
    T_cam : array, shape (4, 4)
        Camera (OpenCV optical frame) to robot frame.
    shape : (int, int)
        Image (H, W).

    Returns
    -------
    array, shape (H, W), bool
        Empty if the box is behind the camera.
    """
    H, W = shape
    R, t = T_cam[:3, :3], T_cam[:3, 3]
    cam = np.einsum("ij,ni->nj", R, box.corners() - t)  # R^T (p - t)
    region = np.zeros((H, W), dtype=bool)
    if np.any(cam[:, 2] <= 1e-9):
        return region
    uvw = cam @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    try:
        hull = uv[ConvexHull(uv).vertices]  # counter-clockwise
    except (QhullError, ValueError):
        return region
    u0, v0 = np.floor(hull.min(axis=0)).astype(int)
    u1, v1 = np.ceil(hull.max(axis=0)).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
    if u0 > u1 or v0 > v1:
        return region
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    inside = np.ones(uu.shape, dtype=bool)
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        inside &= (b[0] - a[0]) * (vv - a[1]) - (b[1] - a[1]) * (uu - a[0]) >= 0
    region[v0 : v1 + 1, u0 : u1 + 1] = inside
    return region


def visible_fraction(robot_mask: NDArray[np.bool_], region: NDArray[np.bool_]) -> float:
    """``1 - |robot_mask & region| / |region|``: the share of the region the robot leaves
    uncovered (1 for an empty region)."""
    n = int(region.sum())
    if n == 0:
        return 1.0
    return 1.0 - float((robot_mask & region).sum()) / n
