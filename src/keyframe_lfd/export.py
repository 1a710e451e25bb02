"""Keyframe demonstrations and a run's executions as a LeRobotDataset (format v3.0), and back.

LeRobot's own reader imports torch, so this module writes and reads the format with pyarrow
(parquet), PyAV (the mp4 video) and Pillow (the depth images) only; ``make check-lerobot`` opens
an export with LeRobot's ``LeRobotDataset`` in a virtual environment of its own.

The layout (LeRobotDataset v3.0, as LeRobot 0.6 writes it)
------------------------------------------------------------
::

    meta/info.json                          codebase_version "v3.0", fps, features, totals, paths
    meta/stats.json                         per feature: min, max, mean, std, count, q01 ... q99
    meta/tasks.parquet                      task (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, where its
                                            rows and video frames are, its stats, our metadata
    meta/keyframe_lfd.json                  what was exported (LeRobot ignores this file)
    data/chunk-000/file-000.parquet         one row per frame, one row group per episode
    videos/observation.images.overhead/chunk-000/file-000.mp4   all episodes, one after another

One **episode** is one demonstration (or one execution of a run) and one **frame** is one
keyframe, at a nominal ``fps`` (default 1: keyframe ``j`` of an episode has ``timestamp = j /
fps``; keyframes are not evenly spaced in time, and nothing here pretends they are).

The features of a frame and the episodes' metadata: :func:`export_lerobot` (Notes); what comes
back: :func:`import_lerobot` (Notes).
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from keyframe_lfd import geometry
from keyframe_lfd.environment import Demonstration
from keyframe_lfd.io import floats_from_json, read_json
from keyframe_lfd.runfolder import CONFIG, LOG, PUBLISHED_LOG, RunFolder

__all__ = [
    "CODEBASE_VERSION",
    "POSE_NAMES",
    "LeRobotExportConfig",
    "export_lerobot",
    "import_lerobot",
]

#: The LeRobotDataset format version written and read.
CODEBASE_VERSION = "v3.0"
#: Names of a pose feature's seven values.
POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]

STATE = "observation.state"
ACTION = "action"
OBJECT = "observation.environment_state"
KEYFRAME = "observation.action_keyframe"
GOAL = "observation.goal_keyframe"
INTRINSICS = "observation.camera_intrinsics"
CAMERA_POSE = "observation.camera_pose"
RGB = "observation.images.overhead"
DEPTH = "observation.images.overhead_depth"
LOG_LIKELIHOOD = "goal.log_likelihood"
ACCEPTED = "goal.accepted"
ORACLE = "oracle.success"

#: LeRobot's bookkeeping columns of every frame (its ``DEFAULT_FEATURES``).
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
CHUNK = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK + ".parquet"
OURS = "keyframe_lfd/"  # prefix of our columns in the episodes file
#: Our metadata columns of the episodes file: name -> (kind, value when it does not apply).
EPISODE_COLUMNS: dict[str, tuple[str, Any]] = {
    "source": ("string", ""),
    "kind": ("string", ""),
    "action_kind": ("string", ""),
    "goal_kind": ("string", ""),
    "reason": ("string", ""),
    "run_episode": ("int64", -1),
    "run_iteration": ("int64", -1),
    "lambda": ("float64", math.nan),
    "r": ("float64", math.nan),
}
META_FILE = "meta/keyframe_lfd.json"
META_FORMAT = "keyframe_lfd.lerobot_export"


@dataclass(frozen=True)
class LeRobotExportConfig:
    """How an export is written.

    Attributes
    ----------
    fps : int
        Nominal frames (keyframes) per second; LeRobot needs an integer.
    video_codec : str
        ``"libsvtav1"`` (AV1, LeRobot's default), ``"h264"`` (libx264) or ``"libx264rgb"``
        (H.264 in RGB, lossless; not every player shows it).
    crf : int
        Quality of the lossy codecs (lower is better; LeRobot's default 30).
    gop : int
        Keyframe interval of the video (LeRobot's default 2).
    depth : bool
        Write the depth frames (``observation.images.overhead_depth``).
    evaluations : bool
        For a run: also export the evaluation executions after each episode.
    robot_type : str
    """

    fps: int = 1
    video_codec: str = "libsvtav1"
    crf: int = 30
    gop: int = 2
    depth: bool = True
    evaluations: bool = True
    robot_type: str = "franka_panda"

    def __post_init__(self) -> None:
        if int(self.fps) != self.fps or self.fps < 1:
            raise ValueError(f"fps: expected a positive integer, got {self.fps!r}")
        if self.video_codec not in _CODECS:
            raise ValueError(
                f"video_codec: expected one of {sorted(_CODECS)}, got {self.video_codec!r}"
            )
        if int(self.gop) != self.gop or self.gop < 1:
            raise ValueError(f"gop: expected a positive integer, got {self.gop!r}")


#: codec -> (pixel format, codec options given crf and gop)
_CODECS: dict[str, tuple[str, Any]] = {
    "libsvtav1": ("yuv420p", lambda crf, g: {"crf": str(crf), "preset": "12", "g": str(g)}),
    "h264": ("yuv420p", lambda crf, g: {"crf": str(crf), "g": str(g)}),
    "libx264rgb": ("rgb24", lambda crf, g: {"qp": "0", "g": str(g)}),
}


# ------------------------------------------------------------------------------ episodes in memory
@dataclass(frozen=True)
class _Episode:
    """One episode to write: per-frame arrays (n, ...) by feature, metadata by column."""

    task: str
    frames: dict[str, np.ndarray]
    rgb: np.ndarray | None = None  # (n, H, W, 3) uint8
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.frames[STATE])


def _next_keyframes(ee: np.ndarray) -> np.ndarray:
    """``action`` of each frame: the next keyframe's pose; the last keyframe holds."""
    return np.concatenate([ee[1:], ee[-1:]], axis=0)


def _repeat(value: float | int, n: int, dtype: type) -> np.ndarray:
    return np.full(n, value, dtype=dtype)


def _demo_episode(d: Demonstration, i: int, config: LeRobotExportConfig) -> _Episode:
    X = np.asarray(d.action_keyframes, dtype=np.float64)
    n = len(X)
    Z = np.asarray(d.goal_keyframes, dtype=np.float64)
    rgb = np.asarray(d.rgb)
    if len(Z) != n or len(rgb) != n:
        raise ValueError(
            f"demo {i}: expected a goal keyframe and an overhead frame at each of its {n} "
            f"keyframes (one LeRobot frame per keyframe), got {len(Z)} goal keyframes and "
            f"{len(rgb)} frames"
        )
    ee = np.asarray(d.ee_poses, dtype=np.float64)
    frames = {
        STATE: ee,
        ACTION: _next_keyframes(ee),
        OBJECT: np.tile(np.asarray(d.object_pose, dtype=np.float64), (n, 1)),
        KEYFRAME: X,
        GOAL: Z,
        INTRINSICS: np.tile(np.asarray(d.K, dtype=np.float64).reshape(9), (n, 1)),
        CAMERA_POSE: np.tile(np.asarray(d.T_cam, dtype=np.float64).reshape(16), (n, 1)),
        LOG_LIKELIHOOD: _repeat(math.nan, n, np.float64),
        ACCEPTED: _repeat(-1, n, np.int64),
        ORACLE: _repeat(int(bool(d.success)), n, np.int64),
    }
    if config.depth:
        frames[DEPTH] = np.asarray(d.depth, dtype=np.float32)
    meta = {
        "source": "demonstration",
        "kind": d.kind,
        "action_kind": d.action_kind,
        "goal_kind": d.goal_kind,
        "reason": d.reason,
    }
    return _Episode(task=d.skill, frames=frames, rgb=rgb.astype(np.uint8), meta=meta)


def _execution_episode(rec: Mapping[str, Any], skill: str, meta: dict[str, Any]) -> _Episode:
    X = np.asarray(rec["sample"], dtype=np.float64)
    pose = np.asarray(rec["object_pose"], dtype=np.float64)
    ee = geometry.to_robot_frame(X, pose)
    n = len(X)
    g = rec.get("g")
    if g is None:
        ll = math.nan
    else:  # a monitored execution the goal model could not score is logged as null: -inf
        ll = float(floats_from_json([rec.get("log_likelihood")])[0])
    oracle = rec.get("oracle")
    frames = {
        STATE: ee,
        ACTION: _next_keyframes(ee),
        OBJECT: np.tile(pose, (n, 1)),
        KEYFRAME: X,
        LOG_LIKELIHOOD: _repeat(ll, n, np.float64),
        ACCEPTED: _repeat(-1 if g is None else int(g), n, np.int64),
        ORACLE: _repeat(-1 if oracle is None else int(bool(oracle)), n, np.int64),
    }
    return _Episode(task=skill, frames=frames, meta={"reason": rec.get("reason", ""), **meta})


def _run_episodes(run_dir: Path, config: LeRobotExportConfig) -> tuple[list[_Episode], dict]:
    run = RunFolder(run_dir)
    if run.file(PUBLISHED_LOG).is_file() and not run.file(LOG).is_file():
        raise ValueError(
            f"{run_dir}: a published run ({PUBLISHED_LOG}) keeps no evaluation keyframes; "
            "export the run's own folder"
        )
    if not run.file(LOG).is_file() or not run.file(CONFIG).is_file():
        raise ValueError(
            f"{run_dir}: expected a run folder ({CONFIG} and {LOG} of keyframe-lfd improve), "
            "got none"
        )
    run_config = run.config()
    skill, kind = str(run_config.get("skill", "")), str(run_config.get("kind", ""))
    if not skill:
        raise ValueError(f"{run.file(CONFIG)}: expected the run's skill, got none")
    episodes = []
    for rec in run.log():
        if rec.get("type") == "iteration":
            meta = {
                "source": "iteration",
                "kind": kind,
                "run_episode": int(rec["episode"]),
                "run_iteration": int(rec["iteration"]),
                # a search's rollouts have no step size: NaN, as the feature's default
                "lambda": float(rec.get("lambda", math.nan)),
                "r": float(rec.get("r", math.nan)),
            }
            episodes.append(_execution_episode(rec, skill, meta))
        elif rec.get("type") == "episode" and config.evaluations:
            for j, ev in enumerate(rec.get("evaluation", []), start=1):
                meta = {
                    "source": "evaluation",
                    "kind": kind,
                    "run_episode": int(rec["episode"]),
                    "run_iteration": j,
                    "lambda": 1.0,
                }
                episodes.append(_execution_episode(ev, skill, meta))
    if not episodes:
        raise ValueError(f"{run.file(LOG)}: expected executions to export, got none")
    return episodes, {"source": "run", "run": str(run_dir), "config": run_config}


# ------------------------------------------------------------------------------------ features
def _vector(n: int, names: list[str] | None = None, dtype: str = "float64") -> dict[str, Any]:
    return {"dtype": dtype, "shape": [n], "names": names}


def _features(ep: _Episode, config: LeRobotExportConfig) -> dict[str, dict[str, Any]]:
    """LeRobot's ``features`` of the episodes (those of the first; all must agree)."""
    f: dict[str, dict[str, Any]] = {}
    for key in (STATE, ACTION, OBJECT, KEYFRAME):
        f[key] = _vector(7, POSE_NAMES)
    if GOAL in ep.frames:
        d = ep.frames[GOAL].shape[1]
        f[GOAL] = _vector(d, [f"f{i}" for i in range(d)])
        f[INTRINSICS] = _vector(9, [f"K{r}{c}" for r in range(3) for c in range(3)])
        f[CAMERA_POSE] = _vector(16, [f"T{r}{c}" for r in range(4) for c in range(4)])
    if ep.rgb is not None:
        h, w = ep.rgb.shape[1:3]
        f[RGB] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    if DEPTH in ep.frames:
        h, w = ep.frames[DEPTH].shape[1:3]
        f[DEPTH] = {
            "dtype": "image",
            "shape": [h, w, 1],
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, "depth_unit": "m"},
        }
    f[LOG_LIKELIHOOD] = _vector(1)
    f[ACCEPTED] = _vector(1, dtype="int64")
    f[ORACLE] = _vector(1, dtype="int64")
    f.update({k: dict(v) for k, v in DEFAULT_FEATURES.items()})
    return f


def _check_same_shapes(episodes: Sequence[_Episode]) -> None:
    first = episodes[0]
    for i, ep in enumerate(episodes[1:], start=1):
        for key, arr in first.frames.items():
            got = ep.frames.get(key)
            if got is None or got.shape[1:] != arr.shape[1:]:
                raise ValueError(
                    f"episode {i}: expected {key} of per-frame shape {arr.shape[1:]} as in "
                    f"episode 0, got {None if got is None else got.shape[1:]}"
                )
        if (first.rgb is None) != (ep.rgb is None) or (
            first.rgb is not None and first.rgb.shape[1:] != ep.rgb.shape[1:]
        ):
            raise ValueError(
                f"episode {i}: expected overhead frames of shape {_shape(first.rgb)} as in "
                f"episode 0, got {_shape(ep.rgb)}"
            )


def _shape(a: np.ndarray | None) -> tuple | None:
    return None if a is None else a.shape[1:]


# --------------------------------------------------------------------------------------- stats
def _stats(x: np.ndarray, image: bool = False, scale: float = 1.0) -> dict[str, np.ndarray]:
    """LeRobot's statistics of one feature over frames.

    Parameters
    ----------
    x : array, shape (n,), (n, d) or, for ``image``, (n, H, W, C)
    image : bool
        Per channel, each statistic of shape (C, 1, 1), divided by ``scale``.

    Returns
    -------
    dict
        ``min``, ``max``, ``mean``, ``std``, ``q01`` ... ``q99`` (shape (d,), (1,) for a scalar,
        (C, 1, 1) for an image) and ``count`` (1,), over the frames whose values are all finite;
        when none is, NaN and a count of 0.
    """
    x = np.asarray(x, dtype=np.float64)
    if image:
        values = np.moveaxis(x, -1, 0).reshape(x.shape[-1], -1).T / scale  # (n*H*W, C)
        shape: tuple[int, ...] = (-1, 1, 1)
    else:
        values, shape = x.reshape(len(x), -1), (-1,)
    finite = np.isfinite(values).all(axis=1)
    values = values[finite]
    count = len(x) if image else len(values)
    if len(values) == 0:
        values, count = np.full((1, values.shape[1]), np.nan), 0
    out = {
        "min": values.min(axis=0),
        "max": values.max(axis=0),
        "mean": values.mean(axis=0),
        "std": values.std(axis=0),
        **{f"q{round(q * 100):02d}": np.quantile(values, q, axis=0) for q in QUANTILES},
    }
    out = {k: v.reshape(shape) for k, v in out.items()}
    out["count"] = np.array([count])
    return out


def _episode_stats(columns: dict[str, np.ndarray]) -> dict[str, dict]:
    out = {}
    for key, arr in columns.items():
        if key == RGB:
            out[key] = _stats(arr, image=True, scale=255.0)
        elif key == DEPTH:
            out[key] = _stats(arr[..., None], image=True)
        else:
            out[key] = _stats(arr)
    return out


def _aggregate(stats: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Dataset statistics of one feature from its episodes' (count-weighted, as LeRobot's);
    empty if no episode has a finite value (strict JSON has no NaN)."""
    stats = [s for s in stats if s and s["count"][0] > 0]
    if not stats:
        return {}
    counts = np.array([s["count"][0] for s in stats], dtype=float)
    w = counts / counts.sum()
    shape = (-1,) + (1,) * stats[0]["mean"].ndim
    means = np.stack([s["mean"] for s in stats])
    mean = (w.reshape(shape) * means).sum(axis=0)
    var = (w.reshape(shape) * (np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2)).sum(
        axis=0
    )
    out = {
        "min": np.min(np.stack([s["min"] for s in stats]), axis=0),
        "max": np.max(np.stack([s["max"] for s in stats]), axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(counts.sum())]),
    }
    for q in QUANTILES:
        k = f"q{round(q * 100):02d}"
        out[k] = (w.reshape(shape) * np.stack([s[k] for s in stats])).sum(axis=0)
    return out


# -------------------------------------------------------------------------------------- writing
def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "the LeRobot export needs pyarrow and av: pip install 'keyframe_lfd[lerobot-export]'"
        ) from exc
    return pa, pq


def _arrow_type(ft: Mapping[str, Any]) -> Any:
    pa, _ = _pa()
    if ft["dtype"] == "image":
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    value = {"float64": pa.float64(), "float32": pa.float32(), "int64": pa.int64()}[ft["dtype"]]
    return value if ft["shape"] == [1] else pa.list_(value, ft["shape"][0])


def _hf_feature(ft: Mapping[str, Any]) -> dict[str, Any]:
    """How the ``datasets`` library (>= 4) describes a column in the parquet schema metadata."""
    if ft["dtype"] == "image":
        return {"_type": "Image"}
    value = {"dtype": ft["dtype"], "_type": "Value"}
    if ft["shape"] == [1]:
        return value
    return {"feature": value, "length": ft["shape"][0], "_type": "List"}


def _tiff(depth: np.ndarray) -> bytes:
    """A depth frame (H, W) as a float32 TIFF (lossless, deflate)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(depth, dtype=np.float32)).save(
        buf, format="TIFF", compression="tiff_adobe_deflate"
    )
    return buf.getvalue()


def _untiff(data: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.array(im, dtype=np.float32)


def _write_video(path: Path, frames: np.ndarray, config: LeRobotExportConfig) -> dict[str, Any]:
    """Encode frames (n, H, W, 3) uint8 as one mp4, frame ``i`` at time ``i / fps``; return its
    LeRobot ``info`` (the stream's properties, as LeRobot probes them, and the encoder's)."""
    import av

    n, h, w = frames.shape[:3]
    pix_fmt, options = _CODECS[config.video_codec]
    if pix_fmt == "yuv420p" and (h % 2 or w % 2):
        raise ValueError(f"{config.video_codec}: expected even frame sizes, got {h} x {w}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream(
            config.video_codec, rate=config.fps, options=options(config.crf, config.gop)
        )
        stream.width, stream.height, stream.pix_fmt = w, h, pix_fmt
        stream.codec_context.time_base = Fraction(1, config.fps)
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = i
            frame.time_base = Fraction(1, config.fps)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    with av.open(str(path)) as container:
        s = container.streams.video[0]
        info = {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.fps": round(s.base_rate.numerator / s.base_rate.denominator),
            "video.channels": 3,
            "has_audio": len(container.streams.audio) > 0,
        }
    return {
        **info,
        "video.g": config.gop,
        "video.crf": config.crf,
        "video.preset": 12 if config.video_codec == "libsvtav1" else None,
        "video.fast_decode": 0,
        "video.video_backend": "pyav",
        "video.extra_options": {},
        "is_depth_map": False,
    }


def _read_video(path: Path, fps: int) -> dict[int, np.ndarray]:
    """Decoded frames of an mp4 by frame number ``round(time * fps)``, each (H, W, 3) uint8."""
    import av

    out: dict[int, np.ndarray] = {}
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            out[round(float(frame.time) * fps)] = frame.to_ndarray(format="rgb24")
    return out


def _column(pa: Any, ft: Mapping[str, Any], values: np.ndarray) -> Any:
    typ = _arrow_type(ft)
    if ft["dtype"] == "image":
        return pa.array(
            [{"bytes": _tiff(v), "path": f"frame-{j:06d}.tiff"} for j, v in enumerate(values)],
            type=typ,
        )
    if ft["shape"] == [1]:
        return pa.array(values.reshape(-1), type=typ)
    flat = pa.array(values.reshape(-1), type=typ.value_type)
    return pa.FixedSizeListArray.from_arrays(flat, ft["shape"][0])


def _json_stats(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, Any]:
    return {k: {s: v.tolist() for s, v in st.items()} for k, st in stats.items()}


def _write(out: Path, episodes: list[_Episode], config: LeRobotExportConfig, about: dict) -> None:
    pa, pq = _pa()
    _check_same_shapes(episodes)
    features = _features(episodes[0], config)
    tasks = sorted({ep.task for ep in episodes}, key=[ep.task for ep in episodes].index)
    task_index = {t: i for i, t in enumerate(tasks)}
    columns = [k for k, ft in features.items() if ft["dtype"] != "video"]
    schema = pa.schema(
        [pa.field(k, _arrow_type(features[k])) for k in columns],
        metadata={
            "huggingface": json.dumps(
                {"info": {"features": {k: _hf_feature(features[k]) for k in columns}}}
            )
        },
    )
    data_path = out / DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True)
    rows, video_frames, ep_rows, ep_stats = 0, [], [], []
    with pq.ParquetWriter(str(data_path), schema, compression="snappy") as writer:
        for e, ep in enumerate(episodes):
            n = ep.length
            values = {
                **ep.frames,
                "timestamp": (np.arange(n) / config.fps).astype(np.float32),
                "frame_index": np.arange(n, dtype=np.int64),
                "episode_index": np.full(n, e, dtype=np.int64),
                "index": np.arange(rows, rows + n, dtype=np.int64),
                "task_index": np.full(n, task_index[ep.task], dtype=np.int64),
            }
            table = pa.Table.from_arrays(
                [_column(pa, features[k], values[k]) for k in columns], schema=schema
            )
            writer.write_table(table)  # one row group per episode, as LeRobot writes
            stat_values = {k: values[k] for k in columns}
            if ep.rgb is not None:
                stat_values[RGB] = ep.rgb
                video_frames.append(ep.rgb)
            ordered = {k: stat_values[k] for k in features if k in stat_values}
            ep_stats.append(_episode_stats(ordered))
            row: dict[str, Any] = {
                "episode_index": e,
                "tasks": [ep.task],
                "length": n,
                "data/chunk_index": 0,
                "data/file_index": 0,
                "dataset_from_index": rows,
                "dataset_to_index": rows + n,
            }
            if ep.rgb is not None:
                start = sum(len(v) for v in video_frames[:-1]) / config.fps
                row.update(
                    {
                        f"videos/{RGB}/chunk_index": 0,
                        f"videos/{RGB}/file_index": 0,
                        f"videos/{RGB}/from_timestamp": start,
                        f"videos/{RGB}/to_timestamp": start + n / config.fps,
                    }
                )
            ep_rows.append(row)
            rows += n
    if RGB in features:
        path = out / VIDEO_PATH.format(video_key=RGB, chunk_index=0, file_index=0)
        features[RGB]["info"] = _write_video(path, np.concatenate(video_frames), config)
    stat_keys = [k for k in features if k in ep_stats[0]]
    _write_episodes(out, episodes, ep_rows, ep_stats, stat_keys)
    _write_tasks(out, tasks)
    dataset_stats = {k: _aggregate([s[k] for s in ep_stats]) for k in stat_keys}
    dataset_stats = {k: v for k, v in dataset_stats.items() if v}
    _write_json(out / "meta" / "stats.json", _json_stats(dataset_stats))
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": config.fps,
        "features": features,
        "total_episodes": len(episodes),
        "total_frames": rows,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if RGB in features else None,
        "robot_type": config.robot_type,
        "splits": {"train": f"0:{len(episodes)}"},
    }
    _write_json(out / "meta" / "info.json", info)
    _write_json(
        out / META_FILE,
        {"format": META_FORMAT, "format_version": 1, **about, "export": config.__dict__},
    )


def _write_episodes(
    out: Path,
    episodes: list[_Episode],
    rows: list[dict[str, Any]],
    stats: list[dict[str, dict]],
    stat_keys: list[str],
) -> None:
    pa, pq = _pa()
    cols: dict[str, Any] = {k: [r[k] for r in rows] for k in rows[0]}
    arrays = {k: pa.array(v) for k, v in cols.items()}
    arrays["tasks"] = pa.array(cols["tasks"], type=pa.list_(pa.string()))
    for key in stat_keys:
        for stat in (
            "min",
            "max",
            "mean",
            "std",
            "count",
            *(f"q{round(q * 100):02d}" for q in QUANTILES),
        ):
            dtype = np.int64 if stat == "count" else np.float64
            arrays[f"stats/{key}/{stat}"] = pa.array(
                [np.asarray(s[key][stat], dtype=dtype).tolist() for s in stats]
            )
    for name, (kind, missing) in EPISODE_COLUMNS.items():
        vals = [ep.meta.get(name, missing) for ep in episodes]
        typ = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64()}[kind]
        arrays[OURS + name] = pa.array(vals, type=typ)
    arrays["meta/episodes/chunk_index"] = pa.array([0] * len(rows), type=pa.int64())
    arrays["meta/episodes/file_index"] = pa.array([0] * len(rows), type=pa.int64())
    path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True)
    pq.write_table(pa.table(arrays), str(path), compression="snappy")


def _write_tasks(out: Path, tasks: list[str]) -> None:
    """``meta/tasks.parquet`` as pandas writes a frame indexed by ``task`` (LeRobot reads it
    with ``pandas.read_parquet``, so the pandas metadata must say which column is the index)."""
    pa, pq = _pa()
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), type=pa.int64()),
            "task": pa.array(tasks, type=pa.string()),
        }
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    pq.write_table(table, str(out / "meta" / "tasks.parquet"))


def _write_json(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # LeRobot's stats may hold NaN-free floats only; ours do (non-finite frames are left out)
    path.write_text(json.dumps(obj, indent=4, allow_nan=False) + "\n")


def export_lerobot(
    out_dir: str | os.PathLike,
    demos: Sequence[Demonstration] | str | os.PathLike | None = None,
    run_dir: str | os.PathLike | None = None,
    config: LeRobotExportConfig | None = None,
    overwrite: bool = False,
) -> Path:
    """Write demonstrations, or a run's executions, as a LeRobotDataset v3.0 folder.

    Parameters
    ----------
    out_dir : path
        The dataset's root. Written whole in a temporary folder beside it, then renamed into
        place, so an interrupted export leaves nothing half-written.
    demos : sequence of Demonstration, or path of an HDF5 demonstration file
        Each needs a goal keyframe and an overhead frame at every keyframe
        (``len(goal_keyframes) == len(rgb) == len(action_keyframes)``).
    run_dir : path
        A run folder of :func:`keyframe_lfd.improve.self_improve` (``config.json``,
        ``log.jsonl``); exactly one of ``demos`` and ``run_dir``.
    config : LeRobotExportConfig, optional
    overwrite : bool
        Replace an existing non-empty ``out_dir``.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    ValueError
        Neither or both sources, no demonstrations, demonstrations of different shapes, a folder
        that is not a run, or an existing ``out_dir`` without ``overwrite``.

    Notes
    -----
    The features of a frame ``j`` (poses ``[x, y, z, qw, qx, qy, qz]``, float64 so that a round
    trip is exact):

    =====================================  ==========  =============================================
    ``observation.state``                  (7,)        end-effector pose, robot frame
                                                       (``ee_poses[j]``)
    ``action``                             (7,)        the next keyframe's end-effector pose, robot
                                                       frame (the last keyframe repeats itself)
    ``observation.environment_state``      (7,)        the object's pose at the start, robot frame
    ``observation.action_keyframe``        (7,)        the end-effector pose in the object frame,
                                                       the paper's action keyframe
                                                       (``action_keyframes[j]``)
    ``observation.goal_keyframe``          (D,)        the goal keyframe (perception, D = 71)
    ``observation.camera_intrinsics``      (9,)        ``K``, row-major
    ``observation.camera_pose``            (16,)       ``T_cam`` (camera to robot frame), row-major
    ``observation.images.overhead``        (H, W, 3)   the overhead RGB frame: video (AV1 by
                                                       default)
    ``observation.images.overhead_depth``  (H, W, 1)   depth in metres: an ``image`` feature holding
                                                       a float32 TIFF per frame (lossless; LeRobot's
                                                       ``is_depth_map`` with ``depth_unit`` "m")
    ``goal.log_likelihood``                (1,)        ``log p(Q; theta_G)`` of the episode's
                                                       execution (NaN: not monitored, -inf: not
                                                       scoreable)
    ``goal.accepted``                      (1,) int64  the goal model's verdict: 1, 0, or -1 (none)
    ``oracle.success``                     (1,) int64  the oracle's truth: 1, 0, or -1 (unknown)
    =====================================  ==========  =============================================

    The last three are properties of the whole execution, repeated on each of its frames. The task
    of every episode is the skill's name (``"close-box"``). A run's log holds neither images nor
    goal keyframes, so an export of a run has only the pose features and the last three; its
    episodes are the run's sampled executions (``keyframe_lfd/source`` = ``iteration``) and, unless
    left out, its evaluation executions (``evaluation``). The episodes file also holds, per episode,
    ``keyframe_lfd/kind``, ``action_kind``, ``goal_kind``, ``reason``, ``source``, ``run_episode``,
    ``run_iteration``, ``lambda`` and ``r`` (NaN or -1 where they do not apply).
    """
    config = config or LeRobotExportConfig()
    out = Path(out_dir)
    if (demos is None) == (run_dir is None):
        raise ValueError(
            "expected exactly one source, demos or run_dir, got "
            f"{'both' if demos is not None else 'neither'}"
        )
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ValueError(f"{out}: expected a new or empty folder, got an existing one")
    if run_dir is not None:
        episodes, about = _run_episodes(Path(run_dir), config)
    else:
        episodes, about = _demos_episodes(demos, config)
    _write_atomically(out, episodes, config, about)
    return out


def _demos_episodes(
    demos: Sequence[Demonstration] | str | os.PathLike, config: LeRobotExportConfig
) -> tuple[list[Any], dict[str, Any]]:
    """The episodes of demonstrations (or of an HDF5 file of them) and what the export says of
    their source."""
    if isinstance(demos, str | os.PathLike):
        from keyframe_lfd.dataset import load

        about = {"source": "demonstrations", "file": str(demos)}
        dataset = load(demos)
        if not dataset.layout.is_pose:  # the export's features are 7-D poses
            raise ValueError(
                f"{demos}: expected demonstrations of 7-D pose keyframes, got keyframes of "
                f"{', '.join(dataset.layout.names)}"
            )
        demos = dataset.demos
    else:
        about = {"source": "demonstrations"}
    if not demos:
        raise ValueError("demos: expected at least one demonstration, got none")
    return [_demo_episode(d, i, config) for i, d in enumerate(demos)], about


def _write_atomically(
    out: Path, episodes: list[Any], config: LeRobotExportConfig, about: dict[str, Any]
) -> None:
    """Write the dataset whole in a temporary folder beside ``out``, then rename it into place
    (an existing ``out`` is replaced only once the new one is complete)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        _write(tmp, episodes, config, about)
        os.chmod(tmp, 0o755)
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, trash / out.name)
            os.replace(tmp, out)
            shutil.rmtree(trash)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# -------------------------------------------------------------------------------------- reading
def _parquet_rows(paths: Sequence[Path], columns: Sequence[str] = ()) -> Iterator[dict[str, Any]]:
    """The rows of parquet files, each file first checked to have ``columns``."""
    _, pq = _pa()
    for p in paths:
        if not p.is_file():
            raise ValueError(f"{p}: expected a parquet file of the dataset, got none")
        try:
            table = pq.read_table(str(p))
        except Exception as exc:  # pyarrow's ArrowInvalid, OSError: not a readable parquet file
            raise ValueError(f"{p}: expected a parquet file, got {exc}") from None
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            raise ValueError(
                f"{p}: expected the columns {missing} (named in meta/info.json or by the "
                f"LeRobotDataset v3.0 layout), got none of that name; its columns: "
                f"{table.column_names}"
            )
        yield from table.to_pylist()


def _check_pose_feature(features: Mapping[str, Any], key: str) -> str | None:
    """Why ``key`` is not a keyframe feature (a 7-vector named as a pose), or None."""
    ft = features.get(key)
    if ft is None:
        return f"{key} is missing"
    if list(ft.get("shape", [])) != [7]:
        return f"{key} has shape {ft.get('shape')}"
    names = ft.get("names")
    if isinstance(names, dict):  # LeRobot also allows {"axes": [...]}
        names = next(iter(names.values()), None)
    if names is not None and list(names) != POSE_NAMES:
        return f"{key} is named {names}"
    return None


def import_lerobot(in_dir: str | os.PathLike) -> list[Demonstration]:
    """Read a LeRobotDataset v3.0 folder as demonstrations, one per episode.

    Parameters
    ----------
    in_dir : path
        A dataset root (``meta/info.json``, ``data/``, ``videos/``): an export of
        :func:`export_lerobot`, or any v3.0 dataset with the keyframe features
        ``observation.state`` (end-effector pose) and ``observation.environment_state`` (object
        pose), each 7 values ``[x, y, z, qw, qx, qy, qz]`` in the robot frame.

    Returns
    -------
    list of Demonstration
        ``action_keyframes`` from ``observation.action_keyframe`` (or, without it, the
        end-effector poses in the frame of the object's pose at the episode's first frame);
        goal keyframes, frames, depth, ``K`` and ``T_cam`` where the dataset has them (else empty,
        empty, NaN); ``success`` from ``oracle.success`` (or LeRobot's ``next.success``) at the
        last frame; the skill from the episode's task.

    Raises
    ------
    ValueError
        Not a LeRobot dataset, another format version, or no keyframe features.

    Notes
    -----
    What comes back: :func:`import_lerobot` rebuilds each :class:`Demonstration` with the same
    action keyframes, end-effector poses, goal keyframes, object pose, ``K``, ``T_cam``, depth,
    success and reason, bit for bit; the RGB frames come back through the video codec, so within its
    error (a few grey levels), unless ``video_codec="libx264rgb"`` (lossless). A LeRobot dataset
    from elsewhere imports if it has the two keyframe features: ``observation.state`` and
    ``observation.environment_state``, each 7 values named as above; the action keyframes are then
    computed in the object frame.
    """
    root = Path(in_dir)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise ValueError(f"{root}: expected a LeRobot dataset (meta/info.json), got none")
    info = read_json(info_path)
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise ValueError(
            f"{info_path}: expected LeRobotDataset codebase_version v3.x, got {version!r}"
        )
    features = info.get("features", {})
    if not isinstance(features, dict) or not all(isinstance(v, dict) for v in features.values()):
        raise ValueError(f"{info_path}: expected features, an object of feature objects")
    problems = [p for k in (STATE, OBJECT) if (p := _check_pose_feature(features, k))]
    if problems:
        raise ValueError(
            f"{root}: a LeRobot dataset without keyframe features: expected {STATE} (end-effector "
            f"pose) and {OBJECT} (object pose), each 7 values named {', '.join(POSE_NAMES)}, "
            f"robot frame; but {'; '.join(problems)} (features: {', '.join(features)})"
        )
    fps = info.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not fps > 0:
        raise ValueError(f"{info_path}: expected fps, a number > 0, got {fps!r}")
    fps = int(fps)
    task_file = [root / "meta" / "tasks.parquet"]
    tasks = {r["task_index"]: r["task"] for r in _parquet_rows(task_file, ["task_index", "task"])}
    episode_columns = ["episode_index"]
    if RGB in features:
        episode_columns += [f"videos/{RGB}/{c}" for c in ("chunk_index", "file_index")]
        episode_columns.append(f"videos/{RGB}/from_timestamp")
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise ValueError(f"{root / 'meta' / 'episodes'}: expected parquet files, got none")
    episodes = sorted(
        _parquet_rows(episode_files, episode_columns), key=lambda r: r["episode_index"]
    )
    rows: dict[int, list[dict[str, Any]]] = {}
    data_files = sorted((root / "data").glob("*/*.parquet"))
    if not data_files:
        raise ValueError(f"{root / 'data'}: expected parquet files of frames, got none")
    # every feature info.json declares, except the videos, is a column of the frames
    frame_columns = ["episode_index", "frame_index", "task_index"]
    frame_columns += [k for k, ft in features.items() if ft.get("dtype") != "video"]
    for r in _parquet_rows(data_files, list(dict.fromkeys(frame_columns))):
        rows.setdefault(int(r["episode_index"]), []).append(r)
    videos: dict[Path, dict[int, np.ndarray]] = {}
    video_path = info.get("video_path")
    about = {}
    if (root / META_FILE).is_file():
        about = read_json(root / META_FILE)
    demos = []
    for ep in episodes:
        e = int(ep["episode_index"])
        frames = sorted(rows.get(e, []), key=lambda r: r["frame_index"])
        if not frames:
            raise ValueError(f"{root}: episode {e} has no frames in data/")
        try:
            demos.append(_demo(root, ep, frames, features, tasks, fps, video_path, videos, about))
        except ValueError as exc:  # name the dataset if the message does not
            text = str(exc)
            raise ValueError(text if str(root) in text else f"{root / 'data'}: {text}") from None
    return demos


def _stack(frames: list[dict[str, Any]], key: str, width: int | None = None) -> np.ndarray:
    """Column ``key`` of an episode's frames, shape (n, width): each frame must hold ``width``
    numbers (info.json's shape of the feature)."""
    for f in frames:
        value = f[key]
        n = len(value) if isinstance(value, list | tuple) else None
        if width is not None and n != width:
            got = f"{n} values" if n is not None else repr(value)
            raise ValueError(
                f"{key}: expected {width} values per frame (info.json's shape), got {got} at "
                f"episode {f.get('episode_index')} frame {f.get('frame_index')}"
            )
    try:
        return np.asarray([f[key] for f in frames], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{key}: expected numbers, got {exc}") from None


def _width(features: Mapping[str, Any], key: str) -> int | None:
    """The number of values info.json says a vector feature has (None: not said)."""
    shape = features[key].get("shape")
    return int(shape[0]) if isinstance(shape, list) and len(shape) == 1 else None


def _demo(
    root: Path,
    ep: Mapping[str, Any],
    frames: list[dict[str, Any]],
    features: Mapping[str, Any],
    tasks: Mapping[int, str],
    fps: int,
    video_path: str | None,
    videos: dict[Path, dict[int, np.ndarray]],
    about: Mapping[str, Any],
) -> Demonstration:
    n = len(frames)
    ee = _stack(frames, STATE, 7)
    pose = _stack(frames[:1], OBJECT, 7)[0]
    if KEYFRAME in features:
        X = _stack(frames, KEYFRAME, _width(features, KEYFRAME))
    else:
        X = geometry.to_object_frame(ee, pose)
    Z = _stack(frames, GOAL, _width(features, GOAL)) if GOAL in features else np.zeros((0, 0))
    if RGB in features:
        if not video_path:
            raise ValueError(f"{root}: {RGB} is a video feature but info.json has no video_path")
        path = root / video_path.format(
            video_key=RGB,
            chunk_index=ep[f"videos/{RGB}/chunk_index"],
            file_index=ep[f"videos/{RGB}/file_index"],
        )
        if path not in videos:
            videos[path] = _read_video(path, fps)
        start = round(float(ep[f"videos/{RGB}/from_timestamp"]) * fps)
        missing = [j for j in range(n) if start + j not in videos[path]]
        if missing:
            raise ValueError(
                f"{path}: expected frames at {start}..{start + n - 1}, missing {missing}"
            )
        rgb = np.stack([videos[path][start + j] for j in range(n)])
    else:
        rgb = np.zeros((0, 0, 0, 3), dtype=np.uint8)
    if DEPTH in features and len(rgb):
        depth = np.stack([_untiff(f[DEPTH]["bytes"]) for f in frames])
        if depth.ndim == 4:
            depth = depth[..., 0]
    else:
        depth = np.full(rgb.shape[:3], np.nan, dtype=np.float32)
    K = _stack(frames[:1], INTRINSICS, 9)[0].reshape(3, 3) if INTRINSICS in features else None
    T = _stack(frames[:1], CAMERA_POSE, 16)[0].reshape(4, 4) if CAMERA_POSE in features else None
    if ORACLE in features:
        success = int(frames[-1][ORACLE]) == 1
    elif "next.success" in features:
        success = bool(frames[-1]["next.success"])
    else:
        success = False
    meta = {name: ep.get(OURS + name, missing) for name, (_, missing) in EPISODE_COLUMNS.items()}
    kind = meta["kind"] or str(about.get("config", {}).get("kind", "")) or "lerobot"
    task = tasks.get(int(frames[0]["task_index"]), "")
    return Demonstration(
        skill=task,
        kind=kind,
        action_keyframes=X,
        ee_poses=ee,
        goal_keyframes=Z,
        object_pose=pose,
        rgb=rgb,
        depth=depth.astype(np.float32),
        K=K if K is not None else np.full((3, 3), np.nan),
        T_cam=T if T is not None else np.full((4, 4), np.nan),
        success=success,
        reason=str(meta["reason"]),
        action_kind=str(meta["action_kind"] or kind),
        goal_kind=str(meta["goal_kind"] or kind),
    )
