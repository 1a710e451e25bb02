"""MJCF scenes: a gravity-compensated Franka Panda on a table, an overhead RGB-D camera, and the
objects of the two skills of the paper (close the box, pour).

Frames and units
----------------
The world frame is the robot frame: the Panda's base (``panda0_link0``) sits at the world origin on
the table top, which is the plane ``z = 0``; ``x`` points away from the robot, ``z`` up. All poses
are ``[x, y, z, qw, qx, qy, qz]`` in metres.

The Panda model (meshes, kinematic chain and position actuators) is the one shipped inside the
``gymnasium-robotics`` wheel (``envs/assets/kitchen_franka/franka_assets``); it is located on disk
at run time, without importing ``gymnasium_robotics``, and included from the scene MJCF built
here. All robot bodies are gravity-compensated (``body_gravcomp = 1``).

Close the box (CLB)
-------------------
A box of outer size 0.108 m (depth, along its x axis, which at zero yaw points away from the
robot) x 0.165 m (width, y) x 0.103 m (height, z, lid included), of one solid red. It is an open
container (bottom and four 5 mm walls, 0.097 m high; 1.5 kg, most of it in the bottom, friction 1
with the table, on a free joint) with a 6 mm lid (50 g) on a hinge along the top edge of the wall
nearest the robot (box x = -0.054). The hinge angle is the lid's opening angle: 0 is closed (the
lower joint limit is the closed stop: the lid lies on the walls) and the upper limit is
``LID_MAX_OPEN`` (120 deg). The lid starts at ``LID_START_OPEN`` (110 deg): just past vertical,
leaning towards the robot, its outer face turned to the robot and its tip about 0.15 m above the
box centre. The hinge has dry friction ``LID_FRICTIONLOSS`` (0.1 N m, about four times the lid's
largest gravity torque) and a little viscous damping, so the lid stays at whatever angle it is left
(like a stiff cardboard hinge): it stays open until pushed, and it closes only when the gripper
pushes it over *and* presses it down. A careless push can still slide or tip the box, which the
oracle checks. The box's pose is its body frame: the geometric centre of the closed box (0.0515 m
above the table), yaw about z.

Pour
----
A cup (outer radius 0.035 m, height 0.10 m; a 16-sided wall of thin boxes and a bottom, light grey)
is a rigid child body of the Panda's last link, held between the open fingers: it is attached at
reset by construction and can never slip. Its axis (bottom to opening) is the end-effector's -x
axis. At the home pose the end-effector approaches horizontally along -y (the hand comes from the
robot's left) and the cup stands upright; turning the end-effector about the world y axis tips the
cup forwards (+x), towards the bowl. Cup geoms collide with the pellets, the arm, the table and the
bowl, but not with the fingers, so the grasp never fights the attachment. The cup holds
``N_PELLETS`` (30) free spheres (radius 8 mm, 2.5 g), pale blue: the bowl's hue, less
saturated. The perception segments the bowl by hue, so pellets that land in the bowl join its
segment and change its shape (height profile, normals, point count); with yellow pellets they only
punched holes into the segment's floor, and the goal model learned from good pours then accepted
35-55% of failed pours (20 executions, 3 demo seeds) against 0% with pale blue. The pellets are
frictionless (``condim=1``): with 30 pellets the frictional contact model made pouring three times
slower to simulate; they still rest in an upright cup and stay in the bowl, and pour only when the
cup is tilted well past horizontal. The bowl (inner radius 0.075 m, height 0.065 m; a 24-sided
wall on a solid 2 cm base, so that its inner floor is seen as bowl, not table; one solid blue) is
a static body on the table; its pose (the centre of its base, yaw about z) is set at each reset.

Camera
------
``overhead``: fixed at (1.0, 0, 0.85) on the far side of the table, looking down at (0.56, 0,
0.05) (about 60 deg below horizontal), fovy 45 deg, 320 x 240 by default (for pour the same
camera is aimed at (0.60, 0, 0.03) with fovy 28 deg, see ``POUR_CAMERA_FOVY``). From there the arm,
which reaches in from the robot's side, hides little of the objects. It draws the robot's coarse
collision hulls (1-2 ms per frame on llvmpipe instead of ~12 ms with the 70k-vertex visual
meshes). ``side``: a fixed side view, drawing the visual meshes, for videos only. Shadows,
reflections and multisampling are off.

Physics
-------
4 ms steps, implicit-fast integrator, pyramidal friction cones, CG solver: the largest step at
which both skills are stable here, and about 10x cheaper than 2 ms with elliptic cones.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "BOX_SIZE",
    "BOX_RGB",
    "BOWL_RGB",
    "BOWL_INNER_RADIUS",
    "BOWL_HEIGHT",
    "CUP_OFFSET",
    "LID_START_OPEN",
    "N_PELLETS",
    "SceneSpec",
    "franka_assets_dir",
    "scene_xml",
]

#: Box outer size (depth x, width y, height z), metres, as in the paper.
BOX_SIZE = (0.108, 0.165, 0.103)
BOX_RGB = (0.85, 0.08, 0.08)
BOWL_RGB = (0.10, 0.25, 0.85)
CUP_RGB = (0.80, 0.80, 0.78)
#: Pale blue: the bowl's hue at lower saturation (see the module docstring, "Pour").
PELLET_RGB = (0.55, 0.65, 1.0)
TABLE_RGB = (0.55, 0.55, 0.55)
BOX_WALL = 0.005
LID_THICKNESS = 0.006
LID_MAX_OPEN = math.radians(120.0)
LID_START_OPEN = math.radians(110.0)
LID_DAMPING = 0.02
LID_FRICTIONLOSS = 0.1
BOX_MASS = 1.5
LID_MASS = 0.05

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

CAMERA_POS = (1.0, 0.0, 0.85)
CAMERA_TARGET = (0.56, 0.0, 0.05)
CAMERA_FOVY = 45.0
#: Pour: the same camera zoomed onto the bowl (fovy 28 deg, aimed at the bowl's centre), so the
#: bowl covers ~2.5x the pixels: at 45 deg the 16 cm bowl spanned ~50 px and the colour and shape
#: statistics that tell pellets in the bowl from an empty bowl were too noisy for the goal model.
POUR_CAMERA_TARGET = (0.60, 0.0, 0.03)
POUR_CAMERA_FOVY = 28.0


@dataclass(frozen=True)
class SceneSpec:
    """What to put in the scene.

    Attributes
    ----------
    skill : str
        ``"close-box"`` or ``"pour"``.
    width, height : int
        Overhead camera image size in pixels.
    timestep : float
        Physics timestep, seconds.
    """

    skill: str = "close-box"
    width: int = 320
    height: int = 240
    timestep: float = 0.004


def franka_assets_dir() -> Path:
    """Directory of the Panda MJCF files inside the installed ``gymnasium-robotics`` wheel.

    Found through the import system without importing the package (its import prints notices and
    pulls in gymnasium).

    Returns
    -------
    Path
        The ``franka_assets`` folder holding ``assets.xml``, ``chain.xml``, ``actuator.xml``.

    Raises
    ------
    FileNotFoundError
        If gymnasium-robotics is not installed or does not ship the kitchen_franka assets.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "expected the gymnasium-robotics package (it ships the Panda model), got none installed"
        )
    for root in spec.submodule_search_locations:
        path = Path(root) / "envs" / "assets" / "kitchen_franka" / "franka_assets"
        if (path / "chain.xml").is_file():
            return path
    raise FileNotFoundError(
        "expected envs/assets/kitchen_franka/franka_assets/chain.xml inside gymnasium-robotics, "
        f"got none under {list(spec.submodule_search_locations)}"
    )


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _ring(
    name: str,
    n: int,
    radius: float,
    wall: float,
    height: float,
    z0: float,
    rgba: tuple[float, ...],
    extra: str = "",
) -> str:
    """Walls of a cylinder-like container: ``n`` thin boxes tangent to a circle of ``radius``."""
    half_len = radius * math.tan(math.pi / n) + wall / 2
    out = []
    prefix = f"{name}_" if name else ""
    for i in range(n):
        a = 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        r = radius + wall / 2
        out.append(
            f'<geom name="{prefix}wall{i}" type="box" size="{wall / 2:.5g} {half_len:.5g} '
            f'{height / 2:.5g}" pos="{r * c:.5g} {r * s:.5g} {z0 + height / 2:.5g}" '
            f'euler="0 0 {a:.6g}" rgba="{_fmt(rgba)} 1" {extra}/>'
        )
    return "\n".join(out)


def _box_body() -> str:
    dx, dy, dz = (s / 2 for s in BOX_SIZE)
    w = BOX_WALL
    wall_h = BOX_SIZE[2] - LID_THICKNESS
    z_top = -dz + wall_h  # top of the walls, box frame
    rgba = f"{_fmt(BOX_RGB)} 1"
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
        f'<geom name="box_{n}" type="box" size="{_fmt(s)}" pos="{_fmt(p)}" rgba="{rgba}" '
        f'mass="{mass:.4g}" friction="1 0.01 0.001"/>'
        for (n, s, p), mass in zip(walls, masses, strict=True)
    )
    return f"""
    <body name="box" pos="0.55 0 {dz:.5g}">
      <freejoint name="box_free"/>
      {geoms}
      <body name="lid" pos="{-dx:.5g} 0 {z_top:.5g}">
        <joint name="lid_hinge" type="hinge" axis="0 -1 0" range="0 {LID_MAX_OPEN:.6g}"
               damping="{LID_DAMPING}" frictionloss="{LID_FRICTIONLOSS}" armature="0.0005"/>
        <geom name="lid" type="box" size="{dx:.5g} {dy:.5g} {LID_THICKNESS / 2:.5g}"
              pos="{dx:.5g} 0 {LID_THICKNESS / 2:.5g}" rgba="{rgba}" mass="{LID_MASS}"
              friction="0.6 0.01 0.001"/>
      </body>
    </body>"""


def cup_xml() -> str:
    """MJCF of the cup alone: body ``body`` (``cup_body`` once attached), origin at its centre.

    Its axis and opening are along +z; :func:`build_model` attaches it to the Panda's last link
    with that axis along the end-effector's -x axis.
    """
    ring = _ring(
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
        f'pos="0 0 {-CUP_HEIGHT / 2 + CUP_WALL / 2:.5g}" rgba="{_fmt(CUP_RGB)} 1" mass="0.02" '
        'contype="3" conaffinity="2"/>'
    )
    return f'<mujoco><worldbody><body name="body">\n{ring}\n{bottom}\n</body></worldbody></mujoco>'


def _pellets() -> str:
    out = []
    for i in range(N_PELLETS):
        out.append(
            f'<body name="pellet{i}" pos="0 0 {0.3 + 0.02 * i:.4g}">'
            f'<freejoint name="pellet{i}_free"/>'
            f'<geom name="pellet{i}" type="sphere" size="{PELLET_RADIUS}" mass="{PELLET_MASS}" '
            f'rgba="{_fmt(PELLET_RGB)} 1" condim="1" solref="0.008 1" priority="1"/></body>'
        )
    return "\n".join(out)


def _bowl_body() -> str:
    ring = _ring(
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
        f'rgba="{_fmt(BOWL_RGB)} 1" friction="0.5 0.01 0.001"/>'
    )
    return f'<body name="bowl" pos="0.5 -0.15 0">\n{ring}\n{bottom}\n</body>'


def _lookat_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> str:
    pos, target, up = (np.asarray(v, dtype=float) for v in (pos, target, up))
    forward = target - pos
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    return _fmt(np.concatenate([right, cam_up]))


def scene_xml(spec: SceneSpec) -> str:
    """The MJCF text of the scene for one skill.

    Parameters
    ----------
    spec : SceneSpec
        Skill, camera image size and physics timestep.

    Returns
    -------
    str
        MJCF that includes the Panda files by absolute path; compile it with
        ``mujoco.MjSpec.from_string``, then set ``meshdir`` (see :func:`keyframe_lfd.sim.env`).

    Raises
    ------
    ValueError
        If the skill is unknown or the image size or timestep is not positive.
    """
    if spec.skill not in ("close-box", "pour"):
        raise ValueError(f"expected skill 'close-box' or 'pour', got {spec.skill!r}")
    if spec.width <= 0 or spec.height <= 0:
        raise ValueError(f"expected a positive image size, got {spec.width}x{spec.height}")
    if not spec.timestep > 0:
        raise ValueError(f"expected a positive timestep, got {spec.timestep}")
    fd = franka_assets_dir()
    off_w = max(640, spec.width)
    off_h = max(480, spec.height)
    objects = _box_body() if spec.skill == "close-box" else _bowl_body() + "\n" + _pellets()
    side_pos = (0.55, -1.25, 0.55)
    pour = spec.skill == "pour"
    cam_target = POUR_CAMERA_TARGET if pour else CAMERA_TARGET
    cam_fovy = POUR_CAMERA_FOVY if pour else CAMERA_FOVY
    side_axes = _lookat_xyaxes(side_pos, (0.5, 0.0, 0.12))
    return f"""
<mujoco model="keyframe_lfd_{spec.skill}">
  <include file="{fd / "assets.xml"}"/>
  <compiler angle="radian" meshdir="{fd / "meshes"}" autolimits="true"/>
  <option timestep="{spec.timestep}" integrator="implicitfast" cone="pyramidal"
          solver="CG" iterations="100" tolerance="1e-8">
    <flag autoreset="disable"/>
  </option>
  <visual>
    <global offwidth="{off_w}" offheight="{off_h}"/>
    <quality shadowsize="0" offsamples="0" numslices="10" numstacks="5" numquads="1"/>
    <map znear="0.01" zfar="10"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    <default class="scene">
      <geom group="2"/>
    </default>
  </default>
  <worldbody>
    <light name="top" pos="0.5 0 2.0" dir="0 0 -1" directional="true" castshadow="false"
           diffuse="0.6 0.6 0.6" specular="0 0 0"/>
    <geom name="table" class="scene" type="box" pos="0.45 0 -0.02" size="1.0 1.0 0.02"
          rgba="{_fmt(TABLE_RGB)} 1" friction="1 0.01 0.001"/>
    <camera name="overhead" pos="{_fmt(CAMERA_POS)}"
            xyaxes="{_lookat_xyaxes(CAMERA_POS, cam_target)}" fovy="{cam_fovy}"/>
    <camera name="side" pos="{_fmt(side_pos)}" xyaxes="{side_axes}" fovy="50"/>
    <body name="robot_base" pos="0 0 0">
      <include file="{fd / "chain.xml"}"/>
    </body>
    <frame childclass="scene">
    {objects}
    </frame>
  </worldbody>
  <include file="{fd / "actuator.xml"}"/>
</mujoco>
"""


ROBOT_COLLISION_GROUP = 3
SCENE_GROUP = 2
ROBOT_RGB = (0.9, 0.9, 0.88)
#: Geom groups drawn by the overhead camera and by the side (video) camera.
OVERHEAD_GROUPS = (SCENE_GROUP, ROBOT_COLLISION_GROUP)
SIDE_GROUPS = (0, SCENE_GROUP)

#: Robot bodies that get gravity compensation (the cup is attached to the last link).
ROBOT_BODY_PREFIXES = ("panda0_", "cup")


def build_model(spec: SceneSpec):
    """Compile the scene of one skill into a ``mujoco.MjModel``.

    The Panda bodies (and the cup, for pour) are gravity-compensated (``body_gravcomp = 1``), as
    the paper's arm is in software.

    Parameters
    ----------
    spec : SceneSpec

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    mj_spec = mujoco.MjSpec.from_string(scene_xml(spec))
    mj_spec.meshdir = str(franka_assets_dir() / "meshes")
    if spec.skill == "pour":
        cup_spec = mujoco.MjSpec.from_string(cup_xml())
        # end-effector site in the last link's frame (chain.xml): pos (0, 0, 0.21), yaw -45 deg
        site_quat = np.array([math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8)])
        site_pos = np.array([0.0, 0.0, 0.21])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, site_quat)
        pos = site_pos + rot.reshape(3, 3) @ np.asarray(CUP_OFFSET)
        ry = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])  # z -> -x
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, site_quat, ry)
        frame = mj_spec.body("panda0_link7").add_frame(pos=pos, quat=quat)
        frame.attach_body(cup_spec.body("body"), "cup_", "")
    for body in mj_spec.bodies:
        if body.name.startswith(ROBOT_BODY_PREFIXES):
            body.gravcomp = 1.0
    model = mj_spec.compile()
    # The overhead camera draws the robot's coarse collision hulls (group 3) instead of its
    # 70k-vertex visual meshes (group 0): 1-2 ms instead of ~12 ms per frame on llvmpipe. Give
    # them the arm's white-grey, opaque.
    robot = model.geom_group == ROBOT_COLLISION_GROUP
    model.geom_rgba[robot] = (*ROBOT_RGB, 1.0)
    return model
