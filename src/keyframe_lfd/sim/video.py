"""Frames of one execution for a video: the side view next to the overhead view with the
perception's segmentation drawn on it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from keyframe_lfd.environment import Execution
from keyframe_lfd.io import atomic_path
from keyframe_lfd.perception import perceive

from .env import SimEnv

__all__ = ["compose_frame", "render_execution", "save_video"]

SEGMENT_TINT = np.array([0, 255, 120], dtype=np.float64)  # green tint
SEGMENT_EDGE = np.array([255, 230, 0], dtype=np.float64)  # yellow outline


def _resize_nearest(img: np.ndarray, height: int) -> np.ndarray:
    h, w = img.shape[:2]
    width = max(1, round(w * height / h))
    rows = (np.arange(height) * h / height).astype(int)
    cols = (np.arange(width) * w / width).astype(int)
    return img[rows][:, cols]


def overlay_mask(rgb: np.ndarray, mask: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """Tint the segment and outline it.

    Parameters
    ----------
    rgb : array, shape (H, W, 3), uint8
    mask : array, shape (H, W), bool
    alpha : float
        Tint strength inside the segment.

    Returns
    -------
    array, shape (H, W, 3), uint8
    """
    out = rgb.astype(np.float64)
    if mask.shape != rgb.shape[:2]:
        raise ValueError(f"expected a mask of shape {rgb.shape[:2]}, got {mask.shape}")
    out[mask] = (1 - alpha) * out[mask] + alpha * SEGMENT_TINT
    edge = mask.copy()
    inner = mask.copy()
    inner[1:-1, 1:-1] = (
        mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    )
    edge &= ~inner
    out[edge] = SEGMENT_EDGE
    return out.clip(0, 255).astype(np.uint8)


def compose_frame(side: np.ndarray, overhead: np.ndarray) -> np.ndarray:
    """Side view and overhead view side by side, the overhead scaled to the side view's height.

    Parameters
    ----------
    side : array, shape (h, w, 3), uint8
    overhead : array, shape (H, W, 3), uint8

    Returns
    -------
    array, shape (h, w + W', 3), uint8
    """
    return np.concatenate([side, _resize_nearest(overhead, side.shape[0])], axis=1)


def render_execution(
    env: SimEnv,
    keyframes_robot: np.ndarray,
    fps: float = 10.0,
    size: tuple[int, int] = (480, 360),
    segmentation: bool = True,
) -> tuple[list[np.ndarray], Execution]:
    """Execute keyframes and return video frames of it.

    Call ``env.reset(rng)`` first. Each frame is the side view (visual meshes) next to the overhead
    camera's image, on which the perception's segment of the target object is tinted and outlined
    (``segmentation``; frames where the perception fails are shown plain).

    Parameters
    ----------
    env : SimEnv
    keyframes_robot : array, shape (m, 7)
        Execution keyframes, robot frame.
    fps : float
        Frames per second of simulated time.
    size : (int, int)
        Side view (width, height).
    segmentation : bool
        Draw the perception's segment on the overhead view.

    Returns
    -------
    frames : list of array, each (height, width + overhead width, 3), uint8
    execution : Execution
        As :meth:`SimEnv.execute` returns it (``info["video"]`` removed).
    """
    if not fps > 0:
        raise ValueError(f"expected fps > 0, got {fps}")
    ex = env.execute(keyframes_robot, video_fps=fps, video_size=size)
    raw = ex.info.pop("video", [])
    frames = []
    for side, frame in raw:
        over = frame.rgb
        if segmentation:
            try:
                p = perceive(frame.rgb, frame.depth, frame.K, frame.T_cam, env.target_rgb)
                over = overlay_mask(frame.rgb, np.asarray(p.mask, dtype=bool))
            except Exception:  # nothing of the target colour in view: show the plain frame
                pass
        frames.append(compose_frame(side, over))
    return frames, ex


def save_video(frames: list[np.ndarray], path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Write frames as a GIF (or MP4 if imageio's ffmpeg plugin is installed), atomically.

    Parameters
    ----------
    frames : list of array, each (h, w, 3), uint8
    path : str or PathLike
        ``.gif`` or ``.mp4``.
    fps : float

    Returns
    -------
    Path
    """
    import imageio.v2 as imageio

    path = Path(path)
    if not frames:
        raise ValueError("expected at least one frame, got none")
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"expected a .gif or .mp4 path, got {path}")
    with atomic_path(path, keep_suffix=True) as tmp:
        if suffix == ".gif":
            # milliseconds per frame: imageio >= 2.28 writes GIFs with Pillow, whose unit it is
            # (in seconds every frame was written as 0 ms, which viewers play at their default)
            imageio.mimsave(tmp, frames, duration=1000.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps)
    return path
