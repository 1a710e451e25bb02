"""The two arms: the stiff (position-controlled) Panda and the compliant one (a torque-driven
Cartesian impedance controller and soft fingertip pads).

The paper credits its real robot's faster self-improvement to "a compliant robot with soft
fingers"; its simulation (and the default "stiff" robot here) is position-controlled. Both arms
are the kitchen_franka Panda with MuJoCo Menagerie's joint damping (1 N m s/rad) and armature
(0.1 kg m^2), gravity-compensated (``body_gravcomp``); they differ in the controller and the
finger pads. Both follow the environment's joint reference: every control period (20 ms) the IK
solution ``q_i`` of the spline's sample and ``qdot_i = (q_i - q_(i-1)) / period``, continued over
the period by a quadratic prediction and evaluated at every physics step (MuJoCo's split step,
250 Hz at the default 4 ms step).

The stiff robot (:class:`StiffRobot`): the kitchen_franka position actuators keep their
stiffness ``kp`` (870 / 120 N m/rad) and force limits (87 / 12 N m); the assets' joint damping
(100 / 10 N m s/rad) becomes the servos' velocity gain ``kv``, so that it acts on the velocity
error, and :class:`JointServo` commands ``q_ref + (kv qdot_ref + M qddot_ref + B qdot_ref + c) /
kp``: a PD servo plus the reference's inverse dynamics, as a real position-controlled robot
tracks its interpolated commands.

The compliant robot (:class:`CompliantRobot`): the seven actuators become torque motors and
:class:`ImpedanceController` gives them, clipped to the force limits,

    tau = J^T (K e - D (J qdot - v_des)) + N (k_n (q_n - q) - d_n qdot) + c(q, qdot)
          + M(q) qddot_des + B qdot_des

``J`` the end-effector site's world-frame Jacobian (linear rows first), ``e = [p_des - p,
log(R_des R^T)]`` the pose error (a world-frame rotation vector), libfranka's example gains ``K =
diag(150, 150, 150, 10, 10, 10)`` (N/m, N m/rad) and ``D = 2 sqrt(K)``, ``N = I - J^T (J^T)^+``
the null-space projector of the posture term (``q_n`` the joint reference, ``k_n = 10`` N m/rad,
``d_n = 2 sqrt(k_n)``), ``c = qfrc_bias - qfrc_gravcomp`` the Coriolis and centrifugal torque,
and the last two terms the reference's feed-forward (:attr:`ImpedanceGains.feedforward`). The 24
finger-pad capsules get a soft contact (:class:`CompliantSpec`: a 5 mm pad that firms up as it
is squeezed); the pour pellets are raised to contact priority 2 to keep their own parameters.

Both step in compiled C (``_control.c``, built by ``_kernel``; docs/decisions/speed.md, "The
controllers in C"). Evidence and sources: docs/decisions/arms.md, "The stiff arm: ...", "The
compliant arm: ...", "Joint damping and armature", "Soft fingertip pads", "The control rate";
what the arms change in the skills: docs/decisions/robot-conditions.md, "Which arm fig8 runs:
compliant".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import _kernel
from .ik import _as_slice, pose_error, solve

__all__ = [
    "ROBOTS",
    "CompliantRobot",
    "CompliantSpec",
    "ImpedanceController",
    "ImpedanceGains",
    "JointServo",
    "StiffRobot",
    "StiffSpec",
    "make_compliant",
    "make_stiff",
    "pad_geoms",
]

#: The robot conditions of :func:`keyframe_lfd.sim.env.make_env`.
ROBOTS = ("stiff", "compliant")

FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")


@dataclass(frozen=True)
class ImpedanceGains:
    """Cartesian impedance gains (sources: docs/decisions/arms.md, "The compliant arm: ...").

    Attributes
    ----------
    translational_stiffness : float
        N/m, the same along x, y and z (libfranka's example: 150).
    rotational_stiffness : float
        N m/rad about each axis (libfranka's example: 10).
    translational_damping, rotational_damping : float, optional
        N s/m and N m s/rad; default ``2 sqrt(stiffness)`` as in libfranka's example.
    nullspace_stiffness : float
        N m/rad, posture term in the task's null space.
    nullspace_damping : float, optional
        N m s/rad; default ``2 sqrt(nullspace_stiffness)`` as in franka_ros' example.
    feedforward : bool
        Add the reference's inertial torque ``M(q) qddot_ref`` (see the module docstring).
    """

    translational_stiffness: float = 150.0
    rotational_stiffness: float = 10.0
    translational_damping: float | None = None
    rotational_damping: float | None = None
    nullspace_stiffness: float = 10.0
    nullspace_damping: float | None = None
    feedforward: bool = True

    def __post_init__(self) -> None:
        for name in ("translational_stiffness", "rotational_stiffness", "nullspace_stiffness"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"expected {name} >= 0, got {v}")
        for name in ("translational_damping", "rotational_damping", "nullspace_damping"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"expected {name} >= 0 or None, got {v}")

    @property
    def stiffness(self) -> np.ndarray:
        """``K``, shape (6,): translational then rotational."""
        return np.array([self.translational_stiffness] * 3 + [self.rotational_stiffness] * 3)

    @property
    def damping(self) -> np.ndarray:
        """``D``, shape (6,): the given dampings or ``2 sqrt(K)``."""
        dt = self.translational_damping
        dr = self.rotational_damping
        dt = 2.0 * math.sqrt(self.translational_stiffness) if dt is None else dt
        dr = 2.0 * math.sqrt(self.rotational_stiffness) if dr is None else dr
        return np.array([dt] * 3 + [dr] * 3)

    @property
    def nullspace_d(self) -> float:
        """Null-space damping, N m s/rad."""
        if self.nullspace_damping is not None:
            return float(self.nullspace_damping)
        return 2.0 * math.sqrt(self.nullspace_stiffness)


@dataclass(frozen=True)
class CompliantSpec:
    """How the model is changed for the compliant robot (sources: docs/decisions/arms.md).

    Attributes
    ----------
    gains : ImpedanceGains
    joint_damping : float
        Viscous damping of the seven arm joints, N m s/rad (Menagerie Panda: 1).
    joint_armature : float
        Armature of the seven arm joints, kg m^2 (Menagerie Panda: 0.1).
    pad_solref : tuple of float, length 2
        ``(timeconst, dampratio)`` of the finger pads' contacts.
    pad_solimp : tuple of float, length 5
        ``(d0, d_width, width, midpoint, power)`` of the finger pads' contacts.
    pad_friction : tuple of float, length 3
        Sliding, torsional, rolling friction of the pads.
    pad_priority : int
        Contact priority of the pads (their parameters win against priority-0 geoms).
    """

    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    joint_damping: float = 1.0
    joint_armature: float = 0.1
    pad_solref: tuple[float, float] = (0.04, 1.0)
    pad_solimp: tuple[float, float, float, float, float] = (0.5, 0.95, 0.005, 0.5, 2.0)
    pad_friction: tuple[float, float, float] = (1.0, 0.5, 0.0001)
    pad_priority: int = 1

    def __post_init__(self) -> None:
        if not (self.joint_damping >= 0 and self.joint_armature >= 0):
            raise ValueError(
                f"expected joint damping and armature >= 0, got {self.joint_damping}, "
                f"{self.joint_armature}"
            )
        if len(self.pad_solref) != 2 or not all(v > 0 for v in self.pad_solref):
            raise ValueError(
                f"expected pad_solref (timeconst, dampratio) > 0, got {self.pad_solref}"
            )
        d0, dw, width, mid, power = self.pad_solimp
        if not (0 < d0 < 1 and 0 < dw < 1 and width > 0 and 0 < mid < 1 and power >= 1):
            raise ValueError(f"expected a valid solimp, got {self.pad_solimp}")


@dataclass(frozen=True)
class StiffSpec:
    """How the model is changed for the stiff (position-controlled) robot: see the module
    docstring and docs/decisions/arms.md, "The stiff arm: ...".

    Attributes
    ----------
    kv : tuple of 7 float
        The servos' velocity gains, N m s/rad (kitchen_franka's joint damping, 100 and 10, now
        acting on the velocity error instead of the velocity).
    joint_damping : float
        Viscous damping of the seven arm joints, N m s/rad (Menagerie Panda: 1).
    joint_armature : float
        Armature of the seven arm joints, kg m^2 (Menagerie Panda: 0.1).
    feedforward : bool
        Add the reference's inverse dynamics ``M qddot_ref + B qdot_ref + c`` to the servo
        torque.
    """

    kv: tuple[float, ...] = (100.0,) * 4 + (10.0,) * 3
    joint_damping: float = 1.0
    joint_armature: float = 0.1
    feedforward: bool = True

    def __post_init__(self) -> None:
        if len(self.kv) != 7 or not all(math.isfinite(v) and v >= 0 for v in self.kv):
            raise ValueError(f"expected 7 servo velocity gains >= 0, got {self.kv}")
        if not (self.joint_damping >= 0 and self.joint_armature >= 0):
            raise ValueError(
                f"expected joint damping and armature >= 0, got {self.joint_damping}, "
                f"{self.joint_armature}"
            )


def pad_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the finger pad geoms: the colliding capsules of the two finger bodies.

    Returns
    -------
    array of int, shape (n_pads,)
        24 for the kitchen_franka hand (12 per finger).
    """
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in FINGER_BODIES]
    if min(bodies) < 0:
        raise ValueError(f"expected finger bodies {FINGER_BODIES} in the model, got ids {bodies}")
    ids = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] in bodies
        and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    return np.array(ids, dtype=int)


def _set_arm_joints(
    model: mujoco.MjModel, arm_joints: Sequence[str], damping: float, armature: float
) -> None:
    """Give the arm joints a viscous damping (N m s/rad) and an armature (kg m^2)."""
    for name in arm_joints:
        dof = model.jnt_dofadr[model.joint(name).id]
        model.dof_damping[dof] = damping
        model.dof_armature[dof] = armature


def make_compliant(
    model: mujoco.MjModel,
    arm_joints: Sequence[str],
    arm_actuators: Sequence[str],
    spec: CompliantSpec | None = None,
) -> None:
    """Change a compiled scene model, in place, into the compliant robot.

    The arm actuators become torque motors (gain 1, no bias, control range = force range); the
    arm joints get ``spec.joint_damping`` and ``spec.joint_armature``; the finger pads get the
    soft contact parameters; pellets (geoms named ``pellet*``) are raised above the pads'
    priority. ``mj_setConst`` then recomputes the constants that depend on the inertia
    (``dof_invweight0`` ..., used to scale constraints), as compiling the changed model would.

    Parameters
    ----------
    model : mujoco.MjModel
    arm_joints : sequence of str
        The seven arm joint names.
    arm_actuators : sequence of str
        Their actuators, same order.
    spec : CompliantSpec, optional
    """
    spec = spec or CompliantSpec()
    for name in arm_actuators:
        a = model.actuator(name).id
        lo, hi = model.actuator_forcerange[a]
        if not (model.actuator_forcelimited[a] and hi > 0):
            raise ValueError(f"expected a force-limited actuator {name!r}, got range {lo}, {hi}")
        model.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
        model.actuator_gainprm[a] = 0.0
        model.actuator_gainprm[a, 0] = 1.0
        model.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_NONE
        model.actuator_biasprm[a] = 0.0
        model.actuator_ctrlrange[a] = (lo, hi)
        model.actuator_ctrllimited[a] = 1
    _set_arm_joints(model, arm_joints, spec.joint_damping, spec.joint_armature)
    pads = pad_geoms(model)
    model.geom_solref[pads] = spec.pad_solref
    model.geom_solimp[pads] = spec.pad_solimp
    model.geom_friction[pads] = spec.pad_friction
    model.geom_priority[pads] = spec.pad_priority
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith("pellet") and model.geom_priority[g] <= spec.pad_priority:
            model.geom_priority[g] = spec.pad_priority + 1
    mujoco.mj_setConst(model, mujoco.MjData(model))


class _SampledReference:
    """A joint trajectory sampled every control period, continued between the samples.

    The environment passes one sample per control period; the controllers evaluate the
    reference at every physics step (:meth:`_joint_reference`), as a real robot's controller
    interpolates its commands at 1 kHz.
    """

    n: int
    model: mujoco.MjModel
    #: Run the steps in the compiled kernel (``_control.c``); False: in Python.
    compiled: bool
    #: When a list, every physics step appends a copy of its controls (``ctrl``, (nu,)).
    ctrl_log: list[np.ndarray] | None

    def _init_reference(self, n: int) -> None:
        # the joint-trajectory segment: q(tau) = q0 + v0 tau + a tau^2 / 2, tau in (0, period]
        self._joint_mode = False
        self._q0 = np.zeros(n)
        self._v0 = np.zeros(n)
        self._a = np.zeros(n)
        self._period = 0.0
        self._clock = 0.0
        # history of the sampled references, for the velocity and acceleration estimates
        self._last_q: np.ndarray | None = None
        self._last_u = np.zeros(n)
        self._last_alpha = np.zeros(n)

    def set_reference(self, q_ref: np.ndarray, qdot_ref: np.ndarray, period: float) -> None:
        """Follow a joint trajectory sampled every ``period`` seconds, one sample at a time.

        With ``u_i = qdot_ref`` (the backward difference ``(q_i - q_(i-1)) / period``, the
        velocity half a period ago) and ``alpha_i = (u_i - u_(i-1)) / period`` (the
        acceleration one period ago), the acceleration over the coming period is extrapolated
        to its middle, ``a = alpha_i + 1.5 (alpha_i - alpha_(i-1))``, and the reference is the
        quadratic ``q(tau) = q_i + (u_i + a period / 2) tau + a tau^2 / 2``, ``0 < tau <=
        period``: it ends within ``O(jerk period^3)`` of the next sample, so the hand follows
        the samples without a period's delay. When ``q_ref - qdot_ref period`` is not the
        previous reference (the first sample, or a new trajectory after a reset) the history
        restarts: ``alpha = 0``.

        Parameters
        ----------
        q_ref : array, shape (n,)
            Joint reference (the IK solution of a trajectory sample); its site pose is the pose
            target and the reference itself the null-space posture.
        qdot_ref : array, shape (n,)
            ``(q_ref - previous q_ref) / period``; zero while holding.
        period : float
            Seconds between samples (> 0).
        """
        if not period > 0:
            raise ValueError(f"expected a period > 0, got {period}")
        q = np.asarray(q_ref, dtype=float).copy()
        u = np.asarray(qdot_ref, dtype=float).copy()
        # np.allclose(q - u period, last, rtol=0, atol=1e-9) for finite arguments (the IK's
        # solutions), without its cost (a fifth of a physics step)
        chained = self._last_q is not None and bool(
            (np.abs(q - u * period - self._last_q) <= 1e-9).all()
        )
        if chained:
            alpha = (u - self._last_u) / period
            a = alpha + 1.5 * (alpha - self._last_alpha)
        else:
            alpha = np.zeros(self.n)
            a = np.zeros(self.n)
        self._last_q, self._last_u, self._last_alpha = q, u, alpha
        self._joint_mode = True
        self._q0 = q
        self._v0 = u + a * (period / 2)
        self._a = a
        self._period = float(period)
        self._clock = 0.0

    def restart_reference(self) -> None:
        """Forget the sampled history (a new trajectory from a reset state follows)."""
        self._last_q = None

    def _joint_reference(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The reference at the internal clock: ``(q, qdot, qddot, moving)``, each (n,) but
        ``moving``; held (zero velocity and acceleration) once the period is over."""
        tau = min(self._clock, self._period)
        moving = self._clock <= self._period * (1.0 + 1e-9)
        qr = self._q0 + self._v0 * tau + 0.5 * self._a * tau * tau
        if moving:
            return qr, self._v0 + self._a * tau, self._a.copy(), True
        return qr, np.zeros(self.n), np.zeros(self.n), False

    def _joint_references(
        self, dt: float, nstep: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[bool]]:
        """:meth:`_joint_reference` at each of the next ``nstep`` physics steps, advancing the
        clock by ``dt`` before each: ``q, qdot, qddot`` (nstep, n) and ``moving`` (nstep,).

        The same numbers as ``nstep`` calls (the clock summed the same way, each entry by the
        same element-wise arithmetic), in a few array operations instead of a few per step.
        """
        clocks = []
        clock = self._clock
        for _ in range(nstep):
            clock += dt
            clocks.append(clock)
        self._clock = clock
        period = self._period
        end = period * (1.0 + 1e-9)
        moving = [c <= end for c in clocks]
        tau = np.array([min(c, period) for c in clocks])[:, None]
        qr = self._q0 + self._v0 * tau + 0.5 * self._a * tau * tau
        qd = np.zeros((nstep, self.n))
        qa = np.zeros((nstep, self.n))
        if any(moving):
            rows = np.flatnonzero(moving)
            qd[rows] = self._v0 + self._a * tau[rows]
            qa[rows] = self._a
        return qr, qd, qa, moving


def make_stiff(
    model: mujoco.MjModel,
    arm_joints: Sequence[str],
    arm_actuators: Sequence[str],
    spec: StiffSpec | None = None,
) -> None:
    """Change a compiled scene model, in place, into the stiff robot.

    The arm's position actuators keep their stiffness and force limits and get the velocity
    gains ``spec.kv`` (MuJoCo's ``kv``: ``biasprm[2] = -kv``, integrated implicitly by the
    implicit-fast integrator) and no control range (the force range is the motor's limit; the
    feed-forward rides on the position command); the arm joints get ``spec.joint_damping``
    and ``spec.joint_armature``. ``mj_setConst`` recomputes the inertia-dependent constants.

    Parameters
    ----------
    model : mujoco.MjModel
    arm_joints : sequence of str
        The seven arm joint names.
    arm_actuators : sequence of str
        Their position actuators, same order.
    spec : StiffSpec, optional
    """
    spec = spec or StiffSpec()
    for name, kv in zip(arm_actuators, spec.kv, strict=True):
        a = model.actuator(name).id
        kp = model.actuator_gainprm[a, 0]
        if not (model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE and kp > 0):
            raise ValueError(f"expected a position actuator {name!r}, got gain {kp}")
        if not (model.actuator_forcelimited[a] and model.actuator_forcerange[a, 1] > 0):
            raise ValueError(f"expected a force-limited actuator {name!r}")
        model.actuator_biasprm[a, 2] = -kv
        model.actuator_ctrllimited[a] = 0
    _set_arm_joints(model, arm_joints, spec.joint_damping, spec.joint_armature)
    mujoco.mj_setConst(model, mujoco.MjData(model))


class ImpedanceController(_SampledReference):
    """Cartesian impedance control of one site by the torques of a set of hinge joints.

    The reference is either a fixed pose (:meth:`set_pose`) or the continuation of a sampled
    joint trajectory over the coming control period (:meth:`set_reference`): a quadratic
    prediction whose site pose (forward kinematics), site velocity and posture :meth:`step`
    evaluates at every physics step, with the control law.

    Parameters
    ----------
    model : mujoco.MjModel
        With torque motors on ``actuators`` (see :func:`make_compliant`).
    site : str
        The controlled site (the end effector).
    joints, actuators : sequence of str
        Arm joints and their motors, same order.
    gains : ImpedanceGains, optional
    compiled : bool
        Step in the compiled kernel (``_control.c``: the same law, the same reference; its
        torques equal :meth:`compute`'s up to rounding, 1e-12 N m), else in Python.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        joints: Sequence[str],
        actuators: Sequence[str],
        gains: ImpedanceGains | None = None,
        compiled: bool = True,
    ) -> None:
        self.model = model
        self.compiled = compiled
        self.ctrl_log = None
        self.gains = gains or ImpedanceGains()
        self._k = self.gains.stiffness
        self._d = self.gains.damping
        self._kn = float(self.gains.nullspace_stiffness)
        self._dn = self.gains.nullspace_d
        self.site_id = model.site(site).id
        jids = [model.joint(j).id for j in joints]
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in jids])
        self.dof_adr = np.array([model.jnt_dofadr[j] for j in jids])
        self.act = np.array([model.actuator(a).id for a in actuators])
        self.limit = model.actuator_forcerange[self.act, 1].copy()
        self._neg_limit = -self.limit
        self._dof = _as_slice(self.dof_adr)
        self._qadr = _as_slice(self.qpos_adr)
        self._act = _as_slice(self.act)
        n = len(jids)
        self.n = n
        self._eye = np.eye(n)
        self._reg6 = 1e-6 * np.eye(6)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._ref = mujoco.MjData(model)  # scratch data for the reference's kinematics
        self._full = np.zeros(model.nv)
        self._mq = np.zeros(model.nv)
        self._init_reference(n)
        #: Current reference (updated by :meth:`step`).
        self.pos_des = np.zeros(3)
        self.quat_des = np.array([1.0, 0.0, 0.0, 0.0])
        self.twist_des = np.zeros(6)
        self.q_posture = np.zeros(n)
        self.qdot_des = np.zeros(n)
        self.qacc_des = np.zeros(n)
        self.tau = np.zeros(n)
        # the kernel's indices: [n, site, qpos addresses, dof addresses, actuators]
        self._idx = np.concatenate(
            [[n, self.site_id], self.qpos_adr, self.dof_adr, self.act]
        ).astype(np.intc)

    # ------------------------------------------------------------------ reference
    def jacobian(self, data: mujoco.MjData) -> np.ndarray:
        """World-frame site Jacobian over the arm dofs, shape (6, n) (linear rows first).

        ``data`` must hold current kinematics (``mj_kinematics`` and ``mj_comPos``).
        """
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.site_id)
        # a new column-major array: the layout np.vstack gave the fancy-indexed columns this
        # replaced (the products' BLAS paths, and last bits, depend on it)
        jac = np.empty((6, self.n), order="F")
        jac[:3] = self._jacp[:, self._dof]
        jac[3:] = self._jacr[:, self._dof]
        return jac

    def site_pose(self, q: np.ndarray) -> np.ndarray:
        """Site pose ``[x, y, z, qw, qx, qy, qz]`` at joint angles ``q`` (n,), shape (7,).

        Leaves the scratch data's kinematics at ``q`` (for :meth:`jacobian` after
        ``mj_comPos``).
        """
        r = self._ref
        r.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, r)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, r.site_xmat[self.site_id])
        return np.concatenate([r.site_xpos[self.site_id], quat])

    def set_pose(
        self, pose: np.ndarray, twist: np.ndarray | None = None, q_posture: np.ndarray | None = None
    ) -> None:
        """Hold a site pose (no trajectory, no feed-forward).

        Parameters
        ----------
        pose : array, shape (7,)
            ``[x, y, z, qw, qx, qy, qz]``, world frame.
        twist : array, shape (6,), optional
            Desired ``[v, omega]``, world frame, for the damping term (zero if omitted).
        q_posture : array, shape (n,), optional
            Null-space posture (the current one is kept if omitted).
        """
        pose = np.asarray(pose, dtype=float)
        self._joint_mode = False
        self._last_q = None
        self.pos_des = pose[:3].copy()
        self.quat_des = pose[3:] / np.linalg.norm(pose[3:])
        self.twist_des = np.zeros(6) if twist is None else np.asarray(twist, dtype=float).copy()
        if q_posture is not None:
            self.q_posture = np.asarray(q_posture, dtype=float).copy()
        self.qdot_des = np.zeros(self.n)
        self.qacc_des = np.zeros(self.n)

    def _evaluate(self) -> None:
        """The joint-trajectory reference at the internal clock (held after the period)."""
        qr, qd, qa, moving = self._joint_reference()
        pose = self.site_pose(qr)
        self.pos_des = pose[:3]
        self.quat_des = pose[3:]
        self.q_posture = qr
        self.qdot_des = qd
        self.qacc_des = qa if self.gains.feedforward else np.zeros(self.n)
        if moving:
            mujoco.mj_comPos(self.model, self._ref)
            self.twist_des = self.jacobian(self._ref) @ self.qdot_des
        else:
            self.twist_des = np.zeros(6)

    # ------------------------------------------------------------------ control law
    def error(self, data: mujoco.MjData) -> np.ndarray:
        """Pose error ``[p_des - p, log(R_des R^T)]``, shape (6,), world frame."""
        i = self.site_id
        return pose_error(data.site_xpos[i], data.site_xmat[i], self.pos_des, self.quat_des)

    def compute(self, data: mujoco.MjData) -> np.ndarray:
        """The joint torques for the current state and reference, shape (n,), clipped.

        ``data`` must hold the current position- and velocity-dependent quantities
        (kinematics, ``qfrc_bias``, ``qfrc_gravcomp``, the inertia): after ``mj_step1`` or
        ``mj_forward``.
        """
        dof = self._dof
        jac = self.jacobian(data)
        qd = data.qvel[self.dof_adr]  # a new array, as the products had it
        wrench = self._k * self.error(data) - self._d * (jac @ qd - self.twist_des)
        tau = jac.T @ wrench
        if self._kn > 0 or self._dn > 0:
            jjt = jac @ jac.T + self._reg6
            proj = self._eye - jac.T @ solve(jjt, jac)
            q = data.qpos[self._qadr]
            tau += proj @ (self._kn * (self.q_posture - q) - self._dn * qd)
        tau += data.qfrc_bias[dof] - data.qfrc_gravcomp[dof]
        if self.gains.feedforward:
            viscous = self.model.dof_damping[dof] * self.qdot_des
            qacc = self.qacc_des
            if qacc.any() or np.signbit(qacc).any():
                self._full[dof] = qacc  # the rest of _full stays 0
                mujoco.mj_mulM(self.model, data, self._mq, self._full)
                tau += self._mq[dof] + viscous
            else:  # M (+0) = +0 (M's diagonal is positive): the sum is what it is with it
                tau += 0.0 + viscous
        # np.clip's arithmetic for finite limits, without its wrapper
        self.tau = np.minimum(np.maximum(tau, self._neg_limit), self.limit)
        return self.tau

    def step(self, data: mujoco.MjData, nstep: int = 1) -> None:
        """Advance the physics ``nstep`` steps, re-evaluating reference and torques at each.

        Each step's torque is computed from the state at its start (``mj_step1``) and the
        reference at its end. The steps run in the compiled kernel (``_control.c``, the same
        law) unless :attr:`compiled` is False (this class's Python, the reference
        implementation).
        """
        if self.compiled:
            _kernel.step(self, data, nstep)
        else:
            self._step_python(data, nstep)

    def _step_python(self, data: mujoco.MjData, nstep: int = 1) -> None:
        """:meth:`step` in Python, one :meth:`compute` per physics step."""
        m = self.model
        dt = m.opt.timestep
        refs = self._references(dt, nstep) if self._joint_mode else None
        for k in range(nstep):
            if refs is not None:
                (
                    self.pos_des,
                    self.quat_des,
                    self.q_posture,
                    self.qdot_des,
                    self.qacc_des,
                    self.twist_des,
                ) = refs[k]
            mujoco.mj_step1(m, data)
            data.ctrl[self._act] = self.compute(data)
            if self.ctrl_log is not None:
                self.ctrl_log.append(data.ctrl.copy())
            mujoco.mj_step2(m, data)

    def _references(self, dt: float, nstep: int) -> list[tuple[np.ndarray, ...]]:
        """What :meth:`_evaluate` sets at each of the next ``nstep`` physics steps (the clock
        advanced by ``dt`` before each): ``(pos_des, quat_des, q_posture, qdot_des, qacc_des,
        twist_des)`` per step, the same numbers. The reference depends on the clock alone, not
        on the state, so it is evaluated before the physics runs."""
        qr, qd, qa, moving = self._joint_references(dt, nstep)
        out = []
        n = self.n
        for k in range(nstep):
            q = qr[k].copy()
            pose = self.site_pose(q)
            if moving[k]:
                qdot = qd[k].copy()  # a new array, as the product had it
                mujoco.mj_comPos(self.model, self._ref)
                twist = self.jacobian(self._ref) @ qdot
                qacc = qa[k].copy() if self.gains.feedforward else np.zeros(n)
            else:
                qdot, qacc, twist = np.zeros(n), np.zeros(n), np.zeros(6)
            out.append((pose[:3], pose[3:], q, qdot, qacc, twist))
        return out


class JointServo(_SampledReference):
    """Joint position servos with an inverse-dynamics feed-forward: the stiff robot's control.

    Each arm joint's position actuator (stiffness ``kp``, velocity gain ``kv``, see
    :func:`make_stiff`) is commanded, at every physics step,

        ctrl = q_ref + (kv qdot_ref + tau_ff) / kp,   tau_ff = M(q) qddot_ref + B qdot_ref + c

    so that its torque is ``kp (q_ref - q) + kv (qdot_ref - qdot) + tau_ff``, clipped to the
    motor's force limit: a PD servo on the tracking error plus the torque the reference motion
    needs (``c`` the Coriolis and centrifugal torque, ``B`` the joint damping; gravity is
    compensated by ``body_gravcomp``). The reference is the sampled joint trajectory continued
    between samples (:meth:`set_reference`) or a held posture (:meth:`set_position`).

    Parameters
    ----------
    model : mujoco.MjModel
        Changed by :func:`make_stiff`.
    joints, actuators : sequence of str
        Arm joints and their position actuators, same order.
    spec : StiffSpec, optional
    compiled : bool
        Step in the compiled kernel (``_control.c``: :meth:`command`'s numbers, bit for bit),
        else in Python.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        joints: Sequence[str],
        actuators: Sequence[str],
        spec: StiffSpec | None = None,
        compiled: bool = True,
    ) -> None:
        self.model = model
        self.compiled = compiled
        self.ctrl_log = None
        self.spec = spec or StiffSpec()
        jids = [model.joint(j).id for j in joints]
        self.qpos_adr = np.array([model.jnt_qposadr[j] for j in jids])
        self.dof_adr = np.array([model.jnt_dofadr[j] for j in jids])
        self.act = np.array([model.actuator(a).id for a in actuators])
        # contiguous index arrays as slices (views, not copies: the same values, cheaper)
        self._dof = _as_slice(self.dof_adr)
        self._act = _as_slice(self.act)
        self.kp = model.actuator_gainprm[self.act, 0].copy()
        self.kv = -model.actuator_biasprm[self.act, 2].copy()
        self.limit = model.actuator_forcerange[self.act, 1].copy()
        self.n = len(jids)
        self._full = np.zeros(model.nv)
        self._mq = np.zeros(model.nv)
        self._init_reference(self.n)
        self.q_des = np.zeros(self.n)
        self.qdot_des = np.zeros(self.n)
        self.qacc_des = np.zeros(self.n)
        self._idx = np.concatenate([[self.n], self.dof_adr, self.act]).astype(np.intc)

    def set_position(self, q: np.ndarray) -> None:
        """Hold the joint posture ``q`` (n,) (no trajectory)."""
        self._joint_mode = False
        self._last_q = None
        self.q_des = np.asarray(q, dtype=float).copy()
        self.qdot_des = np.zeros(self.n)
        self.qacc_des = np.zeros(self.n)

    def command(self, data: mujoco.MjData) -> np.ndarray:
        """The position commands for the current state and reference, shape (n,).

        ``data`` must hold the current position- and velocity-dependent quantities (after
        ``mj_step1`` or ``mj_forward``).
        """
        ff = self.kv * self.qdot_des
        if self.spec.feedforward:
            dof = self.dof_adr
            self._full[:] = 0.0
            self._full[dof] = self.qacc_des
            mujoco.mj_mulM(self.model, data, self._mq, self._full)
            ff = ff + self._mq[dof] + self.model.dof_damping[dof] * self.qdot_des
            ff += data.qfrc_bias[dof] - data.qfrc_gravcomp[dof]
        return self.q_des + ff / self.kp

    def step(self, data: mujoco.MjData, nstep: int = 1) -> None:
        """Advance the physics ``nstep`` steps, re-evaluating reference and commands at each.

        The steps run in the compiled kernel (``_control.c``, :meth:`command`'s law) unless
        :attr:`compiled` is False (:meth:`_step_python`, the reference implementation).
        """
        if self.compiled:
            _kernel.step(self, data, nstep)
        else:
            self._step_python(data, nstep)

    def _step_python(self, data: mujoco.MjData, nstep: int = 1) -> None:
        """:meth:`step` in Python.

        The commands are :meth:`command`'s, number for number: the reference and its
        state-independent terms (``kv qdot_ref``, ``B qdot_ref``) for the ``nstep`` steps are
        computed at once before the physics runs (:meth:`_joint_references`), and where the
        reference is held (zero acceleration) ``M qddot_ref`` is the zero it is without asking
        MuJoCo for the product (``M 0`` has only positive zeros: ``M``'s diagonal is positive;
        docs/decisions/speed.md, the servo loops' behaviour-preserving speed-ups).
        """
        m = self.model
        dt = m.opt.timestep
        if self._joint_mode:
            q_ref, qd_ref, qa_ref, moving = self._joint_references(dt, nstep)
        else:
            q_ref = np.broadcast_to(self.q_des, (nstep, self.n))
            qd_ref = np.broadcast_to(self.qdot_des, (nstep, self.n))
            qa_ref = np.broadcast_to(self.qacc_des, (nstep, self.n))
            moving = [bool(self.qacc_des.any())] * nstep
        dof, act, kp = self._dof, self._act, self.kp
        ff_rate = self.kv * qd_ref  # kv qdot_ref
        feedforward = self.spec.feedforward
        if feedforward:
            viscous = self.model.dof_damping[self.dof_adr] * qd_ref  # B qdot_ref
            held = ff_rate + 0.0  # + M qddot_ref, which is 0 (+0.0) where held
            held += viscous
        full, mq = self._full, self._mq
        for k in range(nstep):
            mujoco.mj_step1(m, data)
            if not feedforward:
                ff = ff_rate[k].copy()
            elif moving[k]:
                full[dof] = qa_ref[k]  # the rest of full stays 0
                mujoco.mj_mulM(m, data, mq, full)
                ff = ff_rate[k] + mq[dof]
                ff += viscous[k]
                ff += data.qfrc_bias[dof] - data.qfrc_gravcomp[dof]
            else:
                ff = held[k] + (data.qfrc_bias[dof] - data.qfrc_gravcomp[dof])
            ff /= kp
            ff += q_ref[k]  # q_ref + ff / kp
            data.ctrl[act] = ff
            if self.ctrl_log is not None:
                self.ctrl_log.append(data.ctrl.copy())
            mujoco.mj_step2(m, data)
        self.q_des = np.array(q_ref[-1])
        self.qdot_des = np.array(qd_ref[-1])
        self.qacc_des = np.array(qa_ref[-1])


@dataclass
class CompliantRobot:
    """The compliant robot of one environment: the model changes and the controller.

    Built by :meth:`install`; :class:`keyframe_lfd.sim.env.SimEnv` calls :meth:`track` where the
    stiff robot sets its position targets.

    Attributes
    ----------
    controller : ImpedanceController
    spec : CompliantSpec
    """

    controller: ImpedanceController
    spec: CompliantSpec

    @classmethod
    def install(
        cls,
        model: mujoco.MjModel,
        site: str,
        arm_joints: Sequence[str],
        arm_actuators: Sequence[str],
        spec: CompliantSpec | None = None,
    ) -> CompliantRobot:
        """Change ``model`` in place (:func:`make_compliant`) and build its controller."""
        spec = spec or CompliantSpec()
        make_compliant(model, arm_joints, arm_actuators, spec)
        ctl = ImpedanceController(model, site, arm_joints, arm_actuators, spec.gains)
        return cls(controller=ctl, spec=spec)

    def track(
        self, data: mujoco.MjData, q_ref: np.ndarray, qdot_ref: np.ndarray, nstep: int
    ) -> None:
        """Follow one control period of the joint reference (``nstep`` physics steps).

        ``qdot_ref`` is the environment's ``(q_ref - previous q_ref) * control_rate``.
        """
        period = nstep * self.controller.model.opt.timestep
        self.controller.set_reference(q_ref, qdot_ref, period)
        self.controller.step(data, nstep)


@dataclass
class StiffRobot:
    """The stiff robot of one environment: the model changes and the servos.

    Attributes
    ----------
    controller : JointServo
    spec : StiffSpec
    """

    controller: JointServo
    spec: StiffSpec

    @classmethod
    def install(
        cls,
        model: mujoco.MjModel,
        arm_joints: Sequence[str],
        arm_actuators: Sequence[str],
        spec: StiffSpec | None = None,
    ) -> StiffRobot:
        """Change ``model`` in place (:func:`make_stiff`) and build its servos."""
        spec = spec or StiffSpec()
        make_stiff(model, arm_joints, arm_actuators, spec)
        return cls(controller=JointServo(model, arm_joints, arm_actuators, spec), spec=spec)

    def track(
        self, data: mujoco.MjData, q_ref: np.ndarray, qdot_ref: np.ndarray, nstep: int
    ) -> None:
        """Follow one control period of the joint reference (``nstep`` physics steps)."""
        period = nstep * self.controller.model.opt.timestep
        self.controller.set_reference(q_ref, qdot_ref, period)
        self.controller.step(data, nstep)
