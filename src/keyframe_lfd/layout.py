"""What an action keyframe holds: a pose in the object frame plus extra dimensions.

An environment declares the layout of its keyframes (:class:`KeyframeLayout`); the action model,
its samples, the searches' parameters and the frame change to the robot read it from there. The
7-D pose ``[x, y, z, qw, qx, qy, qz]`` of one object frame is the default, :data:`POSE`, and for
it every operation is the one of :mod:`keyframe_lfd.geometry` (value for value).

The columns of a keyframe, in order:

* ``x, y, z``: the position in the keyframe's frame;
* ``qw, qx, qy, qz``: the orientation, if the layout has one (``orientation``; without it the
  orientation is fixed by the environment, e.g. a gripper that always points down);
* one weight per frame after the first (``frames[1:]``): the keyframe's frame is the first frame
  moved towards the others, origin ``(1 - sum w) t_0 + sum w_i t_i``, rotation that of the first
  frame. A keyframe that follows the object has weights 0, one that follows the goal weight 1;
  a Gaussian fits a weight as any other coordinate, and a sample may blend;
* the extra dimensions (``extra``, e.g. a gripper command), which no frame change touches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd import geometry

__all__ = ["POSE", "KeyframeLayout"]


@dataclass(frozen=True)
class KeyframeLayout:
    """The columns of an action keyframe (see the module docstring).

    Attributes
    ----------
    orientation : bool
        The keyframe has a quaternion ``[qw, qx, qy, qz]`` after its position.
    frames : tuple of str
        The names of the reference frames an environment's ``reset`` gives, the object's first;
        ``reset`` returns one pose (7,) for one frame, ``(len(frames), 7)`` for several.
    extra : tuple of str
        The names of the extra dimensions, last.
    """

    orientation: bool = True
    frames: tuple[str, ...] = ("object",)
    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.orientation, bool):
            raise ValueError(f"orientation: expected true or false, got {self.orientation!r}")
        for name in ("frames", "extra"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or not all(isinstance(s, str) and s for s in value):
                raise ValueError(f"{name}: expected a tuple of non-empty names, got {value!r}")
        if not self.frames:
            raise ValueError("frames: expected at least the object's frame, got none")
        names = self.names
        if len(set(names)) != len(names):
            raise ValueError(f"expected distinct column names, got {names}")

    # ------------------------------------------------------------------------------- columns
    @property
    def is_pose(self) -> bool:
        """The 7-D pose of one frame (:data:`POSE`): everything is :mod:`geometry`'s."""
        return self.orientation and len(self.frames) == 1 and not self.extra

    @property
    def dim(self) -> int:
        """The number of columns D."""
        return 3 + 4 * self.orientation + len(self.frames) - 1 + len(self.extra)

    @property
    def quaternion(self) -> slice | None:
        """The quaternion's columns, None without orientation."""
        return slice(3, 7) if self.orientation else None

    @property
    def weights(self) -> slice:
        """The columns of the frame weights (empty for one frame)."""
        start = 3 + 4 * self.orientation
        return slice(start, start + len(self.frames) - 1)

    @property
    def extras(self) -> slice:
        """The columns of the extra dimensions."""
        return slice(self.weights.stop, self.dim)

    @property
    def names(self) -> list[str]:
        """One name per column, e.g. ``["x", "y", "z", "w_goal", "gripper"]``."""
        quat = ["qw", "qx", "qy", "qz"] if self.orientation else []
        return ["x", "y", "z", *quat, *(f"w_{f}" for f in self.frames[1:]), *self.extra]

    # ------------------------------------------------------------------------------ checks
    def check(self, X: ArrayLike, name: str = "X", min_length: int = 1) -> np.ndarray:
        """Validate keyframes of this layout.

        Parameters
        ----------
        X : array_like, shape (m, D)
        name : str
            Used in error messages.
        min_length : int

        Returns
        -------
        ndarray of float, shape (m, D)

        Raises
        ------
        ValueError
            Another shape, fewer than ``min_length`` rows, NaN/inf, or a zero quaternion.
        """
        if self.is_pose:
            return geometry.check_poses(X, name, min_length)
        arr = geometry._as_float(X, name)
        if arr.ndim != 2 or arr.shape[1] != self.dim:
            raise ValueError(
                f"{name}: expected keyframes of shape (m, {self.dim}) ({', '.join(self.names)}), "
                f"got shape {arr.shape}"
            )
        if arr.shape[0] < min_length:
            raise ValueError(f"{name}: expected at least {min_length} keyframe(s), got {len(arr)}")
        geometry._check_finite(arr, name)
        if self.orientation:
            geometry._check_quat_norms(arr[:, 3:7], name)
        return arr

    def check_frames(self, frames: ArrayLike, name: str = "object_pose") -> np.ndarray:
        """Validate what an environment's ``reset`` returned: one pose (7,) for one frame,
        ``(len(frames), 7)`` for several (each a pose of :func:`geometry.check_pose`)."""
        if len(self.frames) == 1:
            return geometry.check_pose(frames, name)
        arr = geometry._as_float(frames, name)
        if arr.shape != (len(self.frames), 7):
            raise ValueError(
                f"{name}: expected the poses of the frames {list(self.frames)}, shape "
                f"({len(self.frames)}, 7), got shape {arr.shape}"
            )
        for i, frame in enumerate(self.frames):
            geometry.check_pose(arr[i], f"{name}[{i}] ({frame})")
        return arr

    # ------------------------------------------------------------------------- operations
    def project(self, X: ArrayLike) -> np.ndarray:
        """Keyframes with unit quaternions (sign kept), a new array of shape (..., D)."""
        if self.is_pose:
            return geometry.project_pose(X)
        out = np.array(X, dtype=float)
        if self.orientation:
            out[..., 3:7] /= np.linalg.norm(out[..., 3:7], axis=-1, keepdims=True)
        return out

    def align(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The sequences with their quaternions on one hemisphere (:func:`geometry.
        align_sequences`'s rule), new arrays; without orientation, copies."""
        if not len(sequences):
            raise ValueError("sequences: expected at least one sequence, got none")
        if self.is_pose:
            return geometry.align_sequences(sequences)
        if not self.orientation:
            return [np.array(s, dtype=float) for s in sequences]
        poses = geometry.align_sequences([np.asarray(s, dtype=float)[:, :7] for s in sequences])
        out = []
        for s, p in zip(sequences, poses, strict=True):
            a = np.array(s, dtype=float)
            a[:, 3:7] = p[:, 3:7]
            out.append(a)
        return out

    def quaternions(self, X: ArrayLike) -> np.ndarray:
        """The quaternion columns of keyframes, shape (..., 4); (..., 0) without orientation."""
        arr = np.asarray(X, dtype=float)
        return arr[..., 3:7] if self.orientation else arr[..., 3:3]

    def _origins(self, X: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Each keyframe's frame, (m, 7): the first frame's rotation, the blended origin."""
        if len(self.frames) == 1:
            return np.broadcast_to(frames, (len(X), 7))
        w = X[:, self.weights]
        t = frames[:, :3]
        origin = t[0] + w @ (t[1:] - t[0])
        return np.concatenate([origin, np.broadcast_to(frames[0, 3:], (len(X), 4))], axis=1)

    def _pose_part(self, X: np.ndarray) -> np.ndarray:
        if self.orientation:
            return X[:, :7]
        return np.concatenate([X[:, :3], np.tile([1.0, 0.0, 0.0, 0.0], (len(X), 1))], axis=1)

    def _with_pose(self, X: np.ndarray, pose: np.ndarray) -> np.ndarray:
        out = np.array(X, dtype=float)
        out[:, :3] = pose[:, :3]
        if self.orientation:
            out[:, 3:7] = pose[:, 3:7]
        return out

    def to_robot_frame(self, X: ArrayLike, frames: ArrayLike) -> np.ndarray:
        """Object-frame keyframes (m, D) -> the same keyframes in the robot frame (m, D).

        Positions (and quaternions) are expressed in the robot frame through each keyframe's
        frame; weights and extra dimensions are kept. For :data:`POSE` this is
        :func:`geometry.to_robot_frame`. Inputs are trusted (see :meth:`check`,
        :meth:`check_frames`).
        """
        if self.is_pose:
            return geometry.to_robot_frame(X, frames)
        X = np.asarray(X, dtype=float)
        F = np.asarray(frames, dtype=float).reshape(len(self.frames), 7)
        pose = geometry.compose_poses(self._origins(X, F), self._pose_part(X))
        return self._with_pose(X, pose)

    def to_object_frame(self, X: ArrayLike, frames: ArrayLike) -> np.ndarray:
        """Robot-frame keyframes (m, D), their weights set -> object-frame keyframes (m, D); the
        inverse of :meth:`to_robot_frame` for the same frames."""
        if self.is_pose:
            return geometry.to_object_frame(X, frames)
        X = np.asarray(X, dtype=float)
        F = np.asarray(frames, dtype=float).reshape(len(self.frames), 7)
        pose = geometry.compose_poses(geometry.invert_pose(self._origins(X, F)), self._pose_part(X))
        return self._with_pose(X, pose)

    # ------------------------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        return {
            "orientation": self.orientation,
            "frames": list(self.frames),
            "extra": list(self.extra),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> KeyframeLayout:
        """The layout of :meth:`to_dict`; None (a file written before layouts) is :data:`POSE`."""
        if d is None:
            return POSE
        if not isinstance(d, Mapping):
            raise ValueError(f"layout: expected a JSON object, got {type(d).__name__}")
        return cls(
            orientation=bool(d.get("orientation", True)),
            frames=tuple(d.get("frames", ("object",))),
            extra=tuple(d.get("extra", ())),
        )


#: The 7-D pose keyframe ``[x, y, z, qw, qx, qy, qz]`` of one object frame: the default.
POSE = KeyframeLayout()
