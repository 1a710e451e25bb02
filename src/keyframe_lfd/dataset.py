"""Keyframe demonstrations on disk, in HDF5.

The format does not depend on the simulator: a real robot's recorder writes the same file.

File layout (``format_version`` 2)
----------------------------------
::

    /                       attrs: format_version=2, library="keyframe_lfd", skill, kind,
                                   n_demos, layout (JSON of KeyframeLayout.to_dict())
    /demos/000000/          attrs: skill, kind, action_kind, goal_kind, success, reason
        action_keyframes    (m, A)  float64  end-effector keyframes in the object frame (A = 7
                                             for the pose layout; a Meta-World task's 5)
        ee_poses            (m, A)  float64  the same keyframes in the robot frame
        goal_keyframes      (k, D)  float64  goal keyframes (perception: D = 71) at the keyframes;
                                             NaN: a feature the robot's own arm hid
        object_pose         (7,)    float64  object pose at the start, robot frame; (F, 7) for a
                                             layout of F frames (object, goal, ...)
        rgb                 (k, H, W, 3) uint8    overhead frames, gzip, one chunk per frame
        depth               (k, H, W)    float32  metres along the optical axis, gzip
        K                   (3, 3)  float64  camera intrinsics
        T_cam               (4, 4)  float64  camera (OpenCV optical frame) to robot frame

Poses are ``[x, y, z, qw, qx, qy, qz]``. Files are written atomically: to a temporary file in the
same folder, then renamed over the destination, so an interrupted run never leaves a half-written
file. Every demonstration is validated when it is saved and when it is loaded (shapes, real-number
dtypes, finite poses with non-zero quaternions, finite K and T_cam, NaN only in goal keyframes,
one goal dimension D for the whole file, as many demonstrations as ``n_demos`` says), so a bad
file fails at load with its name and the field, not deep in a fit; so does a file HDF5 cannot
read (truncated, damaged). Every non-empty array is checksummed (HDF5's fletcher32 filter), so a
damaged value fails at load too instead of loading another value. Loading a file of another
``format_version`` raises ``ValueError``. Version 1 files (before layouts) hold 7-D poses and
no ``layout``; they load as :data:`~keyframe_lfd.layout.POSE`. (Files of earlier versions may
hold an empty ``/samples`` group; it is ignored.)
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from keyframe_lfd.environment import Demonstration
from keyframe_lfd.io import atomic_hdf5
from keyframe_lfd.layout import POSE, KeyframeLayout

__all__ = [
    "FORMAT_VERSION",
    "Dataset",
    "Demonstration",
    "check_demos",
    "load",
    "load_demos",
    "save",
    "save_demos",
]

FORMAT_VERSION = 2
#: The versions this module reads: 1 (7-D poses, no layout) and the current one.
READABLE_VERSIONS = (1, FORMAT_VERSION)


@dataclass(frozen=True)
class Dataset:
    """Contents of one file.

    Attributes
    ----------
    skill, kind : str
    demos : list of Demonstration
    layout : KeyframeLayout
        The columns of the action keyframes (:data:`~keyframe_lfd.layout.POSE` for 7-D poses).
    """

    skill: str
    kind: str
    demos: list[Demonstration]
    layout: KeyframeLayout = POSE

    def action_demos(self) -> list[np.ndarray]:
        """Action keyframes of every demonstration, each (m_d, A), for ``ActionModel.learn``."""
        return [d.action_keyframes for d in self.demos]

    def goal_demos(self) -> list[np.ndarray]:
        """Goal keyframes of every demonstration, each (k_d, D), for ``GoalModel.learn``."""
        return [d.goal_keyframes for d in self.demos]


#: Quaternion norms below this are no rotation (as in :mod:`keyframe_lfd.geometry`).
_QUAT_NORM_EPS = 1e-12


def _array(value, shape_tail: tuple, name: str, dtype=np.float64) -> np.ndarray:
    raw = np.asarray(value) if not isinstance(value, np.ndarray) else value
    if raw.dtype.kind not in "fiu" and raw.size > 0:  # numbers; no strings, bytes, complex
        raise ValueError(
            f"{name}: expected real numbers ({np.dtype(dtype)}), got dtype {raw.dtype}"
        )
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers of dtype {np.dtype(dtype)}, got {exc}") from exc
    ok = arr.ndim == len(shape_tail) and all(
        want is None or got == want for got, want in zip(arr.shape, shape_tail, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("n" if w is None else str(w) for w in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _check_finite(arr: np.ndarray, name: str, allow_nan: bool = False) -> None:
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        value = "NaN" if np.isnan(arr[index]) else str(arr[index])
        expected = "finite values or NaN" if allow_nan else "finite values"
        raise ValueError(f"{name}: expected {expected}, got {value} at index {index}")


def _check_quaternions(poses: np.ndarray, name: str) -> None:
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(poses[..., 3:], axis=-1)
    if not np.all(np.isfinite(norms)):  # finite entries whose norm overflows (beyond ~1e154)
        first = int(np.flatnonzero(~np.isfinite(norms.ravel()))[0])
        raise ValueError(
            f"{name}: expected quaternions of finite norm, got one that overflows at pose {first}"
        )
    if np.any(norms < _QUAT_NORM_EPS):
        first = int(np.flatnonzero(norms.ravel() < _QUAT_NORM_EPS)[0])
        raise ValueError(f"{name}: expected non-zero quaternions, got a zero one at pose {first}")


def _check_demo(
    d: Demonstration, name: str, goal_dim: int | None, layout: KeyframeLayout = POSE
) -> int:
    """Validate one demonstration of ``layout``'s keyframes; return its goal dimension D."""
    dim = layout.dim
    X = _array(d.action_keyframes, (None, dim), f"{name} action_keyframes")
    if len(X) == 0:
        raise ValueError(f"{name} action_keyframes: expected at least one keyframe, got none")
    ee = _array(d.ee_poses, (len(X), dim), f"{name} ee_poses")
    Z = _array(d.goal_keyframes, (None, goal_dim), f"{name} goal_keyframes")
    n_frames = len(layout.frames)
    pose = _array(d.object_pose, (7,) if n_frames == 1 else (n_frames, 7), f"{name} object_pose")
    K = _array(d.K, (3, 3), f"{name} K")
    T = _array(d.T_cam, (4, 4), f"{name} T_cam")
    for arr, field_name in ((X, "action_keyframes"), (ee, "ee_poses"), (pose, "object_pose")):
        _check_finite(arr, f"{name} {field_name}")
        if field_name == "object_pose" or layout.orientation:  # [x, y, z, qw, qx, qy, qz, ...]
            _check_quaternions(arr[..., :7], f"{name} {field_name}")
    # NaN in a goal keyframe: a feature the robot hid from the camera
    _check_finite(Z, f"{name} goal_keyframes", allow_nan=True)
    _check_finite(K, f"{name} K")
    _check_finite(T, f"{name} T_cam")
    rgb = np.asarray(d.rgb)
    depth = np.asarray(d.depth)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:3]:
        raise ValueError(
            f"{name}: expected rgb (k, H, W, 3) and depth (k, H, W), got {rgb.shape} and "
            f"{depth.shape}"
        )
    if rgb.dtype != np.uint8 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(
            f"{name}: expected rgb of dtype uint8 and floating-point depth, got {rgb.dtype} and "
            f"{depth.dtype}"
        )
    return Z.shape[1]


def _check_demos(
    demos: Sequence[Demonstration], where: str = "", layout: KeyframeLayout = POSE
) -> None:
    goal_dim: int | None = None
    for i, d in enumerate(demos):
        goal_dim = _check_demo(d, f"{where}demo {i}", goal_dim, layout)


def check_demos(demos: Sequence[Demonstration], layout: KeyframeLayout = POSE) -> None:
    """Validate demonstrations as :func:`save` does before it writes (shapes, dtypes, finite
    poses with non-zero quaternions, one goal dimension for all).

    Parameters
    ----------
    demos : sequence of Demonstration
    layout : KeyframeLayout
        The columns of the action keyframes.

    Raises
    ------
    ValueError
        Naming the demonstration (its index) and the field.
    """
    _check_demos(list(demos), layout=layout)


def _write_array(group: h5py.Group, name: str, data: np.ndarray, images: bool = False) -> None:
    """One dataset, every byte of it checksummed (HDF5's fletcher32 filter): a damaged value
    fails at load instead of loading another value. Frames (``images``) are gzip-compressed,
    one chunk per frame; an empty array has no bytes to check."""
    if data.size == 0:
        group.create_dataset(name, data=data)
        return
    group.create_dataset(
        name,
        data=data,
        chunks=(1, *data.shape[1:]) if images else data.shape,
        fletcher32=True,
        compression="gzip" if images else None,
        compression_opts=4 if images else None,
        shuffle=images,
    )


def _write_images(group: h5py.Group, name: str, data: np.ndarray) -> None:
    """Frames, shape (k, H, W[, 3]): :func:`_write_array` with one gzip chunk per frame."""
    _write_array(group, name, data, images=True)


def save(
    path: str | os.PathLike,
    demos: Sequence[Demonstration],
    skill: str | None = None,
    kind: str | None = None,
    layout: KeyframeLayout = POSE,
) -> Path:
    """Write demonstrations to an HDF5 file, atomically.

    Parameters
    ----------
    path : str or PathLike
        Destination; its folder must exist. Replaced if it exists.
    demos : sequence of Demonstration
    skill, kind : str, optional
        File attributes; default to the first demonstration's.
    layout : KeyframeLayout
        The columns of the action keyframes (a Meta-World task's: its adapter's ``LAYOUT``).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        For malformed demonstrations or no skill to record.
    """
    path = Path(path)
    demos = list(demos)
    _check_demos(demos, layout=layout)
    skill = skill if skill is not None else (demos[0].skill if demos else None)
    kind = kind if kind is not None else (demos[0].kind if demos else "")
    if not skill:
        raise ValueError("expected a skill name (from the demonstrations or given), got none")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"expected an existing folder for {path}, got none at {folder}")
    with atomic_hdf5(path) as f:
        f.attrs["format_version"] = FORMAT_VERSION
        _put_text(f.attrs, "library", "keyframe_lfd")
        _put_text(f.attrs, "skill", skill)
        _put_text(f.attrs, "kind", kind)
        f.attrs["n_demos"] = len(demos)
        _put_text(f.attrs, "layout", json.dumps(layout.to_dict()))
        g_demos = f.create_group("demos")
        for i, d in enumerate(demos):
            g = g_demos.create_group(f"{i:06d}")
            _put_text(g.attrs, "skill", d.skill)
            _put_text(g.attrs, "kind", d.kind)
            _put_text(g.attrs, "action_kind", d.action_kind)
            _put_text(g.attrs, "goal_kind", d.goal_kind)
            g.attrs["success"] = bool(d.success)
            _put_text(g.attrs, "reason", d.reason)
            for name in (
                "action_keyframes",
                "ee_poses",
                "goal_keyframes",
                "object_pose",
                "K",
                "T_cam",
            ):
                _write_array(g, name, np.asarray(getattr(d, name), dtype=np.float64))
            _write_images(g, "rgb", np.asarray(d.rgb, dtype=np.uint8))
            _write_images(g, "depth", np.asarray(d.depth, dtype=np.float32))
    return path


def _put_text(attrs: h5py.AttributeManager, name: str, text: str) -> None:
    """Write ``text`` as a fixed-length UTF-8 attribute.

    h5py writes a ``str`` as a variable-length string, whose bytes live in the file's global
    heap, which HDF5 does not checksum (damage there can hang HDF5:
    docs/decisions/reproducibility.md, "HDF5: the 1.10 format and fixed-length strings"). A
    fixed-length string lives in the object header,
    which the 1.10 format checksums. It reads back as bytes (see :func:`_text`).
    """
    raw = str(text).encode("utf-8")
    attrs.create(name, np.bytes_(raw), dtype=h5py.string_dtype("utf-8", max(1, len(raw))))


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def load(path: str | os.PathLike) -> Dataset:
    """Read a file written by :func:`save`, validating every demonstration.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    Dataset

    Raises
    ------
    ValueError
        A file that is not HDF5 (or cannot be read), of another ``format_version``, with a
        missing attribute, group or dataset, or with a malformed demonstration (shape, dtype, a
        NaN or infinite pose); the message names the file and the field.
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"expected a dataset file at {path}, got none")
    try:
        f = h5py.File(path, "r")
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"{path}: expected a keyframe_lfd HDF5 dataset, got {exc}") from None
    try:
        with f:
            return _Reader(f, path).dataset()
    except (OSError, RuntimeError, KeyError, TypeError) as exc:
        # HDF5's own errors on a damaged file (the reader's checks raise ValueError)
        raise ValueError(f"{path}: cannot read the file (damaged?): {exc}") from None


class _Reader:
    """Reads one open file; every error names the file and the attribute, group or dataset."""

    def __init__(self, f: h5py.File, path: Path) -> None:
        self.f, self.path = f, path

    def fail(self, message: str) -> ValueError:
        return ValueError(f"{self.path}: {message}")

    def dataset(self) -> Dataset:
        f = self.f
        version = self.attr(f, "format_version")
        number = _as_int(version) if np.ndim(version) == 0 else None
        dtype_kind = np.asarray(version).dtype.kind
        # a fractional version is another version, not its integer part (2.5 is not 2)
        if number not in READABLE_VERSIONS or dtype_kind not in "iuf" or number != version:
            raise self.fail(
                f"expected keyframe_lfd dataset format_version "
                f"{' or '.join(map(str, READABLE_VERSIONS))}, got {_show(version)}"
            )
        layout = POSE if number == 1 else self.layout(f)
        skill = _text(self.attr(f, "skill"))
        kind = _text(f.attrs.get("kind", ""))
        group = self.group(f, "demos")
        keys = sorted(group)
        n_demos = f.attrs.get("n_demos")
        if n_demos is not None and _as_int(n_demos) != len(keys):
            raise self.fail(
                f"expected the n_demos={_show(n_demos)} demonstrations of the file's attribute in "
                f"/demos, got {len(keys)}"
            )
        demos, goal_dim = [], None
        for i, key in enumerate(keys):
            g = self.group(group, key)
            d = self.demo(g)
            goal_dim = _check_demo(d, f"{self.path}: demo {i} ({g.name})", goal_dim, layout)
            demos.append(d)
        return Dataset(skill=skill, kind=kind, demos=demos, layout=layout)

    def layout(self, f: h5py.File) -> KeyframeLayout:
        text = _text(self.attr(f, "layout"))
        try:
            return KeyframeLayout.from_dict(json.loads(text))
        except (ValueError, TypeError) as exc:  # not JSON, or not a layout
            raise self.fail(
                f"expected the attribute 'layout' a keyframe layout, got {exc}"
            ) from None

    def attr(self, obj: h5py.HLObject, name: str) -> object:
        if name not in obj.attrs:
            raise self.fail(f"expected the attribute {name!r} of {obj.name}, got none")
        try:
            return obj.attrs[name]
        except (OSError, TypeError) as exc:
            raise self.fail(f"cannot read the attribute {name!r} of {obj.name}: {exc}") from None

    def group(self, parent: h5py.Group, name: str) -> h5py.Group:
        where = f"{parent.name.rstrip('/')}/{name}"
        obj = parent.get(name)
        if obj is None:
            raise self.fail(f"expected the group {where}, got none")
        if not isinstance(obj, h5py.Group):
            raise self.fail(f"expected the group {where}, got a {type(obj).__name__}")
        return obj

    def data(self, g: h5py.Group, name: str) -> np.ndarray:
        obj = g.get(name)
        if obj is None:
            raise self.fail(f"expected the dataset {g.name}/{name}, got none")
        if not isinstance(obj, h5py.Dataset):
            raise self.fail(f"expected the dataset {g.name}/{name}, got a {type(obj).__name__}")
        try:
            return obj[()]
        except (OSError, TypeError, ValueError) as exc:  # a damaged chunk, an odd dtype
            raise self.fail(f"cannot read {g.name}/{name}: {exc}") from None

    def demo(self, g: h5py.Group) -> Demonstration:
        return Demonstration(
            skill=_text(self.attr(g, "skill")),
            kind=_text(self.attr(g, "kind")),
            action_keyframes=self.data(g, "action_keyframes"),
            ee_poses=self.data(g, "ee_poses"),
            goal_keyframes=self.data(g, "goal_keyframes"),
            object_pose=self.data(g, "object_pose"),
            rgb=self.data(g, "rgb"),
            depth=self.data(g, "depth"),
            K=self.data(g, "K"),
            T_cam=self.data(g, "T_cam"),
            success=self.flag(g, "success"),
            reason=_text(g.attrs.get("reason", "")),
            action_kind=_text(g.attrs.get("action_kind", "good")),
            goal_kind=_text(g.attrs.get("goal_kind", "good")),
        )

    def flag(self, g: h5py.Group, name: str) -> bool:
        value = self.attr(g, name)
        if np.ndim(value) != 0 or np.asarray(value).dtype.kind not in "biu":
            raise self.fail(
                f"expected the attribute {name!r} of {g.name} true or false, got {value!r}"
            )
        return bool(value)


def _show(value: object) -> str:
    """An attribute's value as the user wrote it (no numpy reprs)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    return repr(value)


def _as_int(value: object) -> int | None:
    try:
        return int(value)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return None


def save_demos(path: str | os.PathLike, demos: Sequence[Demonstration], **kwargs) -> Path:
    """Alias of :func:`save` for demonstrations only."""
    return save(path, demos, **kwargs)


def load_demos(path: str | os.PathLike) -> list[Demonstration]:
    """The demonstrations of a file (see :func:`load`)."""
    return load(path).demos
