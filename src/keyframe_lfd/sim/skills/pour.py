"""Pour (the paper's Sec. V-B): tip the pellets of a held cup into a bowl.

The scene
---------
A cup (outer radius 0.035 m, height 0.10 m; a 16-sided wall of thin boxes and a bottom, light
grey) is a rigid child body of the Panda's last link, held between the open fingers: it is
attached by construction and can never slip. Its axis (bottom to opening) is the end-effector's
-x axis. At the home pose the end-effector approaches horizontally along -y (the hand comes from
the robot's left) and the cup stands upright; turning the end-effector about the world y axis
tips the cup forwards (+x), towards the bowl. Cup geoms collide with the pellets, the arm, the
table and the bowl, but not with the fingers, so the grasp never fights the attachment. The cup
holds ``N_PELLETS`` (30) free spheres (radius 8 mm, 2.5 g), frictionless and pale blue: the
bowl's hue, less saturated, so that pellets that land in the bowl join its segment (the
perception segments by hue) and change its shape. The bowl (inner radius 0.075 m, height
0.065 m; a 24-sided wall on a solid 2 cm base, so that its inner floor is seen as bowl, not
table; one solid blue) is a static body on the table; its pose (the centre of its base, yaw
about z) is set at each reset. The pellets are dropped into the cup once, when the environment
is built, and that settled state is restored at every reset. The overhead camera is zoomed onto
the bowl (fovy 28 deg, aimed at the bowl's centre). Evidence: docs/decisions/pour.md.

The teacher
-----------
Four keyframes of the cup (:data:`CUP_KEYFRAMES`: bring it next to the bowl, start tilting over
the rim, pour, upright again), a quarter of the demonstrations with a first stop on the way
(:data:`EXTRA`). People pour at rather different angles: each demonstration's tilted keyframes
are tipped by one draw of N(0, 6 deg) (the skill's ``style``). Kinds:

``good``
    The script as designed.
``bad``
    A teacher who holds the cup 1.5 cm too far from the bowl and 1 cm too high, and tilts it 45
    deg less (80 instead of 125 deg): the paper's "1-2 cm away from the bowl and not tilted
    enough" (docs/decisions/pour.md, "The bad pour").

The oracle
----------
Success: at least ``MIN_POURED_FRACTION`` (70%) of the pellets inside the bowl at the end:
within the bowl's inner radius of its axis and below its rim (plus one pellet radius).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from keyframe_lfd.geometry import compose_poses, invert_pose, quat_from_axis_angle, quat_multiply
from keyframe_lfd.sim.mjcf import fmt, ring_xml

from .base import OracleResult, OutcomeBins, Posture, SimHost, Skill

__all__ = [
    "BOWL_RGB",
    "CUP_IN_EE",
    "POUR",
    "QUAT_POUR",
    "cup_to_ee",
    "pellets_in_bowl",
    "pour_oracle",
    "script",
]

BOWL_RGB = (0.10, 0.25, 0.85)
CUP_RGB = (0.80, 0.80, 0.78)
#: Pale blue: the bowl's hue at lower saturation (docs/decisions/pour.md, "The pellets").
PELLET_RGB = (0.55, 0.65, 1.0)

CUP_RADIUS = 0.035
CUP_HEIGHT = 0.10
CUP_WALL = 0.004
#: The cup's centre in the end-effector site frame: 4 cm ahead of the site along the approach axis.
CUP_OFFSET = (0.0, 0.0, 0.04)
N_PELLETS = 30
PELLET_RADIUS = 0.008
PELLET_MASS = 0.0025

BOWL_INNER_RADIUS = 0.075
BOWL_HEIGHT = 0.065
#: The bowl's solid base: its inner floor is this high, above the perception's table tolerance
#: (1 cm), so that the floor is part of the bowl's segment and pellets on it change what is seen.
BOWL_BASE = 0.02
BOWL_WALL = 0.006

MIN_POURED_FRACTION = 0.7

#: End-effector approaching along -y with its x axis down (the held cup upright, opening up).
QUAT_POUR = np.array([0.5, 0.5, 0.5, -0.5])

#: The held cup's pose in the end-effector site frame.
CUP_IN_EE = np.array([*CUP_OFFSET, math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])

#: Cup-centre positions (bowl frame: origin at the centre of the bowl's base, x away from the
#: robot) and forward tilt of the cup (rad, about the bowl's y axis).
CUP_KEYFRAMES = np.array(
    [
        [-0.140, 0.0, 0.190, 0.0],  # 1 bring the cup next to the bowl, upright
        [-0.090, 0.0, 0.165, math.radians(45.0)],  # 2 over the rim, start tilting
        [-0.070, 0.0, 0.150, math.radians(125.0)],  # 3 pour
        [-0.130, 0.0, 0.300, 0.0],  # 4 upright again, lifted well above keyframe 1
    ]
)
#: The keyframe some demonstrations have: a first stop on the way, cup still upright.
EXTRA = (0, np.array([-0.190, 0.0, 0.240, 0.0]))
#: Bad pour: the cup this much further from the bowl (m, bowl -x, and up) and tilted this much less.
BAD_OFFSET = np.array([-0.015, 0.0, 0.01])
BAD_TILT = math.radians(45.0)

KINDS = {
    "good": "the script as designed",
    "bad": "cup 1.5 cm too far and 1 cm too high, tilted 45 deg too little (paper Sec. V-B)",
}


def cup_to_ee(cup_pose: np.ndarray) -> np.ndarray:
    """End-effector pose that puts the held cup at ``cup_pose`` (same frame), shape (7,)."""
    return compose_poses(cup_pose, invert_pose(CUP_IN_EE))


def _cup_pose(row: np.ndarray) -> np.ndarray:
    """Cup pose (bowl frame) from ``[x, y, z, tilt]``: upright cup tilted forwards by ``tilt``."""
    upright = quat_multiply(QUAT_POUR, CUP_IN_EE[3:])  # the cup at the home pose
    tilt = quat_from_axis_angle([0.0, 1.0, 0.0], row[3])
    return np.concatenate([row[:3], quat_multiply(tilt, upright)])


def script(kind: str = "good", style: float = 0.0) -> np.ndarray:
    """Nominal pour action keyframes (bowl frame) of a kind, shape (4, 7).

    Parameters
    ----------
    kind : str
        ``good`` or ``bad`` (see the module docstring).
    style : float
        Added to the tilt of the tilted keyframes (rad): how far this teacher tips the cup.
    """
    rows = CUP_KEYFRAMES.copy()
    rows[rows[:, 3] > 0, 3] += style
    if kind == "bad":
        rows[1:3, :3] += BAD_OFFSET
        rows[2, 3] -= BAD_TILT
        rows[1, 3] = min(rows[1, 3], rows[2, 3])
    elif kind != "good":
        raise ValueError(f"expected kind in {tuple(KINDS)}, got {kind!r}")
    return np.array([cup_to_ee(_cup_pose(r)) for r in rows])


def extra_keyframe(kind: str, style: float = 0.0) -> tuple[int, np.ndarray]:
    """The first stop some demonstrations make: (where it is inserted, its pose (7,))."""
    idx, row = EXTRA
    row = row.copy()
    if row[3] > 0:
        row[3] += style
    if kind == "bad":  # further and higher; tilted less, but never backwards: upright stays so
        row[:3] += BAD_OFFSET
        row[3] = max(0.0, row[3] - BAD_TILT)
    return idx, cup_to_ee(_cup_pose(row))


# ----------------------------------------------------------------------------------------- MJCF
def _cup_xml() -> str:
    """The cup alone: body ``body`` (``cup_body`` once attached), origin at its centre, opening
    along +z."""
    ring = ring_xml(
        "",
        16,
        CUP_RADIUS - CUP_WALL,
        CUP_WALL,
        CUP_HEIGHT,
        -CUP_HEIGHT / 2,
        CUP_RGB,
        'mass="0.006" friction="0.4 0.01 0.001" contype="3" conaffinity="2"',
    )
    bottom = (
        f'<geom name="bottom" type="cylinder" size="{CUP_RADIUS:.5g} {CUP_WALL / 2:.5g}" '
        f'pos="0 0 {-CUP_HEIGHT / 2 + CUP_WALL / 2:.5g}" rgba="{fmt(CUP_RGB)} 1" mass="0.02" '
        'contype="3" conaffinity="2"/>'
    )
    return f'<mujoco><worldbody><body name="body">\n{ring}\n{bottom}\n</body></worldbody></mujoco>'


def _objects_xml() -> str:
    ring = ring_xml(
        "bowl",
        24,
        BOWL_INNER_RADIUS,
        BOWL_WALL,
        BOWL_HEIGHT,
        0.0,
        BOWL_RGB,
        'friction="0.5 0.01 0.001"',
    )
    bottom = (
        f'<geom name="bowl_bottom" type="cylinder" '
        f'size="{BOWL_INNER_RADIUS + BOWL_WALL:.5g} {BOWL_BASE / 2:.5g}" '
        f'pos="0 0 {BOWL_BASE / 2:.5g}" '
        f'rgba="{fmt(BOWL_RGB)} 1" friction="0.5 0.01 0.001"/>'
    )
    pellets = "\n".join(
        f'<body name="pellet{i}" pos="0 0 {0.3 + 0.02 * i:.4g}">'
        f'<freejoint name="pellet{i}_free"/>'
        f'<geom name="pellet{i}" type="sphere" size="{PELLET_RADIUS}" mass="{PELLET_MASS}" '
        f'rgba="{fmt(PELLET_RGB)} 1" condim="1" solref="0.008 1" priority="1"/></body>'
        for i in range(N_PELLETS)
    )
    return f'<body name="bowl" pos="0.5 -0.15 0">\n{ring}\n{bottom}\n</body>' + "\n" + pellets


def _attach_cup(spec: mujoco.MjSpec) -> None:
    """Attach the cup to the Panda's last link, its axis along the end-effector's -x axis."""
    cup_spec = mujoco.MjSpec.from_string(_cup_xml())
    # end-effector site in the last link's frame (chain.xml): pos (0, 0, 0.21), yaw -45 deg
    site_quat = np.array([math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8)])
    site_pos = np.array([0.0, 0.0, 0.21])
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, site_quat)
    pos = site_pos + rot.reshape(3, 3) @ np.asarray(CUP_OFFSET)
    ry = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])  # z -> -x
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, site_quat, ry)
    frame = spec.body("panda0_link7").add_frame(pos=pos, quat=quat)
    frame.attach_body(cup_spec.body("body"), "cup_", "")
    spec.body("cup_body").gravcomp = 1.0  # held by the robot: compensated like its links


# ------------------------------------------------------------------------------------- oracle
def pellets_in_bowl(
    pellet_positions: np.ndarray,
    bowl_pose: np.ndarray,
    inner_radius: float = BOWL_INNER_RADIUS,
    rim_height: float = BOWL_HEIGHT,
    pellet_radius: float = PELLET_RADIUS,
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


class BowlScene:
    """The bowl and the filled cup in one environment.

    On construction the pellets are dropped into the cup at the home pose and left to settle for
    a second; every reset restores that state and moves the (static) bowl.
    """

    def __init__(self, env: SimHost) -> None:
        self.env = env
        m = env.model
        self._bowl_body = m.body("bowl").id
        self._cup_body = m.body("cup_body").id
        self._pellet_qadr = np.array(
            [m.jnt_qposadr[m.joint(f"pellet{i}_free").id] for i in range(N_PELLETS)]
        )
        self._pellet_bodies = np.array([m.body(f"pellet{i}").id for i in range(N_PELLETS)])
        self._settled = self._fill_cup()

    def _fill_cup(self) -> np.ndarray:
        """Drop the pellets into the cup at the home pose and let them settle; return the state."""
        m, d = self.env.model, self.env.data
        mujoco.mj_resetData(m, d)
        self.env.set_robot_home()
        m.body_pos[self._bowl_body] = [*self.env.config.object_center, 0.0]
        mujoco.mj_forward(m, d)
        centre = d.xpos[self._cup_body].copy()
        axis = d.xmat[self._cup_body].reshape(3, 3)[:, 2]
        if axis[2] < 0.95:
            raise ValueError(f"expected the cup upright at the home pose, got axis {axis}")
        # a loose lattice inside the cup, rising from its bottom
        r_in = CUP_RADIUS - CUP_WALL - PELLET_RADIUS - 0.001
        step = 2.05 * PELLET_RADIUS
        grid = np.arange(-r_in, r_in + 1e-9, step)
        offsets = [(x, y) for x in grid for y in grid if x * x + y * y <= r_in * r_in]
        z0 = centre[2] - CUP_HEIGHT / 2 + CUP_WALL + PELLET_RADIUS + 0.001
        for i, adr in enumerate(self._pellet_qadr):
            layer, k = divmod(i, len(offsets))
            dx, dy = offsets[k]
            # small deterministic stagger so that layers interleave
            sx = 0.3 * PELLET_RADIUS * (layer % 2)
            d.qpos[adr : adr + 3] = [centre[0] + dx + sx, centre[1] + dy, z0 + layer * step]
            d.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
        mujoco.mj_forward(m, d)
        self.env.hold_home(round(1.0 / m.opt.timestep))
        inside = self._pellets_in_cup()
        if inside < N_PELLETS:
            raise ValueError(f"expected all {N_PELLETS} pellets in the cup, got {inside}")
        state = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        return state

    def _pellets_in_cup(self) -> int:
        d = self.env.data
        rel = d.xpos[self._pellet_bodies] - d.xpos[self._cup_body]
        local = rel @ d.xmat[self._cup_body].reshape(3, 3)
        radial = np.hypot(local[:, 0], local[:, 1])
        return int(np.sum((radial < CUP_RADIUS) & (np.abs(local[:, 2]) < CUP_HEIGHT / 2)))

    def reset(self, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """The settled state (robot home, cup full), the bowl's base centred on ``position``."""
        m, d = self.env.model, self.env.data
        mujoco.mj_setState(m, d, self._settled, mujoco.mjtState.mjSTATE_INTEGRATION)
        m.body_pos[self._bowl_body] = [position[0], position[1], 0.0]
        m.body_quat[self._bowl_body] = quat
        return np.array([position[0], position[1], 0.0, *quat])

    def judge(self, start_pose: np.ndarray) -> OracleResult:
        inside = pellets_in_bowl(self.env.data.xpos[self._pellet_bodies], start_pose)
        return pour_oracle(int(inside.sum()), N_PELLETS)


POUR = Skill(
    name="pour",
    description="pour pellets from a held cup into a bowl",
    objects_xml=_objects_xml(),
    target_rgb=BOWL_RGB,
    posture=Posture(
        q_rest=(0.5, 0.4, 0.0, -2.1, -1.2, -0.2, -0.6), home_quat=tuple(QUAT_POUR), fingers=0.03
    ),
    kinds=KINDS,
    script=script,
    extra_keyframe=extra_keyframe,
    scene=BowlScene,
    config={
        "object_center": (0.60, 0.0),
        "home_position": (0.40, 0.06, 0.30),
        "settle_time": 0.8,
        "final_settle_time": 0.6,
    },
    camera_target=(0.60, 0.0, 0.03),
    camera_fovy=28.0,
    style_noise=math.radians(6.0),
    symmetric=True,
    outcome=OutcomeBins(
        measure="pellets_in_bowl",
        label="pellets in the bowl",
        bins=tuple(
            (f"{lo}-{hi - 1}", lo, hi)
            for lo, hi in ((0, 5), (5, 10), (10, 15), (15, 18), (18, 21), (21, 24), (24, 27))
        )
        + ((f"27-{N_PELLETS}", 27, N_PELLETS + 1),),
        note=f"the oracle's success is >= {math.ceil(MIN_POURED_FRACTION * N_PELLETS)} of "
        f"{N_PELLETS}",
    ),
    edit_model=_attach_cup,
)
