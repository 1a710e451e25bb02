"""Keyframe demonstrations (and successful self-improvement samples) on disk, in HDF5.

The format does not depend on the simulator: a real robot's recorder writes the same file.

File layout (``format_version`` 1)
----------------------------------
::

    /                       attrs: format_version=1, library="keyframe_lfd", skill, kind,
                                   n_demos, n_samples
    /demos/000000/          attrs: skill, kind, action_kind, goal_kind, success, reason
        action_keyframes    (m, 7)  float64  end-effector poses in the object frame
        ee_poses            (m, 7)  float64  the same keyframes in the robot frame
        goal_keyframes      (k, 71) float64  goal keyframes (perception) at the recorded keyframes
        object_pose         (7,)    float64  object pose at the start, robot frame
        rgb                 (k, H, W, 3) uint8    overhead frames, gzip, one chunk per frame
        depth               (k, H, W)    float32  metres along the optical axis, gzip
        K                   (3, 3)  float64  camera intrinsics
        T_cam               (4, 4)  float64  camera (OpenCV optical frame) to robot frame
    /samples/000000/        attrs: success (the goal model's verdict), oracle_success
                                   (-1 unknown, 0, 1), episode, iteration
        action_keyframes    (m, 7)  float64  sampled execution keyframes, object frame
        observations        (k, 71) float64  goal observations Q of the execution
        object_pose         (7,)    float64

Poses are ``[x, y, z, qw, qx, qy, qz]``. Files are written atomically: to a temporary file in the
same folder, then renamed over the destination, so an interrupted run never leaves a half-written
file. Loading a file of another ``format_version`` raises ``ValueError``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from keyframe_lfd._atomic import atomic_path

__all__ = [
    "FORMAT_VERSION",
    "Dataset",
    "Demonstration",
    "Sample",
    "load",
    "load_demos",
    "save",
    "save_demos",
]

FORMAT_VERSION = 1
GOAL_DIM = 71


@dataclass(frozen=True)
class Demonstration:
    """One recorded keyframe demonstration.

    Attributes
    ----------
    skill : str
        E.g. ``"close-box"``, ``"pour"``.
    kind : str
        ``good``, ``bad``, ``bad-robot`` (how the teacher made it).
    action_keyframes : array, shape (m, 7)
        End-effector poses in the object frame (the action demonstration X^d).
    ee_poses : array, shape (m, 7)
        The same keyframes in the robot frame.
    goal_keyframes : array, shape (k, 71)
        Goal keyframes recorded at the keyframes (the goal demonstration Z^d).
    object_pose : array, shape (7,)
        The object's pose at the start, robot frame.
    rgb : array, shape (k, H, W, 3), uint8
        Overhead frames at the recorded keyframes (may be empty, ``k = 0`` frames).
    depth : array, shape (k, H, W), float32
    K : array, shape (3, 3)
    T_cam : array, shape (4, 4)
    success : bool
        Outcome of the recorded execution (the simulator's oracle, or the teacher's word).
    reason : str
    action_kind : str
        Which script the action keyframes follow (``kind``).
    goal_kind : str
        Which script's execution gave the goal keyframes and frames: ``good`` also for bad
        demonstrations, whose goal keyframes come from the good demonstration they modify
        (the paper shares one goal model between good and bad action models).
    bad_success : bool or None
        If the modified (bad) demonstration was executed too: its outcome. Not saved.
    bad_reason : str
        Not saved.
    info : dict
        Anything else (timings); not saved.
    """

    skill: str
    kind: str
    action_keyframes: np.ndarray
    ee_poses: np.ndarray
    goal_keyframes: np.ndarray
    object_pose: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_cam: np.ndarray
    success: bool
    reason: str = ""
    action_kind: str = "good"
    goal_kind: str = "good"
    bad_success: bool | None = None
    bad_reason: str = ""
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Sample:
    """One self-improvement execution kept for relearning.

    Attributes
    ----------
    action_keyframes : array, shape (m, 7)
        Execution keyframes in the object frame.
    observations : array, shape (k, 71)
        Goal observations Q.
    object_pose : array, shape (7,)
    success : bool
        The goal model's verdict.
    oracle_success : bool or None
        Ground truth where known.
    episode, iteration : int
    """

    action_keyframes: np.ndarray
    observations: np.ndarray
    object_pose: np.ndarray
    success: bool
    oracle_success: bool | None = None
    episode: int = 0
    iteration: int = 0


@dataclass(frozen=True)
class Dataset:
    """Contents of one file.

    Attributes
    ----------
    skill, kind : str
    demos : list of Demonstration
    samples : list of Sample
    """

    skill: str
    kind: str
    demos: list[Demonstration]
    samples: list[Sample] = field(default_factory=list)

    def action_demos(self) -> list[np.ndarray]:
        """Action keyframes of every demonstration, each (m_d, 7), for ``ActionModel.learn``."""
        return [d.action_keyframes for d in self.demos]

    def goal_demos(self) -> list[np.ndarray]:
        """Goal keyframes of every demonstration, each (k_d, 71), for ``GoalModel.learn``."""
        return [d.goal_keyframes for d in self.demos]


def _array(value, shape_tail: tuple, name: str, dtype=np.float64) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    ok = arr.ndim == len(shape_tail) and all(
        want is None or got == want for got, want in zip(arr.shape, shape_tail, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("n" if w is None else str(w) for w in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _check_demo(d: Demonstration, i: int) -> None:
    X = _array(d.action_keyframes, (None, 7), f"demo {i} action_keyframes")
    _array(d.ee_poses, (len(X), 7), f"demo {i} ee_poses")
    _array(d.goal_keyframes, (None, GOAL_DIM), f"demo {i} goal_keyframes")
    _array(d.object_pose, (7,), f"demo {i} object_pose")
    _array(d.K, (3, 3), f"demo {i} K")
    _array(d.T_cam, (4, 4), f"demo {i} T_cam")
    if not (np.isfinite(X).all() and np.isfinite(d.goal_keyframes).all()):
        raise ValueError(f"demo {i}: expected finite keyframes, got NaN or inf")
    rgb = np.asarray(d.rgb)
    depth = np.asarray(d.depth)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:3]:
        raise ValueError(
            f"demo {i}: expected rgb (k, H, W, 3) and depth (k, H, W), got {rgb.shape} and "
            f"{depth.shape}"
        )


def _write_images(group: h5py.Group, name: str, data: np.ndarray) -> None:
    chunks = (1, *data.shape[1:]) if data.shape[0] > 0 and data.size > 0 else None
    group.create_dataset(
        name,
        data=data,
        compression="gzip" if chunks else None,
        compression_opts=4 if chunks else None,
        chunks=chunks,
        shuffle=bool(chunks),
    )


def save(
    path: str | os.PathLike,
    demos: Sequence[Demonstration],
    samples: Sequence[Sample] = (),
    skill: str | None = None,
    kind: str | None = None,
) -> Path:
    """Write demonstrations (and samples) to an HDF5 file, atomically.

    Parameters
    ----------
    path : str or PathLike
        Destination; its folder must exist. Replaced if it exists.
    demos : sequence of Demonstration
    samples : sequence of Sample
    skill, kind : str, optional
        File attributes; default to the first demonstration's.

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
    samples = list(samples)
    for i, d in enumerate(demos):
        _check_demo(d, i)
    skill = skill if skill is not None else (demos[0].skill if demos else None)
    kind = kind if kind is not None else (demos[0].kind if demos else "")
    if not skill:
        raise ValueError("expected a skill name (from the demonstrations or given), got none")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"expected an existing folder for {path}, got none at {folder}")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["library"] = "keyframe_lfd"
            f.attrs["skill"] = skill
            f.attrs["kind"] = kind
            f.attrs["n_demos"] = len(demos)
            f.attrs["n_samples"] = len(samples)
            g_demos = f.create_group("demos")
            for i, d in enumerate(demos):
                g = g_demos.create_group(f"{i:06d}")
                g.attrs["skill"] = d.skill
                g.attrs["kind"] = d.kind
                g.attrs["action_kind"] = d.action_kind
                g.attrs["goal_kind"] = d.goal_kind
                g.attrs["success"] = bool(d.success)
                g.attrs["reason"] = d.reason
                for name in (
                    "action_keyframes",
                    "ee_poses",
                    "goal_keyframes",
                    "object_pose",
                    "K",
                    "T_cam",
                ):
                    g.create_dataset(name, data=np.asarray(getattr(d, name), dtype=np.float64))
                _write_images(g, "rgb", np.asarray(d.rgb, dtype=np.uint8))
                _write_images(g, "depth", np.asarray(d.depth, dtype=np.float32))
            g_samples = f.create_group("samples")
            for i, s in enumerate(samples):
                g = g_samples.create_group(f"{i:06d}")
                g.attrs["success"] = bool(s.success)
                g.attrs["oracle_success"] = (
                    -1 if s.oracle_success is None else int(bool(s.oracle_success))
                )
                g.attrs["episode"] = int(s.episode)
                g.attrs["iteration"] = int(s.iteration)
                g.create_dataset(
                    "action_keyframes", data=_array(s.action_keyframes, (None, 7), f"sample {i}")
                )
                g.create_dataset(
                    "observations", data=_array(s.observations, (None, GOAL_DIM), f"sample {i}")
                )
                g.create_dataset("object_pose", data=_array(s.object_pose, (7,), f"sample {i}"))
    return path


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def load(path: str | os.PathLike) -> Dataset:
    """Read a file written by :func:`save`.

    Parameters
    ----------
    path : str or PathLike

    Returns
    -------
    Dataset

    Raises
    ------
    ValueError
        If the file has no ``format_version`` or another version than :data:`FORMAT_VERSION`.
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"expected a dataset file at {path}, got none")
    with h5py.File(path, "r") as f:
        version = f.attrs.get("format_version")
        if version is None or int(version) != FORMAT_VERSION:
            raise ValueError(
                f"{path}: expected keyframe_lfd dataset format_version {FORMAT_VERSION}, "
                f"got {version!r}"
            )
        skill = _text(f.attrs["skill"])
        kind = _text(f.attrs.get("kind", ""))
        demos = []
        for key in sorted(f.get("demos", {})):
            g = f["demos"][key]
            demos.append(
                Demonstration(
                    skill=_text(g.attrs["skill"]),
                    kind=_text(g.attrs["kind"]),
                    action_keyframes=g["action_keyframes"][()],
                    ee_poses=g["ee_poses"][()],
                    goal_keyframes=g["goal_keyframes"][()],
                    object_pose=g["object_pose"][()],
                    rgb=g["rgb"][()],
                    depth=g["depth"][()],
                    K=g["K"][()],
                    T_cam=g["T_cam"][()],
                    success=bool(g.attrs["success"]),
                    reason=_text(g.attrs.get("reason", "")),
                    action_kind=_text(g.attrs.get("action_kind", "good")),
                    goal_kind=_text(g.attrs.get("goal_kind", "good")),
                )
            )
        samples = []
        for key in sorted(f.get("samples", {})):
            g = f["samples"][key]
            oracle = int(g.attrs.get("oracle_success", -1))
            samples.append(
                Sample(
                    action_keyframes=g["action_keyframes"][()],
                    observations=g["observations"][()],
                    object_pose=g["object_pose"][()],
                    success=bool(g.attrs["success"]),
                    oracle_success=None if oracle < 0 else bool(oracle),
                    episode=int(g.attrs.get("episode", 0)),
                    iteration=int(g.attrs.get("iteration", 0)),
                )
            )
    return Dataset(skill=skill, kind=kind, demos=demos, samples=samples)


def save_demos(path: str | os.PathLike, demos: Sequence[Demonstration], **kwargs) -> Path:
    """Alias of :func:`save` for demonstrations only."""
    return save(path, demos, **kwargs)


def load_demos(path: str | os.PathLike) -> list[Demonstration]:
    """The demonstrations of a file (see :func:`load`)."""
    return load(path).demos
