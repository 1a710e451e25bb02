"""Tests of keyframe_lfd.layout: the 7-D pose is geometry's, value for value; other layouts
change frames by independent arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd import geometry
from keyframe_lfd.layout import POSE, KeyframeLayout

GRIPPER = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))
POSE_GRIPPER = KeyframeLayout(extra=("gripper",))


def random_poses(rng, m):
    q = rng.standard_normal((m, 4))
    return np.hstack([rng.uniform(-0.5, 0.5, (m, 3)), q / np.linalg.norm(q, axis=1)[:, None]])


def test_columns_of_each_layout():
    assert POSE.dim == 7 and POSE.is_pose and POSE.names == ["x", "y", "z", "qw", "qx", "qy", "qz"]
    assert GRIPPER.dim == 5 and not GRIPPER.is_pose
    assert GRIPPER.names == ["x", "y", "z", "w_goal", "gripper"]
    assert GRIPPER.quaternion is None and GRIPPER.weights == slice(3, 4)
    assert GRIPPER.extras == slice(4, 5)
    assert POSE_GRIPPER.dim == 8 and POSE_GRIPPER.quaternion == slice(3, 7)
    assert POSE_GRIPPER.extras == slice(7, 8) and POSE_GRIPPER.weights == slice(7, 7)


def test_the_pose_layout_is_geometry_bit_for_bit():
    rng = np.random.default_rng(0)
    X = random_poses(rng, 5) * np.array([1, 1, 1, 2, 2, 2, 2])  # not unit quaternions
    obj = random_poses(rng, 1)[0]
    assert_array_equal(POSE.project(X), geometry.project_pose(X))
    assert_array_equal(POSE.to_robot_frame(X, obj), geometry.to_robot_frame(X, obj))
    assert_array_equal(POSE.to_object_frame(X, obj), geometry.to_object_frame(X, obj))
    seqs = [X, -X[:3]]
    for a, b in zip(POSE.align(seqs), geometry.align_sequences(seqs), strict=True):
        assert_array_equal(a, b)


def test_two_frames_blend_the_origin_and_keep_the_extra_dimensions():
    obj = np.array([0.1, 0.6, 0.02, 1, 0, 0, 0])
    goal = np.array([0.2, 0.8, 0.13, 1, 0, 0, 0])
    X = np.array(
        [
            [0.0, 0.0, 0.05, 0.0, -1.0],  # 5 cm above the object, gripper open
            [0.01, -0.02, 0.03, 1.0, 1.0],  # beside the goal, closed
            [0.0, 0.0, 0.0, 0.25, 0.5],  # a quarter of the way from object to goal
        ]
    )
    R = GRIPPER.to_robot_frame(X, np.stack([obj, goal]))
    assert_allclose(R[0, :3], [0.1, 0.6, 0.07])
    assert_allclose(R[1, :3], [0.21, 0.78, 0.16])
    assert_allclose(R[2, :3], 0.75 * obj[:3] + 0.25 * goal[:3])
    assert_array_equal(R[:, 3:], X[:, 3:])  # weights and the gripper untouched
    back = GRIPPER.to_object_frame(R, np.stack([obj, goal]))
    assert_allclose(back, X, atol=1e-15)


def test_a_rotated_first_frame_rotates_the_position_only():
    yaw = np.pi / 2
    obj = np.array([0.5, 0.0, 0.0, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    layout = KeyframeLayout(orientation=False, extra=("gripper",))
    R = layout.to_robot_frame(np.array([[0.1, 0.0, 0.2, 0.3]]), obj)
    assert_allclose(R, [[0.5, 0.1, 0.2, 0.3]], atol=1e-15)  # x of the object is y of the robot


def test_a_blended_keyframe_takes_its_rotation_from_the_first_frame():
    """Two rotated frames: the keyframe's frame is the blended origin with the *first* frame's
    rotation, so its position turns and its orientation composes with that rotation only;
    expected values from scipy's Rotation, not from geometry."""
    from scipy.spatial.transform import Rotation

    layout = KeyframeLayout(frames=("object", "goal"))
    r_obj = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    r_goal = Rotation.from_euler("xyz", [-1.0, 0.4, -0.5])
    t_obj, t_goal = np.array([0.4, -0.1, 0.05]), np.array([0.6, 0.3, 0.2])

    def pose(t, r):
        x, y, z, w = r.as_quat()
        return np.array([*t, w, x, y, z])

    frames = np.stack([pose(t_obj, r_obj), pose(t_goal, r_goal)])
    r_kf = Rotation.from_euler("xyz", [0.5, 0.1, -0.7])
    X = np.array([[0.02, -0.03, 0.1, *pose(np.zeros(3), r_kf)[3:], w] for w in (0.0, 0.3, 1.0)])
    R = layout.to_robot_frame(X, frames)
    for row, w in zip(R, (0.0, 0.3, 1.0), strict=True):
        origin = (1 - w) * t_obj + w * t_goal
        assert_allclose(row[:3], origin + r_obj.apply(X[0, :3]), atol=1e-12)
        expected = pose(np.zeros(3), r_obj * r_kf)[3:]
        assert_allclose(abs(np.dot(row[3:7], expected)), 1.0, atol=1e-12)
        assert row[7] == w
    assert_allclose(layout.to_object_frame(R, frames), X, atol=1e-12)


def test_a_pose_with_extra_dimensions_composes_like_a_pose():
    rng = np.random.default_rng(1)
    P = random_poses(rng, 4)
    obj = random_poses(rng, 1)[0]
    X = np.hstack([P, rng.uniform(-1, 1, (4, 1))])
    R = POSE_GRIPPER.to_robot_frame(X, obj)
    assert_allclose(R[:, :7], geometry.to_robot_frame(P, obj))
    assert_array_equal(R[:, 7], X[:, 7])
    # only the quaternions are aligned and projected; the gripper is no quaternion part
    aligned = POSE_GRIPPER.align([X, -X])
    assert_array_equal(aligned[1][:, 7], -X[:, 7])
    assert_allclose(aligned[1][:, :7], geometry.align_sequences([P, -P])[1])
    scaled = X.copy()
    scaled[:, 3:7] *= 3.0
    assert_allclose(POSE_GRIPPER.project(scaled), X)


def test_no_orientation_is_never_normalised_nor_aligned():
    X = np.array([[0.1, 0.2, 0.3, 0.9, -0.5]])
    assert_array_equal(GRIPPER.project(X), X)
    assert_array_equal(GRIPPER.align([X, -X])[1], -X)
    assert GRIPPER.quaternions(X).shape == (1, 0)


@pytest.mark.parametrize(
    "X, match",
    [
        (np.zeros((2, 7)), r"shape \(m, 5\) \(x, y, z, w_goal, gripper\)"),
        (np.zeros((0, 5)), "at least 1 keyframe"),
        (np.array([[0, 0, 0, 0, np.nan]]), "finite"),
    ],
)
def test_check_names_what_was_expected(X, match):
    with pytest.raises(ValueError, match=match):
        GRIPPER.check(X)


def test_check_frames_wants_one_pose_per_frame():
    good = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (2, 1))
    assert_array_equal(GRIPPER.check_frames(good), good)
    with pytest.raises(ValueError, match=r"frames \['object', 'goal'\], shape \(2, 7\)"):
        GRIPPER.check_frames(good[0])
    bad = good.copy()
    bad[1, 3:] = 0.0
    with pytest.raises(ValueError, match=r"\[1\] \(goal\).*non-zero quaternion"):
        GRIPPER.check_frames(bad)


def test_round_trip_through_a_dict_and_the_default():
    for layout in (POSE, GRIPPER, POSE_GRIPPER):
        assert KeyframeLayout.from_dict(layout.to_dict()) == layout
    assert KeyframeLayout.from_dict(None) == POSE


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"frames": ()}, "at least the object's frame"),
        ({"extra": ("x",)}, "distinct column names"),
        ({"extra": ["gripper"]}, "tuple of non-empty names"),
        ({"orientation": 1}, "true or false"),
    ],
)
def test_bad_layouts_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KeyframeLayout(**kwargs)


# ------------------------------------------------------------------ error messages and names
def test_check_names_the_input_x_by_default_and_the_given_name_otherwise():
    """Every message starts with the name of what was checked: ``X`` unless told."""
    with pytest.raises(ValueError) as excinfo:
        GRIPPER.check(np.zeros((2, 7)))
    assert str(excinfo.value) == (
        "X: expected keyframes of shape (m, 5) (x, y, z, w_goal, gripper), got shape (2, 7)"
    )
    with pytest.raises(ValueError, match=r"^kf: expected a numeric array, got str \("):
        GRIPPER.check("abc", name="kf")
    with pytest.raises(ValueError) as excinfo:
        GRIPPER.check(np.zeros((1, 5)), min_length=2)
    assert str(excinfo.value) == "X: expected at least 2 keyframe(s), got 1"
    with pytest.raises(ValueError, match=r"^kf: expected finite values, got 1 non-finite entry"):
        GRIPPER.check([[0, 0, 0, 0, np.nan]], name="kf")


def test_check_of_a_pose_with_a_gripper_tests_the_quaternion_columns_only():
    """The quaternion is columns 3:7: (1, 0, 0, 0) is fine although qx, qy, qz are 0, and a zero
    quaternion is refused although the gripper column after it is not 0."""
    X = [[0.1, 0.2, 0.3, 1, 0, 0, 0, 0], [0.0, 0.0, 0.0, 0, 0, 0, 1, 1]]
    out = POSE_GRIPPER.check(X)
    assert out.dtype == np.float64
    assert_array_equal(out, np.array(X, dtype=float))
    zero_quat = [[0.1, 0.2, 0.3, 0, 0, 0, 0, 1.0]]
    with pytest.raises(ValueError) as excinfo:
        POSE_GRIPPER.check(zero_quat, name="kf")
    assert str(excinfo.value) == (
        "kf: expected non-zero quaternions, got 1 with norm < 1e-12 (first at index (0,))"
    )
    with pytest.raises(ValueError, match=r"^X: expected non-zero quaternions"):
        POSE_GRIPPER.check(zero_quat)


def test_check_of_the_pose_layout_passes_its_name_and_minimum_on():
    X = [[0.1, 0.2, 0.3, 1, 0, 0, 0]]
    out = POSE.check(X)
    assert out.dtype == np.float64
    assert_array_equal(out, np.array(X, dtype=float))
    with pytest.raises(ValueError) as excinfo:
        POSE.check(X, "kf", 2)
    assert str(excinfo.value) == "kf: expected at least 2 pose(s), got 1 (shape (1, 7))"
    with pytest.raises(ValueError) as excinfo:
        POSE.check(X, min_length=2)
    assert str(excinfo.value) == "X: expected at least 2 pose(s), got 1 (shape (1, 7))"
    with pytest.raises(ValueError, match=r"^kf: expected non-zero quaternions"):
        POSE.check([[0.1, 0.2, 0.3, 0, 0, 0, 0]], "kf")


def test_check_frames_names_the_object_pose_by_default():
    one = [0.1, 0.2, 0.3, 1, 0, 0, 0]
    out = POSE.check_frames(one)
    assert out.dtype == np.float64
    assert_array_equal(out, np.array(one, dtype=float))
    with pytest.raises(ValueError) as excinfo:
        POSE.check_frames([1.0, 2.0])
    assert str(excinfo.value) == "object_pose: expected a pose of shape (7,), got shape (2,)"
    with pytest.raises(ValueError) as excinfo:
        POSE.check_frames([0.0] * 7, "goal_pose")
    assert str(excinfo.value) == "goal_pose: expected non-zero quaternions, got 1 with norm < 1e-12"
    with pytest.raises(ValueError) as excinfo:
        GRIPPER.check_frames(one)
    assert str(excinfo.value) == (
        "object_pose: expected the poses of the frames ['object', 'goal'], shape (2, 7), "
        "got shape (7,)"
    )
    with pytest.raises(ValueError, match=r"^frames: expected a numeric array, got list \("):
        GRIPPER.check_frames([["a"] * 7] * 2, "frames")


def test_an_empty_list_of_sequences_is_refused_by_every_layout():
    for layout in (POSE, GRIPPER, POSE_GRIPPER):
        with pytest.raises(ValueError) as excinfo:
            layout.align([])
        assert str(excinfo.value) == "sequences: expected at least one sequence, got none"


def test_bad_layouts_are_refused_with_exact_messages():
    with pytest.raises(ValueError) as excinfo:
        KeyframeLayout(frames=())
    assert str(excinfo.value) == "frames: expected at least the object's frame, got none"
    # a name must be a string *and* non-empty
    for extra in (("",), ("gripper", 1)):
        with pytest.raises(ValueError) as excinfo:
            KeyframeLayout(extra=extra)
        assert str(excinfo.value) == f"extra: expected a tuple of non-empty names, got {extra!r}"
    with pytest.raises(ValueError, match=r"^frames: expected a tuple of non-empty names"):
        KeyframeLayout(frames=("object", ""))


def test_from_dict_fills_in_the_pose_defaults_and_names_a_non_object():
    """A dict without a key takes the pose's value: orientation, the object's frame, no extra."""
    assert KeyframeLayout.from_dict({}) == POSE
    empty = KeyframeLayout.from_dict({})
    assert empty.orientation is True and empty.frames == ("object",) and empty.extra == ()
    assert KeyframeLayout.from_dict({"extra": ["gripper"]}) == POSE_GRIPPER
    assert KeyframeLayout.from_dict({"orientation": False}).frames == ("object",)
    with pytest.raises(ValueError) as excinfo:
        KeyframeLayout.from_dict([("orientation", True)])
    assert str(excinfo.value) == "layout: expected a JSON object, got list"


# ------------------------------------------------------------ operations: dtypes and shapes
def test_operations_return_floats_for_integer_input():
    """Integer keyframes (e.g. whole millimetres) come back as floats, as check gives them."""
    X = np.array([[1, 2, 3, 2, 0, 0, 0, 1], [1, 2, 3, 0, 0, 0, -3, 0]])
    P = POSE_GRIPPER.project(X)
    assert P.dtype == np.float64
    assert_allclose(P, [[1, 2, 3, 1, 0, 0, 0, 1], [1, 2, 3, 0, 0, 0, -1, 0]])
    G = np.array([[1, 2, 3, 1, 0]])
    assert GRIPPER.project(G).dtype == np.float64
    for layout, seqs in ((GRIPPER, [G, -G]), (POSE_GRIPPER, [X, -X])):
        for a, s in zip(layout.align(seqs), seqs, strict=True):
            assert a.dtype == np.float64
            assert_array_equal(np.abs(a), np.abs(s))
    assert POSE_GRIPPER.quaternions(X).dtype == np.float64
    assert GRIPPER.quaternions(G).dtype == np.float64


def test_the_frame_changes_convert_their_input_as_check_does():
    """Keyframes and frames that check / check_frames accept (here numeric strings, as read
    from a text file) give the same robot-frame keyframes as their float values."""
    obj = [0.1, 0.6, 0.02, 1, 0, 0, 0]
    goal = [0.2, 0.8, 0.13, 1, 0, 0, 0]
    frames = np.array([obj, goal])
    X = np.array([[0.0, 0.0, 0.05, 0.25, -1.0]])
    expected = [[0.125, 0.65, 0.0975, 0.25, -1.0]]  # 0.75 obj + 0.25 goal, 5 cm up
    as_text = X.astype(str)
    frames_text = frames.astype(str)
    assert_allclose(GRIPPER.to_robot_frame(as_text, frames), expected, atol=1e-15)
    assert_allclose(GRIPPER.to_robot_frame(X, frames_text), expected, atol=1e-15)
    back = np.array(expected)
    assert_allclose(GRIPPER.to_object_frame(back.astype(str), frames), X, atol=1e-15)
    assert_allclose(GRIPPER.to_object_frame(back, frames_text), X, atol=1e-15)


def test_project_normalises_each_quaternion_by_its_own_norm():
    """Rows of different norms, a single keyframe (D,) and a batch (k, m, D)."""
    X = np.array(
        [[0.1, 0.2, 0.3, 0.0, 2.0, 0.0, 0.0, 0.7], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0]]
    )
    unit = np.array(
        [[0.1, 0.2, 0.3, 0.0, 1.0, 0.0, 0.0, 0.7], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]]
    )
    assert_allclose(POSE_GRIPPER.project(X), unit)
    assert_allclose(POSE_GRIPPER.project(X[0]), unit[0])
    batch = np.stack([X, X[::-1], 3 * X])
    expected = np.stack([unit, unit[::-1], unit])
    expected[2, :, [0, 1, 2, 7]] *= 3  # positions and the gripper scale, the quaternion not
    assert_allclose(POSE_GRIPPER.project(batch), expected)


def test_quaternions_are_the_columns_after_the_position():
    X = np.arange(16.0).reshape(2, 8)
    assert_array_equal(POSE_GRIPPER.quaternions(X), [[3, 4, 5, 6], [11, 12, 13, 14]])
    assert_array_equal(POSE.quaternions(X[:, :7]), [[3, 4, 5, 6], [11, 12, 13, 14]])
    assert GRIPPER.quaternions(X[:, :5]).shape == (2, 0)
