"""Quintic (5th-order) trajectories through execution keyframes: the paper's *execute* step.

The paper (Sec. III-C) fits "a 5th order spline between the execution keyframes". We impose **zero
velocity and zero acceleration at every keyframe**: each segment is the rest-to-rest quintic
(minimum-jerk) time scaling

    s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,    tau = (t - t_k) / (t_{k+1} - t_k) in [0, 1],

rather than a C2 spline that stops only at the first and last keyframe: keyframes are rest poses
(the camera sees a still scene at each), the path never overshoots a keyframe, and a bad sampled
keyframe changes only its two adjacent segments (docs/decisions/trajectory.md, "Rest-to-rest quintic
segments"). Positions move along the straight line, ``s`` monotone in [0, 1]. The peak of
``ds/dtau`` is 15/8 (at ``tau = 1/2``), so a segment of length ``d`` and rotation ``theta`` lasting
``T`` peaks at ``15/8 d/T`` and ``15/8 theta/T``; :func:`allocate_times` chooses ``T`` from these,
so speed limits hold exactly (and are reached on the binding segment).

Orientation is interpolated by SLERP with the same time scaling, ``q(t) = slerp(q_k, q_{k+1},
s(tau))`` (:func:`keyframe_lfd.geometry.slerp`), so every commanded quaternion is unit (no
un-normalised quaternion reaches the robot), the angular velocity has a fixed axis per segment,
and it also vanishes (with the angular acceleration) at every keyframe.

Quaternion signs are made continuous along the trajectory (each keyframe's quaternion is flipped,
if needed, to a non-negative dot with the previous one); the rotations are unchanged and the
first keyframe keeps its sign.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.geometry import check_poses, project_pose, rotation_distance, slerp

__all__ = ["PEAK_SPEED_FACTOR", "QuinticTrajectory", "allocate_times", "min_jerk_scaling"]

#: max over tau of ds/dtau for the rest-to-rest quintic: 30/16 = 15/8 (at tau = 1/2).
PEAK_SPEED_FACTOR = 15.0 / 8.0


def min_jerk_scaling(tau: ArrayLike) -> np.ndarray:
    """The rest-to-rest quintic time scaling ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``.

    Parameters
    ----------
    tau : array_like, shape (...)
        Normalised times; clipped to [0, 1] (the scaling holds at 0 before and 1 after).

    Returns
    -------
    ndarray, shape (...)
        ``s(0) = 0``, ``s(1) = 1``; its first and second derivatives vanish at both ends.
    """
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return v


def _continuous_signs(quats: np.ndarray) -> np.ndarray:
    """Flip each quaternion of ``quats (m, 4)`` to a non-negative dot with its predecessor."""
    out = quats.copy()
    for k in range(1, len(out)):
        if out[k] @ out[k - 1] < 0:
            out[k] = -out[k]
    return out


def _segment_lengths(keyframes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) and rotation angle (rad) of each segment, shapes (m - 1,)."""
    d = np.linalg.norm(np.diff(keyframes[:, :3], axis=0), axis=1)
    return d, rotation_distance(keyframes[:-1, 3:], keyframes[1:, 3:])


def allocate_times(
    keyframes: ArrayLike,
    max_linear_speed: float = 0.25,
    max_angular_speed: float = 1.0,
    min_segment_time: float = 0.2,
) -> np.ndarray:
    """Times at which a rest-to-rest quintic trajectory reaches each keyframe.

    Segment ``k`` (from keyframe ``k`` to ``k + 1``, distance ``d_k`` in metres, rotation
    ``theta_k`` in radians) lasts

        T_k = max(15/8 d_k / v_max, 15/8 theta_k / w_max, min_segment_time),

    the shortest time at which the quintic's peak speed (15/8 of its mean speed) stays within
    the limits.

    Parameters
    ----------
    keyframes : array_like, shape (m, 7)
        Poses ``[x, y, z, qw, qx, qy, qz]``, ``m >= 1``.
    max_linear_speed : float
        Peak end-effector speed, m/s (> 0).
    max_angular_speed : float
        Peak angular speed, rad/s (> 0).
    min_segment_time : float
        Shortest segment, s (> 0); also the time spent on a segment between identical keyframes.

    Returns
    -------
    ndarray, shape (m,)
        ``times[0] == 0``, strictly increasing.
    """
    return _allocate_times(
        project_pose(check_poses(keyframes, "keyframes")),
        _positive(max_linear_speed, "max_linear_speed"),
        _positive(max_angular_speed, "max_angular_speed"),
        _positive(min_segment_time, "min_segment_time"),
    )


_LIMIT_DEFAULTS = {"max_linear_speed": 0.25, "max_angular_speed": 1.0, "min_segment_time": 0.2}


def _allocate_times(X: np.ndarray, v: float, w: float, t_min: float) -> np.ndarray:
    d, theta = _segment_lengths(X)
    durations = np.maximum.reduce(
        [PEAK_SPEED_FACTOR * d / v, PEAK_SPEED_FACTOR * theta / w, np.full_like(d, t_min)]
    )
    return np.concatenate([[0.0], np.cumsum(durations)])


def _check_times(times: ArrayLike, m: int) -> np.ndarray:
    try:
        t = np.asarray(times, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"times: expected a numeric array of shape ({m},), got {exc}") from exc
    if t.shape != (m,):
        raise ValueError(f"times: expected shape ({m},) (one per keyframe), got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"times: expected finite values, got {t}")
    if m > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(
            f"times: expected strictly increasing times, got times[{k}] = {t[k]} >= "
            f"times[{k + 1}] = {t[k + 1]}"
        )
    return t


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class QuinticTrajectory:
    """Rest-to-rest quintic pose trajectory through keyframes (see the module docstring).

    Build it with :meth:`fit`, which validates its input; the constructor trusts its arguments
    (unit quaternions, times as :meth:`fit` makes them). Times are absolute (``times[0]`` is
    usually 0); evaluation before ``times[0]`` or after ``times[-1]`` holds the first or last
    keyframe.

    Attributes
    ----------
    keyframes : ndarray, shape (m, 7)
        The keyframes, quaternion signs made continuous (read-only).
    times : ndarray, shape (m,)
        When each keyframe is reached, strictly increasing (read-only).
    """

    keyframes: np.ndarray
    times: np.ndarray

    def __post_init__(self) -> None:
        X = np.array(self.keyframes, dtype=float)
        X[:, 3:] = _continuous_signs(X[:, 3:])
        object.__setattr__(self, "keyframes", _readonly(X))
        object.__setattr__(self, "times", _readonly(self.times))

    @classmethod
    def fit(
        cls,
        keyframes: ArrayLike,
        times: ArrayLike | None = None,
        **limits: float,
    ) -> QuinticTrajectory:
        """Fit the trajectory through ``keyframes``.

        Parameters
        ----------
        keyframes : array_like, shape (m, 7)
            Execution keyframes (robot frame), ``m >= 1``; quaternions are normalised here.
            ``m == 1`` gives a constant trajectory of duration 0.
        times : array_like, shape (m,), optional
            When to reach each keyframe (strictly increasing). If omitted, from
            :func:`allocate_times` with ``limits``.
        **limits : float
            Keyword arguments of :func:`allocate_times` (``max_linear_speed``,
            ``max_angular_speed``, ``min_segment_time``); only without ``times``.

        Returns
        -------
        QuinticTrajectory

        Raises
        ------
        ValueError
            For malformed keyframes or times, or both ``times`` and ``limits`` given.
        """
        X = project_pose(check_poses(keyframes, "keyframes"))
        if times is None:
            unknown = sorted(set(limits) - set(_LIMIT_DEFAULTS))
            if unknown:
                raise ValueError(f"unknown limit(s) {unknown}; expected {sorted(_LIMIT_DEFAULTS)}")
            lim = {**_LIMIT_DEFAULTS, **limits}
            t = _allocate_times(X, *(_positive(lim[k], k) for k in _LIMIT_DEFAULTS))
        elif limits:
            raise ValueError(
                f"expected either times or speed limits, got both (limits {sorted(limits)})"
            )
        else:
            t = _check_times(times, len(X))
        return cls(keyframes=X, times=t)

    @property
    def n_keyframes(self) -> int:
        """Number of keyframes ``m``."""
        return len(self.keyframes)

    @property
    def duration(self) -> float:
        """``times[-1] - times[0]``, seconds."""
        return float(self.times[-1] - self.times[0])

    def poses(self, t: ArrayLike) -> np.ndarray:
        """Poses at times ``t``.

        Parameters
        ----------
        t : float or array_like, shape (T,)
            Seconds (same clock as :attr:`times`); held outside ``[times[0], times[-1]]``.

        Returns
        -------
        ndarray, shape (T, 7)
            Unit quaternions; at ``t == times[k]`` exactly ``keyframes[k]``.
        """
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        if tt.ndim != 1 or not np.all(np.isfinite(tt)):
            raise ValueError(f"t: expected finite times, a scalar or shape (T,), got {tt!r}")
        X = self.keyframes
        m = self.n_keyframes
        if m == 1:
            return np.repeat(X, len(tt), axis=0)
        k = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, m - 2)
        T = self.times[k + 1] - self.times[k]
        tau = np.clip((tt - self.times[k]) / T, 0.0, 1.0)
        s = min_jerk_scaling(tau)
        a, b = X[k], X[k + 1]
        pos = a[:, :3] + s[:, None] * (b[:, :3] - a[:, :3])
        quat = slerp(a[:, 3:], b[:, 3:], s)
        out = np.concatenate([pos, quat], axis=1)
        # exact keyframes at the segment ends
        out[tau == 0.0] = a[tau == 0.0]
        out[tau == 1.0] = b[tau == 1.0]
        return out

    def sample_times(self, rate_hz: float) -> np.ndarray:
        """The sampling instants used by :meth:`sample`.

        A uniform grid ``times[0] + i / rate_hz``, ``i = 0 .. ceil(duration * rate_hz)``, whose
        last point is clamped to ``times[-1]`` (so the last interval may be shorter than
        ``1 / rate_hz`` and the last sample is the last keyframe exactly).

        Parameters
        ----------
        rate_hz : float
            Sampling (control) rate, > 0.

        Returns
        -------
        ndarray, shape (T,)
            ``T >= 1``; ``t[0] == times[0]``, ``t[-1] == times[-1]``.
        """
        rate = _positive(rate_hz, "rate_hz")
        n = int(np.ceil(self.duration * rate - 1e-9))
        t = self.times[0] + np.arange(n + 1) / rate
        t[-1] = self.times[-1]
        return np.minimum(t, self.times[-1])

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample the trajectory at a fixed rate.

        Parameters
        ----------
        rate_hz : float
            Sampling (control) rate, > 0.

        Returns
        -------
        t : ndarray, shape (T,)
            See :meth:`sample_times`.
        poses : ndarray, shape (T, 7)
            Unit quaternions; ``poses[-1]`` equals the last keyframe exactly.
        """
        t = self.sample_times(rate_hz)
        return t, self.poses(t)

    def keyframe_sample_indices(self, rate_hz: float) -> np.ndarray:
        """Index into :meth:`sample`'s output of the sample at which each keyframe is reached.

        The first sample at or after the keyframe's time. Because the trajectory is at rest at
        each keyframe (zero velocity and acceleration), that sample, at most ``1 / rate_hz``
        later, is within ``~ jerk * (1 / rate_hz)^3 / 6`` of the keyframe (micrometres at control
        rates), and the first and last keyframes are sampled exactly.

        Parameters
        ----------
        rate_hz : float

        Returns
        -------
        ndarray of int, shape (m,)
            Non-decreasing; ``indices[0] == 0`` and ``indices[-1] == T - 1``.
        """
        t = self.sample_times(rate_hz)
        idx = np.searchsorted(t, self.times - 1e-9, side="left")
        return np.minimum(idx, len(t) - 1).astype(int)
