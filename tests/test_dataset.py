"""Tests of the HDF5 demonstration format: round trips, atomic writes, and files damaged in
every way hypothesis can think of, which must fail at load naming the file and the field."""

from __future__ import annotations

import dataclasses
import functools
import os
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from keyframe_lfd import dataset as ds
from keyframe_lfd.layout import POSE, KeyframeLayout

#: every array of a demonstration in the file
FIELDS = (
    "action_keyframes",
    "ee_poses",
    "goal_keyframes",
    "object_pose",
    "rgb",
    "depth",
    "K",
    "T_cam",
)


def make_demo(rng: np.random.Generator, m: int = 4, frames: int = 4, kind: str = "good"):
    X = rng.normal(size=(m, 7))
    X[:, 3:] /= np.linalg.norm(X[:, 3:], axis=1, keepdims=True)
    return ds.Demonstration(
        skill="close-box",
        kind=kind,
        action_keyframes=X,
        ee_poses=X + 1.0,
        goal_keyframes=rng.normal(size=(m, 71)),
        object_pose=np.array([0.55, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0]),
        rgb=rng.integers(0, 256, size=(frames, 12, 16, 3), dtype=np.uint8),
        depth=rng.random((frames, 12, 16)).astype(np.float32),
        K=np.eye(3),
        T_cam=np.eye(4),
        success=True,
        reason="lid closed",
        action_kind=kind,
        goal_kind="good",
    )


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    demos = [make_demo(rng, m=4), make_demo(rng, m=5, frames=5, kind="bad")]
    path = ds.save(tmp_path / "demos.h5", demos, kind="bad")
    loaded = ds.load(path)
    assert loaded.skill == "close-box" and loaded.kind == "bad"
    assert len(loaded.demos) == 2
    for a, b in zip(demos, loaded.demos, strict=True):
        for name in FIELDS:
            got, want = getattr(b, name), getattr(a, name)
            assert got.dtype == np.asarray(want).dtype or name not in ("rgb", "depth")
            assert np.array_equal(got, want), name
        assert (b.kind, b.action_kind, b.goal_kind, b.success, b.reason) == (
            a.kind,
            a.action_kind,
            a.goal_kind,
            a.success,
            a.reason,
        )
    assert [x.shape for x in loaded.action_demos()] == [(4, 7), (5, 7)]
    assert [x.shape for x in loaded.goal_demos()] == [(4, 71), (5, 71)]
    with h5py.File(path) as f:
        assert f["demos/000000/rgb"].compression == "gzip"


def test_wrong_format_version_raises(tmp_path):
    path = ds.save(tmp_path / "d.h5", [make_demo(np.random.default_rng(1))])
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(ValueError, match="format_version"):
        ds.load(path)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.create_dataset("x", data=[1, 2])
    with pytest.raises(ValueError, match="format_version"):
        ds.load(tmp_path / "other.h5")


#: A layout of two frames and a gripper, no orientation (Meta-World's, written out here).
TWO_FRAMES = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))


def layout_demo(rng: np.random.Generator, m: int = 4) -> ds.Demonstration:
    X = rng.normal(size=(m, TWO_FRAMES.dim))
    frames = np.array([[0.0, 0.6, 0.02, 1.0, 0.0, 0.0, 0.0], [0.1, 0.7, 0.1, 1.0, 0.0, 0.0, 0.0]])
    return dataclasses.replace(
        make_demo(rng, m=m, frames=0),
        skill="metaworld:fake",
        action_keyframes=X,
        ee_poses=TWO_FRAMES.to_robot_frame(X, frames),
        goal_keyframes=rng.normal(size=(m + 1, 20)),
        object_pose=frames,
        rgb=np.zeros((0, 0, 0, 3), dtype=np.uint8),
        depth=np.zeros((0, 0, 0), dtype=np.float32),
    )


def test_a_layout_other_than_poses_round_trips_and_is_checked(tmp_path):
    rng = np.random.default_rng(7)
    demos = [layout_demo(rng, m=4), layout_demo(rng, m=6)]
    path = ds.save(tmp_path / "mw.h5", demos, layout=TWO_FRAMES)
    back = ds.load(path)
    assert back.layout == TWO_FRAMES and back.skill == "metaworld:fake"
    for a, b in zip(demos, back.demos, strict=True):
        for name in ("action_keyframes", "ee_poses", "goal_keyframes", "object_pose"):
            assert_array_equal(getattr(a, name), getattr(b, name))
    assert ds.load(ds.save(tmp_path / "p.h5", [make_demo(rng)])).layout == POSE
    # the keyframes must be the layout's: 5 columns are not 7-D poses, nor two frames one
    with pytest.raises(ValueError, match=r"demo 0 action_keyframes: expected shape \(n, 7\)"):
        ds.save(tmp_path / "x.h5", demos)
    one_frame = dataclasses.replace(demos[0], object_pose=demos[0].object_pose[0])
    with pytest.raises(ValueError, match=r"demo 0 object_pose: expected shape \(2, 7\)"):
        ds.save(tmp_path / "x.h5", [one_frame], layout=TWO_FRAMES)
    bad = dataclasses.replace(demos[0], object_pose=np.zeros((2, 7)))
    with pytest.raises(ValueError, match="object_pose: expected non-zero quaternions"):
        ds.save(tmp_path / "x.h5", [bad], layout=TWO_FRAMES)
    assert not (tmp_path / "x.h5").exists()
    # a damaged layout attribute is named
    with h5py.File(path, "r+") as f:
        del f.attrs["layout"]
        f.attrs["layout"] = np.bytes_(b'{"frames": 3}')
    with pytest.raises(ValueError, match="mw.h5: expected the attribute 'layout' a keyframe"):
        ds.load(path)


def test_a_version_1_file_loads_as_poses(tmp_path):
    """Files written before layouts (format_version 1, no ``layout``) still load."""
    demos = [make_demo(np.random.default_rng(3))]
    path = ds.save(tmp_path / "v1.h5", demos)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 1
        del f.attrs["layout"]
    back = ds.load(path)
    assert back.layout == POSE
    assert_array_equal(back.demos[0].action_keyframes, demos[0].action_keyframes)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 2  # version 2 without its layout
    with pytest.raises(ValueError, match="expected the attribute 'layout' of /"):
        ds.load(path)


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    good = make_demo(rng)
    ds.save(tmp_path / "d.h5", [good])
    broken = make_demo(rng)
    object.__setattr__(broken, "goal_keyframes", np.zeros((4, 70)))
    with pytest.raises(ValueError, match="goal_keyframes"):
        ds.save(tmp_path / "d.h5", [good, broken])
    # a failure halfway through writing (the second demonstration's images) as well
    calls = []

    def images(group, name, data):
        calls.append(group.name)
        if len(calls) > 2:
            raise OSError("disk full (injected)")
        real(group, name, data)

    real = ds._write_images
    monkeypatch.setattr(ds, "_write_images", images)
    with pytest.raises(OSError, match="injected"):
        ds.save(tmp_path / "d.h5", [good, make_demo(rng), make_demo(rng)])
    assert calls == ["/demos/000000", "/demos/000000", "/demos/000001"]
    # the old file is intact and no temporary file is left behind
    loaded = ds.load(tmp_path / "d.h5").demos
    assert len(loaded) == 1
    assert_array_equal(loaded[0].action_keyframes, good.action_keyframes)
    assert sorted(os.listdir(tmp_path)) == ["d.h5"]


def test_bad_input_messages(tmp_path):
    demo = make_demo(np.random.default_rng(3))
    object.__setattr__(demo, "action_keyframes", np.full((4, 7), np.nan))
    object.__setattr__(demo, "ee_poses", np.zeros((4, 7)))
    with pytest.raises(ValueError, match="finite"):
        ds.save(tmp_path / "x.h5", [demo])
    with pytest.raises(FileNotFoundError):
        ds.load(tmp_path / "missing.h5")
    with pytest.raises(ValueError, match="folder"):
        ds.save(tmp_path / "no" / "such" / "x.h5", [make_demo(np.random.default_rng(4))])


@pytest.mark.slow
def test_simulated_demonstrations_round_trip(tmp_path):
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.teacher import generate_demos

    env = make_env("close-box")
    try:
        demos = generate_demos("close-box", "good", 2, rng=0, env=env)
    finally:
        env.close()
    path = ds.save(tmp_path / "clb.h5", demos)
    loaded = ds.load(path)
    assert loaded.skill == "close-box" and loaded.kind == "good"
    for a, b in zip(demos, loaded.demos, strict=True):
        assert np.array_equal(a.goal_keyframes, b.goal_keyframes)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert os.path.getsize(path) < 2_000_000  # compressed frames


# ------------------------------------------------------------ corrupted files, found at load
REQUIRED_ATTRS = {
    "/": ("format_version", "skill"),
    "demo": ("skill", "kind", "success"),
}
OPTIONAL_ATTRS = {
    "/": ("kind", "library", "n_demos"),
    "demo": ("reason", "action_kind"),
}
OPTIONAL_ATTRS["demo"] += ("goal_kind",)
#: (field, a shape that is wrong by itself whatever the rest of the demonstration)
WRONG_SHAPES = {
    "action_keyframes": [(4, 6), (4, 7, 1), (28,)],
    "ee_poses": [(4, 8), (4,)],
    "goal_keyframes": [(284,), (4, 71, 1)],
    "object_pose": [(6,), (1, 7)],
    "K": [(3,), (3, 4)],
    "T_cam": [(4, 3), (16,)],
}
POSES = ("action_keyframes", "ee_poses", "object_pose")


@functools.cache
def _valid_bytes() -> tuple[bytes, ds.Dataset]:
    with tempfile.TemporaryDirectory() as folder:
        rng = np.random.default_rng(7)
        path = ds.save(Path(folder) / "demos.h5", [make_demo(rng), make_demo(rng, kind="bad")])
        return path.read_bytes(), ds.load(path)


def valid_file(folder) -> tuple[Path, ds.Dataset]:
    """A valid file of two demonstrations in ``folder``, and what it holds."""
    data, dataset = _valid_bytes()
    path = Path(folder) / "demos.h5"
    path.write_bytes(data)
    return path, dataset


def replace(f: h5py.File, name: str, data) -> None:
    del f[name]
    f[name] = data


corruption = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0.0, 0.99)),
    st.tuples(st.just("attribute"), st.sampled_from(["/", "demo"]), st.data()),
    st.tuples(st.just("dataset"), st.sampled_from(FIELDS)),
    st.tuples(st.just("shape"), st.sampled_from(sorted(WRONG_SHAPES)), st.data()),
    st.tuples(st.just("dtype"), st.sampled_from(FIELDS), st.sampled_from(["S8", "c16", "?"])),
    st.tuples(st.just("nonfinite"), st.sampled_from(POSES + ("K", "T_cam")), st.data()),
    st.tuples(st.just("zero-quaternion"), st.sampled_from(POSES)),
)


def corrupt(path: Path, how: tuple, demo: int) -> tuple[str, ...]:
    """Damage the file; return the words its error must name (besides the file)."""
    kind, *args = how
    g = f"demos/{demo:06d}"
    if kind == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: int(args[0] * len(data))])
        return ()
    with h5py.File(path, "r+") as f:
        if kind == "attribute":
            where, data = args
            obj = f if where == "/" else f[g]
            name = data.draw(st.sampled_from(REQUIRED_ATTRS[where]), label="attribute")
            del obj.attrs[name]
            return (f"attribute {name!r}", obj.name)
        if kind == "dataset":
            del f[f"{g}/{args[0]}"]
            return (f"/{g}/{args[0]}",)
        if kind == "shape":
            name, data = args
            shape = data.draw(st.sampled_from(WRONG_SHAPES[name]), label="shape")
            replace(f, f"{g}/{name}", np.ones(shape))
            return (f"demo {demo}", name, "expected shape")
        if kind == "dtype":
            name, dtype = args
            replace(f, f"{g}/{name}", np.zeros(f[f"{g}/{name}"].shape, dtype=dtype))
            # a uint8 image and a floating-point depth are checked as a pair
            return (f"demo {demo}", "dtype") + (() if name in ("rgb", "depth") else (name,))
        if kind == "nonfinite":
            name, data = args
            values = f[f"{g}/{name}"][()]
            index = data.draw(st.tuples(*(st.integers(0, n - 1) for n in values.shape)))
            value = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]), label="value")
            values[index] = value
            replace(f, f"{g}/{name}", values)
            return (f"demo {demo}", name, "expected finite values", str(index))
        if kind == "zero-quaternion":
            values = f[f"{g}/{args[0]}"][()]
            values[..., 3:] = 0.0
            replace(f, f"{g}/{args[0]}", values)
            return (f"demo {demo}", args[0], "non-zero quaternions")
    raise AssertionError(kind)  # pragma: no cover


@settings(max_examples=150, deadline=None)
@given(how=corruption, demo=st.integers(0, 1))
def test_a_corrupted_file_fails_at_load_naming_the_file_and_the_field(how, demo):
    with tempfile.TemporaryDirectory() as folder:
        path, _ = valid_file(Path(folder))
        words = corrupt(path, how, demo)
        with pytest.raises(ValueError) as exc:
            ds.load(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: "), message
    for word in words:
        assert word in message, (word, message)


@settings(max_examples=40, deadline=None)
@given(
    where=st.sampled_from(["/", "demo"]),
    data=st.data(),
    demo=st.integers(0, 1),
)
def test_optional_attributes_may_be_missing(where, data, demo):
    with tempfile.TemporaryDirectory() as folder:
        path, original = valid_file(Path(folder))
        name = data.draw(st.sampled_from(OPTIONAL_ATTRS[where]))
        with h5py.File(path, "r+") as f:
            del (f if where == "/" else f[f"demos/{demo:06d}"]).attrs[name]
        loaded = ds.load(path)
    assert len(loaded.demos) == 2
    for a, b in zip(loaded.demos, original.demos, strict=True):
        assert_array_equal(a.action_keyframes, b.action_keyframes)
    defaults = {"kind": "", "reason": "", "action_kind": "good", "goal_kind": "good"}
    if where == "/" and name == "kind":
        assert loaded.kind == ""
    elif where == "demo" and name in defaults:
        assert getattr(loaded.demos[demo], name) == defaults[name]


@settings(max_examples=40, deadline=None)
@given(
    rows=st.lists(st.integers(0, 3), min_size=1, max_size=4, unique=True),
    cols=st.lists(st.integers(0, 70), min_size=1, max_size=71, unique=True),
)
def test_nan_goal_keyframes_are_hidden_features_and_load(rows, cols):
    # NaN in a goal keyframe is legal (a feature the robot's arm hid); NaN in a pose is not
    with tempfile.TemporaryDirectory() as folder:
        path, original = valid_file(Path(folder))
        with h5py.File(path, "r+") as f:
            values = f["demos/000001/goal_keyframes"][()]
            values[np.ix_(rows, cols)] = np.nan
            replace(f, "demos/000001/goal_keyframes", values)
        loaded = ds.load(path).demos[1].goal_keyframes
    hidden = np.zeros(loaded.shape, dtype=bool)
    hidden[np.ix_(rows, cols)] = True
    assert_array_equal(np.isnan(loaded), hidden)
    assert_array_equal(loaded[~hidden], original.demos[1].goal_keyframes[~hidden])


# derandomize: the same 60 damages every run, so that CI is deterministic. HDF5 itself (C, not
# catchable) can crash or hang on a damaged file: a CI run's random draws crashed it once in the
# old format (variable-length strings, no checksums). What is written now (io.atomic_hdf5,
# dataset._put_text) showed no crash or hang in 3000 random damages; the random search over many
# more damages than a test can afford is scripts/fuzz_dataset.py, in child processes.
@settings(max_examples=60, deadline=None, derandomize=True)
@given(offset=st.floats(0.0, 1.0), junk=st.binary(min_size=1, max_size=64))
def test_random_damage_loads_the_original_values_or_raises_value_error_naming_the_file(
    offset, junk
):
    # bytes overwritten anywhere: the file may still read (the damage hit bytes no value
    # depends on, or wrote the same bytes) or not; what loads is the original, value for value
    # (every dataset is checksummed), and nothing else than a ValueError naming it comes out
    with tempfile.TemporaryDirectory() as folder:
        path, original = valid_file(Path(folder))
        data = bytearray(path.read_bytes())
        at = int(offset * (len(data) - len(junk)))
        data[at : at + len(junk)] = junk
        path.write_bytes(bytes(data))
        try:
            loaded = ds.load(path)
        except ValueError as exc:
            assert str(exc).startswith(f"{path}: "), exc
            return
    assert_same_dataset(loaded, original)


def assert_same_dataset(a: ds.Dataset, b: ds.Dataset) -> None:
    """Every attribute and array of two datasets equal (NaN equal to NaN, dtypes too)."""
    assert (a.skill, a.kind, len(a.demos)) == (b.skill, b.kind, len(b.demos))
    for x, y in zip(a.demos, b.demos, strict=True):
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(v, np.ndarray):
                assert u.dtype == v.dtype and u.shape == v.shape, f.name
                assert np.array_equal(u, v, equal_nan=u.dtype.kind == "f"), f.name
            else:
                assert u == v, f.name


def test_every_dataset_of_a_file_is_checksummed(tmp_path):
    # what makes a damaged value fail at load: HDF5's fletcher32 filter on every non-empty array
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r") as f:
        checked = {f"{k}/{n}": f[f"demos/{k}/{n}"].fletcher32 for k in f["demos"] for n in FIELDS}
    assert len(checked) == 2 * len(FIELDS) and all(checked.values()), checked


def test_goal_dimensions_must_agree_and_counts_match(tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        replace(f, "demos/000001/goal_keyframes", np.zeros((4, 70)))
    with pytest.raises(ValueError) as exc:
        ds.load(path)
    assert str(exc.value) == (
        f"{path}: demo 1 (/demos/000001) goal_keyframes: expected shape (n, 71), got (4, 70)"
    )
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos/000001"]
    with pytest.raises(ValueError) as exc:
        ds.load(path)
    assert str(exc.value) == (
        f"{path}: expected the n_demos=2 demonstrations of the file's attribute in /demos, got 1"
    )
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos"]
        f["demos"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"expected the group /demos, got a Dataset$"):
        ds.load(path)


@pytest.mark.parametrize("name", ["action_keyframes", "ee_poses", "object_pose"])
def test_a_quaternion_whose_norm_overflows_is_named(name, tmp_path):
    # finite entries pass the finiteness check, but their norm is inf and normalising them
    # would give a zero quaternion
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        values = f[f"demos/000001/{name}"][()]
        values[..., 3:] = 1e200
        replace(f, f"demos/000001/{name}", values)
    with pytest.raises(ValueError, match=rf"demo 1 .*{name}: expected quaternions of finite norm"):
        ds.load(path)


def test_text_attributes_are_fixed_length_in_the_checksummed_object_header(tmp_path):
    # a variable-length string lives in the global heap, which HDF5 does not checksum (damage
    # there hung it); a fixed-length one in the object header (see dataset._put_text)
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r") as f:
        objects = [f, *(f["demos"][k] for k in f["demos"])]
        for obj in objects:
            for name in obj.attrs:
                info = h5py.check_string_dtype(obj.attrs.get_id(name).dtype)
                assert info is None or info.length is not None, (obj.name, name)
        assert f.attrs["skill"].decode() == "close-box"


# ------------------------------------------------------------- exact messages of save's checks
def _demo(**changes) -> ds.Demonstration:
    """make_demo's demonstration (4 keyframes, 4 frames of 12 x 16, 71-D goals), changed."""
    return dataclasses.replace(make_demo(np.random.default_rng(11)), **changes)


def _with(field: str, index, value) -> ds.Demonstration:
    """make_demo's demonstration with one entry of one array set to ``value``."""
    demo = _demo()
    arr = np.array(getattr(demo, field), dtype=float)
    arr[index] = value
    return dataclasses.replace(demo, **{field: arr})


POSE_ROW = [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("demo", "message"),
    [
        # dtypes: numbers only
        (
            _demo(action_keyframes=np.full((4, 7), "a")),
            "demo 0 action_keyframes: expected real numbers (float64), got dtype <U1",
        ),
        (
            _demo(ee_poses=np.ones((4, 7), dtype=bool)),
            "demo 0 ee_poses: expected real numbers (float64), got dtype bool",
        ),
        (
            _demo(K=np.eye(3, dtype=complex)),
            "demo 0 K: expected real numbers (float64), got dtype complex128",
        ),
        (
            _demo(goal_keyframes=np.full((1, 1), "x")),  # one entry is checked like many
            "demo 0 goal_keyframes: expected real numbers (float64), got dtype <U1",
        ),
        # shapes: n is any number of rows; the other sizes are the layout's and the file's
        (
            _demo(action_keyframes=np.ones((4, 6))),
            "demo 0 action_keyframes: expected shape (n, 7), got (4, 6)",
        ),
        (
            _demo(action_keyframes=np.ones(28)),
            "demo 0 action_keyframes: expected shape (n, 7), got (28,)",
        ),
        (
            _demo(ee_poses=np.ones((5, 7))),
            "demo 0 ee_poses: expected shape (4, 7), got (5, 7)",
        ),
        (
            _demo(goal_keyframes=np.ones((4, 71, 1))),
            "demo 0 goal_keyframes: expected shape (n, n), got (4, 71, 1)",
        ),
        (
            _demo(object_pose=np.ones(6)),
            "demo 0 object_pose: expected shape (7), got (6,)",
        ),
        (_demo(K=np.eye(4)[:3]), "demo 0 K: expected shape (3, 3), got (3, 4)"),
        (_demo(K=np.eye(4)[:, :3]), "demo 0 K: expected shape (3, 3), got (4, 3)"),
        (_demo(T_cam=np.eye(5)[:4]), "demo 0 T_cam: expected shape (4, 4), got (4, 5)"),
        (
            _demo(T_cam=np.eye(5)[:, :4]),
            "demo 0 T_cam: expected shape (4, 4), got (5, 4)",
        ),
        (
            _demo(action_keyframes=np.ones((0, 7)), ee_poses=np.ones((0, 7))),
            "demo 0 action_keyframes: expected at least one keyframe, got none",
        ),
        # values: the first bad entry, by index
        (
            _with("action_keyframes", (1, 2), np.inf),
            "demo 0 action_keyframes: expected finite values, got inf at index (1, 2)",
        ),
        (
            _with("ee_poses", (3, 0), np.nan),
            "demo 0 ee_poses: expected finite values, got NaN at index (3, 0)",
        ),
        (
            _with("object_pose", 5, -np.inf),
            "demo 0 object_pose: expected finite values, got -inf at index (5,)",
        ),
        (
            _with("K", (2, 1), np.nan),
            "demo 0 K: expected finite values, got NaN at index (2, 1)",
        ),
        (
            _with("T_cam", (0, 3), np.inf),
            "demo 0 T_cam: expected finite values, got inf at index (0, 3)",
        ),
        (
            _with("goal_keyframes", (2, 5), -np.inf),
            "demo 0 goal_keyframes: expected finite values or NaN, got -inf at index (2, 5)",
        ),
        (
            _with("ee_poses", (2, slice(3, None)), 0.0),
            "demo 0 ee_poses: expected non-zero quaternions, got a zero one at pose 2",
        ),
        (
            _with("action_keyframes", (1, slice(3, None)), 1e200),
            "demo 0 action_keyframes: expected quaternions of finite norm, got one that overflows "
            "at pose 1",
        ),
        (
            _with("object_pose", slice(3, None), 0.0),
            "demo 0 object_pose: expected non-zero quaternions, got a zero one at pose 0",
        ),
        # images
        (
            _demo(rgb=np.zeros((4, 12, 16, 4), dtype=np.uint8)),
            "demo 0: expected rgb (k, H, W, 3) and depth (k, H, W), got (4, 12, 16, 4) and "
            "(4, 12, 16)",
        ),
        (
            _demo(
                rgb=np.zeros((4, 12, 3), dtype=np.uint8),
                depth=np.zeros((4, 12, 3), np.float32),
            ),
            "demo 0: expected rgb (k, H, W, 3) and depth (k, H, W), got (4, 12, 3) and (4, 12, 3)",
        ),
        (
            _demo(depth=np.zeros((4, 12, 15), dtype=np.float32)),
            "demo 0: expected rgb (k, H, W, 3) and depth (k, H, W), got (4, 12, 16, 3) and "
            "(4, 12, 15)",
        ),
        (
            _demo(rgb=np.zeros((4, 12, 16, 3))),
            "demo 0: expected rgb of dtype uint8 and floating-point depth, got float64 and float32",
        ),
        (
            _demo(depth=np.zeros((4, 12, 16), dtype=np.uint16)),
            "demo 0: expected rgb of dtype uint8 and floating-point depth, got uint8 and uint16",
        ),
    ],
)
def test_save_refuses_a_bad_demonstration_with_its_field_and_what_was_expected(
    demo, message, tmp_path
):
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "x.h5", [demo])
    assert str(exc.value) == message
    assert not (tmp_path / "x.h5").exists()


def test_the_first_bad_entry_is_named_when_there_are_several(tmp_path):
    demo = _with("action_keyframes", (2, 4), np.nan)
    demo.action_keyframes[3, 1] = np.inf
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "x.h5", [demo])
    assert (
        str(exc.value) == "demo 0 action_keyframes: expected finite values, got NaN at index (2, 4)"
    )
    demo = _with("ee_poses", (1, slice(3, None)), 1e200)
    demo.ee_poses[3, 3:] = 1e200
    demo.ee_poses[2, 3:] = 0.0
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "x.h5", [demo])
    assert str(exc.value) == (
        "demo 0 ee_poses: expected quaternions of finite norm, got one that overflows at pose 1"
    )


def test_a_quaternion_of_norm_1e_minus_12_is_the_smallest_that_is_kept(tmp_path):
    """Norms below 1e-12 are zero; 1e-12 itself is not (the bound is strict)."""
    demo = _with("ee_poses", (0, slice(3, None)), [1e-12, 0.0, 0.0, 0.0])
    ds.save(tmp_path / "x.h5", [demo])
    assert_array_equal(ds.load(tmp_path / "x.h5").demos[0].ee_poses, demo.ee_poses)
    demo.ee_poses[2, 3:] = [5e-13, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "y.h5", [demo])
    assert (
        str(exc.value) == "demo 0 ee_poses: expected non-zero quaternions, got a zero one at pose 2"
    )


def test_an_overflowing_quaternion_is_refused_without_a_numpy_warning(tmp_path):
    demo = _with("object_pose", slice(3, None), 1e200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "overflow encountered" would be an error
        with pytest.raises(
            ValueError, match=r"^demo 0 object_pose: expected quaternions of finite"
        ):
            ds.save(tmp_path / "x.h5", [demo])


def test_a_pose_layout_with_a_gripper_checks_the_quaternion_columns_only(tmp_path):
    """The quaternion of a pose with a gripper is columns 3:7: a zero one is refused even if the
    gripper after it is not 0, and (1, 0, 0, 0) is fine."""
    layout = KeyframeLayout(extra=("gripper",))
    demo = _demo()
    X = np.hstack([np.tile(POSE_ROW, (4, 1)), np.ones((4, 1))])
    good = dataclasses.replace(demo, action_keyframes=X, ee_poses=X + 1.0)
    back = ds.load(ds.save(tmp_path / "g.h5", [good], layout=layout))
    assert back.layout == layout
    assert_array_equal(back.demos[0].action_keyframes, X)
    X0 = X.copy()
    X0[1, 3:7] = 0.0
    with pytest.raises(ValueError) as exc:
        ds.save(
            tmp_path / "x.h5",
            [dataclasses.replace(good, action_keyframes=X0)],
            layout=layout,
        )
    assert str(exc.value) == (
        "demo 0 action_keyframes: expected non-zero quaternions, got a zero one at pose 1"
    )


def test_without_orientation_only_the_object_pose_has_a_quaternion(tmp_path):
    """A layout without orientation has no quaternion columns: keyframes whose columns 3: are 0
    are fine; the frames' poses still need non-zero quaternions."""
    rng = np.random.default_rng(5)
    demo = layout_demo(rng)
    X = demo.action_keyframes.copy()
    X[:, 3:] = 0.0
    zeros = dataclasses.replace(demo, action_keyframes=X, ee_poses=X)
    back = ds.load(ds.save(tmp_path / "z.h5", [zeros], layout=TWO_FRAMES))
    assert_array_equal(back.demos[0].action_keyframes, X)
    pose = demo.object_pose.copy()
    pose[1, 3:] = 0.0
    with pytest.raises(ValueError) as exc:
        ds.save(
            tmp_path / "x.h5",
            [dataclasses.replace(demo, object_pose=pose)],
            layout=TWO_FRAMES,
        )
    assert (
        str(exc.value)
        == "demo 0 object_pose: expected non-zero quaternions, got a zero one at pose 1"
    )


def test_a_demonstration_of_one_keyframe_and_empty_arrays_of_any_dtype_are_fine(
    tmp_path,
):
    """One keyframe is enough; an empty array holds no wrong numbers, whatever its dtype."""
    demo = _demo(
        action_keyframes=np.array([POSE_ROW]),
        ee_poses=np.array([POSE_ROW]),
        goal_keyframes=np.zeros((0, 71), dtype=object),
    )
    back = ds.load(ds.save(tmp_path / "one.h5", [demo])).demos[0]
    assert back.action_keyframes.shape == (1, 7) and back.goal_keyframes.shape == (
        0,
        71,
    )
    assert back.goal_keyframes.dtype == np.float64


def test_the_goal_dimension_of_the_first_demonstration_is_the_files(tmp_path):
    demos = [_demo(), _demo(goal_keyframes=np.zeros((3, 70)))]
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "x.h5", demos)
    assert str(exc.value) == "demo 1 goal_keyframes: expected shape (n, 71), got (3, 70)"


def test_save_names_a_missing_skill_and_a_missing_folder(tmp_path):
    for demos, kwargs in (
        ([], {}),
        ([_demo(skill="")], {}),
        ([_demo()], {"skill": ""}),
    ):
        with pytest.raises(ValueError) as exc:
            ds.save(tmp_path / "x.h5", demos, **kwargs)
        assert (
            str(exc.value) == "expected a skill name (from the demonstrations or given), got none"
        )
    path = tmp_path / "no" / "x.h5"
    with pytest.raises(ValueError) as exc:
        ds.save(path, [_demo()])
    assert (
        str(exc.value) == f"expected an existing folder for {path}, got none at {tmp_path / 'no'}"
    )


def test_save_in_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert ds.save("here.h5", [_demo()]) == Path("here.h5")
    assert ds.load(tmp_path / "here.h5").skill == "close-box"


def test_the_file_takes_skill_and_kind_from_the_first_demonstration_unless_given(
    tmp_path,
):
    demos = [_demo(skill="push", kind="good"), _demo(skill="pour", kind="bad")]
    back = ds.load(ds.save(tmp_path / "a.h5", demos))
    assert (back.skill, back.kind) == ("push", "good")
    assert [d.skill for d in back.demos] == ["push", "pour"]
    back = ds.load(ds.save(tmp_path / "b.h5", demos, skill="close-box", kind="mixed"))
    assert (back.skill, back.kind) == ("close-box", "mixed")
    empty = ds.load(ds.save(tmp_path / "c.h5", [], skill="push"))
    assert (empty.skill, empty.kind, empty.demos) == ("push", "", [])
    path = ds.save_demos(tmp_path / "d.h5", demos, kind="k")
    assert path == tmp_path / "d.h5" and ds.load(path).kind == "k"
    loaded = ds.load_demos(path)
    assert [d.skill for d in loaded] == ["push", "pour"]
    assert_array_equal(loaded[1].action_keyframes, demos[1].action_keyframes)


def test_every_attribute_of_a_demonstration_round_trips(tmp_path):
    """Text (also non-ASCII), flags of both values, kinds that are not the defaults."""
    demos = [
        _demo(skill="fermer-la-boîte", kind="bad", action_kind="bad", goal_kind="bad"),
        _demo(success=False, reason="lid still open: 12°", goal_kind="ugly"),
    ]
    back = ds.load(ds.save(tmp_path / "a.h5", demos, skill="fermer-la-boîte")).demos
    for a, b in zip(demos, back, strict=True):
        got = (b.skill, b.kind, b.action_kind, b.goal_kind, b.success, b.reason)
        assert got == (a.skill, a.kind, a.action_kind, a.goal_kind, a.success, a.reason)
        assert type(b.success) is bool


def test_the_files_attributes_and_arrays_are_the_documented_ones(tmp_path):
    """The layout of the module docstring, read with h5py directly: root attributes, fixed-length
    UTF-8 text of exactly its bytes, float64 arrays (also from integers), float32 depth (also
    from float64), uint8 frames; every other array one chunk, frames one gzip chunk each."""
    demo = _demo(
        action_keyframes=np.tile([0, 0, 0, 1, 0, 0, 0], (4, 1)),
        ee_poses=np.tile([1, 2, 3, 1, 0, 0, 0], (4, 1)),
        goal_keyframes=np.ones((300, 71)),
        K=np.eye(3, dtype=int),
        depth=np.full((4, 12, 16), 0.5),
    )
    layout = KeyframeLayout(extra=("gripper",))
    X = np.hstack([demo.action_keyframes, np.ones((4, 1))])
    demo = dataclasses.replace(demo, action_keyframes=X, ee_poses=X)
    path = ds.save(tmp_path / "a.h5", [demo, demo], skill="close-box", kind="", layout=layout)
    with h5py.File(path, "r") as f:
        assert f.attrs["format_version"] == 2
        assert f.attrs["n_demos"] == 2
        texts = {"library": "keyframe_lfd", "skill": "close-box", "kind": ""}
        texts["layout"] = '{"orientation": true, "frames": ["object"], "extra": ["gripper"]}'
        for name, text in texts.items():
            info = h5py.check_string_dtype(f.attrs.get_id(name).dtype)
            assert info.encoding == "utf-8" and info.length == max(1, len(text)), name
            assert f.attrs[name].decode() == text
        g = f["demos/000001"]
        for name in ("skill", "kind", "action_kind", "goal_kind", "reason"):
            info = h5py.check_string_dtype(g.attrs.get_id(name).dtype)
            assert info.encoding == "utf-8"
            assert info.length == max(1, len(getattr(demo, name).encode())), name
        for name in (
            "action_keyframes",
            "ee_poses",
            "goal_keyframes",
            "object_pose",
            "K",
            "T_cam",
        ):
            assert g[name].dtype == np.float64, name
            assert g[name].chunks == g[name].shape and g[name].compression is None, name
            assert not g[name].shuffle and g[name].fletcher32, name
        assert g["depth"].dtype == np.float32 and g["rgb"].dtype == np.uint8
        for name, shape in (("rgb", (1, 12, 16, 3)), ("depth", (1, 12, 16))):
            assert g[name].chunks == shape, name
            assert (g[name].compression, g[name].compression_opts) == ("gzip", 4), name
            assert g[name].shuffle and g[name].fletcher32, name
    back = ds.load(path).demos[1]
    assert back.K.dtype == np.float64 and back.depth.dtype == np.float32
    assert_array_equal(back.depth, np.float32(0.5))


# ------------------------------------------------------------- exact messages of load's checks
def _load_error(path: Path) -> str:
    with pytest.raises(ValueError) as exc:
        ds.load(path)
    return str(exc.value)


def test_load_names_a_missing_file_and_one_that_is_not_hdf5(tmp_path):
    with pytest.raises(FileNotFoundError) as exc:
        ds.load(tmp_path / "missing.h5")
    assert str(exc.value) == f"expected a dataset file at {tmp_path / 'missing.h5'}, got none"
    text = tmp_path / "notes.h5"
    text.write_text("not an HDF5 file\n")
    assert _load_error(text).startswith(f"{text}: expected a keyframe_lfd HDF5 dataset, got ")


@pytest.mark.parametrize(
    ("version", "shown"),
    [
        (99, "99"),
        (2.5, "2.5"),  # not truncated to 2
        (np.bytes_(b"2"), "'2'"),  # text is no version, even the right one
        (np.bytes_(b"\xff"), "'\ufffd'"),  # undecodable bytes shown replaced
        (np.array([2]), "array([2])"),  # an array is no version either
        (True, "True"),
    ],
)
def test_load_refuses_another_format_version_and_shows_it(version, shown, tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = version
    assert _load_error(path) == (
        f"{path}: expected keyframe_lfd dataset format_version 1 or 2, got {shown}"
    )


def test_load_names_missing_groups_datasets_and_attributes(tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos/000000/K"]
    assert _load_error(path) == f"{path}: expected the dataset /demos/000000/K, got none"
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos/000001/rgb"]
        f.create_group("demos/000001/rgb")
    assert _load_error(path) == f"{path}: expected the dataset /demos/000001/rgb, got a Group"
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos/000001"]
        f["demos/000001"] = np.zeros(3)
    assert _load_error(path) == f"{path}: expected the group /demos/000001, got a Dataset"
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        del f["demos"]
    assert _load_error(path) == f"{path}: expected the group /demos, got none"
    for where, name in (
        ("/", "skill"),
        ("/", "format_version"),
        ("/demos/000001", "kind"),
    ):
        path, _ = valid_file(tmp_path)
        with h5py.File(path, "r+") as f:
            del f[where].attrs[name]
        assert _load_error(path) == f"{path}: expected the attribute {name!r} of {where}, got none"


def test_load_names_a_damaged_array(tmp_path):
    """Bytes of one chunk changed on disk: fletcher32 fails, and the dataset is named."""
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r") as f:
        offset = f["demos/000000/action_keyframes"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset : offset + 8] = bytes(255 - b for b in data[offset : offset + 8])
    path.write_bytes(bytes(data))
    assert _load_error(path).startswith(f"{path}: cannot read /demos/000000/action_keyframes: ")


@pytest.mark.parametrize(
    ("value", "loaded"),
    [(True, True), (False, False), (1, True), (0, False), (np.uint8(1), True)],
)
def test_success_is_read_from_a_boolean_or_integer_scalar(value, loaded, tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f["demos/000001"].attrs["success"] = value
    assert ds.load(path).demos[1].success is loaded


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (np.array([1, 1]), "array([1, 1])"),
        (1.0, "np.float64(1.0)"),
        (np.bytes_(b"yes"), None),
    ],
)
def test_a_success_that_is_no_flag_is_refused(value, shown, tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f["demos/000000"].attrs["success"] = value
    message = _load_error(path)
    prefix = f"{path}: expected the attribute 'success' of /demos/000000 true or false, got "
    assert message.startswith(prefix), message
    if shown is not None:
        assert message == prefix + shown


def test_the_optional_attributes_have_their_defaults(tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        for name in ("kind", "library", "n_demos"):
            del f.attrs[name]
        for name in ("reason", "action_kind", "goal_kind"):
            del f["demos/000000"].attrs[name]
    back = ds.load(path)
    assert back.kind == "" and len(back.demos) == 2
    d = back.demos[0]
    assert (d.reason, d.action_kind, d.goal_kind) == ("", "good", "good")


def test_variable_length_text_attributes_load_too(tmp_path):
    """h5py writes a str as a variable-length string (read back as str, not bytes): files
    written that way by other tools load with the same text."""
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["skill"] = "push"
        f.attrs["kind"] = "mixed"
        f["demos/000000"].attrs["reason"] = "pushed 3 cm"
    back = ds.load(path)
    assert (back.skill, back.kind, back.demos[0].reason) == (
        "push",
        "mixed",
        "pushed 3 cm",
    )


def test_a_bad_n_demos_or_layout_attribute_is_shown(tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["n_demos"] = np.bytes_(b"two")
    assert _load_error(path) == (
        f"{path}: expected the n_demos='two' demonstrations of the file's attribute in /demos, "
        "got 2"
    )
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["layout"] = np.bytes_(b"not json")
    assert _load_error(path).startswith(
        f"{path}: expected the attribute 'layout' a keyframe layout, got Expecting value"
    )


def test_a_demonstration_of_python_lists_round_trips(tmp_path):
    """Arrays given as nested lists (what a recorder may hold) are checked and saved as
    arrays."""
    demo = _demo()
    lists = dataclasses.replace(
        demo,
        action_keyframes=demo.action_keyframes.tolist(),
        ee_poses=demo.ee_poses.tolist(),
        goal_keyframes=demo.goal_keyframes.tolist(),
        object_pose=[0.55, 0.0, 0.05, 1, 0, 0, 0],
        K=[[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        T_cam=np.eye(4).tolist(),
    )
    back = ds.load(ds.save(tmp_path / "lists.h5", [lists])).demos[0]
    for name in ("action_keyframes", "ee_poses", "goal_keyframes", "object_pose", "K", "T_cam"):
        got = getattr(back, name)
        assert got.dtype == np.float64, name
        assert_array_equal(got, np.array(getattr(lists, name), dtype=float))
    with pytest.raises(ValueError) as exc:
        ds.save(tmp_path / "x.h5", [dataclasses.replace(lists, K=[["a"] * 3] * 3)])
    assert str(exc.value) == "demo 0 K: expected real numbers (float64), got dtype <U1"


def _time_attribute(obj, name: str) -> None:
    """Replace an attribute by one of HDF5's (deprecated) time type, which numpy cannot hold:
    reading it raises in h5py."""
    if name in obj.attrs:
        del obj.attrs[name]
    space = h5py.h5s.create(h5py.h5s.SCALAR)
    h5py.h5a.create(obj.id, name.encode(), h5py.h5t.UNIX_D32LE.copy(), space)


def test_an_attribute_h5py_cannot_read_is_named(tmp_path):
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        _time_attribute(f, "skill")
    assert _load_error(path) == (
        f"{path}: cannot read the attribute 'skill' of /: No NumPy equivalent for TypeTimeID exists"
    )
    # an optional one is read without the reader's checks: reported as a damaged file
    path, _ = valid_file(tmp_path)
    with h5py.File(path, "r+") as f:
        _time_attribute(f, "kind")
    assert _load_error(path) == (
        f"{path}: cannot read the file (damaged?): No NumPy equivalent for TypeTimeID exists"
    )
