"""Close the box (CLB, the paper's Sec. V): push an open lid over and press it shut.

The box
-------
A box of outer size 0.108 m (depth, along its x axis, which at zero yaw points away from the
robot) x 0.165 m (width, y) x 0.103 m (height, z, lid included), as in the paper, of one solid
red. It is an open container (bottom and four 5 mm walls, 0.097 m high; 1.5 kg, most of it in the
bottom, friction 1 with the table, on a free joint) with a 6 mm lid on a hinge along the top edge
of the wall nearest the robot (box x = -0.054). The hinge angle is the lid's opening angle: 0 is
closed, the lid lying on the walls. The box's pose is its body frame: the geometric centre of the
closed box (0.0515 m above the table), yaw about z.

The lid and its hinge are a cardboard box's: 9 g (``LID_MASS``), a dry friction of a fiftieth of
the lid's largest gravity torque (``LID_FRICTIONLOSS``: it balances only within 1.2 deg of
vertical), a little damping (``LID_DAMPING``), no armature (``LID_ARMATURE``), and two stops, the
joint's limits: 0 (the walls; MuJoCo does not collide a body with its parent, so the stop is the
lid's support) and ``LID_MAX_OPEN``, 110 deg, the open stop it starts on (``LID_START_OPEN``:
leaning towards the robot, its tip about 0.15 m above the box centre), as rigid for the light lid
as walls are (``LID_STOP_SOLREF``, ``LID_STOP_SOLIMP``). Pushed past vertical the lid falls shut by
itself; left before vertical it falls back onto its open stop. A careless push can still slide or
tip the box, which the oracle checks. Evidence: docs/decisions/box.md, from "The lid" on.

The teacher
-----------
Four keyframes with the gripper pointing down and closed (:data:`POSITIONS`); a quarter of the
demonstrations stop once more on the way (:data:`EXTRA`). The press keyframe puts the fingertips
5 mm into the closed lid, where a person pressing it shut puts the hand (the teacher records where
the hand got to, :mod:`keyframe_lfd.sim.teacher`; docs/decisions/box.md, "The press keyframe").
Kinds (docs/decisions/bad-models.md): ``good``, the script as designed; ``bad``, the paper's
CLB-sim modification (Sec. V-A): a constant 0.027 m added to the second keyframe up and
horizontally away from the box (towards the robot, box -x); ``bad-robot``, its CLB-robot
modification (Sec. V-B), "similar to the simulation case": the second keyframe 0.03 m towards the
robot and 0.04 m up (the paper: 0.03 m; one more centimetre brings the model to the paper's start,
docs/decisions/bad-models.md), the third 0.03 m up.

The oracle
----------
Success: the lid within ``LID_TOLERANCE`` (10 deg) of closed at the end, and the box neither
knocked over (its up axis tilted more than ``MAX_BOX_TILT``, 20 deg) nor pushed more than
``MAX_BOX_SHIFT`` (5 cm, horizontally) from where it was placed at reset.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from keyframe_lfd.sim.mjcf import fmt

from .base import OracleResult, OutcomeBins, Posture, SimHost, Skill

__all__ = ["BOX_RGB", "BOX_SIZE", "CLOSE_BOX", "QUAT_DOWN", "close_box_oracle", "script"]

#: Box outer size (depth x, width y, height z), metres, as in the paper.
BOX_SIZE = (0.108, 0.165, 0.103)
BOX_RGB = (0.85, 0.08, 0.08)
BOX_WALL = 0.005
LID_THICKNESS = 0.006
LID_MAX_OPEN = math.radians(110.0)
LID_START_OPEN = LID_MAX_OPEN
LID_MASS = 0.009
LID_FRICTIONLOSS = 1e-4
LID_DAMPING = 1e-5
LID_ARMATURE = 0.0
LID_STOP_SOLREF = (0.008, 1.0)
LID_STOP_SOLIMP = (0.95, 0.999, 0.001)
BOX_MASS = 1.5

LID_TOLERANCE = math.radians(10.0)
MAX_BOX_SHIFT = 0.05
MAX_BOX_TILT = math.radians(20.0)

#: End-effector orientation pointing straight down, fingers opening along the robot's y.
QUAT_DOWN = np.array([0.0, 1.0, 0.0, 0.0])

#: End-effector site positions in the box frame (gripper pointing down, closed). The fingertips
#: are 0.05 m below the site. Box frame: origin at the closed box's centre, x away from the
#: robot, the hinge along the near top edge (x = -0.054, z = 0.0455), the open lid leaning
#: towards the robot with its tip near (-0.09, 0, 0.147).
POSITIONS = np.array(
    [
        [-0.165, 0.0, 0.165],  # 1 approach: in front of the open lid, fingertips at mid-lid height
        [-0.020, 0.0, 0.194],  # 2 push the lid over, past vertical, near its tip
        [0.010, 0.0, 0.0965],  # 3 press the lid shut: fingertips 5 mm into the lid's middle
        [-0.120, 0.0, 0.260],  # 4 retract up and back, out of the way of the camera
    ]
)
#: The keyframe some demonstrations have: a first stop on the way from home to the approach,
#: before the lid is touched. (An extra keyframe *while* the lid moves would be an overhead view
#: that only 2-3 of 10 demonstrations show: the goal model cannot learn it, and its calibrated
#: threshold collapses; a teacher pausing early changes the action demonstration only.)
EXTRA = (0, np.array([-0.215, 0.0, 0.235]))

KINDS = {
    "good": "the script as designed",
    "bad": "CLB-sim: keyframe 2 biased 2.7 cm up and towards the robot (paper Sec. V-A)",
    "bad-robot": "CLB-robot: keyframe 2 4 cm up and 3 cm towards the robot, keyframe 3 3 cm up "
    "(paper Sec. V-B, 3 cm each)",
}


def _pose(pos: np.ndarray) -> np.ndarray:
    return np.concatenate([np.asarray(pos, dtype=float), QUAT_DOWN])


def script(kind: str = "good", style: float = 0.0) -> np.ndarray:
    """Nominal close-the-box action keyframes (box frame) of a kind, shape (4, 7).

    ``style`` is unused: this teacher has no per-demonstration style.
    """
    P = POSITIONS.copy()
    if kind == "bad":
        P[1] += [-0.027, 0.0, 0.027]
    elif kind == "bad-robot":
        P[1] += [-0.03, 0.0, 0.04]
        P[2] += [0.0, 0.0, 0.03]
    elif kind != "good":
        raise ValueError(f"expected kind in {tuple(KINDS)}, got {kind!r}")
    return np.array([_pose(p) for p in P])


def extra_keyframe(kind: str, style: float = 0.0) -> tuple[int, np.ndarray]:
    """The first stop some demonstrations make: (where it is inserted, its pose (7,))."""
    idx, pos = EXTRA
    return idx, _pose(pos)


def _box_xml() -> str:
    dx, dy, dz = (s / 2 for s in BOX_SIZE)
    w = BOX_WALL
    wall_h = BOX_SIZE[2] - LID_THICKNESS
    z_top = -dz + wall_h  # top of the walls, box frame
    rgba = f"{fmt(BOX_RGB)} 1"
    walls = [
        ("bottom", (dx, dy, w / 2), (0, 0, -dz + w / 2)),
        ("front", (w / 2, dy, wall_h / 2), (-dx + w / 2, 0, -dz + wall_h / 2)),
        ("back", (w / 2, dy, wall_h / 2), (dx - w / 2, 0, -dz + wall_h / 2)),
        ("left", (dx - w, w / 2, wall_h / 2), (0, dy - w / 2, -dz + wall_h / 2)),
        ("right", (dx - w, w / 2, wall_h / 2), (0, -dy + w / 2, -dz + wall_h / 2)),
    ]
    # most of the mass in the bottom (a weighted box: pushing the lid must not tip it)
    masses = [0.6 * BOX_MASS] + [0.1 * BOX_MASS] * 4
    geoms = "\n".join(
        f'<geom name="box_{n}" type="box" size="{fmt(s)}" pos="{fmt(p)}" rgba="{rgba}" '
        f'mass="{mass:.4g}" friction="1 0.01 0.001"/>'
        for (n, s, p), mass in zip(walls, masses, strict=True)
    )
    return f"""
    <body name="box" pos="0.55 0 {dz:.5g}">
      <freejoint name="box_free"/>
      {geoms}
      <body name="lid" pos="{-dx:.5g} 0 {z_top:.5g}">
        <joint name="lid_hinge" type="hinge" axis="0 -1 0" range="0 {LID_MAX_OPEN:.6g}"
               damping="{LID_DAMPING:.6g}" frictionloss="{LID_FRICTIONLOSS:.6g}"
               armature="{LID_ARMATURE:.6g}" solreflimit="{fmt(LID_STOP_SOLREF)}"
               solimplimit="{fmt(LID_STOP_SOLIMP)}"/>
        <geom name="lid" type="box" size="{dx:.5g} {dy:.5g} {LID_THICKNESS / 2:.5g}"
              pos="{dx:.5g} 0 {LID_THICKNESS / 2:.5g}" rgba="{rgba}" mass="{LID_MASS}"
              friction="0.6 0.01 0.001"/>
      </body>
    </body>"""


def _tilt(quat: np.ndarray) -> float:
    """Angle between a body's z axis and the world's z axis, radians (NaN for a NaN
    orientation: ``np.clip`` keeps a NaN, where ``min(1.0, nan)`` would give 1.0, tilt 0)."""
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
    return float(math.acos(np.clip(zz, -1.0, 1.0)))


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


class BoxScene:
    """The box in one environment: placed with its lid open at reset, judged at the end."""

    def __init__(self, env: SimHost) -> None:
        self.env = env
        m = env.model
        self._box_qadr = m.jnt_qposadr[m.joint("box_free").id]
        self._lid_qadr = m.jnt_qposadr[m.joint("lid_hinge").id]

    def reset(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Robot at home, the closed box's centre above ``position``, the lid on its open stop."""
        m, d = self.env.model, self.env.data
        mujoco.mj_resetData(m, d)
        self.env.set_robot_home()
        z = BOX_SIZE[2] / 2
        a = self._box_qadr
        d.qpos[a : a + 3] = [position[0], position[1], z]
        d.qpos[a + 3 : a + 7] = quat
        d.qpos[self._lid_qadr] = LID_START_OPEN
        return np.array([position[0], position[1], z, *quat])

    def judge(self, start_pose: np.ndarray) -> OracleResult:
        d = self.env.data
        a = self._box_qadr
        return close_box_oracle(float(d.qpos[self._lid_qadr]), d.qpos[a : a + 7].copy(), start_pose)


CLOSE_BOX = Skill(
    name="close-box",
    description="close the lid of an open box (the paper's CLB)",
    objects_xml=_box_xml(),
    target_rgb=BOX_RGB,
    posture=Posture(q_rest=(0.0, 0.2, 0.0, -2.2, 0.0, 0.85, 0.0), home_quat=tuple(QUAT_DOWN)),
    kinds=KINDS,
    script=script,
    extra_keyframe=extra_keyframe,
    scene=BoxScene,
    config={"object_center": (0.55, 0.0), "home_position": (0.35, 0.0, 0.30)},
    outcome=OutcomeBins(
        measure="lid_angle_deg",
        label="lid angle at the end (deg)",
        bins=(
            ("0-5", -math.inf, 5.0),
            ("5-10", 5.0, 10.0),
            ("10-12.5", 10.0, 12.5),
            ("12.5-15", 12.5, 15.0),
            ("15-20", 15.0, 20.0),
            ("20-45", 20.0, 45.0),
            ("45-90", 45.0, 90.0),
            (">= 90", 90.0, math.inf),
        ),
        note=f"the oracle's success is a lid within {math.degrees(LID_TOLERANCE):.0f} deg of "
        f"closed and the box neither pushed more than {100 * MAX_BOX_SHIFT:.0f} cm nor tipped "
        f"more than {math.degrees(MAX_BOX_TILT):.0f} deg",
    ),
)
