"""Tests of keyframe_lfd.trajectory: checked by finite differences and scipy, not by its own
formulas."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from keyframe_lfd.trajectory import (
    PEAK_SPEED_FACTOR,
    QuinticTrajectory,
    allocate_times,
    min_jerk_scaling,
)

V_MAX, W_MAX = 0.25, 1.0


def R(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def quat(r: Rotation) -> np.ndarray:
    return r.as_quat(scalar_first=True)


def angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle between quaternions, by scipy."""
    return (R(q1).inv() * R(q2)).magnitude()


def skill_keyframes() -> np.ndarray:
    """A close-the-box-like skill: approach, descend, push (with a turn), retreat.

    Includes a quaternion given with the opposite sign and a repeated keyframe.
    """
    down = quat(Rotation.from_rotvec([np.pi, 0.0, 0.0]))  # gripper pointing down
    q1 = quat(Rotation.from_euler("z", 0.4) * R(down))
    q2 = quat(Rotation.from_rotvec([0.0, 0.8, 0.0]) * R(q1))
    return np.array(
        [
            [0.40, 0.00, 0.40, *down],
            [0.55, 0.10, 0.25, *q1],
            [0.55, 0.10, 0.15, *(-q1)],  # same rotation, other sign: must not spin around
            [0.60, -0.05, 0.15, *q2],
            [0.60, -0.05, 0.15, *q2],  # repeated keyframe: the robot waits
            [0.40, 0.00, 0.45, *down],
        ]
    )


@pytest.fixture(scope="module")
def traj() -> QuinticTrajectory:
    return QuinticTrajectory.fit(skill_keyframes(), max_linear_speed=V_MAX, max_angular_speed=W_MAX)


class TestScaling:
    def test_min_jerk_boundary_values_and_peak_speed(self) -> None:
        assert_array_equal(min_jerk_scaling([0.0, 1.0]), [0.0, 1.0])
        assert_array_equal(min_jerk_scaling([-1.0, 2.0]), [0.0, 1.0])  # held outside [0, 1]
        tau = np.linspace(0, 1, 200001)
        s = min_jerk_scaling(tau)
        assert np.all(np.diff(s) >= 0)  # monotone: no overshoot
        ds = np.gradient(s, tau)
        dds = np.gradient(ds, tau)
        assert_allclose(ds.max(), PEAK_SPEED_FACTOR, rtol=1e-6)  # 15/8 at tau = 1/2
        # at rest at both ends: zero velocity and acceleration
        assert abs(ds[0]) < 1e-6 and abs(ds[-1]) < 1e-6
        assert abs(dds[1]) < 1e-3 and abs(dds[-2]) < 1e-3


class TestAllocateTimes:
    def test_formula_and_minimum(self) -> None:
        X = skill_keyframes()
        t = allocate_times(X, max_linear_speed=0.2, max_angular_speed=0.5, min_segment_time=0.3)
        assert t.shape == (6,) and t[0] == 0.0 and np.all(np.diff(t) > 0)
        d = np.linalg.norm(np.diff(X[:, :3], axis=0), axis=1)
        th = angle(X[:-1, 3:], X[1:, 3:])
        expected = np.maximum.reduce([15 / 8 * d / 0.2, 15 / 8 * th / 0.5, np.full(5, 0.3)])
        assert_allclose(np.diff(t), expected, rtol=1e-12)
        assert_allclose(np.diff(t)[3], 0.3)  # the repeated keyframe waits min_segment_time

    def test_pure_rotation_segment(self) -> None:
        turned = quat(Rotation.from_euler("z", -1.5))
        X = np.array([[0, 0, 0, 1, 0, 0, 0], [0, 0, 0, *turned]], float)
        assert_allclose(allocate_times(X, max_angular_speed=0.5), [0.0, 15 / 8 * 1.5 / 0.5])

    def test_single_keyframe(self) -> None:
        assert_array_equal(allocate_times(np.array([[0, 0, 0, 1, 0, 0, 0]], float)), [0.0])

    @pytest.mark.parametrize(
        "kw, match",
        [
            ({"max_linear_speed": 0.0}, "max_linear_speed: expected a finite number > 0"),
            ({"max_angular_speed": -1.0}, "max_angular_speed"),
            ({"min_segment_time": 0.0}, "min_segment_time"),
            ({"max_linear_speed": np.nan}, "max_linear_speed"),
        ],
    )
    def test_rejects_bad_limits(self, kw: dict[str, float], match: str) -> None:
        with pytest.raises(ValueError, match=match):
            allocate_times(skill_keyframes(), **kw)


class TestQuinticTrajectory:
    def test_passes_through_keyframes(self, traj: QuinticTrajectory) -> None:
        X = skill_keyframes()
        P = traj.poses(traj.times)
        assert_allclose(P[:, :3], X[:, :3], atol=1e-15)
        assert np.all(angle(P[:, 3:], X[:, 3:]) < 1e-12)
        assert traj.times[0] == 0.0 and traj.duration == traj.times[-1]
        # stored keyframes are the inputs, signs made continuous
        assert_allclose(traj.keyframes[2, 3:], -X[2, 3:])
        assert np.all(np.sum(traj.keyframes[1:, 3:] * traj.keyframes[:-1, 3:], axis=1) >= 0)

    def test_unit_quaternions_everywhere(self, traj: QuinticTrajectory) -> None:
        t = np.linspace(-1.0, traj.duration + 1.0, 20001)
        P = traj.poses(t)
        assert P.shape == (20001, 7)
        assert_allclose(np.linalg.norm(P[:, 3:], axis=1), 1.0, atol=1e-14)
        assert np.all(np.isfinite(P))

    def test_rest_at_every_keyframe(self, traj: QuinticTrajectory) -> None:
        """Velocity and acceleration vanish at keyframes (finite differences of poses)."""
        h = 1e-3
        inner = traj.times[1:-1]
        # central differences at interior keyframes: v = O(h^2 jerk), a = O(h^2 snap)
        p0, pp, pm = traj.poses(inner), traj.poses(inner + h), traj.poses(inner - h)
        v = (pp[:, :3] - pm[:, :3]) / (2 * h)
        a = (pp[:, :3] - 2 * p0[:, :3] + pm[:, :3]) / h**2
        assert np.abs(v).max() < 1e-5 and np.abs(a).max() < 1e-2
        w_plus = angle(p0[:, 3:], pp[:, 3:]) / h
        w_minus = angle(p0[:, 3:], pm[:, 3:]) / h
        # displacement grows like h^3 (not h or h^2): rest with zero acceleration
        assert np.max(w_plus + w_minus) < 1e-4
        # ends: one-sided differences
        ends = traj.poses([0.0, h, 2 * h, traj.duration - 2 * h, traj.duration - h, traj.duration])
        for a0, a1, a2 in ((0, 1, 2), (5, 4, 3)):
            dv = (ends[a1, :3] - ends[a0, :3]) / h
            da = (ends[a2, :3] - 2 * ends[a1, :3] + ends[a0, :3]) / h**2
            assert np.abs(dv).max() < 1e-5 and np.abs(da).max() < 1e-1

    def test_orientation_is_scipys_slerp_of_the_time_scaling(self, traj: QuinticTrajectory):
        from scipy.spatial.transform import Slerp

        X = traj.keyframes
        for k in range(len(X) - 1):
            tau = np.linspace(0, 1, 51)
            t = traj.times[k] + tau * (traj.times[k + 1] - traj.times[k])
            expected = Slerp([0.0, 1.0], R(X[k : k + 2, 3:]))(min_jerk_scaling(tau))
            assert np.all(angle(traj.poses(t)[:, 3:], quat(expected)) < 1e-9)

    def test_speed_limits_hold_and_bind(self, traj: QuinticTrajectory) -> None:
        """Finite-difference speeds over a 1 kHz sampling stay within the limits."""
        t, P = traj.sample(1000.0)
        dt = np.diff(t)
        lin = np.linalg.norm(np.diff(P[:, :3], axis=0), axis=1) / dt
        ang = angle(P[:-1, 3:], P[1:, 3:]) / dt
        assert lin.max() <= V_MAX * (1 + 1e-9)
        assert ang.max() <= W_MAX * (1 + 1e-9)
        # the allocation is tight: the binding limit is reached (to the sampling's resolution)
        assert max(lin.max() / V_MAX, ang.max() / W_MAX) > 0.999

    def test_no_overshoot(self, traj: QuinticTrajectory) -> None:
        X = traj.keyframes
        for k in range(len(X) - 1):
            t = np.linspace(traj.times[k], traj.times[k + 1], 501)
            P = traj.poses(t)
            lo = np.minimum(X[k, :3], X[k + 1, :3]) - 1e-15
            hi = np.maximum(X[k, :3], X[k + 1, :3]) + 1e-15
            assert np.all((P[:, :3] >= lo) & (P[:, :3] <= hi))
            # orientation moves monotonically along the shortest arc
            d = angle(X[k, 3:], P[:, 3:])
            assert np.all(np.diff(d) >= -1e-12)
            assert_allclose(d.max(), angle(X[k, 3:], X[k + 1, 3:]), atol=1e-9)

    def test_sign_flipped_keyframe_takes_short_path(self, traj: QuinticTrajectory) -> None:
        # keyframes 1 and 2 are the same rotation given with opposite signs: no rotation at all
        t = np.linspace(traj.times[1], traj.times[2], 101)
        d = angle(traj.keyframes[1, 3:], traj.poses(t)[:, 3:])
        assert d.max() < 1e-7

    def test_sample(self, traj: QuinticTrajectory) -> None:
        rate = 50.0
        t, P = traj.sample(rate)
        assert t.ndim == 1 and P.shape == (len(t), 7)
        assert t[0] == 0.0 and t[-1] == traj.times[-1]
        assert_array_equal(P[-1], traj.keyframes[-1])  # the last keyframe, exactly
        assert_array_equal(P[0], traj.keyframes[0])
        assert np.all(np.diff(t) > 0) and np.all(np.diff(t) <= 1 / rate + 1e-12)
        assert_allclose(np.diff(t)[:-1], 1 / rate, rtol=1e-9)
        idx = traj.keyframe_sample_indices(rate)
        assert idx.shape == (traj.n_keyframes,) and idx[0] == 0 and idx[-1] == len(t) - 1
        assert np.all(np.diff(idx) >= 0)
        assert np.all(t[idx] >= traj.times - 1e-9)
        assert np.all(t[idx] - traj.times < 1 / rate + 1e-9)
        # at rest around keyframes, so the sample at each keyframe index is (almost) the keyframe
        dpos = np.linalg.norm(P[idx, :3] - traj.keyframes[:, :3], axis=1)
        drot = angle(P[idx, 3:], traj.keyframes[:, 3:])
        assert dpos.max() < 1e-4 and drot.max() < 1e-3

    def test_sample_rate_not_dividing_duration(self) -> None:
        X = np.array([[0, 0, 0, 1, 0, 0, 0], [0.1, 0, 0, 1, 0, 0, 0]], float)
        tr = QuinticTrajectory.fit(X, times=[0.0, 1.0])
        t, P = tr.sample(3.0)
        assert_allclose(t, [0, 1 / 3, 2 / 3, 1.0])
        t, P = tr.sample(0.7)  # coarser than the trajectory
        assert_allclose(t, [0.0, 1.0])
        assert_array_equal(P[-1], X[-1])

    def test_explicit_times_and_hold_outside(self) -> None:
        X = skill_keyframes()[:3]
        tr = QuinticTrajectory.fit(X, times=[1.0, 2.0, 4.0])
        assert tr.duration == 3.0
        assert_allclose(tr.poses([0.0, 1.0])[:, :3], X[[0, 0], :3])
        assert_allclose(tr.poses(10.0)[0, :3], X[2, :3])
        # midpoint of a rest-to-rest segment is the midpoint of the straight line (s(1/2) = 1/2)
        assert_allclose(tr.poses(1.5)[0, :3], X[:2, :3].mean(axis=0), atol=1e-15)
        t, _ = tr.sample(10)
        assert t[0] == 1.0 and t[-1] == 4.0

    def test_single_keyframe_is_constant(self) -> None:
        X = np.array([[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 2.0]])
        tr = QuinticTrajectory.fit(X)
        assert tr.duration == 0.0 and tr.times.shape == (1,)
        assert_allclose(tr.poses([0.0, 5.0]), [[0.1, 0.2, 0.3, 0, 0, 0, 1.0]] * 2)
        t, P = tr.sample(100.0)
        assert_array_equal(t, [0.0])
        assert P.shape == (1, 7)
        assert_array_equal(tr.keyframe_sample_indices(100.0), [0])

    def test_immutable(self, traj: QuinticTrajectory) -> None:
        with pytest.raises(AttributeError):
            traj.times = np.zeros(6)  # type: ignore[misc]
        with pytest.raises(ValueError):
            traj.keyframes[0, 0] = 1.0

    @pytest.mark.parametrize(
        "X, match",
        [
            (np.zeros(7), r"expected poses of shape \(m, 7\), got shape \(7,\)"),
            (np.zeros((3, 6)), r"got shape \(3, 6\)"),
            (np.zeros((0, 7)), "at least 1"),
            (np.array([[0, 0, 0, 1, 0, 0, 0], [np.nan, 0, 0, 1, 0, 0, 0]]), "finite"),
            (np.array([[0, 0, 0, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0, 0]]), "non-zero quaternion"),
        ],
    )
    def test_rejects_bad_keyframes(self, X: np.ndarray, match: str) -> None:
        with pytest.raises(ValueError, match=match):
            QuinticTrajectory.fit(X)
        with pytest.raises(ValueError, match=match):
            allocate_times(X)

    @pytest.mark.parametrize(
        "times, match",
        [
            ([0.0, 1.0], r"expected shape \(3,\)"),
            ([0.0, 1.0, 1.0], "strictly increasing"),
            ([0.0, 2.0, 1.0], "strictly increasing"),
            ([0.0, np.inf, 3.0], "finite"),
        ],
    )
    def test_rejects_bad_times(self, times: list[float], match: str) -> None:
        with pytest.raises(ValueError, match=match):
            QuinticTrajectory.fit(skill_keyframes()[:3], times=times)

    def test_rejects_times_with_limits_and_bad_queries(self, traj: QuinticTrajectory) -> None:
        with pytest.raises(ValueError, match="either times or speed limits"):
            QuinticTrajectory.fit(skill_keyframes()[:2], times=[0, 1], max_linear_speed=1.0)
        with pytest.raises(ValueError, match="unknown limit"):
            QuinticTrajectory.fit(skill_keyframes()[:2], max_speed=1.0)
        with pytest.raises(ValueError, match="rate_hz"):
            traj.sample(0.0)
        with pytest.raises(ValueError, match="finite"):
            traj.poses([np.nan])
        with pytest.raises(ValueError, match=r"shape \(T,\)"):
            traj.poses(np.zeros((2, 2)))


# ---------------------------------------------------------------------------------------------
# contract details: default limits, exact messages, signs, dtypes, exact holds
# (each test builds its own trajectory, so that it is credited with the code it runs)
# ---------------------------------------------------------------------------------------------

#: a unit quaternion whose float normalisation is not exactly idempotent (|q| != 1.0 after it):
#: re-normalising it, as slerp does, moves it by an ulp
Q_ROUGH = np.array([0.13, -0.13, 0.64, 0.1])


def rough_keyframes() -> np.ndarray:
    """Three keyframes whose end quaternions are Q_ROUGH and whose last segment has
    ``a + (b - a) != b`` in floating point (so only an explicit hold returns ``b`` exactly)."""
    return np.array(
        [
            [0.40, 0.00, 0.40, *Q_ROUGH],
            [0.55, 0.10, 0.15, 1.0, 0.0, 0.0, 0.0],
            [0.60, -0.05, 0.15, *Q_ROUGH],
        ]
    )


class TestContract:
    def test_default_limits_are_quarter_metre_per_second_one_radian_per_second_and_0_2_s(
        self,
    ) -> None:
        """Each default binds on one segment: 0.1 m at 0.25 m/s, 0.8 rad at 1 rad/s, and a
        1 mm step that the 0.2 s minimum outlasts (hand arithmetic with the 15/8 peak)."""
        turned = quat(Rotation.from_euler("x", 0.8))
        X = np.array(
            [
                [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0, *turned],
                [0.1, 0.0, 0.001, *turned],
            ]
        )
        expected = np.cumsum([0.0, 15 / 8 * 0.1 / 0.25, 15 / 8 * 0.8 / 1.0, 0.2])
        assert_allclose(allocate_times(X), expected, rtol=1e-12)
        assert_allclose(QuinticTrajectory.fit(X).times, expected, rtol=1e-12)

    @pytest.mark.parametrize(
        "kw, message",
        [
            ({"max_linear_speed": 0.0}, "max_linear_speed: expected a finite number > 0, got 0.0"),
            (
                {"max_angular_speed": -1.0},
                "max_angular_speed: expected a finite number > 0, got -1.0",
            ),
            ({"min_segment_time": 0}, "min_segment_time: expected a finite number > 0, got 0"),
            (
                {"max_linear_speed": np.inf},
                "max_linear_speed: expected a finite number > 0, got inf",
            ),
        ],
    )
    def test_a_bad_limit_is_named_in_the_message(self, kw: dict[str, float], message: str) -> None:
        with pytest.raises(ValueError) as excinfo:
            allocate_times(skill_keyframes(), **kw)
        assert str(excinfo.value) == message
        with pytest.raises(ValueError) as excinfo:
            QuinticTrajectory.fit(skill_keyframes(), **kw)
        assert str(excinfo.value) == message

    def test_a_bad_rate_is_named_in_the_message(self) -> None:
        tr = QuinticTrajectory.fit(skill_keyframes()[:2], times=[0.0, 1.0])
        for call in (tr.sample, tr.sample_times, tr.keyframe_sample_indices):
            with pytest.raises(ValueError) as excinfo:
                call(-5.0)
            assert str(excinfo.value) == "rate_hz: expected a finite number > 0, got -5.0"

    @pytest.mark.parametrize(
        "X, pattern",
        [
            (np.zeros(7), r"^keyframes: expected poses of shape \(m, 7\), got shape \(7,\)$"),
            (np.zeros((0, 7)), r"^keyframes: expected at least 1 pose\(s\), got 0"),
            (np.array([[0, 0, 0, 1, 0, 0, 0], [0, np.inf, 0, 1, 0, 0, 0]]), r"^keyframes: "),
        ],
    )
    def test_bad_keyframes_are_called_keyframes_in_the_message(
        self, X: np.ndarray, pattern: str
    ) -> None:
        with pytest.raises(ValueError, match=pattern):
            QuinticTrajectory.fit(X)
        with pytest.raises(ValueError, match=pattern):
            QuinticTrajectory.fit(X, times=np.arange(len(X), dtype=float))
        with pytest.raises(ValueError, match=pattern):
            allocate_times(X)

    @pytest.mark.parametrize(
        "n, times, message",
        [
            # integer times are converted: the message shows floats
            (3, [0, 2, 1], "got times[1] = 2.0 >= times[2] = 1.0"),
            # the first offending pair is named, not the first short or shrinking interval
            (3, [0.0, 0.5, 0.5], "got times[1] = 0.5 >= times[2] = 0.5"),
            (4, [0.0, 0.5, 0.4, 0.3], "got times[1] = 0.5 >= times[2] = 0.4"),
            # two keyframes are checked too
            (2, [1.0, 1.0], "got times[0] = 1.0 >= times[1] = 1.0"),
        ],
    )
    def test_non_increasing_times_name_the_first_offending_pair(
        self, n: int, times: list[float], message: str
    ) -> None:
        with pytest.raises(ValueError) as excinfo:
            QuinticTrajectory.fit(skill_keyframes()[:n], times=times)
        assert str(excinfo.value) == "times: expected strictly increasing times, " + message

    def test_non_numeric_times_raise_a_value_error_naming_the_shape(self) -> None:
        with pytest.raises(ValueError, match=r"^times: expected a numeric array of shape \(3,\), "):
            QuinticTrajectory.fit(skill_keyframes()[:3], times=["a", "b", "c"])

    def test_a_single_time_is_valid_for_a_single_keyframe(self) -> None:
        tr = QuinticTrajectory.fit(skill_keyframes()[:1], times=[2.5])
        assert_array_equal(tr.times, [2.5])
        assert tr.duration == 0.0

    @pytest.mark.parametrize(
        "signs, expected",
        [
            ([1, -1], [1, 1]),  # the second follows the first, which keeps its sign
            ([-1, 1], [-1, -1]),
            ([1, -1, -1], [1, 1, 1]),  # each follows its (already flipped) predecessor
            ([1, -1, 1, -1], [1, 1, 1, 1]),
        ],
    )
    def test_quaternion_signs_follow_the_first_keyframe(
        self, signs: list[int], expected: list[int]
    ) -> None:
        q = np.array([0.5, 0.5, 0.5, 0.5])  # exactly unit: stored values are exact
        X = np.array([[0.1 * k, 0.0, 0.0, *(s * q)] for k, s in enumerate(signs)])
        tr = QuinticTrajectory.fit(X)
        assert_array_equal(tr.keyframes[:, 3:], np.outer(expected, q))
        assert_array_equal(tr.keyframes[:, :3], X[:, :3])
        # the commanded pose at each keyframe time is the stored keyframe, sign included
        assert_array_equal(tr.poses(tr.times), tr.keyframes)

    def test_a_quaternion_orthogonal_to_its_predecessor_keeps_its_sign(self) -> None:
        """A dot of exactly 0 (a half-turn apart) is already non-negative: no flip."""
        qa = np.array([0.5, 0.5, 0.5, 0.5])
        qb = np.array([0.5, -0.5, 0.5, -0.5])
        assert qa @ qb == 0.0
        X = np.array([[0.0, 0.0, 0.0, *qa], [0.1, 0.0, 0.0, *qb]])
        tr = QuinticTrajectory.fit(X)
        assert_array_equal(tr.keyframes, X)
        assert_array_equal(tr.poses(tr.times[-1]), X[-1:])

    def test_the_arrays_are_read_only_floats_even_from_integer_input(self) -> None:
        X = np.array([[0, 0, 0, 1, 0, 0, 0], [1, 0, 0, 0, 1, 0, 0]])
        for tr in (
            QuinticTrajectory(keyframes=X, times=np.array([0, 2])),
            QuinticTrajectory.fit(X, times=[0, 2]),
            QuinticTrajectory.fit(X),
        ):
            for a in (tr.keyframes, tr.times):
                assert isinstance(a, np.ndarray) and a.dtype == np.float64
                assert not a.flags.writeable
                with pytest.raises(ValueError, match="read-only"):
                    a[0] = 3.0
        assert_array_equal(QuinticTrajectory(keyframes=X, times=np.array([0, 2])).times, [0, 2])

    def test_min_jerk_scaling_computes_in_double_precision(self) -> None:
        """Single-precision input is promoted: the result is s(tau) to double accuracy."""
        tau32 = np.array([0.1, 0.3, 0.7], dtype=np.float32)
        t = tau32.astype(float)
        s = min_jerk_scaling(tau32)
        assert s.dtype == np.float64
        assert_allclose(s, 10 * t**3 - 15 * t**4 + 6 * t**5, rtol=1e-14, atol=0)

    def test_poses_accept_any_real_number_type(self) -> None:
        from decimal import Decimal
        from fractions import Fraction

        tr = QuinticTrajectory.fit(skill_keyframes()[:3], times=[0.0, 1.0, 2.0])
        expected = tr.poses([0.5, 1.25])
        assert_array_equal(tr.poses([Fraction(1, 2), Fraction(5, 4)]), expected)
        assert_array_equal(tr.poses([Decimal("0.5"), Decimal("1.25")]), expected)
        assert_array_equal(tr.poses(Fraction(1, 2)), expected[:1])

    def test_poses_outside_the_time_span_are_exactly_the_end_keyframes(self) -> None:
        X = rough_keyframes()
        tr = QuinticTrajectory.fit(X, times=[1.0, 2.0, 4.0])
        K = tr.keyframes
        assert_array_equal(tr.poses([-5.0, 0.0, 0.999, 1.0]), K[[0, 0, 0, 0]])
        assert_array_equal(tr.poses([4.0, 4.5, 6.0, 1e3]), K[[2, 2, 2, 2]])
        # the hold is exact, not a rounding-off of the end of the segment
        assert not np.array_equal(K[1, :3] + (K[2, :3] - K[1, :3]), K[2, :3])
        assert not np.array_equal(K[2, 3:] / np.linalg.norm(K[2, 3:]), K[2, 3:])
