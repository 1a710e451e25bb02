"""Open keyframe_lfd's LeRobot exports with LeRobot's ``LeRobotDataset`` (``make check-lerobot``).

Runs in a virtual environment with the ``lerobot`` extra (LeRobot, torch); not part of the test
suite. It

1. records three demonstrations of close-box with the scripted teacher and exports them;
2. opens the export with ``lerobot.datasets.lerobot_dataset.LeRobotDataset(repo_id, root=DIR)``,
   prints it and its first frames, and checks each frame's values against the demonstrations
   (state, action, object pose, RGB frame, depth in LeRobot's millimetres, task);
3. writes the same frames with LeRobot's own writer (``LeRobotDataset.create``, ``add_frame``,
   ``save_episode``) and compares the two folders field by field: info.json, the parquet schemas
   of data/ and meta/episodes/, meta/tasks.parquet and meta/stats.json;
4. imports LeRobot's copy with our importer (the same keyframes);
5. runs a two-iteration self-improvement, exports the run and opens that too;
6. renders the overhead camera and imports torch, torchvision and LeRobot, and the reverse
   order, each in a fresh process: both must live.

Prints ``check-lerobot: OK`` at the end, or stops at the first failed check (exit status 1).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only

import numpy as np  # noqa: E402


def check(cond: bool, what: str) -> None:
    print(("  ok    " if cond else "  FAIL  ") + what)
    if not cond:
        sys.exit(1)


def open_with_lerobot(root: Path, repo_id: str):
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    print(f"\n$ LeRobotDataset({repo_id!r}, root={str(root)!r})   # lerobot {lerobot.__version__}")
    ds = LeRobotDataset(repo_id, root=root)
    print(ds)
    print(f"  video backend: {ds._video_backend}")
    return ds


def show(item: dict) -> str:
    out = []
    for k, v in item.items():
        if hasattr(v, "shape") and v.ndim >= 2:
            out.append(f"{k}: {tuple(v.shape)} {v.dtype}")
        elif hasattr(v, "shape"):
            vals = np.round(v.numpy().astype(float), 4).reshape(-1).tolist()
            text = str(vals if len(vals) <= 7 else [*vals[:4], "...", f"({len(vals)} values)"])
            out.append(f"{k}: {text if v.ndim else vals[0]}")
        else:
            out.append(f"{k}: {v!r}")
    return "\n    ".join(out)


def lerobot_writer_copy(ours: Path, demos, ref_root: Path) -> None:
    """The same episodes written by LeRobot's own writer, with our info.json's features."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from keyframe_lfd import export as ex

    info = json.loads((ours / "meta/info.json").read_text())
    features = {}
    for k, ft in info["features"].items():
        if k in ex.DEFAULT_FEATURES:
            continue
        ft = {**ft, "shape": tuple(ft["shape"])}
        if ft["dtype"] == "video":
            ft.pop("info", None)  # LeRobot probes the video it writes
        features[k] = ft
    ds = LeRobotDataset.create(
        "keyframe_lfd/reference",
        fps=info["fps"],
        features=features,
        root=ref_root,
        robot_type=info["robot_type"],
        use_videos=True,
    )
    cfg = ex.LeRobotExportConfig()
    for i, d in enumerate(demos):
        ep = ex._demo_episode(d, i, cfg)
        for j in range(ep.length):
            frame = {"task": ep.task, ex.RGB: ep.rgb[j]}
            for k, v in ep.frames.items():
                v = np.asarray(v[j])
                frame[k] = v[..., None] if k == ex.DEPTH else (v.reshape(1) if v.ndim == 0 else v)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()


def compare_layouts(ours: Path, ref: Path) -> None:
    import pyarrow.parquet as pq

    print(f"\ncomparing our export {ours} with LeRobot's writer's {ref}:")
    a = json.loads((ours / "meta/info.json").read_text())
    b = json.loads((ref / "meta/info.json").read_text())
    check(list(a) == list(b), f"info.json: the same fields in the same order ({len(a)})")
    for key in a:
        if key != "features":
            check(a[key] == b[key], f"info.json {key}: {a[key]!r}")
    check(list(a["features"]) == list(b["features"]), "info.json features: the same keys, in order")
    for key, fa in a["features"].items():
        fb = b["features"][key]
        same = {k: fa[k] for k in ("dtype", "shape", "names")} == {
            k: fb[k] for k in ("dtype", "shape", "names")
        }
        check(same, f"feature {key}: {fa['dtype']} {fa['shape']}")
        if "info" in fb:
            ia, ib = fa.get("info", {}), fb["info"]
            check(list(ia) == list(ib), f"feature {key} info keys: {sorted(ib)}")
            diff = {k: (ia[k], ib[k]) for k in ib if ia.get(k) != ib[k]}
            check(not diff, f"feature {key} info values equal (differences: {diff})")
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet"):
        sa, sb = pq.read_schema(ours / rel), pq.read_schema(ref / rel)
        ours_only = [n for n in sa.names if n not in sb.names]
        theirs_only = [n for n in sb.names if n not in sa.names]
        check(not theirs_only, f"{rel}: every LeRobot column is there (missing: {theirs_only})")
        types = {n: (str(sa.field(n).type), str(sb.field(n).type)) for n in sb.names}
        diff = {n: t for n, t in types.items() if t[0] != t[1]}
        check(not diff, f"{rel}: {len(sb.names)} columns of the same arrow types (diff: {diff})")
        extra = [n for n in ours_only if not n.startswith("keyframe_lfd/")]
        check(not extra, f"{rel}: only keyframe_lfd/ columns added ({len(ours_only)})")
        ga = pq.ParquetFile(ours / rel).metadata.num_row_groups
        gb = pq.ParquetFile(ref / rel).metadata.num_row_groups
        if rel.startswith("data"):
            check(ga == gb, f"{rel}: {ga} row groups (one per episode)")
    ta, tb = pq.read_table(ours / "meta/tasks.parquet"), pq.read_table(ref / "meta/tasks.parquet")
    check(ta.schema.names == tb.schema.names, f"meta/tasks.parquet columns {tb.schema.names}")
    check(ta.to_pylist() == tb.to_pylist(), f"meta/tasks.parquet rows {tb.to_pylist()}")
    ma = json.loads(ta.schema.metadata[b"pandas"])["index_columns"]
    mb = json.loads(tb.schema.metadata[b"pandas"])["index_columns"]
    check(ma == mb, f"meta/tasks.parquet pandas index {mb}")
    xa = json.loads((ours / "meta/stats.json").read_text())
    xb = json.loads((ref / "meta/stats.json").read_text())
    # LeRobot's writer keeps NaN stats of a NaN feature (goal.log_likelihood of demonstrations)
    check(set(xa) <= set(xb), f"stats.json: features {sorted(xa)}")
    for key in xa:
        check(set(xa[key]) == set(xb[key]), f"stats.json {key}: {sorted(xb[key])}")
        shapes = {s: (np.shape(xa[key][s]), np.shape(xb[key][s])) for s in xb[key]}
        check(all(p == q for p, q in shapes.values()), f"stats.json {key}: shapes equal")
        close = {
            s: bool(np.allclose(xa[key][s], xb[key][s], rtol=0.05, atol=0.02))
            for s in ("min", "max", "mean", "std", "count")
        }
        check(all(close.values()), f"stats.json {key}: min/max/mean/std/count agree ({close})")


#: A fresh interpreter that renders the overhead camera, then imports ``modules``, or imports
#: them first; it prints OK if it lives (a segmentation fault kills it with status -11).
_ORDER = """
import os, sys
os.environ.setdefault("MUJOCO_GL", "egl")
modules = sys.argv[2].split(",")
if sys.argv[1] == "imports-first":
    for m in modules:
        __import__(m)
import numpy as np
from keyframe_lfd.sim import make_env
env = make_env("close-box", self_filter=True)
env.reset(np.random.default_rng(0))
env.render_overhead()
if sys.argv[1] == "render-first":
    for m in modules:
        __import__(m)
env.render_overhead()
env.close()
print("OK")
"""


def check_import_orders() -> None:
    """torch, torchvision and LeRobot beside an EGL context, in both orders, each in a fresh
    process (Mesa's LLVM and triton's clashed when triton came second: keyframe_lfd.sim.camera
    imports triton before the first OpenGL context)."""
    import subprocess

    modules = "torch,torchvision,lerobot.datasets.lerobot_dataset"
    print(f"\nimport orders ({modules}) beside a rendering environment, fresh processes:")
    for order in ("render-first", "imports-first"):
        p = subprocess.run(
            [sys.executable, "-c", _ORDER, order, modules], capture_output=True, text=True
        )
        lived = p.returncode == 0 and p.stdout.strip().endswith("OK")
        check(lived, f"{order}: exit status {p.returncode}")


def main() -> int:
    from keyframe_lfd.export import export_lerobot, import_lerobot
    from keyframe_lfd.sim.teacher import generate_demos

    work = Path(tempfile.mkdtemp(prefix="check-lerobot-"))
    print(f"working in {work}")
    demos = generate_demos("close-box", "bad", 3, rng=0)
    root = export_lerobot(work / "close-box-demos", demos=demos)
    print(f"exported {len(demos)} demonstrations to {root}")

    ds = open_with_lerobot(root, "keyframe_lfd/close-box-demos")
    check(len(ds) == sum(len(d.action_keyframes) for d in demos), f"{len(ds)} frames")
    check(ds.num_episodes == len(demos), f"{ds.num_episodes} episodes")
    for i in range(3):
        print(f"  frame {i}:\n    {show(ds[i])}")
    print("checking every frame against the demonstrations:")
    index = 0
    for e, d in enumerate(demos):
        for j in range(len(d.action_keyframes)):
            item = ds[index]
            nxt = d.ee_poses[min(j + 1, len(d.ee_poses) - 1)]
            ok = (
                int(item["episode_index"]) == e
                and int(item["frame_index"]) == j
                and np.allclose(item["observation.state"].numpy(), d.ee_poses[j], atol=1e-6)
                and np.allclose(item["action"].numpy(), nxt, atol=1e-6)
                and np.allclose(
                    item["observation.environment_state"].numpy(), d.object_pose, atol=1e-6
                )
                and np.allclose(
                    item["observation.goal_keyframe"].numpy(), d.goal_keyframes[j], atol=1e-3
                )
                and item["task"] == "close-box"
            )
            if not ok:
                check(False, f"episode {e} frame {j} (dataset index {index})")
            img = item["observation.images.overhead"].numpy().transpose(1, 2, 0) * 255
            err = float(np.abs(img - d.rgb[j]).mean())
            depth_mm = item["observation.images.overhead_depth"].numpy()[0]
            if err > 3.0 or not np.allclose(depth_mm, d.depth[j] * 1000.0, rtol=1e-6):
                check(False, f"episode {e} frame {j}: image error {err:.2f}, depth (mm)")
            index += 1
    check(True, f"all {index} frames: state, action, object pose, goal keyframe, task, RGB, depth")
    back = import_lerobot(root)
    worst = max(
        float(np.abs(a.action_keyframes - b.action_keyframes).max())
        for a, b in zip(demos, back, strict=True)
    )
    check(worst <= 1e-9, f"our import of the export: action keyframes equal (max error {worst})")

    ref = work / "lerobot-writer"
    lerobot_writer_copy(root, demos, ref)
    compare_layouts(root, ref)
    theirs = import_lerobot(ref)
    worst = max(
        float(np.abs(a.action_keyframes - b.action_keyframes).max())
        for a, b in zip(demos, theirs, strict=True)
    )
    check(worst <= 1e-9, f"our import of LeRobot's writer's copy: the same keyframes ({worst})")

    from keyframe_lfd.cli import main as cli

    run = work / "run"
    argv = ["improve", "--skill", "close-box", "--episodes", "1", "--iterations", "2"]
    argv += ["--n-eval", "1", "--no-video", "--out", str(run)]
    print(f"\n$ keyframe-lfd {' '.join(argv)}")
    check(cli(argv) == 0, "a two-iteration run")
    run_root = export_lerobot(work / "close-box-run", run_dir=run)
    ds = open_with_lerobot(run_root, "keyframe_lfd/close-box-run")
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    n_exec = sum(1 for r in log if r["type"] == "iteration") + sum(
        len(r["evaluation"]) for r in log if r["type"] == "episode"
    )
    check(ds.num_episodes == n_exec, f"{n_exec} executions as episodes")
    print(f"  last frame:\n    {show(ds[len(ds) - 1])}")
    check_import_orders()
    print("\ncheck-lerobot: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
