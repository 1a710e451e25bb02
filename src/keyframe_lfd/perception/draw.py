"""Drawing a percept for a person to look at (matplotlib, imported lazily)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from .pipeline import Percept

__all__ = ["draw_percept", "project_points"]

# Box edges as pairs of corner indices (bottom face 0-3, top face 4-7).
_EDGES = (
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)


def project_points(
    points: NDArray[np.float64], K: NDArray[np.float64], T_cam: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Project robot-frame points into the image.

    Parameters
    ----------
    points : array, shape (N, 3)
    K : array, shape (3, 3)
    T_cam : array, shape (4, 4)
        Camera-to-robot transform.

    Returns
    -------
    uv : array, shape (N, 2)
        Pixel coordinates (column, row).
    in_front : array, shape (N,), bool
        True where the point is in front of the camera.
    """
    R, t = T_cam[:3, :3], T_cam[:3, 3]
    cam = (np.asarray(points, dtype=np.float64) - t) @ R
    z = cam[:, 2]
    in_front = z > 1e-9
    h = cam @ np.asarray(K, dtype=np.float64).T
    uv = h[:, :2] / np.where(in_front, z, 1.0)[:, None]
    return uv, in_front


def draw_percept(
    rgb: ArrayLike,
    percept: Percept,
    ax: Axes | None = None,
    *,
    outline_color: str = "yellow",
    box_color: str = "cyan",
    title: bool = True,
) -> Axes:
    """Draw the image with the segment outlined and the fitted box (wireframe, centre, yaw).

    Parameters
    ----------
    rgb : array, shape (H, W, 3)
        The frame's colour image (uint8 or floats in [0, 1]).
    percept : Percept
        Result of :func:`~keyframe_lfd.perception.perceive` on that frame.
    ax : matplotlib Axes, optional
        Where to draw; a new figure is made if omitted.
    outline_color, box_color : str
        Matplotlib colours of the segment outline and the box.
    title : bool
        Write the box size, yaw and point count as the title.

    Returns
    -------
    matplotlib Axes
    """
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots()
    img = np.asarray(rgb)
    ax.imshow(img)
    mask = np.asarray(percept.mask, dtype=np.float64)
    if mask.any():
        ax.contour(mask, levels=[0.5], colors=[outline_color], linewidths=1.0)
    corners, ok = project_points(percept.box_corners, percept.K, percept.T_cam)
    for i, j in _EDGES:
        if ok[i] and ok[j]:
            ax.plot(corners[[i, j], 0], corners[[i, j], 1], color=box_color, linewidth=1.0)
    tip = percept.box_center + 0.5 * percept.box_size[0] * percept.box_axes[:, 0]
    ends = np.array([percept.box_center, tip])
    uv, ok2 = project_points(ends, percept.K, percept.T_cam)
    if ok2.all():
        ax.plot(uv[:, 0], uv[:, 1], color=box_color, linewidth=2.0)
        ax.plot(uv[0, 0], uv[0, 1], "+", color=box_color, markersize=8)
    ax.set_xlim(-0.5, img.shape[1] - 0.5)
    ax.set_ylim(img.shape[0] - 0.5, -0.5)
    ax.set_axis_off()
    if title:
        length, width, height = (float(x) * 100 for x in percept.box_size)
        ax.set_title(
            f"{length:.1f} x {width:.1f} x {height:.1f} cm, yaw {np.rad2deg(percept.box_yaw):.1f}"
            f" deg, {percept.n_points} pts",
            fontsize=9,
        )
    return ax
