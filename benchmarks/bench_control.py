"""Measure the compliant robot (:mod:`keyframe_lfd.sim.control`) against the stiff one.

Sections (the default run does the quick ones: model, gravcomp, stability, pads, tracking):

``model``
    Joint damping, armature and actuator gains of both robots; the largest eigenvalue of
    ``M^-1 J^T D J`` (the controller's damping per unit inertia) with and without armature,
    and ``timestep * eigenvalue`` (explicit integration of that damping needs < 2).
``gravcomp``
    Does ``body_gravcomp`` cancel gravity? ``qfrc_bias`` vs ``qfrc_gravcomp`` at rest at random
    poses, and the drift of the arm with zero torque.
``stability``
    Hold the home pose, kick the joints (0.5 rad/s), 3 s: ratio of final to initial energy
    (kinetic + the controller's springs) and the largest joint speed in the last 0.5 s, for
    timestep 4 / 2 / 1 (/ 0.5) ms, torque recomputed every physics step ("step") or held for
    each 20 ms control period ("tick"), with and without the joint armature.
``pads``
    Soft fingertips: penetration of the pads into the table under a known push, and into the lid
    during good close-box executions, for kitchen_franka's, MuJoCo's default and the chosen pad
    parameters.
``tracking``
    Good close-box and pour demonstrations (teacher seeds ``--seeds``): pose error at each
    keyframe after the settle time, the error during motion (end of each control period, against
    the spline's next sample), the IK residual, and wall time per execution; stiff, compliant,
    compliant without feed-forward, compliant at a 2 ms timestep.
``success`` (``--success``)
    Oracle success of the teacher's good demonstrations on each robot, and of 20 samples
    (lambda 1) of action models learned from 10 good demonstrations.
``bad-robot`` (``--bad-robot``)
    Close the box from the paper's robot-style bad keyframes: per teacher seed, 10 "bad-robot"
    demonstrations recorded on the robot (``generate_demos``), an action model, ``--n`` samples
    at lambda 1 and 1.5, oracle success per robot.

Seeds: development seeds only, 50 and up (default 50-54): the lab's rule, ``lab/_seeds.py``.

Usage::

    .venv/bin/python benchmarks/bench_control.py [--sections model,tracking] [--seeds 50-54]
    .venv/bin/python benchmarks/bench_control.py --success --bad-robot --seeds 50-59 --n 20
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # as the command line sets it

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.models import ActionModel  # noqa: E402
from keyframe_lfd.sim import control as C  # noqa: E402
from keyframe_lfd.sim import get_skill  # noqa: E402
from keyframe_lfd.sim import teacher as T  # noqa: E402
from keyframe_lfd.sim.env import ARM_JOINTS, EE_SITE, SimEnv, make_env  # noqa: E402
from keyframe_lfd.sim.ik import pose_error  # noqa: E402
from keyframe_lfd.sim.skills.close_box import QUAT_DOWN  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lab"))  # the lab's seed rule

from _seeds import development_seeds  # noqa: E402

ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
RESULTS: dict = {}


def _fake_observe(*_args) -> np.ndarray:
    return np.zeros(71)


def _table(headers: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _pose_err(pose: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(mm, deg) between two poses (7,)."""
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, pose[3:])
    e = pose_error(pose[:3], mat, target[:3], target[3:])
    return float(np.linalg.norm(e[:3]) * 1e3), float(math.degrees(np.linalg.norm(e[3:])))


# ---------------------------------------------------------------------------------------------
def section_model() -> None:
    print("\n## model\n")
    rows = []
    for robot in ("stiff", "compliant"):
        env = make_env("close-box", robot=robot, observe=_fake_observe)
        m = env.model
        a = env._arm_act
        rows.append(
            [
                robot,
                np.round(m.dof_damping[env._arm_dadr], 3).tolist(),
                np.round(m.dof_armature[env._arm_dadr], 3).tolist(),
                np.round(m.actuator_gainprm[a, 0], 1).tolist(),
                np.round(m.actuator_biasprm[a, 1], 1).tolist(),
                np.round(m.actuator_ctrlrange[a, 1], 2).tolist(),
            ]
        )
        env.close()
    print(_table(["robot", "dof_damping", "dof_armature", "gain", "bias[1]", "ctrl max"], rows))
    gains = C.ImpedanceGains()
    print()
    rows = []
    for armature in (0.0, 0.1):
        env = make_env("close-box", observe=_fake_observe)
        spec = C.CompliantSpec(joint_armature=armature)
        robot = C.CompliantRobot.install(env.model, EE_SITE, ARM_JOINTS, ARM_ACTUATORS, spec)
        m, d = env.model, env.data
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        dof = env._arm_dadr
        M = full[np.ix_(dof, dof)]
        J = robot.controller.jacobian(d)
        lam = np.abs(np.linalg.eigvals(np.linalg.solve(M, J.T @ np.diag(gains.damping) @ J)))
        mass = np.linalg.eigvalsh(np.linalg.inv(J @ np.linalg.solve(M, J.T)))
        rows.append(
            [
                armature,
                f"{lam.max():.0f}",
                f"{0.004 * lam.max():.2f}",
                f"{0.002 * lam.max():.2f}",
                f"{2 / lam.max() * 1e3:.2f}",
                np.round(mass, 3).tolist(),
            ]
        )
        RESULTS.setdefault("model", {})[f"armature {armature}"] = {"lambda_max": lam.max()}
        env.close()
    print(
        _table(
            [
                "armature",
                "max eig M^-1 J^T D J (1/s)",
                "x 4 ms",
                "x 2 ms",
                "largest stable step (ms)",
                "task-space mass eigenvalues (kg, kg m^2)",
            ],
            rows,
        )
    )


# ---------------------------------------------------------------------------------------------
def section_gravcomp() -> None:
    print("\n## gravcomp\n")
    env = make_env("pour", robot="compliant", observe=_fake_observe)
    m, d = env.model, env.data
    rng = np.random.default_rng(50)
    worst = 0.0
    for _ in range(20):
        d.qpos[env._arm_qadr] = rng.uniform(env.ik.lower, env.ik.upper)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        dof = env._arm_dadr
        worst = max(worst, float(np.abs(d.qfrc_bias[dof] - d.qfrc_gravcomp[dof]).max()))
    print(
        f"max |qfrc_bias - qfrc_gravcomp| over arm dofs at rest, 20 random poses: {worst:.2e} N m"
    )
    env = make_env("close-box", robot="compliant", observe=_fake_observe)
    m, d = env.model, env.data
    env.reset(np.random.default_rng(50))
    q0 = d.qpos[env._arm_qadr].copy()
    d.ctrl[env._arm_act] = 0.0
    mujoco.mj_step(m, d, nstep=round(1.0 / m.opt.timestep))
    drift = float(np.abs(d.qpos[env._arm_qadr] - q0).max())
    print(f"zero torque, 1 s at the close-box home pose: largest joint drift {drift:.2e} rad")
    RESULTS["gravcomp"] = {"bias_minus_gravcomp": worst, "zero_torque_drift": drift}


# ---------------------------------------------------------------------------------------------
def _energy(ctl: C.ImpedanceController, m, d) -> float:
    v = np.zeros(m.nv)
    v[ctl.dof_adr] = d.qvel[ctl.dof_adr]
    mv = np.zeros(m.nv)
    mujoco.mj_mulM(m, d, mv, v)
    e = ctl.error(d)
    dq = ctl.q_posture - d.qpos[ctl.qpos_adr]
    return float(0.5 * v @ mv + 0.5 * e @ (ctl.gains.stiffness * e) + 0.5 * ctl._kn * dq @ dq)


def hold_kick(timestep: float, update: str, armature: float, seconds: float = 3.0) -> dict:
    """Hold the home pose after a 0.5 rad/s kick; energy ratio and late joint speed."""
    env = make_env("close-box", timestep=timestep, observe=_fake_observe)
    spec = C.CompliantSpec(joint_armature=armature)
    robot = C.CompliantRobot.install(env.model, EE_SITE, ARM_JOINTS, ARM_ACTUATORS, spec)
    ctl = robot.controller
    m, d = env.model, env.data
    env.reset(np.random.default_rng(50))
    d.joint("box_free").qpos[:3] = [1.2, 0.8, 0.0515]  # out of reach
    mujoco.mj_forward(m, d)
    ctl.set_pose(env.ee_pose(), q_posture=d.qpos[env._arm_qadr].copy())
    kick = np.random.default_rng(7).normal(size=7)
    d.qvel[env._arm_dadr] = 0.5 * kick / np.linalg.norm(kick)
    mujoco.mj_forward(m, d)
    e0 = _energy(ctl, m, d)
    nsub = max(1, round(0.02 / timestep))
    n = round(seconds / timestep)
    late = 0.0
    status = "ok"
    for k in range(n):
        if update == "step" or k % nsub == 0:
            mujoco.mj_step1(m, d)
            d.ctrl[ctl.act] = ctl.compute(d)
            mujoco.mj_step2(m, d)
        else:
            mujoco.mj_step(m, d)
        speed = float(np.abs(d.qvel[env._arm_dadr]).max())
        if not np.isfinite(speed) or speed > 25.0:
            status = "diverged"
            break
        if k * timestep >= seconds - 0.5:
            late = max(late, speed)
    mujoco.mj_forward(m, d)
    ratio = _energy(ctl, m, d) / e0 if status == "ok" else float("inf")
    if status == "ok":
        status = "stable" if late < 1e-2 and ratio < 1e-3 else "limit cycle"
    env.close()
    return {"status": status, "energy_ratio": ratio, "late_speed": late}


def section_stability() -> None:
    print("\n## stability (hold after a 0.5 rad/s kick, 3 s)\n")
    rows = []
    for armature in (0.1, 0.0):
        for timestep in (0.004, 0.002, 0.001, 0.0005):
            for update in ("step", "tick"):
                if (armature > 0 and timestep < 0.001) or (armature == 0 and update == "tick"):
                    continue
                r = hold_kick(timestep, update, armature)
                RESULTS.setdefault("stability", []).append(
                    {"armature": armature, "timestep": timestep, "update": update, **r}
                )
                rows.append(
                    [
                        armature,
                        f"{timestep * 1e3:g}",
                        update,
                        r["status"],
                        f"{r['energy_ratio']:.2e}",
                        f"{r['late_speed']:.2e}",
                    ]
                )
    print(
        _table(
            [
                "armature",
                "timestep (ms)",
                "torque update",
                "status",
                "E(3 s) / E(0)",
                "max joint speed, last 0.5 s (rad/s)",
            ],
            rows,
        )
    )


# ---------------------------------------------------------------------------------------------
def section_pads() -> None:
    print("\n## pads\n")
    variants = {
        "kitchen_franka (0.01 1 / 0.8 0.9 0.001)": ((0.01, 1.0), (0.8, 0.9, 0.001, 0.5, 2.0)),
        "MuJoCo default (0.02 1 / 0.9 0.95 0.001)": ((0.02, 1.0), (0.9, 0.95, 0.001, 0.5, 2.0)),
        "chosen (0.04 1 / 0.5 0.95 0.005)": ((0.04, 1.0), (0.5, 0.95, 0.005, 0.5, 2.0)),
    }
    env = make_env("close-box", robot="compliant", observe=_fake_observe)
    m, d = env.model, env.data
    pads = C.pad_geoms(m)
    pad_set = set(pads.tolist())
    table, lid = m.geom("table").id, m.geom("lid").id
    ctl = env._compliant.controller
    orig_step = ctl.step
    stat = {"pen": 0.0}

    def step_and_watch(data, nstep=1):
        for _ in range(nstep):
            orig_step(data, 1)
            for i in range(data.ncon):
                c = data.contact[i]
                if lid in (c.geom1, c.geom2) and (c.geom1 in pad_set or c.geom2 in pad_set):
                    stat["pen"] = max(stat["pen"], c.includemargin - c.dist)

    rows = []
    for name, (solref, solimp) in variants.items():
        m.geom_solref[pads] = solref
        m.geom_solimp[pads] = solimp
        press = []
        for push in (2.0, 10.0):
            env.reset(np.random.default_rng(50))
            d.joint("box_free").qpos[:3] = [1.2, 0.8, 0.0515]
            mujoco.mj_forward(m, d)
            ctl.set_pose(np.r_[0.45, 0.0, 0.10, QUAT_DOWN], q_posture=d.qpos[env._arm_qadr].copy())
            ctl.step(d, 500)
            tip = min(d.geom_xpos[g][2] - m.geom_size[g][0] for g in pads)
            offset = d.site_xpos[env._site][2] - tip
            ctl.set_pose(
                np.r_[0.45, 0.0, offset - push / ctl.gains.translational_stiffness, QUAT_DOWN]
            )
            ctl.step(d, 750)
            pen, force = 0.0, 0.0
            f6 = np.zeros(6)
            for i in range(d.ncon):
                c = d.contact[i]
                if table in (c.geom1, c.geom2) and (c.geom1 in pad_set or c.geom2 in pad_set):
                    pen = max(pen, c.includemargin - c.dist)
                    mujoco.mj_contactForce(m, d, i, f6)
                    force += f6[0]
            press.append(f"{pen * 1e3:.2f} mm at {force:.1f} N")
        ctl.step = step_and_watch
        lid_pen = []
        for seed in (50, 51, 52):
            stat["pen"] = 0.0
            rng = np.random.default_rng(seed)
            good, _ = T.demo_keyframes("close-box", "good", rng)
            obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
            env.execute(to_robot_frame(good, obj))
            lid_pen.append(stat["pen"] * 1e3)
        ctl.step = orig_step
        rows.append([name, *press, f"{np.mean(lid_pen):.2f} (max {np.max(lid_pen):.2f})"])
        RESULTS.setdefault("pads", {})[name] = {"table": press, "lid_mm": lid_pen}
    print(
        _table(
            [
                "pad solref / solimp",
                "table, 2 N push",
                "table, 10 N push",
                "lid, good close-box, mean max penetration (mm)",
            ],
            rows,
        )
    )
    env.close()


# ---------------------------------------------------------------------------------------------
def _instrument(env: SimEnv) -> list:
    """Log, at the end of every control tick, the pose error against the spline's next sample."""
    log: list = []
    rate = env.config.control_rate
    scratch = mujoco.MjData(env.model)
    env.batched_ticks = False  # one _control_tick per tick, watched below
    orig = env._control_tick

    def tick(q_target, qdot, timer):
        fault = orig(q_target, qdot, timer)
        scratch.qpos[env._arm_qadr] = q_target + qdot / rate
        mujoco.mj_kinematics(env.model, scratch)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, scratch.site_xmat[env._site])
        e = pose_error(
            env.data.site_xpos[env._site],
            env.data.site_xmat[env._site],
            scratch.site_xpos[env._site],
            quat,
        )
        log.append((np.linalg.norm(e[:3]), np.linalg.norm(e[3:]), bool(np.any(qdot != 0))))
        return fault

    env._control_tick = tick
    return log


def _ik_residual(env: SimEnv, poses: np.ndarray, q0: np.ndarray) -> float:
    q = q0.copy()
    worst = 0.0
    for p in poses:
        r = env.ik.solve(p[:3], p[3:], q)
        q = r.q
        worst = max(worst, r.position_error)
    return worst


def _variants() -> dict[str, Callable[[str], SimEnv]]:
    def no_ff(skill: str) -> SimEnv:
        env = make_env(skill, robot="compliant")
        ctl = env._compliant.controller
        ctl.gains = C.ImpedanceGains(feedforward=False)
        return env

    return {
        "stiff": lambda skill: make_env(skill, robot="stiff"),
        "compliant": lambda skill: make_env(skill, robot="compliant"),
        "compliant, no feed-forward": no_ff,
        "compliant, 2 ms": lambda skill: make_env(skill, robot="compliant", timestep=0.002),
    }


def section_tracking(seeds: list[int]) -> None:
    print("\n## tracking (good demonstrations, real perception)\n")
    for skill in ("close-box", "pour"):
        summary = []
        per_key = []
        for name, build in _variants().items():
            env = build(skill)
            log = _instrument(env)
            # warm-up (first render compiles shaders)
            env.reset(np.random.default_rng(0))
            env.execute(to_robot_frame(get_skill(skill).script("good", 0.0), env.object_pose))
            keys, motion_max, motion_rms, rot_max, walls, phys, wins, ik = (
                [],
                [],
                [],
                [],
                [],
                [],
                0,
                0,
            )
            for seed in seeds:
                log.clear()
                rng = np.random.default_rng(seed)
                good, _ = T.demo_keyframes(skill, "good", rng)
                obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
                X = to_robot_frame(good, obj)
                ex = env.execute(X)
                if "sim_time" not in ex.info["timing"]:
                    print(f"  {name} seed {seed}: refused ({ex.reason})")
                    continue
                errs = [_pose_err(p, X[k]) for k, p in enumerate(ex.info["ee_poses"])]
                keys.extend(errs)
                if seed == seeds[0]:
                    per_key.append([name] + [f"{a:.1f} / {b:.2f}" for a, b in errs])
                L = np.array(log)
                mv = L[L[:, 2] > 0]
                motion_max.append(mv[:, 0].max() * 1e3)
                motion_rms.append(math.sqrt((mv[:, 0] ** 2).mean()) * 1e3)
                rot_max.append(math.degrees(mv[:, 1].max()))
                walls.append(ex.info["timing"]["total"])
                phys.append(ex.info["timing"]["physics"])
                wins += int(ex.success)
                ik = max(ik, _ik_residual(env, ex.trajectory, env.q_home))
            K = np.array(keys)
            row = {
                "keyframe_mm_mean": K[:, 0].mean(),
                "keyframe_mm_max": K[:, 0].max(),
                "keyframe_deg_mean": K[:, 1].mean(),
                "keyframe_deg_max": K[:, 1].max(),
                "motion_mm_max": max(motion_max),
                "motion_mm_rms": float(np.mean(motion_rms)),
                "motion_deg_max": max(rot_max),
                "wall_s": float(np.mean(walls)),
                "physics_s": float(np.mean(phys)),
                "success": f"{wins}/{len(walls)}",
                "ik_residual_mm": ik * 1e3,
            }
            RESULTS.setdefault("tracking", {}).setdefault(skill, {})[name] = row
            summary.append(
                [
                    name,
                    f"{row['keyframe_mm_mean']:.1f} ({row['keyframe_mm_max']:.1f})",
                    f"{row['keyframe_deg_mean']:.2f} ({row['keyframe_deg_max']:.2f})",
                    f"{row['motion_mm_rms']:.1f} / {row['motion_mm_max']:.1f}",
                    f"{row['motion_deg_max']:.2f}",
                    f"{row['wall_s']:.2f} ({row['physics_s']:.2f})",
                    row["success"],
                ]
            )
            env.close()
        n_keys = max(len(r) for r in per_key) - 1
        print(f"### {skill}: error at each keyframe after the settle, teacher seed {seeds[0]}\n")
        print(_table(["robot"] + [f"kf {k + 1} (mm / deg)" for k in range(n_keys)], per_key))
        print(f"\n### {skill}: seeds {seeds[0]}-{seeds[-1]}\n")
        print(
            _table(
                [
                    "robot",
                    "keyframe error mm, mean (max)",
                    "keyframe error deg, mean (max)",
                    "motion error mm, rms / max",
                    "motion error deg, max",
                    "wall s per execution (physics)",
                    "oracle success",
                ],
                summary,
            )
        )
        ik = RESULTS["tracking"][skill]["stiff"]["ik_residual_mm"]
        print(f"\nlargest IK residual of a spline sample: {ik:.2f} mm\n")


# ---------------------------------------------------------------------------------------------
def section_success(seeds: list[int], n: int) -> None:
    print("\n## success: good demonstrations and models learned from them\n")
    rows = []
    for skill in ("close-box", "pour"):
        for robot in ("stiff", "compliant"):
            env = make_env(skill, robot=robot)
            demo_ok = 0
            for seed in seeds:
                rng = np.random.default_rng(seed)
                good, _ = T.demo_keyframes(skill, "good", rng)
                obj = env.reset(np.random.default_rng(int(rng.integers(2**63))))
                demo_ok += int(env.execute(to_robot_frame(good, obj)).success)
            demos = T.generate_demos(skill, "good", 10, rng=seeds[0], env=env)
            action = ActionModel.learn(T.action_demos(demos), random_state=seeds[0])
            rng = np.random.default_rng(seeds[0] + 1000)
            model_ok = 0
            for _ in range(n):
                kf = action.sample(1.0, rng)
                obj = env.reset(rng)
                model_ok += int(env.execute(action.to_robot_frame(kf, obj)).success)
            obj = env.reset(np.random.default_rng(seeds[0]))
            mean_ok = env.execute(action.to_robot_frame(action.mean_keyframes(), obj)).success
            RESULTS.setdefault("success", {})[f"{skill}/{robot}"] = {
                "good_demos": f"{demo_ok}/{len(seeds)}",
                "good_model_samples": f"{model_ok}/{n}",
                "good_model_mean": bool(mean_ok),
            }
            rows.append(
                [skill, robot, f"{demo_ok}/{len(seeds)}", f"{model_ok}/{n}", str(bool(mean_ok))]
            )
            env.close()
    print(
        _table(
            [
                "skill",
                "robot",
                f"good demos (seeds {seeds[0]}-{seeds[-1]})",
                "good model, samples lambda 1",
                "good model, mean path",
            ],
            rows,
        )
    )


def section_bad_robot(seeds: list[int], n: int) -> None:
    print("\n## close the box from bad-robot demonstrations\n")
    lambdas = (1.0, 1.5)
    counts: dict = {}
    demo_keys: dict = {}
    for robot in ("stiff", "compliant"):
        env = make_env("close-box", robot=robot)
        for seed in seeds:
            t0 = time.perf_counter()
            demos = T.generate_demos("close-box", "bad-robot", 10, rng=seed, env=env)
            demo_keys[(robot, seed)] = np.concatenate([d.action_keyframes for d in demos])
            action = ActionModel.learn(T.action_demos(demos), random_state=seed)
            obj = env.reset(np.random.default_rng(seed))
            mean_ok = env.execute(action.to_robot_frame(action.mean_keyframes(), obj)).success
            counts.setdefault((robot, "mean"), []).append(int(mean_ok))
            line = [f"{robot} seed {seed}: mean path {'ok' if mean_ok else 'fail'}"]
            for lam in lambdas:
                rng = np.random.default_rng([seed, int(lam * 10)])
                ok = 0
                for _ in range(n):
                    kf = action.sample(lam, rng)
                    obj = env.reset(rng)
                    ok += int(env.execute(action.to_robot_frame(kf, obj)).success)
                counts.setdefault((robot, lam), []).append(ok)
                line.append(f"lambda {lam}: {ok}/{n}")
            print("  " + ", ".join(line) + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
        env.close()
    same = all(np.array_equal(demo_keys[("stiff", s)], demo_keys[("compliant", s)]) for s in seeds)
    print(f"\nsame action demonstrations on both robots: {same}\n")
    rows = []
    for lam in lambdas:
        row = [f"{lam}"]
        for robot in ("stiff", "compliant"):
            c = counts[(robot, lam)]
            row.append(f"{sum(c)}/{n * len(c)} ({100 * sum(c) / (n * len(c)):.0f}%)")
        pairs = zip(counts[("stiff", lam)], counts[("compliant", lam)], strict=True)
        row.append(" ".join(f"{a}-{b}" for a, b in pairs))
        rows.append(row)
    means = [sum(counts[(r, "mean")]) for r in ("stiff", "compliant")]
    rows.append(["mean path", f"{means[0]}/{len(seeds)}", f"{means[1]}/{len(seeds)}", ""])
    print(
        _table(["lambda", "stiff", "compliant", "per seed (stiff-compliant successes of n)"], rows)
    )
    RESULTS["bad_robot"] = {
        f"{robot}/{lam}": counts[(robot, lam)]
        for robot in ("stiff", "compliant")
        for lam in lambdas
    }
    RESULTS["bad_robot"]["same_demos"] = same


def _use_python_controllers() -> None:
    """Every environment this script makes steps its arm and solves its IK in Python."""
    global make_env
    make = make_env

    def python_make_env(*args, **kwargs):
        env = make(*args, **kwargs)
        env._robot.controller.compiled = False
        env.ik.compiled = False
        return env

    make_env = python_make_env


# ---------------------------------------------------------------------------------------------
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sections", default="model,gravcomp,stability,pads,tracking")
    p.add_argument(
        "--seeds", type=development_seeds, default="50-54", help="teacher/env seeds (default 50-54)"
    )
    p.add_argument("--success", action="store_true", help="also the success section")
    p.add_argument("--bad-robot", action="store_true", help="also the bad-robot section")
    p.add_argument("--n", type=int, default=20, help="samples per model and lambda")
    p.add_argument("--json", help="write the measurements to this JSON file")
    p.add_argument(
        "--controller",
        choices=("compiled", "python"),
        default="compiled",
        help="the arms' steps and IK in the compiled kernel (the default) or in Python (the "
        "reference implementation, the arms before issue 40): run both and compare",
    )
    args = p.parse_args()
    if args.controller == "python":
        _use_python_controllers()
    seeds = args.seeds
    sections = [s for s in args.sections.split(",") if s]
    t0 = time.perf_counter()
    for s in sections:
        if s == "model":
            section_model()
        elif s == "gravcomp":
            section_gravcomp()
        elif s == "stability":
            section_stability()
        elif s == "pads":
            section_pads()
        elif s == "tracking":
            section_tracking(seeds)
        else:
            raise SystemExit(f"unknown section {s!r}")
    if args.success:
        section_success(seeds, args.n)
    if args.bad_robot:
        section_bad_robot(seeds, args.n)
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(RESULTS, f, indent=1, default=float)


if __name__ == "__main__":
    main()
