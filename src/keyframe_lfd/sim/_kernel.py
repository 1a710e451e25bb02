"""Build and load the arms' compiled control loop (``_control.c``) for the installed MuJoCo.

The C file is compiled once per MuJoCo version and source (a C compiler, ``cc`` or ``$CC``, and
MuJoCo's own headers and library from its Python package: nothing else) by the package's
builder (:mod:`keyframe_lfd._cbuild`), into ``$KEYFRAME_LFD_KERNEL_DIR``, else a ``_build``
folder beside this file when it is writable, else ``~/.cache/keyframe_lfd``. ``make install``
builds it (:func:`main`); a missing build is made on first use. The library is loaded with
:mod:`ctypes` and links the very ``libmujoco`` the ``mujoco`` module loaded, so the
``MjModel`` and ``MjData`` it is handed (their ``_address``) are the same structs.

Why C, not MuJoCo actuators or numba: the compliant arm's law needs the site Jacobian, the
inertia and the bias forces at every step (MuJoCo's API), which numba cannot call and actuators
cannot express; docs/decisions/speed.md, "The controllers in C".
"""

from __future__ import annotations

import ctypes
import glob
import sys
from pathlib import Path

import mujoco
import numpy as np

from .. import _cbuild
from .._cbuild import KernelBuildError

__all__ = ["KernelBuildError", "build", "ik_path", "load", "step", "ticks"]

_SOURCE = Path(__file__).with_name("_control.c")
#: No fast-math and no fused multiply-adds: the same numbers on every x86-64 and arm64 machine.
_FLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off")
_LIB: ctypes.CDLL | None = None


def _mujoco_dir() -> Path:
    return Path(mujoco.__file__).parent


def _libmujoco() -> Path:
    """The MuJoCo shared library the ``mujoco`` package ships (and has loaded)."""
    names = sorted(glob.glob(str(_mujoco_dir() / "libmujoco.so*")))
    names += sorted(glob.glob(str(_mujoco_dir() / "libmujoco*.dylib")))
    if not names:
        raise KernelBuildError(f"expected MuJoCo's shared library in {_mujoco_dir()}, found none")
    return Path(names[0])


def _target() -> Path:
    """Where the build for this MuJoCo and this source lives."""
    return _cbuild.target(_SOURCE, f"_control-{mujoco.__version__}", _FLAGS)


def build(force: bool = False) -> Path:
    """Compile ``_control.c`` for the installed MuJoCo (if not built already); return its path.

    Raises
    ------
    KernelBuildError
        No C compiler, MuJoCo's headers missing, or the compilation failed (its output is in
        the message).
    """
    target = _target()
    if target.exists() and not force:
        return target
    what = "keyframe_lfd's arm controllers are compiled C"
    _cbuild.compiler(what)  # no compiler: that error first
    include = _mujoco_dir() / "include"
    if not (include / "mujoco" / "mujoco.h").exists():
        raise KernelBuildError(f"expected MuJoCo's headers in {include}, found none")
    lib = _libmujoco()
    return _cbuild.build(
        _SOURCE,
        target,
        _FLAGS,
        what=what,
        before=[f"-I{include}"],
        after=[str(lib), f"-Wl,-rpath,{lib.parent}"],
    )


def load() -> ctypes.CDLL:
    """The compiled kernel (built first if needed), its functions' signatures declared."""
    global _LIB
    if _LIB is not None:
        return _LIB
    lib = ctypes.CDLL(str(build()))
    if lib.kl_version() != mujoco.mj_version():
        raise KernelBuildError(
            f"the control kernel was built for MuJoCo {lib.kl_version()}, the installed one is "
            f"{mujoco.mj_version()}: delete {_target()} to rebuild it"
        )
    p, i = ctypes.c_void_p, ctypes.c_int
    lib.kl_servo_step.argtypes = [p, p, p, p, p, p, i, p]
    lib.kl_impedance_step.argtypes = [p, p, p, p, p, p, p, p, i, p]
    lib.kl_ticks.argtypes = [p, p, ctypes.POINTER(_Ticks), p, p, i, p, i, p]
    lib.kl_ik_path.argtypes = [p, p, p, p, p, i, p, p, p]
    lib.kl_servo_step.restype = lib.kl_impedance_step.restype = lib.kl_ticks.restype = i
    lib.kl_ik_path.restype = i
    _LIB = lib
    return lib


class _Ticks(ctypes.Structure):
    """``kl_ticks_t`` of ``_control.c``, field for field."""

    _fields_ = (
        [(name, ctypes.c_int) for name in ("kind", "nsub", "nfinger", "narm")]
        + [
            (name, ctypes.c_void_p)
            for name in (
                "idx",
                "par",
                "ref",
                "target",
                "tau",
                "rd",
                "finger_act",
                "arm_dof",
                "warn0",
            )
        ]
        + [(name, ctypes.c_double) for name in ("period", "finger_ctrl", "max_speed", "tol")]
        + [("ctrl_log", ctypes.c_void_p), ("scratch", ctypes.c_void_p)]
    )


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


def _check(rc: int) -> int:
    if rc < 0:
        why = {-1: "more than 16 arm joints", -2: "out of memory"}.get(rc, "unknown")
        raise RuntimeError(f"the control kernel failed: {why} (code {rc})")
    return rc


def _reference_state(ctl) -> np.ndarray:
    """A controller's reference (``_SampledReference``) as the kernel's ``ref`` array:
    ``[joint_mode, clock, period, has_last, q0, v0, a, last_q, last_u, last_alpha]``."""
    has = ctl._last_q is not None
    last = [ctl._last_q, ctl._last_u, ctl._last_alpha] if has else [np.zeros(3 * ctl.n)]
    head = [float(ctl._joint_mode), ctl._clock, ctl._period, float(has)]
    return np.concatenate([head, ctl._q0, ctl._v0, ctl._a, *last])


def _load_reference_state(ctl, ref: np.ndarray) -> None:
    n = ctl.n
    ctl._joint_mode, ctl._clock, ctl._period = bool(ref[0]), float(ref[1]), float(ref[2])
    ctl._q0, ctl._v0, ctl._a = (ref[4 + k * n : 4 + (k + 1) * n].copy() for k in range(3))
    if ref[3]:
        ctl._last_q, ctl._last_u, ctl._last_alpha = (
            ref[4 + k * n : 4 + (k + 1) * n].copy() for k in range(3, 6)
        )
    else:
        ctl._last_q = None


def _impedance(ctl) -> bool:
    """Whether ``ctl`` is the compliant arm's ImpedanceController (else the stiff JointServo)."""
    return hasattr(ctl, "site_id")


def _gains(ctl) -> np.ndarray:
    """The kernel's ``par``: the law's gains, and the joint damping as the law reads it now."""
    damping = ctl.model.dof_damping[ctl.dof_adr]
    if _impedance(ctl):
        head = [float(ctl.gains.feedforward)]
        return np.concatenate([head, ctl._k, ctl._d, [ctl._kn, ctl._dn], ctl.limit, damping])
    return np.concatenate([[float(ctl.spec.feedforward)], ctl.kp, ctl.kv, damping])


def _pack_target(ctl) -> np.ndarray:
    """The controller's present target as the kernel's array (see ``_control.c``)."""
    if _impedance(ctl):
        parts = [ctl.pos_des, ctl.quat_des, ctl.q_posture, ctl.qdot_des, ctl.qacc_des]
        return np.concatenate([*parts, ctl.twist_des])
    return np.concatenate([ctl.q_des, ctl.qdot_des, ctl.qacc_des])


def _store_target(ctl, target: np.ndarray, tau: np.ndarray | None) -> None:
    n = ctl.n
    if _impedance(ctl):
        ctl.pos_des, ctl.quat_des = target[:3], target[3:7]
        ctl.q_posture, ctl.qdot_des = target[7 : 7 + n], target[7 + n : 7 + 2 * n]
        ctl.qacc_des, ctl.twist_des = target[7 + 2 * n : 7 + 3 * n], target[7 + 3 * n :]
        if tau is not None:
            ctl.tau = tau
    else:
        ctl.q_des, ctl.qdot_des, ctl.qacc_des = target[:n], target[n : 2 * n], target[2 * n :]


def _keep_log(ctl, log: np.ndarray | None, rows: int) -> None:
    if log is not None and ctl.ctrl_log is not None:
        ctl.ctrl_log.extend(row.copy() for row in log[:rows])


def step(ctl, data: mujoco.MjData, nstep: int) -> None:
    """``nstep`` physics steps of a controller's law (its ``step``), in the kernel."""
    lib = load()
    ref, target, par = _reference_state(ctl), _pack_target(ctl), _gains(ctl)
    log = None if ctl.ctrl_log is None else np.empty((nstep, ctl.model.nu))
    tau = np.empty(ctl.n)
    m, d = ctl.model._address, data._address
    if _impedance(ctl):
        args = (ctl._ref._address, _ptr(ctl._idx), _ptr(par), _ptr(ref), _ptr(target), _ptr(tau))
        _check(lib.kl_impedance_step(m, d, *args, nstep, _ptr(log)))
    else:
        args = (_ptr(ctl._idx), _ptr(par), _ptr(ref), _ptr(target))
        _check(lib.kl_servo_step(m, d, *args, nstep, _ptr(log)))
    ctl._clock = float(ref[1])
    _store_target(ctl, target, tau if nstep > 0 else None)
    _keep_log(ctl, log, nstep)


def ticks(
    ctl,
    data: mujoco.MjData,
    rows: np.ndarray,
    rates: np.ndarray,
    hold: np.ndarray,
    settle: int,
    *,
    nsub: int,
    fingers: tuple[np.ndarray, float],
    arm_dof: np.ndarray,
    warnings: np.ndarray,
    max_speed: float,
    tol: float | None,
) -> tuple[int, bool, bool]:
    """Control ticks in the kernel: one per row of ``rows`` (its rate from ``rates``), then up to
    ``settle`` holding ``hold`` (ended at rest when ``tol`` is given), each tick the finger
    command, ``set_reference`` and ``nsub`` physics steps, and ``SimEnv._fault``'s checks.

    Returns ``(ticks run, whether the settle ended at rest, whether the last tick faulted)``.
    """
    lib = load()
    n = ctl.n
    rows = np.ascontiguousarray(rows, dtype=float).reshape(-1, n)
    rates = np.ascontiguousarray(rates, dtype=float).reshape(-1, n)
    hold = np.ascontiguousarray(hold, dtype=float)
    ref, target, par = _reference_state(ctl), _pack_target(ctl), _gains(ctl)
    finger_act = np.ascontiguousarray(fingers[0], dtype=np.intc)
    arm_dof = np.ascontiguousarray(arm_dof, dtype=np.intc)
    warn0 = np.ascontiguousarray(warnings, dtype=np.intc)
    tau = ctl.tau.copy() if _impedance(ctl) else np.empty(n)
    total = len(rows) + settle
    log = None if ctl.ctrl_log is None else np.empty((total * nsub, ctl.model.nu))
    period = nsub * ctl.model.opt.timestep
    c = _Ticks(
        kind=int(_impedance(ctl)),
        nsub=nsub,
        nfinger=len(finger_act),
        narm=len(arm_dof),
        idx=_ptr(ctl._idx),
        par=_ptr(par),
        ref=_ptr(ref),
        target=_ptr(target),
        tau=_ptr(tau),
        rd=ctl._ref._address if _impedance(ctl) else None,
        finger_act=_ptr(finger_act),
        arm_dof=_ptr(arm_dof),
        warn0=_ptr(warn0),
        period=period,
        finger_ctrl=fingers[1],
        max_speed=max_speed,
        tol=-1.0 if tol is None else tol,
        ctrl_log=_ptr(log),
    )
    out = np.zeros(2, dtype=np.intc)
    rc = lib.kl_ticks(
        ctl.model._address, data._address, ctypes.byref(c), _ptr(rows), _ptr(rates),
        len(rows), _ptr(hold), settle, _ptr(out),
    )  # fmt: skip
    _check(rc)
    done = int(out[0])
    _load_reference_state(ctl, ref)
    _store_target(ctl, target, tau if done else None)
    _keep_log(ctl, log, done * nsub)
    return done, bool(out[1]), rc == 1


def ik_path(solver, poses: np.ndarray, q_init: np.ndarray) -> tuple[np.ndarray, int, float, float]:
    """An IKSolver's solves along ``poses`` (T, 7), each warm-started from the previous one.

    Returns ``(q, n_ok, position_error, rotation_error)``: the solutions (n_ok or n_ok + 1 rows
    filled of (T, n)), how many were within the tolerances before the first that was not, and
    the errors of the last solve.
    """
    poses = np.ascontiguousarray(poses, dtype=float).reshape(-1, 7)
    n = len(solver.dof_adr)
    idx = np.concatenate([[n, solver.site_id], solver.qpos_adr, solver.dof_adr]).astype(np.intc)
    head = [solver.damping, solver.position_tolerance, solver.rotation_tolerance]
    head += [float(solver.max_iterations), solver.nullspace_gain]
    par = np.concatenate([head, solver.lower, solver.upper, solver.q_rest])
    q = np.zeros((len(poses), n))
    q0 = np.ascontiguousarray(q_init, dtype=float)
    err = np.zeros(2)
    k = _check(
        load().kl_ik_path(
            solver.model._address, solver.data._address, _ptr(idx), _ptr(par), _ptr(poses),
            len(poses), _ptr(q0), _ptr(q), _ptr(err),
        )
    )  # fmt: skip
    return q, k, float(err[0]), float(err[1])


def main(argv: list[str] | None = None) -> None:
    """``make install``'s build: ``python -c 'from keyframe_lfd.sim import _kernel;
    _kernel.main()' [--force]``."""
    path = build(force="--force" in (sys.argv[1:] if argv is None else argv))
    load()
    print(f"keyframe_lfd control kernel: {path}")
