"""Tests of keyframe_lfd.export: the LeRobotDataset v3.0 round trip, and the layout field by field
against LeRobot's documented schema (``meta/info.json``, ``meta/stats.json``,
``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet``,
``data/chunk-000/file-000.parquet``, ``videos/<key>/chunk-000/file-000.mp4``).

The expectations below are written from LeRobot's format description (its ``DatasetInfo``,
``DEFAULT_FEATURES``, path templates and statistics), not from this module's constants, so that
a change of the writer that breaks the format fails here. Opening an export with LeRobot's own
``LeRobotDataset`` is ``make check-lerobot`` (it needs torch).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import av  # av and pyarrow: test dependencies (the lerobot-export extra), never skipped
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd import geometry
from keyframe_lfd.cli import main
from keyframe_lfd.dataset import load_demos, save_demos
from keyframe_lfd.environment import Demonstration
from keyframe_lfd.export import LeRobotExportConfig, export_lerobot, import_lerobot
from keyframe_lfd.models import ActionModel, GoalModel

H, W, D = 32, 48, 71
POSE = ["x", "y", "z", "qw", "qx", "qy", "qz"]
QUANTS = ["q01", "q10", "q50", "q90", "q99"]
STATS = ["min", "max", "mean", "std", "count", *QUANTS]


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([rng.normal(scale=0.2, size=(n, 3)), q], axis=1)


def _frames(rng: np.random.Generator, n: int) -> np.ndarray:
    """Smooth colour ramps (what a video codec keeps well), a different one per frame."""
    yy, xx = np.mgrid[0:H, 0:W]
    out = np.empty((n, H, W, 3), dtype=np.uint8)
    for j in range(n):
        a = rng.uniform(0, 1, size=3)
        out[j, ..., 0] = 40 + 150 * a[0] * xx / W
        out[j, ..., 1] = 40 + 150 * a[1] * yy / H
        out[j, ..., 2] = 60 + 100 * a[2]
    return out


def make_demos(lengths=(3, 4, 2), seed=0, skill="close-box") -> list[Demonstration]:
    rng = np.random.default_rng(seed)
    demos = []
    for i, m in enumerate(lengths):
        obj = _poses(rng, 1)[0]
        X = _poses(rng, m)
        demos.append(
            Demonstration(
                skill=skill,
                kind="bad",
                action_keyframes=X,
                ee_poses=geometry.to_robot_frame(X, obj),
                goal_keyframes=rng.normal(size=(m, D)),
                object_pose=obj,
                rgb=_frames(rng, m),
                depth=rng.uniform(0.4, 1.3, size=(m, H, W)).astype(np.float32),
                K=rng.normal(size=(3, 3)),
                T_cam=rng.normal(size=(4, 4)),
                success=bool(i % 2),
                reason=f"reason {i}",
                action_kind="bad",
                goal_kind="good",
            )
        )
    return demos


@pytest.fixture(scope="module")
def demos() -> list[Demonstration]:
    return make_demos()


@pytest.fixture(scope="module")
def exported(tmp_path_factory, demos) -> Path:
    return export_lerobot(tmp_path_factory.mktemp("lr") / "ds", demos=demos)


def _info(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


# ---------------------------------------------------------------------------------- round trip
def test_round_trip_gives_the_same_keyframes(exported, demos):
    back = import_lerobot(exported)
    assert len(back) == len(demos)
    for a, b in zip(demos, back, strict=True):
        for name in ("action_keyframes", "ee_poses", "goal_keyframes", "object_pose", "K", "T_cam"):
            assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-9, err_msg=name)
        assert_array_equal(b.depth, a.depth)  # float32 TIFF: lossless
        assert b.rgb.shape == a.rgb.shape and b.rgb.dtype == np.uint8
        # AV1 is lossy: the frames come back within a few grey levels, in their order
        err = np.abs(b.rgb.astype(int) - a.rgb.astype(int)).mean(axis=(1, 2, 3))
        assert err.max() < 3.0, err
        assert (b.skill, b.kind, b.action_kind, b.goal_kind) == ("close-box", "bad", "bad", "good")
        assert (b.success, b.reason) == (a.success, a.reason)


def test_round_trip_learns_the_same_models(exported, demos):
    back = import_lerobot(exported)
    kw = {"random_state": 3, "n_states": range(1, 3), "n_restarts": 2}
    a = ActionModel.learn([d.action_keyframes for d in demos], **kw)
    b = ActionModel.learn([d.action_keyframes for d in back], **kw)
    assert a.to_dict() == b.to_dict()
    ga = GoalModel.learn([d.goal_keyframes for d in demos], threshold=-100.0, **kw)
    gb = GoalModel.learn([d.goal_keyframes for d in back], threshold=-100.0, **kw)
    assert ga.to_dict() == gb.to_dict()


def test_lossless_codec_gives_the_frames_back_exactly(tmp_path, demos):
    out = export_lerobot(
        tmp_path / "ds", demos=demos, config=LeRobotExportConfig(video_codec="libx264rgb")
    )
    for a, b in zip(demos, import_lerobot(out), strict=True):
        assert_array_equal(b.rgb, a.rgb)  # also proves frame j of episode e is at its timestamp


def test_hdf5_file_in_and_out(tmp_path, demos):
    save_demos(tmp_path / "d.h5", demos)
    export_lerobot(
        tmp_path / "ds", demos=tmp_path / "d.h5", config=LeRobotExportConfig(depth=False)
    )
    assert "observation.images.overhead_depth" not in _info(tmp_path / "ds")["features"]
    back = import_lerobot(tmp_path / "ds")
    assert np.isnan(back[0].depth).all() and back[0].depth.shape == back[0].rgb.shape[:3]
    save_demos(tmp_path / "back.h5", back)  # what `import` writes is a valid demonstration file
    again = load_demos(tmp_path / "back.h5")
    assert_array_equal(again[1].action_keyframes, demos[1].action_keyframes)


# -------------------------------------------------------------------------------------- layout
def test_layout_info_json(exported, demos):
    info = _info(exported)
    # DatasetInfo of LeRobot 0.6: every field, with its type
    expected = {
        "codebase_version": str,
        "fps": int,
        "features": dict,
        "total_episodes": int,
        "total_frames": int,
        "total_tasks": int,
        "chunks_size": int,
        "data_files_size_in_mb": int,
        "video_files_size_in_mb": int,
        "data_path": str,
        "video_path": str,
        "robot_type": str,
        "splits": dict,
    }
    assert set(info) == set(expected)
    for key, typ in expected.items():
        assert isinstance(info[key], typ), key
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 1
    n_frames = sum(len(d.action_keyframes) for d in demos)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, n_frames, 1)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert (
        info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    assert info["splits"] == {"train": "0:3"}
    f = info["features"]
    for key, ft in f.items():
        assert {"dtype", "shape", "names"} <= set(ft), key
        assert isinstance(ft["shape"], list) and all(isinstance(s, int) for s in ft["shape"])
        if ft["names"] is not None and ft["dtype"] not in ("video", "image"):
            assert len(ft["names"]) == ft["shape"][0], key
    # LeRobot's DEFAULT_FEATURES, as it declares them
    for key, dtype in [
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ]:
        assert f[key] == {"dtype": dtype, "shape": [1], "names": None}
    for key in ("observation.state", "action", "observation.environment_state"):
        assert f[key] == {"dtype": "float64", "shape": [7], "names": POSE}
    assert f["observation.goal_keyframe"]["shape"] == [D]
    video = f["observation.images.overhead"]
    assert (video["dtype"], video["shape"], video["names"]) == (
        "video",
        [H, W, 3],
        ["height", "width", "channels"],
    )
    vi = video["info"]
    assert (vi["video.height"], vi["video.width"], vi["video.channels"]) == (H, W, 3)
    assert (vi["video.codec"], vi["video.pix_fmt"], vi["video.fps"]) == ("av1", "yuv420p", 1)
    assert vi["has_audio"] is False and vi["is_depth_map"] is False
    depth = f["observation.images.overhead_depth"]
    assert (depth["dtype"], depth["shape"]) == ("image", [H, W, 1])
    assert depth["info"] == {"is_depth_map": True, "depth_unit": "m"}
    for key, dtype in [
        ("goal.log_likelihood", "float64"),
        ("goal.accepted", "int64"),
        ("oracle.success", "int64"),
    ]:
        assert f[key] == {"dtype": dtype, "shape": [1], "names": None}


def test_layout_data_parquet(exported, demos):
    info = _info(exported)
    path = exported / info["data_path"].format(chunk_index=0, file_index=0)
    pf = pq.ParquetFile(path)
    # one row group per episode, as LeRobot's writer leaves them
    assert pf.metadata.num_row_groups == len(demos)
    schema = pf.schema_arrow
    features = info["features"]
    columns = [k for k, ft in features.items() if ft["dtype"] != "video"]
    assert schema.names == columns
    for key in columns:
        ft, typ = features[key], schema.field(key).type
        if ft["dtype"] == "image":  # the datasets library's Image: struct<bytes, path>
            assert typ == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        elif ft["shape"] == [1]:
            assert typ == pa.from_numpy_dtype(np.dtype(ft["dtype"])), key
        else:
            assert typ == pa.list_(pa.from_numpy_dtype(np.dtype(ft["dtype"])), ft["shape"][0]), key
    hf = json.loads(schema.metadata[b"huggingface"])["info"]["features"]
    assert hf["observation.state"] == {
        "feature": {"dtype": "float64", "_type": "Value"},
        "length": 7,
        "_type": "List",
    }
    assert hf["observation.images.overhead_depth"] == {"_type": "Image"}
    t = pq.read_table(path)
    n = sum(len(d.action_keyframes) for d in demos)
    assert_array_equal(t["index"].to_numpy(), np.arange(n))
    ep = t["episode_index"].to_numpy()
    assert_array_equal(ep, np.repeat(np.arange(3), [len(d.action_keyframes) for d in demos]))
    fi = t["frame_index"].to_numpy()
    assert_array_equal(fi, np.concatenate([np.arange(len(d.action_keyframes)) for d in demos]))
    assert_array_equal(t["timestamp"].to_numpy(), (fi / info["fps"]).astype(np.float32))
    state = np.stack(t["observation.state"].to_numpy(zero_copy_only=False))
    assert_array_equal(state, np.concatenate([d.ee_poses for d in demos]))
    action = np.stack(t["action"].to_numpy(zero_copy_only=False))
    for e, d in enumerate(demos):  # the next keyframe; the last one holds
        assert_array_equal(action[ep == e], np.concatenate([d.ee_poses[1:], d.ee_poses[-1:]]))
    assert set(t["task_index"].to_numpy()) == {0}
    row = t.slice(0, 1).to_pylist()[0]["observation.images.overhead_depth"]
    assert row["path"].endswith(".tiff") and row["bytes"][:4] == b"II*\x00"  # a TIFF


def test_layout_episodes_parquet(exported, demos):
    info = _info(exported)
    t = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet")
    key = "observation.images.overhead"
    required = [
        "episode_index",
        "tasks",
        "length",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
        f"videos/{key}/chunk_index",
        f"videos/{key}/file_index",
        f"videos/{key}/from_timestamp",
        f"videos/{key}/to_timestamp",
        "meta/episodes/chunk_index",
        "meta/episodes/file_index",
    ]
    assert set(required) <= set(t.column_names)
    assert t.schema.field("tasks").type == pa.list_(pa.string())
    for c in required:
        if c != "tasks":
            want = pa.float64() if c.endswith("timestamp") else pa.int64()
            assert t.schema.field(c).type == want, c
    rows = t.to_pylist()
    lengths = [len(d.action_keyframes) for d in demos]
    assert [r["episode_index"] for r in rows] == [0, 1, 2]
    assert [r["length"] for r in rows] == lengths
    assert [r["tasks"] for r in rows] == [["close-box"]] * 3
    ends = np.cumsum(lengths)
    assert [r["dataset_from_index"] for r in rows] == [0, *ends[:-1]]
    assert [r["dataset_to_index"] for r in rows] == list(ends)
    fps = info["fps"]
    assert [r[f"videos/{key}/from_timestamp"] for r in rows] == [0.0, *(ends[:-1] / fps)]
    assert [r[f"videos/{key}/to_timestamp"] for r in rows] == list(ends / fps)
    for feature, ft in info["features"].items():
        if ft["dtype"] in ("string",):
            continue
        for stat in STATS:
            assert f"stats/{feature}/{stat}" in t.column_names, (feature, stat)
    assert t.schema.field("stats/observation.state/count").type == pa.list_(pa.int64())
    # demonstrations have no log-likelihood: NaN statistics over no finite frame
    assert rows[0]["stats/goal.log_likelihood/count"] == [0]
    assert np.isnan(rows[0]["stats/goal.log_likelihood/mean"]).all()
    mean = np.array(rows[1]["stats/observation.state/mean"])
    assert_allclose(mean, demos[1].ee_poses.mean(axis=0), rtol=1e-12)


def test_layout_tasks_parquet_reads_as_an_indexed_frame(exported):
    t = pq.read_table(exported / "meta/tasks.parquet")
    assert t.column("task").to_pylist() == ["close-box"]
    assert t.column("task_index").to_pylist() == [0]
    pandas_meta = json.loads(t.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["task"]  # pandas.read_parquet makes it the index


def test_layout_stats_json(exported, demos):
    info = _info(exported)
    stats = json.loads((exported / "meta/stats.json").read_text())
    n = info["total_frames"]
    for feature, ft in info["features"].items():
        if feature == "goal.log_likelihood":  # NaN for demonstrations: no finite value, no stats
            assert feature not in stats
            continue
        assert set(stats[feature]) == set(STATS), feature
        assert stats[feature]["count"] == [n]
        for stat in STATS:
            shape = np.array(stats[feature][stat]).shape
            if stat == "count":
                assert shape == (1,)
            elif "image" in feature:  # LeRobot's rule for image keys: (3,1,1) or (1,1,1)
                assert shape == ((3, 1, 1) if ft["shape"][-1] == 3 else (1, 1, 1)), feature
            else:
                assert shape == (ft["shape"][0],), feature
    ee = np.concatenate([d.ee_poses for d in demos])
    assert_allclose(stats["observation.state"]["mean"], ee.mean(axis=0), rtol=1e-12)
    assert_allclose(stats["observation.state"]["std"], ee.std(axis=0), rtol=1e-9)
    assert_allclose(stats["observation.state"]["min"], ee.min(axis=0))
    rgb = np.concatenate([d.rgb for d in demos]) / 255.0  # normalised to [0, 1], per channel
    assert_allclose(
        np.ravel(stats["observation.images.overhead"]["mean"]), rgb.mean(axis=(0, 1, 2)), rtol=1e-12
    )
    depth = np.concatenate([d.depth for d in demos]).astype(float)  # metres, not rescaled
    assert_allclose(np.ravel(stats["observation.images.overhead_depth"]["max"]), [depth.max()])


def test_layout_video(exported, demos):
    info = _info(exported)
    key = "observation.images.overhead"
    path = exported / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert (s.width, s.height, s.codec_context.name in ("libdav1d", "av1")) == (W, H, True)
        times = [float(f.time) for f in c.decode(video=0)]
    n = info["total_frames"]
    # frame i of the concatenated episodes at i / fps, within LeRobot's tolerance_s = 1e-4
    assert_allclose(times, np.arange(n) / info["fps"], atol=1e-4)


# ------------------------------------------------------------------------------------------ runs
def write_run(path: Path) -> Path:
    """A tiny run folder as self_improve writes it: 2 iterations and one evaluated episode."""
    rng = np.random.default_rng(1)
    path.mkdir()
    (path / "config.json").write_text(json.dumps({"skill": "pour", "kind": "bad", "seed": 0}))

    def attempt(m: int, g, ll, oracle) -> dict:
        return {
            "sample": _poses(rng, m).tolist(),
            "object_pose": _poses(rng, 1)[0].tolist(),
            "log_likelihood": ll,
            "g": g,
            "oracle": oracle,
            "reason": "spilled" if not oracle else "poured",
        }

    records = [
        {"type": "episode", "episode": 0, "evaluation": [attempt(3, 0, -900.5, False)]},
        {
            "type": "iteration",
            "episode": 1,
            "iteration": 1,
            "r": 0.5,
            "lambda": 1.0,
            **attempt(4, 1, -10.25, True),
        },
        {
            "type": "iteration",
            "episode": 1,
            "iteration": 2,
            "r": 0.6,
            "lambda": 1.2,
            **attempt(3, 0, None, None),
        },  # not scoreable (null = -inf), oracle unknown
        {"type": "episode", "episode": 1, "evaluation": [attempt(4, None, None, True)]},
    ]
    (path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def test_run_export_holds_every_execution(tmp_path):
    run = write_run(tmp_path / "run")
    out = export_lerobot(tmp_path / "ds", run_dir=run)
    info = _info(out)
    assert info["video_path"] is None  # a run's log holds no images
    assert "observation.images.overhead" not in info["features"]
    assert info["total_episodes"] == 4 and info["total_frames"] == 3 + 4 + 3 + 4
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["keyframe_lfd/source"] for e in eps] == [
        "evaluation",
        "iteration",
        "iteration",
        "evaluation",
    ]
    assert [e["keyframe_lfd/lambda"] for e in eps] == [1.0, 1.0, 1.2, 1.0]
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    last = {}
    for row in data.to_pylist():
        last[row["episode_index"]] = row
    assert [last[e]["goal.accepted"] for e in range(4)] == [0, 1, 0, -1]
    assert [last[e]["oracle.success"] for e in range(4)] == [0, 1, -1, 1]
    ll = [last[e]["goal.log_likelihood"] for e in range(4)]
    assert ll[:2] == [-900.5, -10.25] and ll[2] == -math.inf and math.isnan(ll[3])
    back = import_lerobot(out)
    records = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    samples = [records[0]["evaluation"][0], records[1], records[2], records[3]["evaluation"][0]]
    for d, rec in zip(back, samples, strict=True):
        assert_allclose(d.action_keyframes, rec["sample"], rtol=0, atol=1e-9)
        assert_allclose(d.object_pose, rec["object_pose"], rtol=0, atol=1e-9)
        want = geometry.to_robot_frame(np.array(rec["sample"]), np.array(rec["object_pose"]))
        assert_allclose(d.ee_poses, want, rtol=0, atol=1e-12)
        assert d.skill == "pour" and d.kind == "bad" and d.rgb.shape[0] == 0
    assert [d.success for d in back] == [False, True, False, True]


def test_run_export_without_evaluations(tmp_path):
    run = write_run(tmp_path / "run")
    out = export_lerobot(
        tmp_path / "ds", run_dir=run, config=LeRobotExportConfig(evaluations=False)
    )
    assert _info(out)["total_episodes"] == 2


# ------------------------------------------------------------------------------------ bad input
def _foreign_dataset(root: Path) -> Path:
    """A minimal v3.0 dataset of some other robot: a 6-joint state, no object pose."""
    (root / "meta").mkdir(parents=True)
    (root / "data/chunk-000").mkdir(parents=True)
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": [6],
            "names": [f"j{i}" for i in range(6)],
        },
        "action": {"dtype": "float32", "shape": [6], "names": [f"j{i}" for i in range(6)]},
    }
    info = {"codebase_version": "v3.0", "fps": 30, "features": features, "total_episodes": 1}
    (root / "meta/info.json").write_text(json.dumps(info))
    return root


def test_import_of_a_dataset_without_keyframe_features_says_so(tmp_path):
    root = _foreign_dataset(tmp_path / "other")
    with pytest.raises(ValueError, match="without keyframe features") as exc:
        import_lerobot(root)
    assert "observation.state has shape [6]" in str(exc.value)
    assert "observation.environment_state is missing" in str(exc.value)


def test_import_of_a_dataset_of_joint_names_is_refused(tmp_path):
    root = _foreign_dataset(tmp_path / "other")
    info = json.loads((root / "meta/info.json").read_text())
    names = [f"joint{i}" for i in range(7)]
    info["features"]["observation.state"] = {"dtype": "float32", "shape": [7], "names": names}
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="observation.state is named"):
        import_lerobot(root)


def test_import_of_a_folder_that_is_not_a_dataset(tmp_path):
    with pytest.raises(ValueError, match="expected a LeRobot dataset"):
        import_lerobot(tmp_path)


def test_import_of_an_older_format_version(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match="codebase_version v3.x, got 'v2.1'"):
        import_lerobot(tmp_path)


def test_export_refuses_bad_sources(tmp_path, demos):
    with pytest.raises(ValueError, match="exactly one source"):
        export_lerobot(tmp_path / "a")
    with pytest.raises(ValueError, match="exactly one source"):
        export_lerobot(tmp_path / "a", demos=demos, run_dir=tmp_path)
    with pytest.raises(ValueError, match="expected a run folder"):
        export_lerobot(tmp_path / "a", run_dir=tmp_path)
    short = [make_demos()[0]]
    bad = Demonstration(**{**short[0].__dict__, "goal_keyframes": short[0].goal_keyframes[:-1]})
    with pytest.raises(ValueError, match="a goal keyframe and an overhead frame at each"):
        export_lerobot(tmp_path / "a", demos=[bad])
    assert not (tmp_path / "a").exists()  # nothing half-written


def test_export_does_not_overwrite_unless_asked(tmp_path, demos):
    out = export_lerobot(tmp_path / "ds", demos=demos[:1])
    with pytest.raises(ValueError, match="new or empty folder"):
        export_lerobot(out, demos=demos)
    export_lerobot(out, demos=demos, overwrite=True)
    assert _info(out)["total_episodes"] == 3
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temporary folder left behind


# ----------------------------------------------------------------------------------------- CLI
def test_cli_export_then_import(tmp_path, demos, capsys):
    save_demos(tmp_path / "d.h5", demos)
    assert (
        main(["export", "--to", "lerobot", str(tmp_path / "ds"), "--demos", str(tmp_path / "d.h5")])
        == 0
    )
    assert "3 episodes, 9 frames" in capsys.readouterr().out
    assert (
        main(["import", "--from", "lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "b.h5")])
        == 0
    )
    back = load_demos(tmp_path / "b.h5")
    assert_allclose(back[2].action_keyframes, demos[2].action_keyframes, rtol=0, atol=1e-9)


def test_cli_errors_are_one_line_and_exit_2(tmp_path, capsys):
    root = _foreign_dataset(tmp_path / "other")
    assert main(["import", "--from", "lerobot", str(root), "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "keyframe features" in err
    assert main(["export", "--to", "lerobot", str(tmp_path / "o"), "--run", str(tmp_path)]) == 2
    assert "expected a run folder" in capsys.readouterr().err


@pytest.mark.slow
def test_round_trip_of_simulated_demonstrations_learns_the_same_models(tmp_path):
    """The teacher's demonstrations in the MuJoCo scene: export, import, learn_models with one
    seed on both sides: the same action and goal models, parameter for parameter."""
    from keyframe_lfd.models import learn_models
    from keyframe_lfd.sim.teacher import generate_demos

    demos = generate_demos("close-box", "bad", 4, rng=0)
    back = import_lerobot(export_lerobot(tmp_path / "ds", demos=demos))
    for a, b in zip(demos, back, strict=True):
        assert_allclose(b.action_keyframes, a.action_keyframes, rtol=0, atol=1e-9)
        assert_allclose(b.goal_keyframes, a.goal_keyframes, rtol=0, atol=1e-9)
    (a1, g1), (a2, g2) = learn_models(demos, random_state=0), learn_models(back, random_state=0)
    assert a1.to_dict() == a2.to_dict()
    assert g1.to_dict() == g2.to_dict()


def test_exported_camera_columns_are_the_simulators_camera_by_their_names(tmp_path):
    """``observation.camera_intrinsics`` and ``observation.camera_pose``, read with pyarrow and
    taken by the names info.json gives their values (``K<r><c>``, ``T<r><c>``: row r, column
    c), are the MuJoCo camera's pinhole matrix and pose, computed here from the model."""
    from keyframe_lfd.sim import make_env

    env = make_env("close-box")
    try:
        m, d, cam = env.model, env.data, env.camera
        cid = m.camera("overhead").id
        fovy, w, h = float(m.cam_fovy[cid]), env.config.width, env.config.height
        position, axes = d.cam_xpos[cid].copy(), d.cam_xmat[cid].reshape(3, 3).copy()
        K, T_cam = cam.K.copy(), cam.T_cam(d)
    finally:
        env.close()
    demo = make_demos(lengths=(2,))[0]
    demo = Demonstration(**{**demo.__dict__, "K": K, "T_cam": T_cam})
    out = export_lerobot(tmp_path / "ds", demos=[demo])
    info = _info(out)
    table = pq.read_table(out / info["data_path"].format(chunk_index=0, file_index=0))

    def by_name(key):
        names = info["features"][key]["names"]
        values = table[key].to_pylist()
        assert all(v == values[0] for v in values)  # the same camera at every frame
        return dict(zip(names, values[0], strict=True))

    k = by_name("observation.camera_intrinsics")
    f = 0.5 * h / math.tan(math.radians(fovy) / 2)  # MuJoCo's fovy is vertical
    expected_k = {"K00": f, "K01": 0, "K02": (w - 1) / 2, "K10": 0, "K11": f, "K12": (h - 1) / 2}
    expected_k.update({"K20": 0, "K21": 0, "K22": 1})
    assert k == pytest.approx(expected_k, abs=1e-9)
    t = by_name("observation.camera_pose")
    pose = np.array([[t[f"T{r}{c}"] for c in range(4)] for r in range(4)])
    assert_allclose(pose[:3, 3], position, atol=1e-12)  # where the camera is, robot frame
    assert_array_equal(pose[3], [0, 0, 0, 1])
    # OpenCV's optical frame: x right as MuJoCo's camera x, y down, z along the view (MuJoCo's
    # camera looks along its -z)
    assert_allclose(pose[:3, :3], axes * [1, -1, -1], atol=1e-12)
    assert pose[2, 2] < -0.5  # the overhead camera looks down
    back = import_lerobot(out)[0]
    assert_array_equal(back.K, K)
    assert_array_equal(back.T_cam, T_cam)


def _rewrite_parquet(path: Path, change) -> None:
    pq.write_table(change(pq.read_table(path)), path)


def _data_file(root: Path) -> Path:
    return root / _info(root)["data_path"].format(chunk_index=0, file_index=0)


@pytest.mark.parametrize(
    "change, named",
    [
        (
            lambda t: t.drop_columns(["observation.environment_state"]),
            "observation.environment_state",
        ),
        # misnamed: the column is there under another name (listed in the message)
        (
            lambda t: t.rename_columns(
                ["observation.State" if c == "observation.state" else c for c in t.column_names]
            ),
            "observation.State",
        ),
        (lambda t: t.drop_columns(["frame_index"]), "frame_index"),
    ],
    ids=["missing", "misnamed", "no-frame-index"],
)
def test_import_of_frames_missing_a_column_names_the_file_and_the_column(
    tmp_path, demos, change, named
):
    root = export_lerobot(tmp_path / "ds", demos=demos)
    _rewrite_parquet(_data_file(root), change)
    with pytest.raises(ValueError, match="expected the columns") as exc:
        import_lerobot(root)
    assert str(exc.value).startswith(f"{_data_file(root)}: ") and named in str(exc.value)


def test_import_of_a_column_of_the_wrong_width_names_it(tmp_path, demos):
    root = export_lerobot(tmp_path / "ds", demos=demos)

    def six_values(t):
        i = t.column_names.index("observation.state")
        short = pa.array([row[:6] for row in t["observation.state"].to_pylist()])
        return t.set_column(i, "observation.state", short)

    _rewrite_parquet(_data_file(root), six_values)
    with pytest.raises(ValueError, match="observation.state: expected 7 values per frame") as exc:
        import_lerobot(root)
    assert str(exc.value).startswith(str(root)) and "got 6 values at episode 0 frame 0" in str(
        exc.value
    )


def test_import_of_episodes_without_their_video_columns_names_the_file(tmp_path, demos):
    root = export_lerobot(tmp_path / "ds", demos=demos)
    episodes = root / "meta/episodes/chunk-000/file-000.parquet"
    column = "videos/observation.images.overhead/from_timestamp"
    _rewrite_parquet(episodes, lambda t: t.drop_columns([column]))
    with pytest.raises(ValueError, match=re.escape(f"{episodes}: expected the columns")) as exc:
        import_lerobot(root)
    assert column in str(exc.value)
    (root / "meta/tasks.parquet").unlink()
    with pytest.raises(ValueError, match="tasks.parquet: expected a parquet file"):
        import_lerobot(root)


def test_a_failed_import_leaves_the_output_file_as_it_was(tmp_path, demos, capsys):
    root = export_lerobot(tmp_path / "ds", demos=demos)
    _rewrite_parquet(_data_file(root), lambda t: t.drop_columns(["observation.state"]))
    out = save_demos(tmp_path / "mine.h5", demos[:1])
    before = out.read_bytes()
    assert main(["import", "--from", "lerobot", str(root), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "observation.state" in err
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "ds",
        "mine.h5",
    ]
