"""Physics of the close-the-box scene (:mod:`keyframe_lfd.sim.skills.close_box`): a light lid on
a nearly frictionless hinge falls shut past vertical, falls open before it, rests only on its
stops (or balanced near vertical), and does not sink into the box when pressed."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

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
