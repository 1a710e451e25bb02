"""The pour skill (:mod:`keyframe_lfd.sim.skills.pour`): the held cup's frame, the teacher's
keyframes, the oracle at and around its thresholds, the cup, bowl and pellets as MuJoCo builds
them, and the scene that fills the cup once and restores it at every reset.

Poses are checked with scipy's rotations (not the skill's own geometry), the oracle by hand
arithmetic, the scene by MuJoCo's own state."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from keyframe_lfd.sim import make_env
from keyframe_lfd.sim import scene as sc
from keyframe_lfd.sim.skills import pour as cp
from test_close_box import zeros_observe

#: Ry(-90 deg): the cup's frame in the hand's, written out: the cup's axis (z) is the hand's -x.
CUP_ROT_IN_EE = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def pour_env():
    env = make_env("pour", observe=zeros_observe)
    yield env
    env.close()


def _mat(quat) -> np.ndarray:
    return Rotation.from_quat(np.asarray(quat, dtype=float), scalar_first=True).as_matrix()


def _cup_of(ee_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The held cup's centre and axis (robot or bowl frame) for an end-effector pose: 4 cm
    ahead of the site along its approach axis (z), the axis along the hand's -x."""
    R = _mat(ee_pose[3:])
    return ee_pose[:3] + 0.04 * R[:, 2], -R[:, 0]


def _tilt_axis(tilt_deg: float) -> np.ndarray:
    """The axis of a cup tipped forwards (towards +x, the bowl) by ``tilt_deg`` about y."""
    t = math.radians(tilt_deg)
    return np.array([math.sin(t), 0.0, math.cos(t)])


# ------------------------------------------------------------------------- the held cup's frame


def test_cup_to_ee_puts_the_cup_4_cm_ahead_of_the_hand_with_its_axis_along_the_hands_minus_x():
    rng = np.random.default_rng(0)
    for _ in range(5):
        cup = np.concatenate([rng.uniform(-0.5, 0.5, 3), Rotation.random(rng=rng).as_quat()])
        cup[3:] = cup[[6, 3, 4, 5]]  # scalar first
        ee = cp.cup_to_ee(cup)
        assert ee.shape == (7,)
        R_ee, R_cup = _mat(ee[3:]), _mat(cup[3:])
        assert_allclose(ee[:3] + R_ee @ [0.0, 0.0, 0.04], cup[:3], atol=1e-12)
        assert_allclose(R_ee.T @ R_cup, CUP_ROT_IN_EE, atol=1e-12)


def test_the_home_orientation_approaches_along_minus_y_with_the_hand_x_down_and_the_cup_upright():
    R = _mat(cp.QUAT_POUR)
    assert_allclose(R[:, 2], [0.0, -1.0, 0.0], atol=1e-12)  # approach axis
    assert_allclose(R[:, 0], [0.0, 0.0, -1.0], atol=1e-12)
    assert_allclose(R @ CUP_ROT_IN_EE[:, 2], [0.0, 0.0, 1.0], atol=1e-12)


# --------------------------------------------------------------------------------- the teacher

#: The cup centres (bowl frame) and forward tilts (deg) of the good script (module docstring).
GOOD_CUP = [
    ((-0.140, 0.0, 0.190), 0.0),
    ((-0.090, 0.0, 0.165), 45.0),
    ((-0.070, 0.0, 0.150), 125.0),
    ((-0.130, 0.0, 0.300), 0.0),
]


def _check_cups(keyframes: np.ndarray, expected) -> None:
    assert keyframes.shape == (len(expected), 7)
    for kf, (centre, tilt) in zip(keyframes, expected, strict=True):
        c, axis = _cup_of(kf)
        assert_allclose(c, centre, atol=1e-12)
        assert_allclose(axis, _tilt_axis(tilt), atol=1e-12)
        # tipping about y leaves the hand's approach axis horizontal, along -y
        assert_allclose(_mat(kf[3:])[:, 2], [0.0, -1.0, 0.0], atol=1e-12)


def test_the_good_script_brings_the_cup_over_the_rim_tilts_it_to_125_deg_and_rights_it():
    _check_cups(cp.script("good"), GOOD_CUP)
    _check_cups(cp.script(), GOOD_CUP)  # the defaults: good, no style
    assert_allclose(cp.script(), cp.script("good", 0.0), atol=0)


@pytest.mark.parametrize("style_deg", [-7.0, 9.0])
def test_the_style_tips_only_the_tilted_keyframes(style_deg):
    expected = [(c, t + style_deg if t > 0 else 0.0) for c, t in GOOD_CUP]
    _check_cups(cp.script("good", math.radians(style_deg)), expected)


@pytest.mark.parametrize("style_deg", [0.0, -7.0, 9.0])
def test_the_bad_pour_is_1p5_cm_further_1_cm_higher_and_45_deg_less_tilted(style_deg):
    s = style_deg
    expected = [
        GOOD_CUP[0],
        ((-0.105, 0.0, 0.175), 45.0 + s),  # over the rim: further and higher, tilt as good
        ((-0.085, 0.0, 0.160), 80.0 + s),  # the pour: 45 deg less
        GOOD_CUP[3],
    ]
    _check_cups(cp.script("bad", math.radians(s)), expected)


def test_an_unknown_kind_is_refused_naming_the_kinds():
    with pytest.raises(ValueError) as err:
        cp.script("ugly")
    assert str(err.value) == "expected kind in ('good', 'bad'), got 'ugly'"


@pytest.mark.parametrize("style_deg", [0.0, 8.0])
def test_the_extra_keyframe_is_a_first_upright_stop_before_the_first_keyframe(style_deg):
    idx, kf = cp.extra_keyframe("good", math.radians(style_deg))
    assert idx == 0
    _check_cups(kf[None], [((-0.190, 0.0, 0.240), 0.0)])
    idx, bad = cp.extra_keyframe("bad", math.radians(style_deg))
    assert idx == 0
    c, _ = _cup_of(bad)
    assert_allclose(c, [-0.205, 0.0, 0.250], atol=1e-12)  # the bad teacher's offset


def test_the_bad_teachers_extra_stop_is_upright_too():
    _, kf = cp.extra_keyframe("bad")
    _, axis = _cup_of(kf)
    assert_allclose(axis, [0.0, 0.0, 1.0], atol=1e-12)


# ---------------------------------------------------------------------------------- the oracle

BOWL = np.array([0.61, -0.02, 0.0, math.cos(0.2), 0.0, 0.0, math.sin(0.2)])


def _inside(points, bowl=BOWL, **kw) -> list[bool]:
    return cp.pellets_in_bowl(np.asarray(points, dtype=float), bowl, **kw).tolist()


def test_a_pellet_is_in_the_bowl_strictly_within_its_inner_radius():
    x0, y0 = BOWL[:2]
    z = 0.03
    # along x, along y, and diagonally (hypot), at and around 0.075 m from the axis
    pts = [
        [x0 + 0.0749, y0, z],
        [x0 - 0.0749, y0, z],
        [x0, y0 + 0.0749, z],
        [x0, y0 - 0.0751, z],
        [x0 + 0.0751, y0, z],
        [x0 + 0.05, y0 + 0.055, z],  # 0.0743 from the axis
        [x0 + 0.05, y0 + 0.056, z],  # 0.0751
        [0.075, 0.0, z],  # exactly on the radius of a bowl at the origin: not inside
    ]
    bowl0 = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    got = _inside(pts[:-1]) + _inside(pts[-1:], bowl0)
    assert got == [True, True, True, False, False, True, False, False]


def test_a_pellet_is_in_the_bowl_below_its_rim_plus_a_radius_and_above_the_table_tolerance():
    bowl = np.array([0.6, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    zs = [0.065 + 0.008, 0.0729, 0.0731, 0.0, -0.0099, -0.01, -0.0101, 0.028]
    got = _inside([[0.6, 0.0, z] for z in zs], bowl)
    assert got == [False, True, False, True, True, False, False, True]
    # the bowl's pose gives the heights: the same pellets 5 cm higher, over a bowl 5 cm higher
    raised = bowl + [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0]
    assert _inside([[0.6, 0.0, z + 0.05] for z in zs[1:3]], raised) == [True, False]


def test_pellets_in_bowl_takes_the_bowl_size_it_is_given():
    bowl = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    pts = [[0.09, 0.0, 0.03], [0.0, 0.0, 0.1], [0.0, 0.0, 0.111]]
    assert _inside(pts, bowl) == [False, False, False]
    got = _inside(pts, bowl, inner_radius=0.1, rim_height=0.09, pellet_radius=0.02)
    assert got == [True, True, False]
    assert _inside(pts[2:], bowl, rim_height=0.09, pellet_radius=0.0211) == [True]


def test_pellets_in_bowl_ignores_the_bowls_yaw_and_keeps_the_order_of_the_pellets():
    yaw0 = BOWL.copy()
    yaw0[3:] = [1.0, 0.0, 0.0, 0.0]
    pts = BOWL[:3] + np.array([[0.0, 0.07, 0.03], [0.0, 0.08, 0.03], [0.07, 0.0, 0.03]])
    assert _inside(pts) == _inside(pts, yaw0) == [True, False, True]
    assert cp.pellets_in_bowl(np.zeros((0, 3)), BOWL).shape == (0,)


@pytest.mark.parametrize("shape", [(3,), (4, 2), (2, 3, 3)])
def test_pellet_positions_of_the_wrong_shape_are_refused(shape):
    with pytest.raises(ValueError) as err:
        cp.pellets_in_bowl(np.zeros(shape), BOWL)
    assert str(err.value) == f"expected pellet positions of shape (n, 3), got {shape}"


def test_the_pour_succeeds_from_70_percent_of_the_pellets_in_the_bowl():
    r = cp.pour_oracle(21, 30)  # 21/30 is 0.7 exactly
    assert r.success is True
    assert r.reason == "21/30 pellets in the bowl (>= 70%)"
    assert r.measurements == {"pellets_in_bowl": 21, "pellets_total": 30, "poured_fraction": 0.7}
    r = cp.pour_oracle(20, 30)
    assert r.success is False
    assert r.reason == "only 20/30 pellets in the bowl (< 70%)"
    assert r.measurements["poured_fraction"] == pytest.approx(2 / 3, abs=1e-15)
    assert cp.pour_oracle(7, 10).success and not cp.pour_oracle(6, 10).success
    assert cp.pour_oracle(30, 30).success and cp.pour_oracle(1, 1).success
    r = cp.pour_oracle(0, 30)
    assert not r.success and r.measurements["poured_fraction"] == 0.0


def test_the_pour_oracles_measurements_are_plain_python_numbers():
    r = cp.pour_oracle(np.int64(22), np.int64(30))
    m = r.measurements
    assert [type(m[k]) for k in ("pellets_in_bowl", "pellets_total", "poured_fraction")] == [
        int,
        int,
        float,
    ]
    assert m["pellets_in_bowl"] == 22 and m["pellets_total"] == 30
    assert m["poured_fraction"] == pytest.approx(22 / 30, abs=1e-15)


@pytest.mark.parametrize("n_inside, n_total", [(31, 30), (-1, 30), (0, 0), (0, -3), (2, 1)])
def test_impossible_pellet_counts_are_refused(n_inside, n_total):
    with pytest.raises(ValueError) as err:
        cp.pour_oracle(n_inside, n_total)
    assert str(err.value) == (
        f"expected 0 <= n_inside <= n_total and n_total > 0, got {n_inside}, {n_total}"
    )


# ---------------------------------------------------------------------- cup, bowl and pellets


def _collide(m: mujoco.MjModel, g1: int, g2: int) -> bool:
    """MuJoCo's contype/conaffinity filter for a pair of geoms."""
    return bool(
        (m.geom_contype[g1] & m.geom_conaffinity[g2])
        or (m.geom_contype[g2] & m.geom_conaffinity[g1])
    )


def _box_extent(m: mujoco.MjModel, d: mujoco.MjData, g: int, frame: int) -> tuple:
    """A wall box's distance range from the z axis of body ``frame`` (its thickness runs
    radially) and its height range, in that body's frame."""
    R = d.xmat[frame].reshape(3, 3)
    centre = R.T @ (d.geom_xpos[g] - d.xpos[frame])
    r = math.hypot(centre[0], centre[1])
    half = m.geom_size[g]
    return r - half[0], r + half[0], centre[2] - half[2], centre[2] + half[2]


def test_the_cup_is_a_16_sided_3_5_cm_by_10_cm_cup_centred_on_its_origin():
    m = mujoco.MjModel.from_xml_string(cp._cup_xml())
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    body = m.body("body").id
    walls = [g for g in range(m.ngeom) if m.geom(g).name.startswith("wall")]
    assert len(walls) == 16 and m.ngeom == 17
    ext = np.array([_box_extent(m, d, g, body) for g in walls])
    assert_allclose(ext[:, 0], 0.031, atol=1e-5)  # inner radius: outer 3.5 cm less the wall
    assert_allclose(ext[:, 1], 0.035, atol=1e-5)
    assert_allclose(ext[:, 2:], np.tile([-0.05, 0.05], (16, 1)), atol=1e-5)
    bottom = m.geom("bottom").id
    assert m.geom_type[bottom] == mujoco.mjtGeom.mjGEOM_CYLINDER
    r, half = m.geom_size[bottom][:2]
    z = d.geom_xpos[bottom][2]
    assert_allclose([r, z - half, z + half], [0.035, -0.05, -0.046], atol=1e-5)
    # light: 16 walls of 6 g and a 20 g bottom
    assert m.body_subtreemass[body] == pytest.approx(16 * 0.006 + 0.02, abs=1e-9)


def test_the_bowl_is_24_sided_7_5_cm_inside_6_5_cm_high_on_a_2_cm_base_and_pellets_are_free():
    """The skill's objects built from ``_objects_xml`` (the module's value is computed once at
    import): the bowl's walls and base as MuJoCo places them, and 30 free, frictionless
    pellets stacked apart above the table."""
    m = sc.build_model(dataclasses.replace(cp.POUR, objects_xml=cp._objects_xml()))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bowl = m.body("bowl").id
    walls = [g for g in range(m.ngeom) if m.geom(g).name.startswith("bowl_wall")]
    assert len(walls) == 24
    ext = np.array([_box_extent(m, d, g, bowl) for g in walls])
    assert_allclose(ext, np.tile([0.075, 0.081, 0.0, 0.065], (24, 1)), atol=1e-5)
    base = m.geom("bowl_bottom").id
    r, half = m.geom_size[base][:2]
    z = d.geom_xpos[base][2] - d.xpos[bowl][2]
    # the inner floor 2 cm up: above the perception's 1 cm table tolerance
    assert_allclose([r, z - half, z + half], [0.081, 0.0, 0.02], atol=1e-5)
    assert {m.geom_bodyid[g] for g in [*walls, base]} == {bowl}
    assert_allclose(m.geom_friction[[*walls, base]], np.tile([0.5, 0.01, 0.001], (25, 1)))
    assert_allclose(m.geom_rgba[[*walls, base], :3], np.tile(cp.BOWL_RGB, (25, 1)), atol=1e-6)
    pellets = [m.geom(f"pellet{i}").id for i in range(cp.N_PELLETS)]
    with pytest.raises(KeyError):
        m.geom(f"pellet{cp.N_PELLETS}")
    bodies = m.geom_bodyid[pellets]
    assert len(set(bodies)) == 30
    for b in bodies:
        assert m.body_jntnum[b] == 1
        assert m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE
    assert_allclose(m.geom_size[pellets, 0], 0.008)
    assert_allclose(m.body_mass[bodies], 0.0025)
    assert (m.geom_condim[pellets] == 1).all()  # frictionless
    assert (m.geom_priority[pellets] == 1).all()
    assert_allclose(m.geom_solref[pellets], np.tile([0.008, 1.0], (30, 1)))
    assert_allclose(m.geom_rgba[pellets, :3], np.tile(cp.PELLET_RGB, (30, 1)), atol=1e-6)
    # as built (before the scene fills the cup): apart from each other and above the table
    pos = d.xpos[bodies]
    assert pdist(pos).min() > 2 * 0.008
    assert pos[:, 2].min() > 0.008
    # and below 1 m: where they are parked sets the model's extent, hence the clipping planes
    # of the overhead camera (MuJoCo's znear and zfar are fractions of it)
    assert pos[:, 2].max() < 1.0


def test_the_objects_mjcf_has_no_stray_text():
    """MuJoCo ignores text between elements; the MJCF of the cup and of the objects has
    none (every element's text and tail is blank)."""
    import xml.etree.ElementTree as ET

    for xml in (cp._cup_xml(), f"<mujoco><worldbody>{cp._objects_xml()}</worldbody></mujoco>"):
        root = ET.fromstring(xml)
        for el in root.iter():
            assert not (el.text or "").strip() and not (el.tail or "").strip(), el.tag


def test_the_cup_is_held_4_cm_ahead_of_the_hand_collides_with_all_but_the_fingers():
    m = sc.build_model(cp.POUR)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    d.qpos[:7] += rng.uniform(-0.5, 0.5, 7)  # any arm posture
    mujoco.mj_forward(m, d)
    cup, site = m.body("cup_body").id, m.site("end_effector").id
    R_site = d.site_xmat[site].reshape(3, 3)
    R_cup = d.xmat[cup].reshape(3, 3)
    assert_allclose(R_site.T @ (d.xpos[cup] - d.site_xpos[site]), [0.0, 0.0, 0.04], atol=1e-6)
    assert_allclose(R_site.T @ R_cup, CUP_ROT_IN_EE, atol=1e-6)  # chain.xml: 6 digits
    assert m.body_parentid[cup] == m.body("panda0_link7").id
    assert m.body_gravcomp[cup] == 1.0
    cup_geoms = np.flatnonzero(m.geom_bodyid == cup)
    assert len(cup_geoms) == 17
    fingers = [
        g
        for g in range(m.ngeom)
        if "finger" in m.body(m.geom_bodyid[g]).name and m.geom_contype[g] | m.geom_conaffinity[g]
    ]
    table = [g for g in range(m.ngeom) if m.geom_bodyid[g] == 0 and m.geom_contype[g]]
    others = {
        "pellet": [m.geom("pellet0").id],
        "bowl": [m.geom("bowl_wall0").id, m.geom("bowl_bottom").id],
        "table": table,
        "arm": [
            g
            for g in range(m.ngeom)
            if m.body(m.geom_bodyid[g]).name == "panda0_link6" and m.geom_contype[g]
        ],
    }
    assert fingers and all(others.values())
    for g in cup_geoms:
        assert not any(_collide(m, g, f) for f in fingers)
        for name, gs in others.items():
            assert all(_collide(m, g, o) for o in gs), name


# ----------------------------------------------------------------------------------- the scene


class _Host:
    """The environment as a :class:`SimHost`, recording the state the scene hands to the
    settling (``hold_home``) and optionally disturbing the arm or the pellets."""

    def __init__(self, env, turn_wrist: float = 0.0, lose_pellet: bool = False) -> None:
        self.env, self.model, self.data, self.config = env, env.model, env.data, env.config
        self.turn_wrist, self.lose_pellet = turn_wrist, lose_pellet
        self.settle_steps: list[int] = []

    def set_robot_home(self) -> None:
        self.env.set_robot_home()
        self.data.qpos[self.env._arm_qadr[6]] += self.turn_wrist  # about the approach axis

    def hold_home(self, nstep: int) -> None:
        m, d = self.model, self.data
        self.settle_steps.append(nstep)
        cup = m.body("cup_body").id
        self.cup = d.xpos[cup].copy(), d.xmat[cup].reshape(3, 3).copy()
        self.pellets = np.array([d.xpos[m.body(f"pellet{i}").id] for i in range(cp.N_PELLETS)])
        adr = [m.jnt_qposadr[m.joint(f"pellet{i}_free").id] for i in range(cp.N_PELLETS)]
        self.quats = np.array([d.qpos[a + 3 : a + 7] for a in adr])  # as set, unnormalised
        self.env.hold_home(nstep)
        if self.lose_pellet:
            a = m.jnt_qposadr[m.joint("pellet7_free").id]
            d.qpos[a : a + 3] = [0.3, 0.3, 0.05]
            mujoco.mj_forward(m, d)


def _pellet_state(env) -> tuple[np.ndarray, np.ndarray]:
    m, d = env.model, env.data
    bodies = [m.body(f"pellet{i}").id for i in range(cp.N_PELLETS)]
    dofs = [m.jnt_dofadr[m.joint(f"pellet{i}_free").id] for i in range(cp.N_PELLETS)]
    return d.xpos[bodies].copy(), np.array([d.qvel[a : a + 6] for a in dofs])


def test_the_pellets_start_in_a_loose_lattice_in_the_cup_and_settle_in_it_for_a_second(pour_env):
    host = _Host(pour_env)
    scene = cp.BowlScene(host)
    assert host.settle_steps == [round(1.0 / 0.004)]
    # the bowl stands on the table at the object centre meanwhile
    assert_array_equal(pour_env.model.body_pos[pour_env.model.body("bowl").id], [0.6, 0.0, 0.0])
    centre, R = host.cup
    assert R[2, 2] > 0.999  # the cup upright at home
    rel = host.pellets - centre  # the lattice is laid out along the world's axes
    radial = np.hypot(rel[:, 0], rel[:, 1])
    # clear of the wall (inner radius 3.1 cm) by a millimetre, the lowest 1 mm above the floor
    assert radial.max() + 0.008 < 0.031 - 0.001
    assert rel[:, 2].min() == pytest.approx(-0.05 + 0.004 + 0.008 + 0.001, abs=1e-12)
    # loose: neighbours 2.05 radii apart (0.4 mm gaps), in 8 layers of 4 (30 pellets), odd
    # layers shifted 0.3 radii along x so that the layers interleave
    assert pdist(host.pellets).min() == pytest.approx(2.05 * 0.008, abs=1e-12)
    heights = np.unique(np.round(rel[:, 2], 9))
    assert_allclose(np.diff(heights), 2.05 * 0.008, atol=1e-9)
    assert len(heights) == 8
    assert_allclose(np.ptp(rel[:, :2], axis=0), [2.05 * 0.008 + 0.3 * 0.008, 2.05 * 0.008])
    assert_allclose(np.linalg.norm(host.quats, axis=1), 1.0, atol=1e-12)
    # the settled state: every pellet inside the cup below its rim, at rest
    mujoco.mj_setState(
        pour_env.model, pour_env.data, scene._settled, mujoco.mjtState.mjSTATE_INTEGRATION
    )
    mujoco.mj_forward(pour_env.model, pour_env.data)
    pos, vel = _pellet_state(pour_env)
    cup = pour_env.model.body("cup_body").id
    local = (pos - pour_env.data.xpos[cup]) @ pour_env.data.xmat[cup].reshape(3, 3)
    assert np.hypot(local[:, 0], local[:, 1]).max() < 0.031 - 0.008 + 5e-4
    assert local[:, 2].min() > -0.046 + 0.008 - 1e-3 and local[:, 2].max() < 0.05 - 0.008
    assert np.abs(vel).max() < 1e-3


def test_a_cup_that_is_not_upright_at_home_is_refused(pour_env):
    with pytest.raises(
        ValueError, match=r"^expected the cup upright at the home pose, got axis \["
    ):
        cp.BowlScene(_Host(pour_env, turn_wrist=math.radians(25.0)))


def test_a_pellet_lost_while_settling_is_refused(pour_env):
    with pytest.raises(ValueError) as err:
        cp.BowlScene(_Host(pour_env, lose_pellet=True))
    assert str(err.value) == "expected all 30 pellets in the cup, got 29"


def test_the_cup_counts_pellets_strictly_within_its_radius_and_half_height(pour_env):
    m, d = pour_env.model, pour_env.data
    scene = pour_env.scene
    pour_env.reset(np.random.default_rng(3))
    cup = m.body("cup_body").id
    centre, R = d.xpos[cup].copy(), d.xmat[cup].reshape(3, 3).copy()
    adr = [m.jnt_qposadr[m.joint(f"pellet{i}_free").id] for i in range(cp.N_PELLETS)]
    for a in adr:  # all out of the cup, on the table far away
        d.qpos[a : a + 3] = [0.2, -0.4, 0.01]
    probes = {
        (0.0, 0.0, 0.0): 1,
        (0.0349, 0.0, 0.0): 1,
        (-0.0349, 0.0, 0.0): 1,
        (0.0, 0.0349, 0.0): 1,
        (0.0, -0.0351, 0.0): 0,
        (0.0351, 0.0, 0.0): 0,
        (0.024, 0.026, 0.0): 0,  # 0.0354 from the axis
        (0.0, 0.0, 0.0499): 1,
        (0.0, 0.0, -0.0499): 1,
        (0.0, 0.0, 0.0501): 0,
        (0.0, 0.0, -0.0501): 0,
    }
    counted = {}
    for p, _ in probes.items():
        d.qpos[adr[4] : adr[4] + 3] = centre + R @ np.array(p)
        mujoco.mj_kinematics(m, d)
        counted[p] = scene._pellets_in_cup()
    assert counted == probes


def test_reset_restores_the_settled_cup_and_places_the_static_bowl(pour_env):
    m, d = pour_env.model, pour_env.data
    scene = pour_env.scene
    yaw = 0.3
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    pose = scene.reset(np.array([0.58, 0.02]), quat)
    assert_array_equal(pose, [0.58, 0.02, 0.0, *quat])
    mujoco.mj_forward(m, d)
    first = d.qpos.copy()
    bowl = m.body("bowl").id
    assert_allclose(d.xpos[bowl], [0.58, 0.02, 0.0], atol=1e-12)
    assert_allclose(d.xquat[bowl], quat, atol=1e-12)
    pos, vel = _pellet_state(pour_env)
    assert np.abs(vel).max() < 1e-3
    assert scene._pellets_in_cup() == 30
    pour_env.hold_home(20)
    d.qpos[pour_env._arm_qadr] += 0.1
    scene.reset(np.array([0.62, -0.01]), np.array([1.0, 0.0, 0.0, 0.0]))
    mujoco.mj_forward(m, d)
    assert_array_equal(d.qpos, first)  # the same state at every reset
    assert_allclose(d.xpos[bowl], [0.62, -0.01, 0.0], atol=1e-12)
    assert_allclose(d.xquat[bowl], [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert_allclose(d.qpos[pour_env._arm_qadr], pour_env.q_home, atol=0.01)  # held at home


def test_the_judge_counts_the_pellets_in_the_bowl_where_it_was_placed(pour_env):
    m, d = pour_env.model, pour_env.data
    scene = pour_env.scene
    start = scene.reset(np.array([0.6, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    mujoco.mj_forward(m, d)
    r = scene.judge(start)
    assert not r.success and r.measurements["pellets_in_bowl"] == 0
    assert r.measurements["pellets_total"] == 30
    adr = [m.jnt_qposadr[m.joint(f"pellet{i}_free").id] for i in range(cp.N_PELLETS)]
    for k, a in enumerate(adr):  # 21 on the bowl's floor, 9 on the table beside it
        x = 0.6 - 0.05 + 0.01 * (k % 7) if k < 21 else 0.75 + 0.01 * k
        d.qpos[a : a + 3] = [x, 0.02 * (k // 7) - 0.02, 0.03]
    mujoco.mj_kinematics(m, d)
    r = scene.judge(start)
    assert r.success and r.reason == "21/30 pellets in the bowl (>= 70%)"
    # judged against the pose it is given: 3 cm further away, the row of pellets nearest the
    # robot (bowl x -0.08) is outside, the rest (x -0.07..-0.02, y 0, +-0.02) inside: 3 x 6
    r = scene.judge(start + [0.03, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not r.success and r.reason == "only 18/30 pellets in the bowl (< 70%)"


def test_a_pellet_exactly_on_the_cups_wall_or_rim_is_not_in_it(pour_env):
    """The count's bounds are strict: with the cup's frame set by hand (at the origin, axes
    the world's) a pellet at exactly 3.5 cm from the axis or 5 cm from the centre is out."""
    m, d = pour_env.model, pour_env.data
    scene = pour_env.scene
    cup = m.body("cup_body").id
    bodies = [m.body(f"pellet{i}").id for i in range(cp.N_PELLETS)]
    try:
        d.xpos[cup] = 0.0
        d.xmat[cup] = np.eye(3).ravel()
        for p, n in [
            ((0.035, 0.0, 0.0), 0),
            ((0.0, -0.035, 0.0), 0),
            ((0.0, 0.0, 0.05), 0),
            ((0.0, 0.0, -0.05), 0),
            ((0.0349, 0.0, 0.0499), 1),
        ]:
            d.xpos[bodies] = [1.0, 1.0, 1.0]
            d.xpos[bodies[0]] = p
            assert scene._pellets_in_cup() == n, p
    finally:
        mujoco.mj_forward(m, d)
