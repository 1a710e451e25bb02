"""Physics of the close-the-box scene (:mod:`keyframe_lfd.sim.skills.close_box`): a light lid on
a nearly frictionless hinge falls shut past vertical, falls open before it, rests only on its
stops (or balanced near vertical), and does not sink into the box when pressed."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from keyframe_lfd.geometry import to_robot_frame
from keyframe_lfd.perception import N_FEATURES
from keyframe_lfd.sim import make_env
from keyframe_lfd.sim.skills import close_box as cb

G = 9.81


def zeros_observe(rgb, depth, K, T_cam, target_rgb):
    return np.zeros(N_FEATURES)


@pytest.fixture(scope="module")
def clb():
    env = make_env("close-box", observe=zeros_observe)
    yield env
    env.close()


def _lid(env) -> tuple[int, int]:
    j = env.model.joint("lid_hinge").id
    return env.model.jnt_qposadr[j], env.model.jnt_dofadr[j]


def release(env, angle_deg: float, seconds: float) -> np.ndarray:
    """The lid let go at rest at ``angle_deg``, the arm holding home: its angle (deg) at every
    physics step for ``seconds``."""
    qadr, _ = _lid(env)
    env.reset(np.random.default_rng(50))
    env.data.qpos[qadr] = math.radians(angle_deg)
    mujoco.mj_forward(env.model, env.data)
    out = np.empty(round(seconds / env.model.opt.timestep))
    for k in range(len(out)):
        env.hold_home(1)
        out[k] = math.degrees(env.data.qpos[qadr])
    assert env._fault() is None
    return out


def test_hinge_is_a_light_nearly_frictionless_crease(clb):
    m = clb.model
    _, dof = _lid(clb)
    lid = m.body("lid").id
    length = cb.BOX_SIZE[0]
    # cardboard: ~0.5 kg/m^2 over the lid's area (corrugated board)
    assert 0.3 < m.body_mass[lid] / (cb.BOX_SIZE[0] * cb.BOX_SIZE[1]) < 0.8
    gravity_torque = m.body_mass[lid] * G * length / 2
    assert m.dof_frictionloss[dof] < 0.2 * gravity_torque
    inertia = m.body_mass[lid] * length**2 / 3
    assert m.dof_armature[dof] <= 0.1 * inertia
    assert inertia / max(m.dof_damping[dof], 1e-12) > 1.0  # the damping's time constant, s
    # it starts resting on its open stop
    assert m.jnt_range[m.joint("lid_hinge").id, 1] == pytest.approx(cb.LID_START_OPEN, abs=1e-5)


def test_hinge_damping_is_the_air_drag_of_a_swinging_flat_lid(clb):
    """The damping stands for the air's drag on the lid (no other damping in a crease): a flat
    plate of the lid's size turning about one edge at omega feels a drag torque
    int_0^L 0.5 rho C_d w (omega r)^2 r dr = rho C_d w omega^2 L^4 / 8, which, divided by omega,
    is a linear damping. At the few rad/s of a pushed lid (2-5 rad/s; air 1.2 kg/m^3, a flat
    plate's C_d 1.2) it is 0.8e-5 to 2e-5 N m s/rad: the model's damping lies in that band."""
    m = clb.model
    _, dof = _lid(clb)
    rho, c_d, width, length = 1.2, 1.2, cb.BOX_SIZE[1], cb.BOX_SIZE[0]
    band = [rho * c_d * width * omega * length**4 / 8 for omega in (2.0, 5.0)]
    assert band[0] <= m.dof_damping[dof] <= band[1], (m.dof_damping[dof], band)


def test_lid_stop_softness_is_within_mujocos_valid_range(clb):
    """MuJoCo clamps a constraint's impedance to [0.0001, 0.9999] without a word, so a value
    outside it silently becomes another: the stops' solimp must be valid as written, with
    d0 <= dwidth (stiffer as the lid sinks) and a positive width."""
    m = clb.model
    j = m.joint("lid_hinge").id
    d0, dwidth, width = m.jnt_solimp[j, :3]
    assert 0.0001 <= d0 <= dwidth <= 0.9999, (d0, dwidth)
    assert 0 < width < 0.01  # metres (radians here) of sinking over which it stiffens


def test_lid_released_past_vertical_falls_shut_within_a_second(clb):
    trace = release(clb, 90.0 - 15.0, 1.0)
    assert trace[-1] <= 2.0
    assert trace.min() > -3.0 and trace[-1] > -0.5  # it lands on its stop, not through it


def test_lid_released_before_vertical_falls_open_onto_its_stop(clb):
    trace = release(clb, 90.0 + 15.0, 1.0)
    assert trace[-1] == pytest.approx(math.degrees(cb.LID_MAX_OPEN), abs=0.5)


def _gravity_torque(env, angle_deg: float) -> float:
    """The torque gravity puts on the resting lid at ``angle_deg`` (N m, + opens it), as
    MuJoCo's own inverse dynamics give it: the bias force at rest, sign flipped."""
    qadr, dof = _lid(env)
    env.reset(np.random.default_rng(50))
    env.data.qpos[qadr] = math.radians(angle_deg)
    env.data.qvel[:] = 0.0
    mujoco.mj_forward(env.model, env.data)
    return -float(env.data.qfrc_bias[dof])


def test_lid_balances_only_within_a_degree_or_two_of_its_balance_point(clb):
    """Dry friction holds the lid only where gravity's torque is below it: from the torque
    curve (MuJoCo's inverse dynamics, not the skill's code) the balance point and the band of
    angles where |torque| <= frictionloss; the band is under 2 deg each side (the module's
    asin(1/50) = 1.2 deg), and the lid released 1.5 deg beyond it on either side falls away
    (shut, or onto its open stop). Five times the friction widens the band to 6 deg: caught."""
    _, dof = _lid(clb)
    friction = clb.model.dof_frictionloss[dof]
    lo, hi = 60.0, 120.0  # the balance point: where gravity's torque changes sign
    assert _gravity_torque(clb, lo) < 0 < _gravity_torque(clb, hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _gravity_torque(clb, mid) < 0 else (lo, mid)
    balance = 0.5 * (lo + hi)
    # the half-widths of the band: the angle where |torque| reaches the friction, by bisection
    widths = []
    for side in (-1.0, 1.0):
        a, b = 0.0, 30.0
        for _ in range(40):
            mid = 0.5 * (a + b)
            a, b = (
                (mid, b) if abs(_gravity_torque(clb, balance + side * mid)) < friction else (a, mid)
            )
        widths.append(0.5 * (a + b))
    assert max(widths) < 2.0, widths
    closed = release(clb, balance - max(widths) - 1.5, 2.0)
    assert closed[-1] <= 2.0, closed[-1]
    opened = release(clb, balance + max(widths) + 1.5, 2.0)
    assert opened[-1] == pytest.approx(math.degrees(cb.LID_MAX_OPEN), abs=0.5)


def test_lid_rests_where_it_starts(clb):
    trace = release(clb, math.degrees(cb.LID_START_OPEN), 1.0)
    assert np.ptp(trace) < 0.2


def random_push(rng: np.random.Generator) -> np.ndarray:
    """Keyframes (box frame, (m, 7)): an approach, a push drawn around the teacher's, an
    optional press, the retract."""
    y = rng.uniform(-0.03, 0.03)
    kf = [
        [rng.uniform(-0.19, -0.14), y, rng.uniform(0.14, 0.19)],
        [rng.uniform(-0.10, 0.04), y + rng.uniform(-0.01, 0.01), rng.uniform(0.12, 0.24)],
    ]
    if rng.random() < 0.5:
        kf.append([rng.uniform(-0.04, 0.04), y, rng.uniform(0.10, 0.16)])
    kf.append(list(cb.POSITIONS[3]))
    return np.array([[*p, *cb.QUAT_DOWN] for p in kf])


def test_no_resting_angle_between_closed_and_near_vertical_after_random_pushes(clb):
    """After random pushes and a second's rest the lid is shut (<= the oracle's tolerance) or
    near vertical / on its open stop (>= 80 deg): nothing props it in between."""
    qadr, _ = _lid(clb)
    rng = np.random.default_rng(57)
    angles = []
    for _ in range(8):
        obj = clb.reset(np.random.default_rng(int(rng.integers(2**63))))
        ex = clb.execute(to_robot_frame(random_push(rng), obj))
        assert not ex.reason.startswith("physics fault"), ex.reason
        q = clb.data.qpos[clb._arm_qadr].copy()
        for _ in range(50):
            clb._step(q, np.zeros(7), clb._nsub)
        assert clb._fault() is None
        angles.append(math.degrees(clb.data.qpos[qadr]))
    a = np.array(angles)
    assert np.all((a <= math.degrees(cb.LID_TOLERANCE)) | (a >= 80.0)), a
    assert (a <= 10).any() and (a >= 80).any()  # the draws both close it and miss it


@pytest.mark.parametrize("robot", ["stiff", "compliant"])
def test_pressed_lid_stays_on_its_stop(robot):
    """The teacher's press (5 mm into the closed lid) does not push the lid into the box."""
    env = make_env("close-box", robot=robot, observe=zeros_observe)
    qadr, _ = _lid(env)
    lowest = []
    orig = env.observe

    def watch(frame):
        lowest.append(math.degrees(env.data.qpos[qadr]))
        return orig(frame)

    env.observe = watch
    try:
        obj = env.reset(np.random.default_rng(51))
        ex = env.execute(to_robot_frame(cb.script("good"), obj))
    finally:
        env.close()
    assert ex.success, ex.reason
    assert lowest[2] <= 1.0 and min(lowest) > -0.5, lowest


def test_modify_applies_the_kinds_difference_to_a_recording():
    from keyframe_lfd.geometry import quat_from_axis_angle, quat_multiply
    from keyframe_lfd.sim.teacher import modify

    good = cb.script("good")
    kind = cb.script("bad")
    kind[2, 3:] = quat_multiply(quat_from_axis_angle([1.0, 0.0, 0.0], 0.2), kind[2, 3:])
    np.testing.assert_allclose(modify(good, good, kind), kind, atol=1e-12)
    rec = good.copy()
    rec[:, :3] += 0.004
    out = modify(rec, good, kind)
    np.testing.assert_allclose(out[:, :3], kind[:, :3] + 0.004, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(out[:, 3:] * kind[:, 3:], axis=1)), 1.0, atol=1e-12)


def test_the_teacher_records_where_the_compliant_hand_was():
    """Kinesthetic teaching records the hand's pose: on the compliant arm, pressing the lid
    (the script puts the fingertips 5 mm into it) stops the hand on the lid, and the recorded
    press keyframe is there, above the scripted one; elsewhere the hand is where it was sent.
    A bad demonstration is the recording moved as its kind says."""
    from keyframe_lfd.sim import teacher as T

    env = make_env("close-box", robot="compliant", observe=zeros_observe)
    try:
        demo = T.demonstrate(env, "bad", np.random.default_rng(52))
    finally:
        env.close()
    good, bad = T.demo_keyframes("close-box", "bad", np.random.default_rng(52))
    assert demo.success
    off = (demo.action_keyframes - bad)[:, :3]  # the recording's deviation, the same for both
    assert off[-2, 2] > 1e-3, off  # the press: held up by the lid
    assert np.abs(np.delete(off, -2, axis=0)).max() < 2e-3, off


# ------------------------------------------------------------------------------ the teacher


def _down(keyframes: np.ndarray) -> None:
    """Every keyframe's gripper points straight down (its z axis is the world's -z)."""
    for q in keyframes[:, 3:]:
        R = Rotation.from_quat(q, scalar_first=True).as_matrix()
        np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)


#: The good script's end-effector positions (box frame; the module docstring and POSITIONS).
GOOD = [[-0.165, 0.0, 0.165], [-0.020, 0.0, 0.194], [0.010, 0.0, 0.0965], [-0.120, 0.0, 0.260]]


@pytest.mark.parametrize(
    "kind, moved",
    [
        ("good", {}),
        ("bad", {1: [-0.027, 0.0, 0.027]}),  # CLB-sim: 2.7 cm up and towards the robot
        ("bad-robot", {1: [-0.03, 0.0, 0.04], 2: [0.0, 0.0, 0.03]}),  # CLB-robot
    ],
)
def test_the_scripts_keyframes_are_the_paper_ones_with_the_gripper_down(kind, moved):
    expected = np.array(GOOD)
    for i, d in moved.items():
        expected[i] += d
    for kf in (cb.script(kind), cb.script(kind, 0.3)):  # the style is unused
        assert kf.shape == (4, 7) and kf.dtype == float
        np.testing.assert_allclose(kf[:, :3], expected, atol=1e-15)
        _down(kf)


def test_the_default_script_is_the_good_one():
    np.testing.assert_array_equal(cb.script(), cb.script("good", 0.0))
    np.testing.assert_allclose(cb.script()[:, :3], GOOD, atol=1e-15)


def test_an_unknown_kind_is_refused_naming_the_kinds():
    with pytest.raises(ValueError) as err:
        cb.script("ugly")
    assert str(err.value) == "expected kind in ('good', 'bad', 'bad-robot'), got 'ugly'"


@pytest.mark.parametrize("kind", ["good", "bad", "bad-robot"])
def test_the_extra_keyframe_is_a_first_stop_before_the_approach(kind):
    for idx, kf in (cb.extra_keyframe(kind), cb.extra_keyframe(kind, 0.4)):
        assert idx == 0
        np.testing.assert_allclose(kf[:3], [-0.215, 0.0, 0.235], atol=1e-15)
        _down(kf[None])


# ------------------------------------------------------------------------------ the box


def test_the_box_is_an_open_weighted_container_with_a_lid_hinged_on_its_near_top_edge():
    """The box as ``_box_xml`` writes it (the skill's value is computed once, at import),
    compiled by MuJoCo, the box's centre on the origin: the closed box's outer size is the
    paper's, its bottom on the table, the walls 5 mm, the lid 6 mm on the walls and hinged
    on the near top edge so that a positive angle lifts it; 1.5 kg with 60% in the bottom."""
    from keyframe_lfd.sim import scene as sc

    m = sc.build_model(dataclasses.replace(cb.CLOSE_BOX, objects_xml=cb._box_xml()))
    d = mujoco.MjData(m)
    box, lid = m.body("box").id, m.body("lid").id
    a = m.jnt_qposadr[m.joint("box_free").id]
    q_lid = m.jnt_qposadr[m.joint("lid_hinge").id]
    d.qpos[a : a + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    d.qpos[q_lid] = 0.0
    mujoco.mj_kinematics(m, d)
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in (box, lid)]
    assert len(geoms) == 6
    lo = np.min([d.geom_xpos[g] - m.geom_size[g] for g in geoms], axis=0)
    hi = np.max([d.geom_xpos[g] + m.geom_size[g] for g in geoms], axis=0)
    np.testing.assert_allclose(lo, [-0.054, -0.0825, -0.0515], atol=1e-6)
    np.testing.assert_allclose(hi, [0.054, 0.0825, 0.0515], atol=1e-6)
    # five walls of the box body, each 5 mm thick, the side walls between front and back
    size = {m.geom(g).name: m.geom_size[g] for g in geoms}
    pos = {m.geom(g).name: d.geom_xpos[g] for g in geoms}
    thin = {"box_bottom": 2, "box_front": 0, "box_back": 0, "box_left": 1, "box_right": 1}
    for name, axis in thin.items():
        assert 2 * size[name][axis] == pytest.approx(0.005, abs=1e-9), name
    for name in ("box_front", "box_back", "box_left", "box_right"):  # up to the lid
        assert pos[name][2] - size[name][2] == pytest.approx(-0.0515, abs=1e-6), name
        assert pos[name][2] + size[name][2] == pytest.approx(0.0455, abs=1e-6), name
    for name in ("box_left", "box_right"):
        assert abs(pos[name][0]) + size[name][0] == pytest.approx(0.054 - 0.005, abs=1e-6)
    # each wall's outer face on the box's outside (front: towards the robot, -x)
    for name, axis, face in [
        ("box_front", 0, -0.054),
        ("box_back", 0, 0.054),
        ("box_left", 1, 0.0825),
        ("box_right", 1, -0.0825),
    ]:
        outer = pos[name][axis] + math.copysign(size[name][axis], face)
        assert outer == pytest.approx(face, abs=1e-6), name
    np.testing.assert_allclose(np.sign([pos["box_front"][0], pos["box_left"][1]]), [-1, 1])
    np.testing.assert_allclose(np.sign([pos["box_back"][0], pos["box_right"][1]]), [1, -1])
    # the lid closed lies on the walls; the hinge on the near top edge
    assert 2 * size["lid"][2] == pytest.approx(0.006, abs=1e-9)
    assert pos["lid"][2] - size["lid"][2] == pytest.approx(0.0455, abs=1e-6)
    np.testing.assert_allclose(d.xpos[lid], [-0.054, 0.0, 0.0455], atol=1e-6)
    j = m.joint("lid_hinge").id
    assert m.jnt_bodyid[j] == lid and m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    d.qpos[q_lid] = math.radians(90.0)  # standing up: the lid's centre above the hinge
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(
        d.geom_xpos[m.geom("lid").id], [-0.054 - 0.003, 0.0, 0.0455 + 0.054], atol=1e-6
    )
    # the masses: 1.5 kg in the box, 60% of it in the bottom (its centre of mass low), the
    # lid 9 g
    assert m.body_mass[box] == pytest.approx(1.5, abs=1e-9)
    assert m.body_mass[lid] == pytest.approx(cb.LID_MASS, abs=1e-12)
    com_z = m.body_ipos[box][2]
    expected = 0.6 * (-0.0515 + 0.0025) + 0.4 * (-0.0515 + 0.097 / 2)
    assert com_z == pytest.approx(expected, abs=1e-5)
    # friction: the box on the table 1, the lid 0.6
    for g in geoms:
        mu = 0.6 if m.geom_bodyid[g] == lid else 1.0
        np.testing.assert_allclose(m.geom_friction[g], [mu, 0.01, 0.001], err_msg=m.geom(g).name)
        np.testing.assert_allclose(m.geom_rgba[g], [*cb.BOX_RGB, 1.0], atol=1e-6)


def test_the_box_mjcf_has_no_stray_text():
    """MuJoCo ignores text between elements; the box's MJCF has none."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(f"<worldbody>{cb._box_xml()}</worldbody>")
    for el in root.iter():
        assert not (el.text or "").strip() and not (el.tail or "").strip(), el.tag


def test_the_hinge_carries_the_modules_lid_constants_into_mujoco():
    """The hinge as ``_box_xml`` writes it: its stops, damping, friction, armature and stop
    softness are the module's constants (whose physics the tests above check on the built
    environment), and the box stands on a free joint."""
    from keyframe_lfd.sim import scene as sc

    m = sc.build_model(dataclasses.replace(cb.CLOSE_BOX, objects_xml=cb._box_xml()))
    j = m.joint("lid_hinge").id
    dof = m.jnt_dofadr[j]
    np.testing.assert_allclose(m.jnt_axis[j], [0.0, -1.0, 0.0])
    assert m.jnt_limited[j]
    np.testing.assert_allclose(m.jnt_range[j], [0.0, math.radians(110.0)], atol=1e-5)  # 6 digits
    assert m.dof_damping[dof] == pytest.approx(cb.LID_DAMPING, rel=1e-5)
    assert m.dof_frictionloss[dof] == pytest.approx(cb.LID_FRICTIONLOSS, rel=1e-5)
    assert m.dof_armature[dof] == pytest.approx(cb.LID_ARMATURE, abs=1e-12)
    np.testing.assert_allclose(m.jnt_solref[j], cb.LID_STOP_SOLREF, rtol=1e-5)
    np.testing.assert_allclose(m.jnt_solimp[j, :3], cb.LID_STOP_SOLIMP, rtol=1e-5)
    assert m.jnt_type[m.joint("box_free").id] == mujoco.mjtJoint.mjJNT_FREE
    assert m.jnt_bodyid[m.joint("box_free").id] == m.body("box").id


# ------------------------------------------------------------------------------ the oracle

START = np.array([0.55, -0.01, 0.0515, 1.0, 0.0, 0.0, 0.0])


def _tipped(deg: float, axis=(1.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    """The start pose turned by ``yaw`` about z, then tipped by ``deg`` about a horizontal
    axis (scipy's rotations)."""
    rot = Rotation.from_rotvec(math.radians(deg) * np.array(axis)) * Rotation.from_euler("z", yaw)
    return np.concatenate([START[:3], rot.as_quat(scalar_first=True)])


def test_the_tilt_is_the_angle_between_the_box_up_axis_and_the_worlds():
    for deg, axis, yaw in [(0.0, (1, 0, 0), 1.0), (15.0, (1, 0, 0), 0.0), (35.0, (0, 1, 0), 2.0)]:
        axis = np.array(axis, dtype=float)
        q = _tipped(deg, axis, yaw)[3:]
        assert cb._tilt(q) == pytest.approx(math.radians(deg), abs=1e-9)
        assert cb._tilt(3.0 * q) == pytest.approx(math.radians(deg), abs=1e-9)  # normalised
        assert cb._tilt(-q) == pytest.approx(math.radians(deg), abs=1e-9)
    assert cb._tilt([0.0, 1.0, 0.0, 0.0]) == pytest.approx(math.pi, abs=1e-12)
    assert type(cb._tilt([1, 0, 0, 0])) is float


def test_an_upside_down_box_whose_rounding_passes_minus_one_has_a_tilt_of_180_deg():
    """``1 - 2 (x^2 + y^2)`` of this normalised quaternion (turned 180 deg about a horizontal
    axis) rounds to -1.0000000000000004: clipped, not a math domain error."""
    q = [0.0, 0.9946128276123087, 0.1036596505350456, 0.0]
    assert cb._tilt(q) == pytest.approx(math.pi, abs=1e-12)


def test_the_box_oracle_passes_a_closed_lid_on_a_box_left_in_place():
    r = cb.close_box_oracle(math.radians(4.0), START, START)
    assert r.success is True
    assert r.reason == "lid closed (4.0 deg), box moved 0.0 cm"
    assert r.measurements == {
        "lid_angle_deg": pytest.approx(4.0),
        "box_shift_m": 0.0,
        "box_tilt_deg": 0.0,
    }
    assert [type(v) for v in r.measurements.values()] == [float, float, float]


def test_the_lid_passes_up_to_10_deg_from_closed():
    for deg in (-1.0, 0.0, 9.9, 10.0):  # 10 deg itself (the tolerance) passes
        assert cb.close_box_oracle(math.radians(deg), START, START).success, deg
    r = cb.close_box_oracle(math.radians(10.05), START, START)
    assert r.success is False
    assert r.reason == "lid open 10.1 deg (> 10 deg from closed)"
    r = cb.close_box_oracle(math.radians(90.0), START, START)
    assert r.reason == "lid open 90.0 deg (> 10 deg from closed)"
    assert r.measurements["lid_angle_deg"] == pytest.approx(90.0, abs=1e-12)


def test_the_box_may_move_up_to_5_cm_horizontally():
    start = START.copy()
    start[:2] = 0.0
    for dxy in ([0.05, 0.0], [0.0, -0.0499], [0.03, 0.04]):  # hypot(0.03, 0.04) = 0.05
        moved = start.copy()
        moved[:2] += dxy
        r = cb.close_box_oracle(0.0, moved, start)
        assert r.success, dxy
        assert r.measurements["box_shift_m"] == pytest.approx(math.hypot(*dxy), abs=1e-15)
    raised = start.copy()
    raised[2] += 0.2  # vertically is not pushed
    assert cb.close_box_oracle(0.0, raised, start).measurements["box_shift_m"] == 0.0
    for dxy, text in (([0.0501, 0.0], "5.0"), ([0.0, -0.06], "6.0"), ([0.031, 0.04], "5.1")):
        moved = start.copy()
        moved[:2] += dxy
        r = cb.close_box_oracle(0.0, moved, start)
        assert r.success is False
        assert r.reason == f"box pushed {text} cm (> 5 cm)", dxy
    moved = START + [0.02, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0]
    r = cb.close_box_oracle(0.0, moved, START)
    assert r.reason == "lid closed (0.0 deg), box moved 2.2 cm"


def test_the_box_may_tilt_up_to_20_deg_about_any_horizontal_axis_at_any_yaw():
    for deg, axis, yaw in [(19.9, (1, 0, 0), 0.0), (19.9, (0, 1, 0), 0.7), (19.9, (1, 1, 0), -2)]:
        axis = np.array(axis, dtype=float) / np.linalg.norm(axis)
        r = cb.close_box_oracle(0.0, _tipped(deg, axis, yaw), START)
        assert r.success, (deg, axis)
        assert r.measurements["box_tilt_deg"] == pytest.approx(deg, abs=1e-9)
    for deg, text in ((20.1, "20"), (35.4, "35"), (120.0, "120")):
        r = cb.close_box_oracle(0.0, _tipped(deg, (0.0, 1.0, 0.0), 0.3), START)
        assert r.success is False
        assert r.reason == f"box knocked over (tilt {text} deg > 20 deg)"


def test_a_tipped_box_is_reported_before_a_push_and_a_push_before_an_open_lid():
    tipped_and_pushed = _tipped(30.0) + [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    r = cb.close_box_oracle(math.radians(60.0), tipped_and_pushed, START)
    assert r.reason == "box knocked over (tilt 30 deg > 20 deg)"
    assert r.measurements == {
        "lid_angle_deg": pytest.approx(60.0, abs=1e-12),
        "box_shift_m": pytest.approx(0.1, abs=1e-12),
        "box_tilt_deg": pytest.approx(30.0, abs=1e-9),
    }
    pushed = START + [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    r = cb.close_box_oracle(math.radians(60.0), pushed, START)
    assert r.reason == "box pushed 10.0 cm (> 5 cm)"
    assert r.measurements == {
        "lid_angle_deg": pytest.approx(60.0, abs=1e-12),
        "box_shift_m": pytest.approx(0.1, abs=1e-12),
        "box_tilt_deg": 0.0,
    }


@pytest.mark.parametrize("where", ["lid", "position", "start"])
def test_a_non_finite_state_fails(where):
    lid, pose, start = 0.0, START.copy(), START.copy()
    if where == "lid":
        lid = math.nan
    elif where == "position":
        pose[0] = math.inf
    else:
        start[1] = math.nan
    r = cb.close_box_oracle(lid, pose, start)
    assert r.success is False and r.reason == "non-finite state"
    assert set(r.measurements) == {"lid_angle_deg", "box_shift_m", "box_tilt_deg"}


def test_a_box_pose_with_a_nan_orientation_is_judged_not_raised():
    """A non-finite state is a verdict, not an error: a NaN quaternion (a blown-up simulation)
    reaches ``_tilt``'s clip and ``acos`` without a math domain error."""
    pose = START.copy()
    pose[3:] = math.nan
    r = cb.close_box_oracle(0.0, pose, START)
    assert isinstance(r.success, bool) and isinstance(r.reason, str)
    assert set(r.measurements) == {"lid_angle_deg", "box_shift_m", "box_tilt_deg"}


def test_an_upside_down_box_whose_r22_rounds_below_minus_one_is_knocked_over_not_nan():
    # normalised, this quaternion's 1 - 2 (x^2 + y^2) is -1.0000000000000004 in float64
    quat = np.array([0.0, 0.1257302210933933, -0.1321048632913019, 0.0])
    w, x, y, z = quat / np.linalg.norm(quat)
    assert 1.0 - 2.0 * (x * x + y * y) < -1.0
    pose = np.concatenate([START[:3], quat])
    r = cb.close_box_oracle(0.0, pose, START)
    assert r.measurements["box_tilt_deg"] == 180.0
    assert r.reason == "box knocked over (tilt 180 deg > 20 deg)"


def test_a_box_pose_with_a_nan_orientation_fails_as_a_non_finite_state():
    pose = START.copy()
    pose[3:] = math.nan
    r = cb.close_box_oracle(0.0, pose, START)
    assert r.success is False and r.reason == "non-finite state"


@pytest.mark.parametrize("shapes", [((6,), (7,)), ((7,), (8,)), ((2, 7), (7,))])
def test_box_poses_of_the_wrong_shape_are_refused(shapes):
    a, b = (np.zeros(s) for s in shapes)
    with pytest.raises(ValueError) as err:
        cb.close_box_oracle(0.0, a, b)
    assert str(err.value) == (f"expected box poses of shape (7,), got {shapes[0]} and {shapes[1]}")


def test_the_box_oracle_reads_poses_given_as_lists():
    r = cb.close_box_oracle(0.0, [0.58, 0, 0.05, 1, 0, 0, 0], [0.5, 0, 0.05, 1, 0, 0, 0])
    assert r.reason == "box pushed 8.0 cm (> 5 cm)"


# ------------------------------------------------------------------------------ the scene


def test_reset_puts_the_closed_box_on_the_table_with_its_lid_on_the_open_stop(clb):
    m, d = clb.model, clb.data
    yaw = 0.2
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    d.qpos[clb._arm_qadr] += 0.2
    pose = clb.scene.reset(np.array([0.56, -0.02]), quat)
    np.testing.assert_array_equal(pose, [0.56, -0.02, 0.0515, *quat])
    mujoco.mj_forward(m, d)
    box = m.body("box").id
    np.testing.assert_allclose(d.xpos[box], [0.56, -0.02, 0.103 / 2], atol=1e-12)
    np.testing.assert_allclose(d.xquat[box], quat, atol=1e-12)
    qadr, _ = _lid(clb)
    assert d.qpos[qadr] == pytest.approx(math.radians(110.0), abs=1e-12)
    np.testing.assert_array_equal(d.qpos[clb._arm_qadr], clb.q_home)
    assert not d.qvel.any()
    # the box's bottom on the table: its lowest geom's lowest point at z = 0
    bottom = m.geom("box_bottom").id
    assert d.geom_xpos[bottom][2] - m.geom_size[bottom][2] == pytest.approx(0.0, abs=1e-9)


def test_the_judge_reads_the_lid_angle_and_the_box_pose_from_the_simulation(clb):
    m, d = clb.model, clb.data
    start = clb.scene.reset(np.array([0.55, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    qadr, _ = _lid(clb)
    r = clb.scene.judge(start)
    assert r.reason == "lid open 110.0 deg (> 10 deg from closed)"
    d.qpos[qadr] = math.radians(3.0)
    r = clb.scene.judge(start)
    assert r.success and r.reason == "lid closed (3.0 deg), box moved 0.0 cm"
    a = m.jnt_qposadr[m.joint("box_free").id]
    d.qpos[a + 1] += 0.07
    r = clb.scene.judge(start)
    assert r.reason == "box pushed 7.0 cm (> 5 cm)"
    # against the pose it is given: the box where judged to have started
    moved = start + [0.0, 0.07, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert clb.scene.judge(moved).success
    d.qpos[a + 3 : a + 7] = Rotation.from_euler("x", 25, degrees=True).as_quat(scalar_first=True)
    assert clb.scene.judge(moved).reason == "box knocked over (tilt 25 deg > 20 deg)"
