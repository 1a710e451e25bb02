"""Tests of the HDF5 demonstration format: round trips, atomic writes, and files damaged in
every way hypothesis can think of, which must fail at load naming the file and the field."""

from __future__ import annotations

import dataclasses
import functools
import os
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from keyframe_lfd import dataset as ds
from keyframe_lfd.layout import POSE, KeyframeLayout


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
        for name in (
            "action_keyframes",
            "ee_poses",
            "goal_keyframes",
            "object_pose",
            "rgb",
            "depth",
            "K",
            "T_cam",
        ):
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
FIELDS = ("action_keyframes", "ee_poses", "goal_keyframes", "object_pose", "rgb", "depth", "K")
FIELDS += ("T_cam",)
REQUIRED_ATTRS = {"/": ("format_version", "skill"), "demo": ("skill", "kind", "success")}
OPTIONAL_ATTRS = {"/": ("kind", "library", "n_demos"), "demo": ("reason", "action_kind")}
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
