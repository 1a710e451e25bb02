"""Ground-truth success of the two skills, from the simulator's state (never from pixels).

* Close the box: the lid within ``LID_TOLERANCE`` (10 deg) of closed at the end, and the box
  neither knocked over (its up axis tilted more than ``MAX_BOX_TILT``, 20 deg) nor pushed more
  than ``MAX_BOX_SHIFT`` (5 cm, horizontally) from where it was placed at reset.
* Pour: at least ``MIN_POURED_FRACTION`` (70%) of the pellets inside the bowl at the end: within
  the bowl's inner radius of its axis and below its rim (plus one pellet radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LID_TOLERANCE",
    "MAX_BOX_SHIFT",
    "MAX_BOX_TILT",
    "MIN_POURED_FRACTION",
    "OracleResult",
    "close_box_oracle",
    "pour_oracle",
]

LID_TOLERANCE = math.radians(10.0)
MAX_BOX_SHIFT = 0.05
MAX_BOX_TILT = math.radians(20.0)
MIN_POURED_FRACTION = 0.7


@dataclass(frozen=True)
class OracleResult:
    """The oracle's verdict.

    Attributes
    ----------
    success : bool
    reason : str
        Human-readable: what was measured against which threshold.
    measurements : dict
        The measured quantities (floats), for logs.
    """

    success: bool
    reason: str
    measurements: dict


def _tilt(quat: np.ndarray) -> float:
    """Angle between a body's z axis and the world's z axis, radians."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
    return float(math.acos(max(-1.0, min(1.0, zz))))


def close_box_oracle(
    lid_angle: float, box_pose: np.ndarray, box_start_pose: np.ndarray
) -> OracleResult:
    """Judge a close-the-box execution.

    Parameters
    ----------
    lid_angle : float
        Hinge opening angle at the end, radians (0 = closed).
    box_pose : array, shape (7,)
        Box pose at the end, robot frame.
    box_start_pose : array, shape (7,)
        Box pose after reset.

    Returns
    -------
    OracleResult
    """
    box_pose = np.asarray(box_pose, dtype=float)
    box_start_pose = np.asarray(box_start_pose, dtype=float)
    if box_pose.shape != (7,) or box_start_pose.shape != (7,):
        raise ValueError(
            f"expected box poses of shape (7,), got {box_pose.shape} and {box_start_pose.shape}"
        )
    shift = float(np.linalg.norm(box_pose[:2] - box_start_pose[:2]))
    tilt = _tilt(box_pose[3:])
    meas = {
        "lid_angle_deg": math.degrees(lid_angle),
        "box_shift_m": shift,
        "box_tilt_deg": math.degrees(tilt),
    }
    if not np.isfinite([lid_angle, shift, tilt]).all():
        return OracleResult(False, "non-finite state", meas)
    if tilt > MAX_BOX_TILT:
        return OracleResult(
            False, f"box knocked over (tilt {math.degrees(tilt):.0f} deg > 20 deg)", meas
        )
    if shift > MAX_BOX_SHIFT:
        return OracleResult(False, f"box pushed {100 * shift:.1f} cm (> 5 cm)", meas)
    if lid_angle > LID_TOLERANCE:
        return OracleResult(
            False, f"lid open {math.degrees(lid_angle):.1f} deg (> 10 deg from closed)", meas
        )
    return OracleResult(
        True,
        f"lid closed ({math.degrees(lid_angle):.1f} deg), box moved {100 * shift:.1f} cm",
        meas,
    )


def pellets_in_bowl(
    pellet_positions: np.ndarray,
    bowl_pose: np.ndarray,
    inner_radius: float,
    rim_height: float,
    pellet_radius: float,
) -> np.ndarray:
    """Which pellets are inside the bowl.

    Parameters
    ----------
    pellet_positions : array, shape (n, 3)
        Robot frame.
    bowl_pose : array, shape (7,)
        Bowl pose (its frame's origin at the centre of its base, on the table), robot frame.
    inner_radius, rim_height, pellet_radius : float
        Metres.

    Returns
    -------
    array of bool, shape (n,)
    """
    p = np.asarray(pellet_positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected pellet positions of shape (n, 3), got {p.shape}")
    rel = p - np.asarray(bowl_pose, dtype=float)[:3]
    radial = np.hypot(rel[:, 0], rel[:, 1])
    return (radial < inner_radius) & (rel[:, 2] < rim_height + pellet_radius) & (rel[:, 2] > -0.01)


def pour_oracle(n_inside: int, n_total: int) -> OracleResult:
    """Judge a pour execution from the pellet count inside the bowl.

    Parameters
    ----------
    n_inside : int
        Pellets inside the bowl at the end.
    n_total : int
        Pellets in the cup at the start (> 0).

    Returns
    -------
    OracleResult
    """
    if n_total <= 0 or not 0 <= n_inside <= n_total:
        raise ValueError(
            f"expected 0 <= n_inside <= n_total and n_total > 0, got {n_inside}, {n_total}"
        )
    frac = n_inside / n_total
    meas = {
        "pellets_in_bowl": int(n_inside),
        "pellets_total": int(n_total),
        "poured_fraction": float(frac),
    }
    if frac >= MIN_POURED_FRACTION:
        return OracleResult(True, f"{n_inside}/{n_total} pellets in the bowl (>= 70%)", meas)
    return OracleResult(False, f"only {n_inside}/{n_total} pellets in the bowl (< 70%)", meas)
