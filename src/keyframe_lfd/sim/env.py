"""The simulated :class:`~keyframe_lfd.environment.Environment`: a Panda in MuJoCo doing a skill.

The skill (its objects, posture, camera aim and oracle) is a record of
:mod:`keyframe_lfd.sim.skills`; this module is written once for all skills.

Execution of a keyframe sequence (``execute``)
----------------------------------------------
1. The keyframes (robot frame, ``(m, 7)``) are validated; malformed or non-finite keyframes end the
   execution as a failure (``reason`` starts with ``"invalid keyframes"``), they never raise.
2. A rest-to-rest quintic trajectory (:class:`keyframe_lfd.trajectory.QuinticTrajectory`) runs from
   the current end-effector pose through the keyframes, sampled at ``control_rate`` Hz.
3. Every sample is turned into arm joint targets by damped-least-squares IK (warm-started from the
   previous sample). If any sample cannot be reached within the joint limits the execution fails
   before any motion, with ``reason`` ``"unreachable: ..."`` (which keyframe, how far off).
4. The arm's controller (:mod:`keyframe_lfd.sim.control`: position servos or the impedance
   controller) follows the joint targets, continued between samples at every physics step;
   physics runs at ``timestep`` seconds. When a keyframe is reached the
   target is held for ``settle_time`` seconds (or, with ``settle_tolerance``, until everything is
   at rest, at most that long), then the overhead camera renders an RGB-D frame and the
   perception pipeline turns it into the goal keyframe (one row of ``Q``).
5. After the last keyframe (and a final settle), the oracle judges the outcome.

Physics faults -- a non-finite state, a MuJoCo warning (bad acceleration, full contact buffer...),
or a joint/body speed beyond ``max_speed`` -- stop the execution; it returns as a failure with
``reason`` ``"physics fault: ..."``. Nothing is raised, so one bad sample never crashes a run.

``observations`` always has one row per execution keyframe, ``(m, 71)``. A row the execution did
not produce is NaN: keyframes not reached (unreachable, fault, invalid input) and keyframes at
which the perception failed (it raises, e.g. because no pixel of the target colour is visible).
:meth:`keyframe_lfd.models.GoalModel.log_likelihood` scores any non-finite row as impossible
(``-inf``), so the goal model judges such an execution a failure without an error.
``info["observation_valid"]`` (m,) says which rows are real. A perception failure does not stop
the execution: the oracle still judges the physical outcome, so ``success`` stays ground truth,
and ``reason`` records the failure.

Determinism: the state after ``reset(rng)`` depends only on the draws from ``rng``; the physics is
deterministic, so the same seed gives the same execution bit for bit on one machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import overload

import mujoco
import numpy as np

from keyframe_lfd.environment import Execution
from keyframe_lfd.geometry import check_poses, project_pose
from keyframe_lfd.perception import (
    N_FEATURES,
    Percept,
    PerceptionConfig,
    box_region,
    perceive,
    visible_fraction,
)
from keyframe_lfd.perception.features import fold_yaw
from keyframe_lfd.trajectory import QuinticTrajectory

from . import _kernel
from . import scene as sc
from .camera import Camera, RGBDFrame
from .control import ROBOTS, CompliantRobot, CompliantSpec, ImpedanceGains, StiffRobot
from .ik import IKSolver, _as_slice
from .skills import OracleResult, Skill, get_skill

__all__ = ["ObserveFn", "SimConfig", "SimEnv", "default_config", "make_env"]

_SOLVERS = {
    "newton": mujoco.mjtSolver.mjSOL_NEWTON,
    "cg": mujoco.mjtSolver.mjSOL_CG,
    "pgs": mujoco.mjtSolver.mjSOL_PGS,
}
_SETTLE = "settle"  # a control tick that holds a keyframe (skipped once at rest)
ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
EE_SITE = "end_effector"

#: ``observe(rgb, depth, K, T_cam, target_rgb) -> (71,)``: the goal keyframe of one frame.
ObserveFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SimConfig:
    """Settings of the simulated environment.

    Attributes
    ----------
    skill : str
        A registered skill (:mod:`keyframe_lfd.sim.skills`): ``"close-box"``, ``"pour"``.
    width, height : int
        Overhead camera image size.
    timestep : float
        Physics step, s.
    control_rate : float
        Trajectory sampling / IK / actuator-target rate, Hz.
    settle_time : float
        Time the robot holds each keyframe before the camera frame is taken, s.
    final_settle_time : float
        Extra time after the last keyframe before the oracle judges, s.
    settle_tolerance : float or None
        None (default): every settle lasts its full time. A speed (rad/s for hinges, m/s and
        rad/s for free bodies): a settle ends at the first control tick after which every
        joint speed of the scene (arm, fingers, objects) is below it; ``settle_time`` and
        ``final_settle_time`` are then the longest settles. Measured with
        ``lab/sim_option_dev.py`` on development seeds 50-52 (90 executions per skill,
        tolerance 0.01): close the box 1.03x less CPU, pour 1.11x; 1 of 90 oracle verdicts
        differ in each skill (the simulation is chaotic), 0 and 3 of 90 goal verdicts.
    solver : str or None
        None (default): the scene's constraint solver (CG, :mod:`keyframe_lfd.sim.scene`);
        ``"newton"``, ``"cg"`` or ``"pgs"`` to override it. Measured like
        ``settle_tolerance``: Newton makes close the box 1.14x less CPU per execution with all
        90 oracle and goal verdicts unchanged (a physics step 29 instead of 45 us); for pour it
        is slower (217 instead of 145 us a step: 189 degrees of freedom).
    solver_tolerance : float or None
        None (default): the scene's solver tolerance (1e-8); else this one. 1e-6: 1.03x (close
        the box) and 1.02x (pour) less CPU, 1 of 90 oracle verdicts differ in each.
    max_linear_speed, max_angular_speed : float
        Trajectory speed limits (m/s, rad/s), see :func:`keyframe_lfd.trajectory.allocate_times`.
    max_duration : float
        Longest trajectory accepted, s (longer ones fail as "trajectory too long").
    object_center : tuple of float, length 2
        Centre of the region where the target object is placed, robot frame (m).
    position_range : float
        The object is placed uniformly within +- this in x and y around ``object_center`` (m).
    yaw_range : float
        ... with a yaw uniform in +- this (rad).
    max_speed : float
        A joint speed (rad/s) or body linear speed (m/s) above this is a physics fault.
    home_position : tuple of float, length 3
        End-effector position at reset, robot frame (m).
    robot : str
        ``"stiff"`` (joint position servos with an inverse-dynamics feed-forward, the
        kitchen_franka gains: the paper's simulation) or
        ``"compliant"`` (Cartesian impedance control and soft fingertip pads, as the paper's
        robot: :mod:`keyframe_lfd.sim.control`).
    stiffness : tuple of float, length 2
        The compliant robot's Cartesian stiffness, translational (N/m) and rotational
        (N m/rad); damping ``2 sqrt(K)``. Default: libfranka's ``cartesian_impedance_control``
        example (150, 10) (see :mod:`keyframe_lfd.sim.control`).
    self_filter : bool
        The robot's self-filter: the overhead camera also renders which pixels show the robot,
        the perception drops them, and the features it cannot trust because the robot hides
        the object are *hidden* (NaN in ``observations``, True in ``Execution.hidden``; see
        :mod:`keyframe_lfd.perception.occlusion`).
    min_visible_fraction : float
        With the self-filter: below this visible fraction of the object the features the robot
        spoils are hidden (:attr:`keyframe_lfd.perception.PerceptionConfig.min_visible_fraction`).
    perceived_frame : bool
        ``reset`` returns the object pose the perception sees in the trial's first frame (the
        box's centre and yaw), as the paper's robot does, instead of the simulator's true pose;
        the oracle always judges against the true pose.
    """

    skill: str = "close-box"
    width: int = 320
    height: int = 240
    timestep: float = 0.004
    control_rate: float = 50.0
    settle_time: float = 0.2
    final_settle_time: float = 0.3
    settle_tolerance: float | None = None
    solver: str | None = None
    solver_tolerance: float | None = None
    max_linear_speed: float = 0.3
    max_angular_speed: float = 1.5
    max_duration: float = 30.0
    object_center: tuple[float, float] = (0.55, 0.0)
    position_range: float = 0.03
    yaw_range: float = math.radians(15.0)
    max_speed: float = 25.0
    home_position: tuple[float, float, float] = (0.35, 0.0, 0.30)
    robot: str = "stiff"
    stiffness: tuple[float, float] = (150.0, 10.0)
    self_filter: bool = False
    min_visible_fraction: float = PerceptionConfig().min_visible_fraction
    perceived_frame: bool = False

    def __post_init__(self) -> None:
        get_skill(self.skill)  # a ValueError naming the registered skills
        if self.robot not in ROBOTS:
            raise ValueError(f"robot: expected one of {ROBOTS}, got {self.robot!r}")
        for name in (
            "timestep",
            "control_rate",
            "max_linear_speed",
            "max_angular_speed",
            "max_duration",
            "max_speed",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"expected {name} > 0, got {getattr(self, name)}")
        if self.settle_time < 0 or self.final_settle_time < 0:
            raise ValueError(
                f"expected settle times >= 0, got {self.settle_time}, {self.final_settle_time}"
            )
        if self.solver is not None and self.solver not in _SOLVERS:
            raise ValueError(
                f"solver: expected one of {sorted(_SOLVERS)} or None, got {self.solver!r}"
            )
        if self.solver_tolerance is not None and not self.solver_tolerance > 0:
            raise ValueError(f"expected solver_tolerance > 0 or None, got {self.solver_tolerance}")
        if self.settle_tolerance is not None and not self.settle_tolerance > 0:
            raise ValueError(f"expected settle_tolerance > 0 or None, got {self.settle_tolerance}")
        if self.position_range < 0 or self.yaw_range < 0:
            raise ValueError(f"expected ranges >= 0, got {self.position_range}, {self.yaw_range}")


def default_config(skill: str, **overrides) -> SimConfig:
    """The :class:`SimConfig` of a skill: the defaults, the skill's own, then ``overrides``.

    Parameters
    ----------
    skill : str
        A registered skill.
    **overrides
        Fields of :class:`SimConfig` to change.
    """
    return SimConfig(**{**get_skill(skill).config, "skill": skill, **overrides})


@dataclass(frozen=True)
class _Plan:
    """An execution decided before anything moves (:meth:`SimEnv._plan`)."""

    keyframes: np.ndarray  # (m, 7), quaternions normalised
    trajectory: QuinticTrajectory
    poses: np.ndarray  # (T, 7), the spline's samples at the control rate
    key_idx: np.ndarray  # (m,), the sample at which each keyframe is reached
    q_traj: np.ndarray  # (T, 7), the arm's joint targets


@dataclass
class _Recording:
    """What an execution recorded as it ran (:meth:`SimEnv._run`)."""

    Q: np.ndarray  # (m, 71), NaN where not observed
    hidden: np.ndarray  # (m, 71) bool
    valid: np.ndarray  # (m,) bool
    ee_poses: np.ndarray  # (m, 7)
    frames: list = field(default_factory=list)
    video: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    ticks: int = 0
    n_obs: int = 0
    fault: str | None = None

    @classmethod
    def empty(cls, m: int) -> _Recording:
        return cls(
            np.full((m, N_FEATURES), np.nan),
            np.zeros((m, N_FEATURES), dtype=bool),
            np.zeros(m, dtype=bool),
            np.zeros((m, 7)),
        )


class _Refused(Exception):
    """An execution refused before anything moved: no observation, the poses planned so far."""

    def __init__(self, n_rows: int, reason: str, poses: np.ndarray | None = None, **info) -> None:
        super().__init__(reason)
        self.n_rows, self.reason, self.poses, self.info = n_rows, reason, poses, info

    def execution(self, elapsed: float) -> Execution:
        info = dict(self.info)
        info["timing"] = {**info.get("timing", {}), "total": elapsed}
        info["observation_valid"] = np.zeros(self.n_rows, dtype=bool)
        planned = np.zeros((0, 7)) if self.poses is None else self.poses
        return Execution(
            np.full((self.n_rows, N_FEATURES), np.nan), planned, False, self.reason, info
        )


@dataclass
class _Timer:
    physics: float = 0.0
    ik: float = 0.0
    render: float = 0.0
    perception: float = 0.0
    trajectory: float = 0.0
    sim_time: float = 0.0
    extra: dict = field(default_factory=dict)


class SimEnv:
    """A Panda in MuJoCo doing a skill, watched by an overhead RGB-D camera.

    Implements :class:`keyframe_lfd.environment.TeachableEnvironment` (an
    :class:`~keyframe_lfd.environment.Environment` whose hand a person can guide:
    :meth:`hand_pose`, :meth:`observe`; :meth:`move_hand` guides it). The robot (world) frame
    has the robot's base at the origin on the table top (z = 0), x away from the robot, z up.

    Parameters
    ----------
    config : SimConfig, optional
        Defaults to :func:`default_config` of ``skill``.
    skill : str
        Used when ``config`` is None.
    observe : callable, optional
        ``observe(rgb, depth, K, T_cam, target_rgb) -> (71,)``; defaults to
        :func:`keyframe_lfd.perception.goal_keyframe`.
    """

    def __init__(
        self,
        config: SimConfig | None = None,
        skill: str = "close-box",
        observe: ObserveFn | None = None,
    ) -> None:
        self.config = config if config is not None else default_config(skill)
        cfg = self.config
        self.skill = cfg.skill
        spec: Skill = get_skill(cfg.skill)
        self.skill_spec = spec
        self.model = sc.build_model(spec, cfg.width, cfg.height, cfg.timestep)
        if cfg.solver is not None:
            self.model.opt.solver = _SOLVERS[cfg.solver]
        if cfg.solver_tolerance is not None:
            self.model.opt.tolerance = cfg.solver_tolerance
        self.data = mujoco.MjData(self.model)
        self._observe_fn = observe
        m = self.model
        self._arm_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS])
        self._arm_dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ARM_JOINTS])
        self._arm_dof = _as_slice(self._arm_dadr)  # the same entries, cheaper to index
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in FINGER_JOINTS])
        self._arm_act = np.array([m.actuator(f"panda0_joint{i}").id for i in range(1, 8)])
        self._finger_act = np.array(
            [m.actuator("r_gripper_finger_joint").id, m.actuator("l_gripper_finger_joint").id]
        )
        # the arm's model changes and its controller (sim/control.py)
        acts = [m.actuator(int(a)).name for a in self._arm_act]
        self._compliant: CompliantRobot | None = None
        if cfg.robot == "compliant":
            gains = CompliantSpec(gains=ImpedanceGains(*cfg.stiffness))
            self._compliant = CompliantRobot.install(m, EE_SITE, ARM_JOINTS, acts, gains)
            self._robot: CompliantRobot | StiffRobot = self._compliant
        else:
            self._robot = StiffRobot.install(m, ARM_JOINTS, acts)
        self._site = m.site(EE_SITE).id
        #: Run the ticks between two observations in one call of the compiled kernel (the
        #: same numbers); False: one :meth:`_control_tick` per tick, for code that watches them.
        self.batched_ticks = True
        self._nsub = max(1, round(1.0 / (cfg.control_rate * cfg.timestep)))
        self.target_rgb = np.array(spec.target_rgb)
        q_rest = np.array(spec.posture.q_rest, dtype=float)
        home_quat = np.array(spec.posture.home_quat, dtype=float)
        self._finger_ctrl = float(spec.posture.fingers)
        self.ik = IKSolver(m, EE_SITE, ARM_JOINTS, q_rest)
        home = self.ik.solve(np.array(cfg.home_position), home_quat, q_rest)
        home = self.ik.solve(np.array(cfg.home_position), home_quat, home.q)
        if not home.ok:
            raise ValueError(
                f"expected a reachable home pose, got IK error {home.position_error:.3g} m / "
                f"{home.rotation_error:.3g} rad for {cfg.home_position}"
            )
        self.q_home = home.q
        self.camera = Camera(
            m,
            "overhead",
            cfg.width,
            cfg.height,
            depth=True,
            groups=sc.OVERHEAD_GROUPS,
            robot_geoms=robot_geoms(m) if cfg.self_filter else None,
        )
        self._side: Camera | None = None
        self._warnings = np.zeros(len(self.data.warning), dtype=int)
        self.object_pose = np.zeros(7)
        self._object_start = np.zeros(7)
        self.reference: Percept | None = None
        self.scene = spec.scene(self)
        self.reset(np.random.default_rng(0))

    # ------------------------------------------------------------------ set-up
    def set_robot_home(self) -> None:
        """Put the arm at its home posture and the fingers at the skill's opening (qpos, ctrl)."""
        d = self.data
        d.qpos[self._arm_qadr] = self.q_home
        d.qpos[self._finger_qadr] = self._finger_ctrl
        d.ctrl[self._arm_act] = self.q_home if self._compliant is None else 0.0  # torques
        self._robot.controller.restart_reference()
        d.ctrl[self._finger_act] = self._finger_ctrl

    def hold_home(self, nstep: int) -> None:
        """Run ``nstep`` physics steps with the arm holding its home posture."""
        self._step(self.q_home, np.zeros(7), nstep)

    # ------------------------------------------------------------------ protocol
    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start a new trial: robot at home, the target object at a random pose.

        The object is placed uniformly within ``+- position_range`` (default 3 cm) in x and y
        around ``config.object_center`` with a yaw uniform in ``+- yaw_range`` (default 15 deg),
        none for a rotationally symmetric object (a bowl: the yaw is drawn and dropped, so the
        draws are the same): no camera sees it, so neither the teacher, who places the keyframes
        in the object's frame, nor the true object frame may depend on it
        (docs/decisions/pour.md, "A round bowl has no yaw"); the skill's scene puts it there
        (and the robot at home).

        With ``perceived_frame`` the pose returned is the one the perception sees in the first
        frame (:meth:`perceive_object`); the true pose is :attr:`true_object_pose`.

        Parameters
        ----------
        rng : numpy.random.Generator

        Returns
        -------
        object_pose : array, shape (7,)
            Robot frame, as the skill defines it (close the box: the closed box's centre; pour:
            the centre of the bowl's base), yaw about z.

        Raises
        ------
        RuntimeError
            With ``perceived_frame``, if the perception cannot find the object.
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"expected a numpy.random.Generator, got {type(rng).__name__}")
        cfg = self.config
        dx, dy = rng.uniform(-cfg.position_range, cfg.position_range, size=2)
        yaw = float(rng.uniform(-cfg.yaw_range, cfg.yaw_range))
        if self.skill_spec.symmetric:
            yaw = 0.0
        position = np.array([cfg.object_center[0] + dx, cfg.object_center[1] + dy])
        quat = np.array([np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)])  # yaw about z
        pose = self.scene.reset(position, quat)
        mujoco.mj_forward(self.model, self.data)
        self._warnings = self.data.warning.number.copy()
        self._object_start = pose.copy()
        self.object_pose = pose
        if cfg.self_filter or cfg.perceived_frame:
            self.reference = self._perceive_reference()
        if cfg.perceived_frame:
            if self.reference is None:
                raise RuntimeError("reset: the perception cannot find the object")
            self.object_pose = self.perceived_pose(self.reference)
        return self.object_pose.copy()

    @property
    def true_object_pose(self) -> np.ndarray:
        """The simulator's pose of the object at the last reset, shape (7,) (for the oracle
        and the scripted teacher, who knows where the object is)."""
        return self._object_start.copy()

    def _perceive_reference(self) -> Percept | None:
        """The object as the perception sees it in the trial's first frame (None if not)."""
        frame = self.render_overhead()
        try:
            return perceive(
                frame.rgb,
                frame.depth,
                frame.K,
                frame.T_cam,
                self.target_rgb,
                exclude_mask=frame.robot_mask,
            )
        except ValueError:
            return None

    def perceived_pose(self, percept: Percept) -> np.ndarray:
        """The object pose a percept gives, shape (7,): the box's centre and its yaw about z,
        folded into (-45, 45] deg (a rectangle's yaw is known modulo 90 deg; objects are
        placed within +- ``yaw_range`` of 0), or no yaw for a rotationally symmetric object
        (:attr:`~keyframe_lfd.sim.skills.Skill.symmetric`: a bowl)."""
        yaw = 0.0 if self.skill_spec.symmetric else fold_yaw(percept.box_yaw)
        quat = np.array([np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)])
        return np.concatenate([np.array(percept.box_center, dtype=float), quat])

    def ee_pose(self) -> np.ndarray:
        """Current end-effector site pose, robot frame, shape (7,)."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._site])
        return np.concatenate([self.data.site_xpos[self._site], quat])

    def hand_pose(self) -> np.ndarray:
        """The hand's pose now, robot frame, shape (7,): :meth:`ee_pose` (the
        :class:`~keyframe_lfd.environment.TeachableEnvironment`'s ``hand_pose()``)."""
        return self.ee_pose()

    def move_hand(self, pose: np.ndarray) -> np.ndarray:
        """Move the hand to a pose as kinesthetic guidance would, physics running.

        The path from the present pose is planned as one segment of an execution (a
        rest-to-rest quintic within the speed limits, IK at every sample), then the arm's
        controller follows it and holds the pose for ``settle_time``; the objects react to
        whatever the arm touches. Nothing moves if any sample is out of reach.

        Parameters
        ----------
        pose : array, shape (7,)
            Robot frame (the quaternion is normalised).

        Returns
        -------
        array, shape (7,)
            The hand's pose reached (:meth:`hand_pose`).

        Raises
        ------
        ValueError
            A malformed pose, or one out of reach within the joint limits (the arm stays).
        RuntimeError
            A physics fault while moving (the state may be unusable: :meth:`reset`).
        """
        timer = _Timer()
        try:
            plan = self._plan(np.asarray(pose, dtype=float).reshape(1, -1), timer)
        except _Refused as refused:
            raise ValueError(refused.reason) from None
        except ValueError as exc:  # a pose that is not 7 numbers
            raise ValueError(f"invalid pose: {exc}") from None
        q_traj, rate = plan.q_traj, self.config.control_rate
        still = np.zeros(7)
        for i in range(len(q_traj)):
            qdot = (q_traj[i] - q_traj[i - 1]) * rate if i > 0 else still
            fault = self._control_tick(q_traj[i], qdot, timer)
            if fault:
                raise RuntimeError(f"physics fault: {fault}")
        for _ in range(round(self.config.settle_time * rate)):
            fault = self._control_tick(q_traj[-1], still, timer)
            if fault:
                raise RuntimeError(f"physics fault: {fault}")
        return self.ee_pose()

    def table_contacts(self) -> list[str]:
        """What of the robot (and what it holds) touches the table now: the names of the bodies
        whose geoms are in contact with it, sorted; empty if none."""
        m, d = self.model, self.data
        table = m.geom("table").id
        robot = set(robot_geoms(m).tolist())
        touching = set()
        for g1, g2 in np.asarray(d.contact.geom[: d.ncon]).tolist():
            if table in (g1, g2):
                other = g2 if g1 == table else g1
                if other in robot:
                    body = int(m.geom_bodyid[other])
                    touching.add(m.body(body).name or f"body {body}")
        return sorted(touching)

    def render_overhead(self) -> RGBDFrame:
        """The overhead RGB-D frame at the current state."""
        return self.camera.render(self.data)

    def render_side(self, width: int = 480, height: int = 360) -> np.ndarray:
        """A side view (for videos), shape (height, width, 3) uint8."""
        if self._side is None or (self._side.width, self._side.height) != (width, height):
            if self._side is not None:
                self._side.close()
            self._side = Camera(
                self.model, "side", width, height, depth=False, groups=sc.SIDE_GROUPS
            )
        return self._side.render_rgb(self.data)

    @overload
    def observe(self) -> np.ndarray: ...

    @overload
    def observe(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]: ...

    def observe(self, frame: RGBDFrame | None = None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """The goal keyframe of a frame and which of its entries the robot hides.

        Without a frame, the goal keyframe seen now (the overhead camera renders the present
        state), shape (71,), NaN where hidden: the
        :class:`~keyframe_lfd.environment.TeachableEnvironment`'s ``observe()``.

        By the perception pipeline (or the injected ``observe`` function). With the
        self-filter, the robot's pixels are left out and, against the trial's first view of the
        object, the features it hides are marked (:mod:`keyframe_lfd.perception.occlusion`);
        if the object cannot be found at all because the robot covers it, the whole keyframe
        is hidden.

        Returns
        -------
        z : array, shape (71,)
            NaN where hidden.
        hidden : array of bool, shape (71,)

        Raises
        ------
        ValueError
            If the object is not seen and not hidden by the robot (a perception failure).
        """
        if frame is None:
            return self.observe(self.render_overhead())[0]
        hidden = np.zeros(N_FEATURES, dtype=bool)
        if self._observe_fn is not None:
            z = self._observe_fn(frame.rgb, frame.depth, frame.K, frame.T_cam, self.target_rgb)
        else:
            mask = frame.robot_mask
            ref = None if self.reference is None else self.reference.box
            try:
                p = perceive(
                    frame.rgb,
                    frame.depth,
                    frame.K,
                    frame.T_cam,
                    self.target_rgb,
                    exclude_mask=mask,
                    reference=ref,
                    min_visible_fraction=self.config.min_visible_fraction,
                )
            except ValueError:
                if mask is None or ref is None:
                    raise
                region = box_region(ref, frame.K, frame.T_cam, mask.shape)
                if visible_fraction(mask, region) >= self.config.min_visible_fraction:
                    raise
                return np.full(N_FEATURES, np.nan), np.ones(N_FEATURES, dtype=bool)
            z, hidden = p.features, np.array(p.hidden)
        z = np.array(z, dtype=float)
        if z.shape != (N_FEATURES,) or not np.isfinite(z).all():
            raise ValueError(
                f"expected a finite goal keyframe of shape ({N_FEATURES},), got {z.shape}"
            )
        z[hidden] = np.nan
        return z, hidden

    def execute(
        self,
        keyframes_robot: np.ndarray,
        record_frames: bool = False,
        video_fps: float | None = None,
        video_size: tuple[int, int] = (480, 360),
    ) -> Execution:
        """Run a trajectory through execution keyframes and judge it.

        Parameters
        ----------
        keyframes_robot : array, shape (m, 7)
            Execution keyframes, robot frame (quaternions are normalised).
        record_frames : bool
            Keep the overhead RGB-D frame of each keyframe in ``info["frames"]``
            (list of :class:`RGBDFrame`).
        video_fps : float, optional
            Also keep side-view images and overhead RGB-D frames at this rate (simulated time) in
            ``info["video"]`` (list of ``(side (h, w, 3) uint8, RGBDFrame)``), for
            :mod:`keyframe_lfd.sim.video`.
        video_size : (int, int)
            Side-view (width, height) for the video.

        Returns
        -------
        Execution
            ``observations`` (m, 71) (NaN rows: not reached or not perceived),
            ``trajectory`` (commanded poses, (T, 7)),
            ``success`` (the oracle's), ``reason``, and ``info`` with ``oracle`` measurements,
            ``timing`` (wall seconds of physics, ik, render, perception, trajectory, total;
            simulated seconds), ``keyframe_times``, ``observation_valid`` (m,), ``ee_poses`` (actual
            end-effector pose at each reached keyframe, (k, 7)), ``object_pose`` and optionally
            ``frames`` / ``video``.
        """
        wall0 = time.perf_counter()
        timer = _Timer()
        try:
            plan = self._plan(keyframes_robot, timer)
        except _Refused as refused:
            return refused.execution(time.perf_counter() - wall0)
        if video_fps is None and self.batched_ticks and self._robot.controller.compiled:
            rec = self._run_batched(plan, timer, record_frames)
        else:
            rec = self._run(plan, timer, record_frames, video_fps, video_size)
        info: dict = {
            "keyframe_times": plan.trajectory.times[1:].copy(),
            "observation_valid": rec.valid,
            "ee_poses": rec.ee_poses[: rec.n_obs].copy(),
            "object_pose": self._object_start.copy(),
        }
        if record_frames:
            info["frames"] = rec.frames
        if video_fps is not None:
            info["video"] = rec.video
        if rec.fault:
            success, reason = False, f"physics fault: {rec.fault}"
        else:
            verdict = self.judge()
            success, reason = verdict.success, verdict.reason
            info["oracle"] = verdict.measurements
        if rec.notes:
            reason = reason + "; " + "; ".join(rec.notes)
        timer.sim_time = rec.ticks / self.config.control_rate
        info["timing"] = {
            "physics": timer.physics,
            "ik": timer.ik,
            "render": timer.render,
            "perception": timer.perception,
            "trajectory": timer.trajectory,
            "total": time.perf_counter() - wall0,
            "sim_time": timer.sim_time,
        }
        info["record"] = self._record(info, rec.hidden)
        hidden = rec.hidden if self.config.self_filter else None
        return Execution(rec.Q, plan.poses.copy(), bool(success), reason, info, hidden)

    def _plan(self, keyframes_robot: np.ndarray, timer: _Timer) -> _Plan:
        """Everything decided before anything moves: the keyframes checked, the quintic spline
        from the present pose through them, sampled at the control rate, and the joint targets
        of every sample (IK warm-started from the previous one).

        Raises
        ------
        _Refused
            Malformed keyframes, a trajectory too long, a sample out of reach.
        """
        try:
            shape = np.shape(keyframes_robot)
        except Exception:  # a ragged list
            shape = ()
        n_rows = int(shape[0]) if len(shape) == 2 and shape[0] > 0 else 1
        try:
            X = project_pose(check_poses(keyframes_robot, "keyframes_robot"))
        except (ValueError, TypeError) as exc:
            raise _Refused(n_rows, f"invalid keyframes: {exc}") from None
        cfg = self.config
        t_traj = time.perf_counter()
        start = self.ee_pose()
        try:
            traj = QuinticTrajectory.fit(
                np.vstack([start, X]),
                max_linear_speed=cfg.max_linear_speed,
                max_angular_speed=cfg.max_angular_speed,
            )
        except ValueError as exc:
            raise _Refused(n_rows, f"invalid keyframes: {exc}") from None
        if traj.duration > cfg.max_duration:
            raise _Refused(
                n_rows, f"trajectory too long: {traj.duration:.1f} s > {cfg.max_duration:.1f} s"
            )
        _, poses = traj.sample(cfg.control_rate)
        key_idx = traj.keyframe_sample_indices(cfg.control_rate)[1:]
        timer.trajectory = time.perf_counter() - t_traj
        t0 = time.perf_counter()
        q_traj, i, res = self.ik.solve_path(poses, self.data.qpos[self._arm_qadr].copy())
        if i < len(poses):
            k = int(np.searchsorted(key_idx, i))  # the keyframe this sample heads for
            timer.ik += time.perf_counter() - t0
            raise _Refused(
                n_rows,
                f"unreachable: sample {i}/{len(poses)} towards keyframe {k} is "
                f"{res.position_error * 100:.1f} cm / {math.degrees(res.rotation_error):.0f}"
                " deg off within the joint limits",
                poses[:i],
                timing={"ik": time.perf_counter() - t0},
                unreachable_keyframe=k,
            )
        timer.ik += time.perf_counter() - t0
        return _Plan(X, traj, poses, key_idx, q_traj)

    def _run(
        self,
        plan: _Plan,
        timer: _Timer,
        record_frames: bool,
        video_fps: float | None,
        video_size: tuple[int, int],
    ) -> _Recording:
        """Track the joint targets; at each keyframe hold it (``settle_time``, or until at rest
        with ``settle_tolerance``) and observe; then the final settle. Stops at a fault."""
        cfg = self.config
        rate = cfg.control_rate
        rec = _Recording.empty(len(plan.keyframes))
        settle_ticks = round(cfg.settle_time * rate)
        tol = cfg.settle_tolerance
        video_every = None if video_fps is None else max(1, round(rate / video_fps))
        key_pos = 0
        settled = False  # the settle in progress has come to rest (settle_tolerance)
        still = np.zeros(7)
        q_traj, m = plan.q_traj, len(plan.keyframes)
        for i in range(len(q_traj)):
            qdot = (q_traj[i] - q_traj[i - 1]) * rate if i > 0 else np.zeros(7)
            ticks: list = [qdot]
            while key_pos < m and plan.key_idx[key_pos] == i:
                ticks.extend([_SETTLE] * settle_ticks)
                ticks.append(None)  # None: observe the next keyframe now
                key_pos += 1
            for item in ticks:
                if item is None:
                    settled = False
                    self._observe_keyframe(rec, timer, record_frames)
                    continue
                holding = item is _SETTLE
                if holding:
                    if settled:
                        continue
                    item = still
                rec.fault = self._control_tick(q_traj[i], item, timer)
                rec.ticks += 1
                if video_every is not None and rec.ticks % video_every == 0:
                    rec.video.append((self.render_side(*video_size), self.render_overhead()))
                if rec.fault:
                    break
                if holding and tol is not None and self._at_rest(tol):
                    settled = True
            if rec.fault:
                break
        if not rec.fault:
            for _ in range(round(cfg.final_settle_time * rate)):
                rec.fault = self._control_tick(q_traj[-1], still, timer)
                if rec.fault or (tol is not None and self._at_rest(tol)):
                    break
        return rec

    def _run_batched(self, plan: _Plan, timer: _Timer, record_frames: bool) -> _Recording:
        """:meth:`_run` with the ticks between two observations in one call of the compiled
        kernel (:func:`keyframe_lfd.sim._kernel.ticks`): the same ticks, the same numbers
        (``tests/test_sim.py`` compares the two), without Python at every tick. The physics
        timer includes the fault checks."""
        cfg = self.config
        rate = cfg.control_rate
        rec = _Recording.empty(len(plan.keyframes))
        q = plan.q_traj
        rates = np.zeros_like(q)
        rates[1:] = (q[1:] - q[:-1]) * rate  # the rows' (q_i - q_(i-1)) * rate, row 0 still
        settle, final = round(cfg.settle_time * rate), round(cfg.final_settle_time * rate)

        def run(start: int, stop: int, hold: np.ndarray, ticks: int, counted: bool = True) -> bool:
            t0 = time.perf_counter()
            done, _, fault = _kernel.ticks(
                self._robot.controller, self.data, q[start:stop], rates[start:stop], hold,
                ticks, nsub=self._nsub, fingers=(self._finger_act, self._finger_ctrl),
                arm_dof=self._arm_dadr, warnings=self._warnings, max_speed=cfg.max_speed,
                tol=cfg.settle_tolerance,
            )  # fmt: skip
            timer.physics += time.perf_counter() - t0
            rec.ticks += done if counted else min(done, stop - start)  # as _run counts them
            if fault:
                rec.fault = self._fault() or "a fault the kernel saw"
            return fault

        start, key_pos, m = 0, 0, len(plan.keyframes)
        for i in range(len(q)):
            while key_pos < m and plan.key_idx[key_pos] == i:
                if run(start, i + 1, q[i], settle):
                    return rec
                start = i + 1
                self._observe_keyframe(rec, timer, record_frames)
                key_pos += 1
        run(start, len(q), q[-1], final, counted=False)  # _run counts no final settle tick
        return rec

    def _observe_keyframe(self, rec: _Recording, timer: _Timer, record_frames: bool) -> None:
        """The keyframe's pose, overhead frame and goal keyframe (a NaN row, with a note, if the
        perception fails: it never crashes a run)."""
        k = rec.n_obs
        rec.ee_poses[k] = self.ee_pose()
        t1 = time.perf_counter()
        frame = self.render_overhead()
        t2 = time.perf_counter()
        try:
            rec.Q[k], rec.hidden[k] = self.observe(frame)
            rec.valid[k] = True
        except Exception as exc:  # perception must not crash a run: NaN row
            rec.notes.append(f"perception failed at keyframe {k}: {exc}")
        timer.render += t2 - t1
        timer.perception += time.perf_counter() - t2
        if record_frames:
            rec.frames.append(frame)
        rec.n_obs += 1

    def _record(self, info: dict, hidden: np.ndarray) -> dict:
        """What the run log keeps of an execution: the oracle's measurements, how much of each
        keyframe the robot hid, and the perceived pose's error."""
        rec = dict(info.get("oracle", {}))
        if self.config.self_filter:
            rec["hidden_keyframes"] = [bool(h.any()) for h in hidden]
        if self.config.perceived_frame:
            rec["pose_error_mm"], rec["pose_error_deg"] = self.pose_error()
        return rec

    def pose_error(self) -> tuple[float, float | None]:
        """The error of the robot's object frame against the truth at the last reset: the
        horizontal position (mm; the two frames may differ by a constant offset: the perceived
        box of an open box includes its lid) and the yaw (deg; None for a symmetric object)."""
        true, seen = self._object_start, self.object_pose
        dist = 1000.0 * float(np.linalg.norm(seen[:2] - true[:2]))
        if self.skill_spec.symmetric:
            return dist, None
        yaw = lambda q: 2.0 * math.atan2(q[3], q[0])  # noqa: E731 (pure yaw quaternions)
        d = (yaw(seen[3:]) - yaw(true[3:]) + math.pi) % (2 * math.pi) - math.pi
        return dist, abs(math.degrees(d))

    # ------------------------------------------------------------------ internals
    def _control_tick(self, q_target: np.ndarray, qdot: np.ndarray, timer: _Timer) -> str | None:
        """Hold one actuator target for one control period; return a fault description or None."""
        self.data.ctrl[self._finger_act] = self._finger_ctrl
        t0 = time.perf_counter()
        self._step(q_target, qdot, self._nsub)
        timer.physics += time.perf_counter() - t0
        return self._fault()

    def _step(self, q_target: np.ndarray, qdot: np.ndarray, nstep: int) -> None:
        """``nstep`` physics steps following the arm joint target ``q_target`` (rad/s ``qdot``):
        the position servos (stiff) or the impedance controller (compliant)."""
        self._robot.track(self.data, q_target, qdot, nstep)

    def _at_rest(self, tolerance: float) -> bool:
        """Whether every joint speed of the scene (all of ``qvel``) is below ``tolerance``."""
        return float(np.max(np.abs(self.data.qvel))) < tolerance

    def _fault(self) -> str | None:
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "non-finite state (NaN/inf in qpos or qvel)"
        counts = d.warning.number  # one array read; a list of MjWarningStat objects costs ~0.5 ms
        raised = counts > self._warnings
        if raised.any():
            names = [mujoco.mjtWarning(int(i)).name for i in np.nonzero(raised)[0]]
            self._warnings = counts.copy()
            return f"MuJoCo warning {', '.join(names)} at t={d.time:.3f} s"
        arm_speed = float(np.abs(d.qvel[self._arm_dof]).max())
        if arm_speed > self.config.max_speed:
            return f"arm joint speed {arm_speed:.1f} rad/s > {self.config.max_speed}"
        lin = np.abs(d.cvel[1:, 3:]).max() if self.model.nbody > 1 else 0.0
        if lin > self.config.max_speed:
            return f"body speed {lin:.1f} m/s > {self.config.max_speed}"
        return None

    def judge(self) -> OracleResult:
        """The oracle's verdict on the present state (the skill's scene judges it)."""
        return self.scene.judge(self._object_start)

    def close(self) -> None:
        """Free the renderers' OpenGL contexts."""
        self.camera.close()
        if self._side is not None:
            self._side.close()


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms of the robot and what it holds: every body below ``robot_base``."""
    base = model.body("robot_base").id
    below = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):  # parents come before their children
        below[b] = b == base or below[model.body_parentid[b]]
    return np.flatnonzero(below[model.geom_bodyid])


def make_env(skill: str, observe: ObserveFn | None = None, **config) -> SimEnv:
    """Build the simulated environment of a skill.

    Parameters
    ----------
    skill : str
        ``"close-box"`` or ``"pour"``.
    observe : callable, optional
        Goal-keyframe function; defaults to the perception pipeline.
    **config
        Overrides of :class:`SimConfig` fields.

    Returns
    -------
    SimEnv
    """
    return SimEnv(default_config(skill, **config), observe=observe)
