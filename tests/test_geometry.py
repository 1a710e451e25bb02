"""Tests of keyframe_lfd.geometry, checked against scipy.spatial.transform.Rotation.

scipy orders quaternions [x, y, z, w]; we use MuJoCo's [w, x, y, z]. The helpers below convert.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from keyframe_lfd import geometry as g


def to_scipy(q: np.ndarray) -> Rotation:
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def from_scipy(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_poses(rng: np.random.Generator, n: int, normalised: bool = False) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    if normalised:
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    else:
        q *= rng.uniform(0.2, 3.0, size=(n, 1))  # deliberately not unit
    return np.concatenate([rng.uniform(-1, 1, size=(n, 3)), q], axis=1)


def same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float = 1e-9) -> None:
    assert np.all(g.rotation_distance(q1, q2) < atol)


# ------------------------------------------------------------------------------ validation


class TestValidation:
    def test_check_pose_accepts_and_returns_float(self) -> None:
        p = g.check_pose([0, 0, 0, 1, 0, 0, 0])
        assert p.dtype == float and p.shape == (7,)

    @pytest.mark.parametrize(
        "bad, match",
        [
            (np.zeros(6), r"expected a pose of shape \(7,\), got shape \(6,\)"),
            (np.zeros((1, 7)), r"expected a pose of shape \(7,\), got shape \(1, 7\)"),
            ([0, 0, 0, np.nan, 0, 0, 0], "expected finite values"),
            ([np.inf, 0, 0, 1, 0, 0, 0], "expected finite values"),
            ([1, 2, 3, 0, 0, 0, 0], "expected non-zero quaternions"),
            ("abc", "expected a numeric array"),
        ],
    )
    def test_check_pose_rejects(self, bad: object, match: str) -> None:
        with pytest.raises(ValueError, match=match):
            g.check_pose(bad)

    def test_check_pose_names_argument(self) -> None:
        with pytest.raises(ValueError, match="^object_pose: "):
            g.check_pose(np.zeros(3), name="object_pose")

    @pytest.mark.parametrize(
        "bad, match",
        [
            (np.zeros(7), r"expected poses of shape \(m, 7\), got shape \(7,\)"),
            (np.zeros((3, 6)), r"got shape \(3, 6\)"),
            (np.zeros((0, 7)), "expected at least 1 pose"),
            (np.array([[0, 0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0]]), "non-zero quaternion"),
            (np.array([[0, 0, np.nan, 1, 0, 0, 0]]), "finite"),
        ],
    )
    def test_check_poses_rejects(self, bad: np.ndarray, match: str) -> None:
        with pytest.raises(ValueError, match=match):
            g.check_poses(bad)

    def test_check_quaternion(self) -> None:
        assert g.check_quaternion(np.ones((2, 3, 4))).shape == (2, 3, 4)
        with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\), got shape \(3,\)"):
            g.check_quaternion([1, 0, 0])
        with pytest.raises(ValueError, match="non-zero"):
            g.check_quaternion([0, 0, 0, 0])
        with pytest.raises(ValueError, match="finite"):
            g.check_quaternion([1, np.nan, 0, 0])

    def test_functions_reject_zero_quaternions(self) -> None:
        zero_pose = np.array([0, 0, 0, 0, 0, 0, 0.0])
        for f in (g.project_pose, g.pose_to_matrix, g.invert_pose):
            with pytest.raises(ValueError, match="non-zero"):
                f(zero_pose)
        with pytest.raises(ValueError, match="object_pose"):
            g.to_object_frame(g.IDENTITY_POSE, zero_pose)
        with pytest.raises(ValueError, match="ee_pose"):
            g.to_object_frame(np.zeros((2, 2, 7)), g.IDENTITY_POSE)

    def test_matrix_to_quat_rejects_non_rotation(self) -> None:
        with pytest.raises(ValueError, match="rotation matrices"):
            g.matrix_to_quat(np.diag([1.0, 1.0, -1.0]))
        with pytest.raises(ValueError, match="rotation matrices"):
            g.matrix_to_quat(2 * np.eye(3))
        with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
            g.matrix_to_quat(np.eye(4))


# ------------------------------------------------------------------------------ quaternions


class TestQuaternions:
    def test_normalize_and_project(self, rng: np.random.Generator) -> None:
        P = random_poses(rng, 10)
        Pp = g.project_pose(P)
        assert_allclose(np.linalg.norm(Pp[:, 3:], axis=1), 1.0, atol=1e-15)
        assert_array_equal(Pp[:, :3], P[:, :3])
        # same direction (sign kept)
        assert np.all(np.sum(Pp[:, 3:] * P[:, 3:], axis=1) > 0)
        assert_allclose(g.normalize_quaternion([0, 0, 0, -2.0]), [0, 0, 0, -1.0])
        assert g.project_pose(P.reshape(2, 5, 7)).shape == (2, 5, 7)

    def test_quat_to_matrix_against_scipy(self, rng: np.random.Generator) -> None:
        q = rng.normal(size=(50, 4))
        assert_allclose(g.quat_to_matrix(q), to_scipy(q).as_matrix(), atol=1e-12)
        assert g.quat_to_matrix(q.reshape(5, 10, 4)).shape == (5, 10, 3, 3)

    def test_matrix_to_quat_against_scipy(self) -> None:
        r = Rotation.random(500, random_state=3)
        edge = Rotation.from_rotvec(
            np.pi * np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0] / np.sqrt(2)])
        )
        mats = np.concatenate([r.as_matrix(), edge.as_matrix(), np.eye(3)[None]])
        q = g.matrix_to_quat(mats)
        assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
        assert np.all(q[:, 0] >= 0)
        ref = from_scipy(Rotation.from_matrix(mats))
        ref *= np.where(np.sum(ref * q, axis=1) < 0, -1.0, 1.0)[:, None]
        assert_allclose(q, ref, atol=1e-12)
        assert_allclose(g.quat_to_matrix(q), mats, atol=1e-12)

    def test_multiply_is_matrix_product(self, rng: np.random.Generator) -> None:
        a, b = rng.normal(size=(2, 30, 4))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        ab = g.quat_multiply(a, b)
        assert_allclose(g.quat_to_matrix(ab), (to_scipy(a) * to_scipy(b)).as_matrix(), atol=1e-12)
        # broadcasting one against many
        assert g.quat_multiply(a[0], b).shape == (30, 4)
        assert_allclose(
            g.quat_multiply(a, g.quat_conjugate(a)), np.tile([1, 0, 0, 0], (30, 1)), atol=1e-12
        )

    def test_rotate_vector_against_scipy(self, rng: np.random.Generator) -> None:
        q = rng.normal(size=(20, 4))
        v = rng.normal(size=(20, 3))
        assert_allclose(g.rotate_vector(q, v), to_scipy(q).apply(v), atol=1e-12)
        assert g.rotate_vector(q[0], v).shape == (20, 3)

    def test_axis_angle_and_yaw_against_scipy(self, rng: np.random.Generator) -> None:
        axis = rng.normal(size=(10, 3))
        angle = rng.uniform(-np.pi, np.pi, size=10)
        unit = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        q = g.quat_from_axis_angle(axis, angle)
        same_rotation(q, from_scipy(Rotation.from_rotvec(unit * angle[:, None])), atol=1e-12)
        assert g.quat_from_axis_angle([0, 0, 1], 0.3).shape == (4,)
        assert g.quat_from_axis_angle([0, 0, 2], [0.1, 0.2, 0.3]).shape == (3, 4)
        with pytest.raises(ValueError, match="non-zero rotation axes"):
            g.quat_from_axis_angle([0, 0, 0], 1.0)

        yaw = rng.uniform(-np.pi + 1e-6, np.pi, size=25)
        qy = g.quat_from_yaw(yaw)
        same_rotation(qy, from_scipy(Rotation.from_euler("z", yaw[:, None])), atol=1e-12)
        assert_allclose(g.yaw_from_quat(qy), yaw, atol=1e-12)
        # yaw of a general rotation equals scipy's ZYX yaw
        qr = from_scipy(Rotation.random(25, random_state=5))
        assert_allclose(g.yaw_from_quat(qr), to_scipy(qr).as_euler("ZYX")[:, 0], atol=1e-9)

    def test_rotvec_round_trip_against_scipy(self, rng: np.random.Generator) -> None:
        v = rng.normal(size=(40, 3))
        v *= (rng.uniform(0, np.pi, size=40) / np.linalg.norm(v, axis=1))[:, None]
        v[0] = 0.0
        v[1] = [1e-10, 0, 0]
        q = g.rotvec_to_quat(v)
        same_rotation(q, from_scipy(Rotation.from_rotvec(v)), atol=1e-12)
        assert_allclose(g.quat_to_rotvec(q), v, atol=1e-12)
        assert_allclose(g.quat_to_rotvec(-q), v, atol=1e-12)  # sign-invariant

    def test_rotation_distance(self, rng: np.random.Generator) -> None:
        a = rng.normal(size=(100, 4))
        b = rng.normal(size=(100, 4))
        d = g.rotation_distance(a, b)
        assert_allclose(d, (to_scipy(a).inv() * to_scipy(b)).magnitude(), atol=1e-10)
        assert np.all((d >= 0) & (d <= np.pi))
        assert_allclose(g.rotation_distance(a, -b), d, atol=1e-14)
        assert_allclose(g.rotation_distance(b, a), d, atol=1e-14)
        assert_allclose(g.rotation_distance(a, -3 * a), 0.0, atol=1e-7)
        # exact small angles (no arccos loss of precision)
        assert_allclose(g.rotation_distance([1, 0, 0, 0], g.quat_from_yaw(1e-9)), 1e-9, rtol=1e-6)
        assert_allclose(g.rotation_distance([1, 0, 0, 0], [0, 1, 0, 0]), np.pi)

    def test_canonical(self) -> None:
        assert_allclose(g.canonical_quaternion([-2, 0, 0, 0]), [1, 0, 0, 0])
        assert_allclose(g.canonical_quaternion([0, 0, -1, 0]), [0, 0, 1, 0])
        assert_allclose(g.canonical_quaternion([[0.0, -0.6, 0.8, 0.0]]), [[0, 0.6, -0.8, 0]])


class TestSlerp:
    def test_midpoint_closed_form(self, rng: np.random.Generator) -> None:
        for _ in range(20):
            q0, q1 = rng.normal(size=(2, 4))
            q0 /= np.linalg.norm(q0)
            q1 /= np.linalg.norm(q1)
            if q0 @ q1 < 0:
                q1 = -q1
            # the midpoint of a great-circle arc is the normalised chord midpoint
            mid = (q0 + q1) / np.linalg.norm(q0 + q1)
            assert_allclose(g.slerp(q0, q1, 0.5), mid, atol=1e-12)
            # shortest path: passing -q1 gives the same rotations
            assert_allclose(g.slerp(q0, -q1, 0.5), mid, atol=1e-12)

    def test_about_a_fixed_axis(self) -> None:
        t = np.linspace(0, 1, 11)
        axis = np.array([1.0, 2.0, -0.5])
        q = g.slerp(g.IDENTITY_QUAT, g.quat_from_axis_angle(axis, 2.5), t)
        assert q.shape == (11, 4)
        assert_allclose(q, g.quat_from_axis_angle(axis, 2.5 * t), atol=1e-12)

    def test_endpoints_units_and_shapes(self, rng: np.random.Generator) -> None:
        q0 = rng.normal(size=(7, 4)) * 3
        q1 = rng.normal(size=(7, 4))
        assert_allclose(g.slerp(q0, q1, 0.0), g.normalize_quaternion(q0), atol=1e-12)
        same_rotation(g.slerp(q0, q1, 1.0), q1, atol=1e-7)
        t = rng.uniform(0, 1, size=7)
        q = g.slerp(q0, q1, t)  # row by row
        assert q.shape == (7, 4)
        assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
        # the rotation moves at a constant rate: distance from q0 is t * total
        assert_allclose(g.rotation_distance(q0, q), t * g.rotation_distance(q0, q1), atol=1e-9)

    def test_identical_and_opposite_inputs(self) -> None:
        q = g.quat_from_yaw(0.7)
        assert_allclose(g.slerp(q, q, [0.0, 0.3, 1.0]), np.tile(q, (3, 1)), atol=1e-15)
        assert_allclose(g.slerp(q, -q, 0.5), q, atol=1e-15)
        with pytest.raises(ValueError, match="finite"):
            g.slerp(q, q, np.nan)


# ------------------------------------------------------------------------------ poses


class TestPoses:
    def test_matrix_round_trip(self, rng: np.random.Generator) -> None:
        P = random_poses(rng, 20)
        T = g.pose_to_matrix(P)
        assert T.shape == (20, 4, 4)
        assert_allclose(T[:, :3, :3], to_scipy(P[:, 3:]).as_matrix(), atol=1e-12)
        assert_allclose(T[:, :3, 3], P[:, :3])
        assert_allclose(T[:, 3], np.tile([0, 0, 0, 1.0], (20, 1)))
        back = g.matrix_to_pose(T)
        assert_allclose(back[:, :3], P[:, :3], atol=1e-15)
        same_rotation(back[:, 3:], P[:, 3:])
        with pytest.raises(ValueError, match="last row"):
            g.matrix_to_pose(np.ones((4, 4)))

    def test_compose_and_invert_are_matrix_algebra(self, rng: np.random.Generator) -> None:
        A = random_poses(rng, 15)
        B = random_poses(rng, 15)
        TA, TB = g.pose_to_matrix(A), g.pose_to_matrix(B)
        assert_allclose(g.pose_to_matrix(g.compose_poses(A, B)), TA @ TB, atol=1e-12)
        assert_allclose(g.pose_to_matrix(g.invert_pose(A)), np.linalg.inv(TA), atol=1e-12)
        ident = g.compose_poses(A, g.invert_pose(A))
        assert_allclose(ident[:, :3], 0.0, atol=1e-12)
        same_rotation(ident[:, 3:], g.IDENTITY_QUAT)
        assert g.compose_poses(A[0], B).shape == (15, 7)

    def test_object_frame_round_trip(self, rng: np.random.Generator) -> None:
        ee = random_poses(rng, 12, normalised=True)
        obj = random_poses(rng, 1)[0]
        kf = g.to_object_frame(ee, obj)
        assert kf.shape == (12, 7)
        back = g.to_robot_frame(kf, obj)
        assert_allclose(back, ee, atol=1e-9)  # exact round trip, sign included
        # a single pose, and the converse round trip
        assert_allclose(g.to_robot_frame(g.to_object_frame(ee[3], obj), obj), ee[3], atol=1e-9)
        assert_allclose(g.to_object_frame(g.to_robot_frame(ee, obj), obj), ee, atol=1e-9)

    def test_object_frame_against_matrices(self, rng: np.random.Generator) -> None:
        ee = random_poses(rng, 6)
        obj = random_poses(rng, 1)[0]
        expected = np.linalg.inv(g.pose_to_matrix(obj)) @ g.pose_to_matrix(ee)
        assert_allclose(g.pose_to_matrix(g.to_object_frame(ee, obj)), expected, atol=1e-12)
        # a box translated and yawed: a point 10 cm in front of it in its own frame
        box = np.r_[0.5, 0.2, 0.1, g.quat_from_yaw(np.pi / 2)]
        kf = np.r_[0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
        robot = g.to_robot_frame(kf, box)
        assert_allclose(robot[:3], [0.5, 0.3, 0.1], atol=1e-15)
        same_rotation(robot[3:], g.quat_from_yaw(np.pi / 2))

    def test_pose_distance(self) -> None:
        a = np.r_[0, 0, 0, g.quat_from_yaw(0.0)]
        b = np.r_[3, 4, 0, g.quat_from_yaw(0.5)]
        dt, dr = g.pose_distance(a, b)
        assert_allclose([dt, dr], [5.0, 0.5])


# ------------------------------------------------------------------------------ alignment


def noisy_rotations(
    rng: np.random.Generator, n: int, centre: np.ndarray, spread_rad: float
) -> np.ndarray:
    """n unit quaternions within about spread_rad of centre, random signs not yet applied."""
    rv = rng.normal(scale=spread_rad, size=(n, 3))
    return g.quat_multiply(centre, g.rotvec_to_quat(rv))


class TestAlignment:
    def test_align_hemisphere(self, rng: np.random.Generator) -> None:
        q = rng.normal(size=(50, 4))
        ref = rng.normal(size=4)
        a = g.align_hemisphere(q, ref)
        assert np.all(a @ ref >= 0)
        assert_allclose(np.abs(a), np.abs(q))  # only signs change
        same_rotation(a, q, atol=1e-7)

    def test_quaternion_mean_against_scipy_and_sign_invariant(
        self, rng: np.random.Generator
    ) -> None:
        centre = g.normalize_quaternion([0.3, 0.9, -0.2, 0.1])
        q = noisy_rotations(rng, 40, centre, 0.4)
        signs = rng.choice([-1.0, 1.0], size=(40, 1))
        m = g.quaternion_mean(q)
        assert_allclose(g.quaternion_mean(q * signs), m, atol=1e-12)
        same_rotation(m, from_scipy(to_scipy(q).mean()), atol=1e-9)
        w = rng.uniform(0, 1, size=40)
        same_rotation(
            g.quaternion_mean(q * signs, weights=w),
            from_scipy(to_scipy(q).mean(weights=w)),
            atol=1e-9,
        )
        with pytest.raises(ValueError, match="weights"):
            g.quaternion_mean(q, weights=-w)
        with pytest.raises(ValueError, match=r"shape \(40,\)"):
            g.quaternion_mean(q, weights=w[:3])

    def test_gaussian_mean_on_flipped_copies(self, rng: np.random.Generator) -> None:
        """A Gaussian fit (mean + renormalise) gives the same rotation on flipped copies."""
        centre = g.normalize_quaternion([0.1, 0.95, 0.2, -0.1])  # gripper pointing down, say
        lengths = [4, 5, 3, 6]
        demos = []
        for m in lengths:
            pos = rng.normal(size=(m, 3))
            demos.append(np.concatenate([pos, noisy_rotations(rng, m, centre, 0.3)], axis=1))
        flipped = []
        for d in demos:
            f = d.copy()
            f[:, 3:] *= rng.choice([-1.0, 1.0], size=(len(d), 1))
            flipped.append(f)
        assert any(np.any(f[:, 3] * d[:, 3] < 0) for f, d in zip(flipped, demos, strict=True))

        def gaussian_mean(seqs: list[np.ndarray]) -> np.ndarray:
            allq = np.concatenate([s[:, 3:] for s in seqs])
            mu = allq.mean(axis=0)
            return mu / np.linalg.norm(mu)

        a = g.align_sequences(demos)
        b = g.align_sequences(flipped)
        for x, y, d in zip(a, b, demos, strict=True):
            assert x.shape == d.shape
            assert_allclose(x, y, atol=0)  # identical outputs regardless of input signs
            assert_array_equal(x[:, :3], d[:, :3])
            same_rotation(x[:, 3:], d[:, 3:], atol=1e-7)
        m_a, m_b = gaussian_mean(a), gaussian_mean(b)
        assert g.rotation_distance(m_a, m_b) < 1e-12
        assert g.rotation_distance(m_a, centre) < 0.2
        # without alignment the naive fit on the flipped copies is wrong (the test has teeth)
        assert g.rotation_distance(gaussian_mean(flipped), m_a) > 1e-3

    def test_align_sequences_does_not_modify_inputs(self, rng: np.random.Generator) -> None:
        d = [random_poses(rng, 3), random_poses(rng, 1)]
        saved = [x.copy() for x in d]
        out = g.align_sequences(d)
        for x, s, o in zip(d, saved, out, strict=True):
            assert_array_equal(x, s)
            assert o is not x

    def test_align_sequences_rejects(self) -> None:
        with pytest.raises(ValueError, match="at least one sequence"):
            g.align_sequences([])
        with pytest.raises(ValueError, match="wrap it in a list"):
            g.align_sequences(np.zeros((3, 7)))
        with pytest.raises(ValueError, match=r"sequences\[1\]"):
            g.align_sequences([np.tile(g.IDENTITY_POSE, (2, 1)), np.zeros((2, 6))])
        with pytest.raises(ValueError, match=r"sequences\[0\].*at least 1"):
            g.align_sequences([np.zeros((0, 7))])

    def test_align_to_states(self, rng: np.random.Generator) -> None:
        # two states 170 degrees apart: a single global reference cannot serve both well
        s0 = g.quat_from_yaw(0.0)
        s1 = g.quat_from_yaw(np.deg2rad(170))
        X = np.concatenate(
            [rng.normal(size=(20, 3)),
             np.concatenate([noisy_rotations(rng, 10, s0, 0.1),
                             noisy_rotations(rng, 10, s1, 0.1)])],
            axis=1,
        )  # fmt: skip
        states = np.repeat([0, 1], 10)
        X[:, 3:] *= rng.choice([-1.0, 1.0], size=(20, 1))
        A = g.align_to_states(X, np.stack([s0, s1]), states=states)
        assert np.all(A[:10, 3:] @ s0 > 0) and np.all(A[10:, 3:] @ s1 > 0)
        refs = np.stack([s0, s1])[states]
        assert_array_equal(g.align_to_states(X, refs), A)
        assert np.all(g.align_to_states(X, s0)[:, 3:] @ s0 >= 0)
        same_rotation(A[:, 3:], X[:, 3:], atol=1e-7)
        with pytest.raises(ValueError, match="indices in"):
            g.align_to_states(X, np.stack([s0, s1]), states=states + 1)
        with pytest.raises(ValueError, match=r"shape \(4,\) or \(20, 4\)"):
            g.align_to_states(X, np.stack([s0, s1]))
