"""Tests of the compliant robot (:mod:`keyframe_lfd.sim.control`), against independent
computations where there is one: finite-difference Jacobians, ``F / K`` displacements, MuJoCo's
own compiler for the model changes."""

from __future__ import annotations

import math

import mujoco  # noqa: E402
import numpy as np
import pytest

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.perception import N_FEATURES as GOAL_DIM  # noqa: E402
from keyframe_lfd.sim import control as C  # noqa: E402
from keyframe_lfd.sim import get_skill, make_env  # noqa: E402
from keyframe_lfd.sim import scene as sc  # noqa: E402
from keyframe_lfd.sim import teacher as T  # noqa: E402
from keyframe_lfd.sim.env import ARM_JOINTS, SimConfig  # noqa: E402
from keyframe_lfd.sim.skills.close_box import BOX_SIZE, QUAT_DOWN  # noqa: E402
from keyframe_lfd.sim.skills.pour import N_PELLETS  # noqa: E402
from keyframe_lfd.trajectory import QuinticTrajectory  # noqa: E402

ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
FAR = [1.2, 0.8, BOX_SIZE[2] / 2]  # a place for the box out of the arm's way


def zeros_observe(rgb, depth, K, T_cam, target_rgb):
    return np.zeros(GOAL_DIM)


@pytest.fixture
def clb():
    """A compliant close-box environment with the box out of reach (free space)."""
    env = make_env("close-box", robot="compliant", observe=zeros_observe)
    env.reset(np.random.default_rng(50))
    env.data.joint("box_free").qpos[:3] = FAR
    mujoco.mj_forward(env.model, env.data)
    yield env
    env.close()


def fd_jacobian(env, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Site Jacobian (6, 7) by central differences of the forward kinematics (no mj_jac*)."""
    m = env.model
    d = mujoco.MjData(m)

    def pose(qq):
        d.qpos[env._arm_qadr] = qq
        mujoco.mj_kinematics(m, d)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[env._site])
        return d.site_xpos[env._site].copy(), quat

    p0, quat0 = pose(q)
    R0 = np.empty(9)
    mujoco.mju_quat2Mat(R0, quat0)
    J = np.zeros((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        pp, qp = pose(q + dq)
        pm, qm = pose(q - dq)
        J[:3, i] = (pp - pm) / (2 * h)
        w = np.empty(3)
        mujoco.mju_subQuat(w, qp, qm)  # in the frame of qm ~ frame 0
        J[3:, i] = R0.reshape(3, 3) @ w / (2 * h)
    return J


# ------------------------------------------------------------------------------ configuration


def test_gains_defaults_are_libfranka_example():
    g = C.ImpedanceGains()
    np.testing.assert_allclose(g.stiffness, [150, 150, 150, 10, 10, 10])
    np.testing.assert_allclose(g.damping, 2 * np.sqrt(g.stiffness))
    assert g.nullspace_d == pytest.approx(2 * math.sqrt(10))
    with pytest.raises(ValueError):
        C.ImpedanceGains(translational_stiffness=-1.0)
    with pytest.raises(ValueError):
        C.CompliantSpec(pad_solimp=(0.5, 0.95, 0.0, 0.5, 2.0))
    with pytest.raises(ValueError, match="robot"):
        SimConfig(robot="soft")


def test_model_changes(clb):
    m = clb.model
    a = clb._arm_act
    np.testing.assert_array_equal(m.actuator_gainprm[a, 0], 1.0)
    np.testing.assert_array_equal(m.actuator_biasprm[a], 0.0)
    np.testing.assert_array_equal(m.actuator_ctrlrange[a, 1], [87] * 4 + [12] * 3)
    np.testing.assert_array_equal(m.dof_damping[clb._arm_dadr], 1.0)
    np.testing.assert_array_equal(m.dof_armature[clb._arm_dadr], 0.1)
    pads = C.pad_geoms(m)
    assert len(pads) == 24
    np.testing.assert_array_equal(m.geom_solref[pads], [[0.04, 1.0]] * 24)
    np.testing.assert_array_equal(m.geom_priority[pads], 1)
    # the motors apply their control as a joint torque
    d = clb.data
    tau = np.linspace(-5, 5, 7)
    d.ctrl[a] = tau
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator[clb._arm_dadr], tau)


def test_stiff_model_changes():
    """The stiff arm keeps kitchen_franka's servo stiffness, force limits and rigid pads; its
    damping acts on the velocity error (the servos' kv) and the joints get Menagerie's."""
    env = make_env("close-box", observe=zeros_observe)
    m = env.model
    a = env._arm_act
    assert env._compliant is None and isinstance(env._robot, C.StiffRobot)
    np.testing.assert_array_equal(m.actuator_gainprm[a, 0], [870] * 4 + [120] * 3)
    np.testing.assert_array_equal(m.actuator_biasprm[a, 1], [-870] * 4 + [-120] * 3)
    np.testing.assert_array_equal(m.actuator_biasprm[a, 2], [-100] * 4 + [-10] * 3)
    np.testing.assert_array_equal(m.actuator_forcerange[a, 1], [87] * 4 + [12] * 3)
    np.testing.assert_array_equal(m.dof_damping[env._arm_dadr], 1.0)
    np.testing.assert_array_equal(m.dof_armature[env._arm_dadr], 0.1)
    assert np.all(m.geom_priority[C.pad_geoms(m)] == 0)
    env.close()
    with pytest.raises(ValueError, match="servo velocity gains"):
        C.StiffSpec(kv=(1.0,) * 6)


def test_post_compile_edit_matches_compiling_the_edited_model():
    """make_compliant + mj_setConst gives the constants MuJoCo's compiler would."""
    skill = get_skill("close-box")
    edited = sc.build_model(skill)
    C.make_compliant(edited, ARM_JOINTS, ARM_ACTUATORS)
    ms = mujoco.MjSpec.from_string(sc.scene_xml(skill))
    ms.meshdir = str(sc.franka_assets_dir() / "meshes")
    for body in ms.bodies:
        if body.name.startswith(sc.ROBOT_BODY_PREFIX):
            body.gravcomp = 1.0
    for j in ms.joints:
        if j.name in ARM_JOINTS:
            j.armature = 0.1
            j.damping = [1.0, 0.0, 0.0]  # MuJoCo 4: (linear, ...) damping coefficients
    compiled = ms.compile()
    np.testing.assert_allclose(compiled.dof_invweight0, edited.dof_invweight0, rtol=1e-10)
    np.testing.assert_allclose(compiled.body_invweight0, edited.body_invweight0, rtol=1e-10)
    np.testing.assert_array_equal(compiled.dof_armature, edited.dof_armature)


def test_pour_pellets_outrank_pads():
    env = make_env("pour", robot="compliant", observe=zeros_observe)
    m = env.model
    pellets = [m.geom(f"pellet{i}").id for i in range(N_PELLETS)]
    assert m.geom_priority[pellets].min() > m.geom_priority[C.pad_geoms(m)].max()
    env.close()


# ------------------------------------------------------------------------------ dynamics


def test_gravcomp_cancels_gravity(clb):
    """qfrc_bias at rest is gravity; gravcomp cancels it, so zero torque holds any pose."""
    m, d = clb.model, clb.data
    rng = np.random.default_rng(51)
    for _ in range(5):
        d.qpos[clb._arm_qadr] = rng.uniform(clb.ik.lower, clb.ik.upper)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        dof = clb._arm_dadr
        assert np.abs(d.qfrc_gravcomp[dof]).max() > 0.1  # there is gravity to cancel
        np.testing.assert_allclose(d.qfrc_bias[dof], d.qfrc_gravcomp[dof], atol=1e-9)
    clb.reset(np.random.default_rng(50))
    d.joint("box_free").qpos[:3] = FAR
    q0 = d.qpos[clb._arm_qadr].copy()
    d.ctrl[clb._arm_act] = 0.0
    mujoco.mj_step(m, d, nstep=250)
    np.testing.assert_allclose(d.qpos[clb._arm_qadr], q0, atol=1e-9)


def test_static_wrench_is_K_times_error(clb):
    """At rest, tau = J^T K e; recover the wrench with an independent (finite-difference) J."""
    ctl = clb._compliant.controller
    d = clb.data
    q = d.qpos[clb._arm_qadr].copy()
    pose = clb.ee_pose()
    e_rot = np.array([0.02, -0.03, 0.01])  # rad, world frame
    target = pose.copy()
    target[:3] += [0.01, -0.02, 0.015]
    dq = np.empty(4)
    mujoco.mju_axisAngle2Quat(dq, e_rot / np.linalg.norm(e_rot), np.linalg.norm(e_rot))
    mujoco.mju_mulQuat(target[3:], dq, pose[3:])
    ctl.set_pose(target, q_posture=q)
    mujoco.mj_forward(clb.model, d)
    tau = ctl.compute(d)
    J = fd_jacobian(clb, q)
    wrench = np.linalg.lstsq(J.T, tau, rcond=None)[0]
    expected = ctl.gains.stiffness * np.r_[0.01, -0.02, 0.015, e_rot]
    np.testing.assert_allclose(wrench, expected, rtol=1e-4, atol=1e-6)


def test_torques_are_clipped_to_the_force_limits(clb):
    ctl = clb._compliant.controller
    target = clb.ee_pose()
    target[:3] += [0.0, 0.0, -1.0]  # 1 m below: 150 N
    ctl.set_pose(target)
    mujoco.mj_forward(clb.model, clb.data)
    tau = ctl.compute(clb.data)
    assert np.all(np.abs(tau) <= ctl.limit + 1e-12)
    assert np.any(np.isclose(np.abs(tau), ctl.limit))


def _apply_site_wrench(env, force: np.ndarray, torque: np.ndarray) -> None:
    """A wrench at the end-effector site as xfrc_applied on its body (applied at the COM)."""
    body = env.model.site_bodyid[env._site]
    r = env.data.site_xpos[env._site] - env.data.xipos[body]
    env.data.xfrc_applied[body, :3] = force
    env.data.xfrc_applied[body, 3:] = torque + np.cross(r, force)


@pytest.mark.parametrize(
    "force, torque",
    [([0.0, 0.0, -3.0], [0.0, 0.0, 0.0]), ([2.0, -1.0, 0.0], [0.0, 0.0, 0.0])]
    + [([0.0, 0.0, 0.0], [0.3, 0.0, -0.2])],
)
def test_static_displacement_under_an_external_wrench(clb, force, torque):
    """A constant push at the hand displaces it by F / K (and turns it by tau / K_rot)."""
    ctl = clb._compliant.controller
    d = clb.data
    start = clb.ee_pose()
    ctl.set_pose(start, q_posture=d.qpos[clb._arm_qadr].copy())
    force, torque = np.asarray(force), np.asarray(torque)
    for _ in range(40):  # 4 s, re-applying the wrench as the hand moves
        _apply_site_wrench(clb, force, torque)
        ctl.step(d, 25)
    assert np.abs(d.qvel[clb._arm_dadr]).max() < 1e-3
    e = -ctl.error(d)  # displacement from the set point
    K = ctl.gains.stiffness
    np.testing.assert_allclose(e[:3], force / K[:3], atol=2e-4)  # 0.2 mm of up to 20 mm
    np.testing.assert_allclose(e[3:], torque / K[3:], atol=1e-3)  # 0.06 deg of up to 2 deg


def _energy(ctl, m, d) -> float:
    v = np.zeros(m.nv)
    v[ctl.dof_adr] = d.qvel[ctl.dof_adr]
    mv = np.zeros(m.nv)
    mujoco.mj_mulM(m, d, mv, v)
    e = ctl.error(d)
    return float(0.5 * v @ mv + 0.5 * e @ (ctl.gains.stiffness * e))


def test_at_rest_stays_at_rest(clb):
    ctl = clb._compliant.controller
    d = clb.data
    start = clb.ee_pose()
    ctl.set_pose(start, q_posture=d.qpos[clb._arm_qadr].copy())
    ctl.step(d, 500)
    assert np.abs(d.qvel[clb._arm_dadr]).max() < 1e-9
    assert np.linalg.norm(ctl.error(d)) < 1e-9


def test_kicked_arm_loses_energy(clb):
    """After a kick the energy (kinetic + the task spring's) decays and never grows much."""
    ctl = clb._compliant.controller
    m, d = clb.model, clb.data
    ctl.set_pose(clb.ee_pose(), q_posture=d.qpos[clb._arm_qadr].copy())
    kick = np.random.default_rng(52).normal(size=7)
    d.qvel[clb._arm_dadr] = 0.5 * kick / np.linalg.norm(kick)
    mujoco.mj_forward(m, d)
    energies = [_energy(ctl, m, d)]
    for _ in range(20):  # 2 s
        ctl.step(d, 25)
        mujoco.mj_forward(m, d)
        energies.append(_energy(ctl, m, d))
    energies = np.array(energies)
    assert energies.max() <= 1.05 * energies[0]
    assert energies[-1] < 1e-3 * energies[0]


# ------------------------------------------------------------------------------ reference


def test_sampled_trajectory_is_tracked_without_delay(clb):
    """Fed 50 Hz IK samples as the environment does, the hand follows the spline itself."""
    d = clb.data
    robot = clb._compliant
    start = clb.ee_pose()
    goal = start.copy()
    goal[:3] += [0.12, 0.08, 0.08]
    traj = QuinticTrajectory.fit(np.vstack([start, goal]), max_linear_speed=0.3)
    rate = clb.config.control_rate
    t, poses = traj.sample(rate)
    q = d.qpos[clb._arm_qadr].copy()
    prev = q.copy()
    worst = 0.0
    for i, p in enumerate(poses):
        q = clb.ik.solve(p[:3], p[3:], q).q
        robot.track(d, q, (q - prev) * rate if i else np.zeros(7), clb._nsub)
        prev = q
        if i + 1 < len(poses):  # at the end of this period the spline is at the next sample
            worst = max(worst, np.linalg.norm(d.site_xpos[clb._site] - poses[i + 1, :3]))
    for _ in range(10):  # 0.2 s settle, as at a keyframe
        robot.track(d, q, np.zeros(7), clb._nsub)
    assert worst < 3e-3
    assert np.linalg.norm(d.site_xpos[clb._site] - goal[:3]) < 1e-3


def _tracking_errors(env, skill: str) -> np.ndarray:
    """Execute the teacher's nominal keyframes of a skill with the box out of reach; the site's
    distance (m) to the spline's next sample at the end of every control period in motion."""
    errs = []
    env.batched_ticks = False  # one _control_tick per tick, watched below
    orig = env._control_tick
    ref = mujoco.MjData(env.model)

    def tick(q_target, qdot, timer):
        fault = orig(q_target, qdot, timer)
        if np.any(qdot != 0):
            ref.qpos[env._arm_qadr] = q_target + qdot / env.config.control_rate
            mujoco.mj_kinematics(env.model, ref)
            errs.append(np.linalg.norm(ref.site_xpos[env._site] - env.data.site_xpos[env._site]))
        return fault

    env._control_tick = tick
    obj = env.reset(np.random.default_rng(53))
    if skill == "close-box":
        env.data.joint("box_free").qpos[:3] = FAR
        mujoco.mj_forward(env.model, env.data)
    ex = env.execute(to_robot_frame(get_skill(skill).script("good", 0.0), obj))
    assert not ex.reason.startswith(("physics fault", "unreachable")), ex.reason
    return np.array(errs)


@pytest.mark.parametrize("robot", ["stiff", "compliant"])
def test_arm_tracks_the_commanded_path_in_free_space(robot):
    """Either arm follows the spline within 2 mm RMS (a position-controlled Panda: 1-2 mm)."""
    env = make_env("close-box", robot=robot, observe=zeros_observe)
    try:
        e = _tracking_errors(env, "close-box")
    finally:
        env.close()
    assert len(e) > 50
    assert math.sqrt(np.mean(e**2)) < 2e-3 and e.max() < 5e-3


def test_stiff_arm_feedforward_halves_the_tracking_error():
    """The servos' inverse-dynamics feed-forward takes the lag of the PD alone down."""
    rms = {}
    for ff in (True, False):
        env = make_env("close-box", observe=zeros_observe)
        env._robot.controller.spec = C.StiffSpec(feedforward=ff)
        try:
            rms[ff] = math.sqrt(np.mean(_tracking_errors(env, "close-box") ** 2))
        finally:
            env.close()
    assert rms[True] < 0.5 * rms[False]


def test_reference_history_restarts_when_not_chained(clb):
    ctl = clb._compliant.controller
    q = clb.data.qpos[clb._arm_qadr].copy()
    v = np.full(7, 0.1)
    ctl.set_reference(q, np.zeros(7), 0.02)
    ctl.set_reference(q + 0.002, v, 0.02)  # chained: q + 0.002 - 0.1 * 0.02 == q
    assert np.abs(ctl._a).max() > 1.0
    ctl.set_reference(q + 0.5, np.zeros(7), 0.02)  # a jump (new trajectory): no acceleration
    np.testing.assert_array_equal(ctl._a, 0.0)


def test_pads_contacts_use_the_pad_parameters(clb):
    """The pads' contacts with the table take the pads' solref/solimp (priority)."""
    ctl = clb._compliant.controller
    m, d = clb.model, clb.data
    pads = set(C.pad_geoms(m).tolist())
    table = m.geom("table").id
    ctl.set_pose(np.r_[0.45, 0.0, 0.02, QUAT_DOWN], q_posture=d.qpos[clb._arm_qadr].copy())
    ctl.step(d, 500)
    found = 0
    for i in range(d.ncon):
        c = d.contact[i]
        if table in (c.geom1, c.geom2) and (c.geom1 in pads or c.geom2 in pads):
            found += 1
            np.testing.assert_allclose(c.solref, C.CompliantSpec().pad_solref)
            np.testing.assert_allclose(c.solimp, C.CompliantSpec().pad_solimp)
    assert found > 0


# ------------------------------------------------------------------------------ environment


@pytest.mark.parametrize("skill", ["close-box", "pour"])
def test_compliant_robot_does_a_good_demonstration(skill):
    env = make_env(skill, robot="compliant", observe=zeros_observe)
    rng = np.random.default_rng(50)
    good, _ = T.demo_keyframes(skill, "good", rng)
    obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
    ex = env.execute(to_robot_frame(good, obj))
    assert ex.success, ex.reason
    env.close()


# ------------------------------------------------------------------------------ compiled kernel


def _controls(skill: str, robot: str, compiled: bool, seed: int = 54) -> tuple[np.ndarray, object]:
    """Every physics step's controls over one execution of the teacher's good keyframes, with
    the compiled kernel or the Python controller (the same start: the same reset seed)."""
    env = make_env(skill, robot=robot, observe=zeros_observe)
    try:
        ctl = env._robot.controller
        ctl.compiled, ctl.ctrl_log = compiled, []
        obj = env.reset(np.random.default_rng(seed))
        ex = env.execute(to_robot_frame(get_skill(skill).script("good", 0.0), obj))
        return np.array(ctl.ctrl_log), ex
    finally:
        env.close()


@pytest.mark.parametrize("skill", ["close-box", "pour"])
def test_compiled_servo_is_the_python_servo_bit_for_bit(skill):
    """The stiff arm's kernel computes JointServo.command's numbers: the same floats, step for
    step, so the stiff arm's runs are the Python controller's runs."""
    c, ex_c = _controls(skill, "stiff", True)
    p, ex_p = _controls(skill, "stiff", False)
    assert len(c) > 500
    np.testing.assert_array_equal(c, p)
    assert ex_c.success == ex_p.success


@pytest.mark.parametrize("skill", ["close-box", "pour"])
def test_compiled_impedance_law_is_the_python_law(skill):
    """The compliant arm's kernel computes ImpedanceController's torques up to rounding (C
    loops and a Cholesky solve instead of BLAS and LU): at every control period of a whole
    execution, contacts included, the kernel's first step from the Python controller's state
    and reference gives the Python step's torques within 1e-12 N m. (The later steps of a
    period start from states the rounding has moved: MuJoCo's contact solver, stopped at its
    tolerance, can amplify a 1e-15 change a thousandfold per step; whole executions drift
    apart as any change of the last bits makes them.)"""
    env = make_env(skill, robot="compliant", observe=zeros_observe)
    env.batched_ticks = False  # one ctl.step per tick, watched below
    ctl, m = env._robot.controller, env.model
    scratch = mujoco.MjData(m)
    python_step = ctl.step
    worst: list[float] = []

    def both(data, nstep=1):
        saved = dict(vars(ctl))
        mujoco.mj_copyData(scratch, m, data)
        ctl.compiled, ctl.ctrl_log = True, []
        python_step(scratch, nstep)
        compiled = np.array(ctl.ctrl_log)
        vars(ctl).update(saved)
        ctl.compiled, ctl.ctrl_log = False, []
        python_step(data, nstep)
        worst.append(float(np.abs(compiled[0] - ctl.ctrl_log[0]).max()))
        ctl.ctrl_log = None

    ctl.step = both
    try:
        obj = env.reset(np.random.default_rng(54))
        env.execute(to_robot_frame(get_skill(skill).script("good", 0.0), obj))
    finally:
        env.close()
    assert len(worst) > 100
    assert max(worst) < 1e-12


def test_compiled_step_keeps_the_reference_state(clb):
    """After a compiled step the controller's reference attributes and clock are the ones the
    Python step leaves (the next step starts from them)."""
    ctl = clb._compliant.controller
    d = clb.data
    q = d.qpos[clb._arm_qadr].copy()
    start = np.empty(mujoco.mj_stateSize(clb.model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(clb.model, d, start, mujoco.mjtState.mjSTATE_INTEGRATION)
    out = {}
    for compiled in (True, False):
        mujoco.mj_setState(clb.model, d, start, mujoco.mjtState.mjSTATE_INTEGRATION)
        ctl.compiled = compiled
        ctl.restart_reference()
        ctl.set_reference(q, np.zeros(7), 0.02)
        ctl.set_reference(q + 0.002, np.full(7, 0.1), 0.02)
        ctl.step(d, 7)  # past the period: the held reference's zero rates
        out[compiled] = [
            ctl._clock,
            ctl.pos_des.copy(),
            ctl.quat_des.copy(),
            ctl.q_posture.copy(),
            ctl.qdot_des.copy(),
            ctl.twist_des.copy(),
            ctl.tau.copy(),
        ]
    for a, b in zip(out[True], out[False], strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
