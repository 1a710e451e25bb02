"""Inverse kinematics of the Panda's end-effector site: damped least squares on ``mj_jacSite``.

Each solve is a few Gauss-Newton steps with Levenberg damping, warm-started from the previous
trajectory sample's solution, with a null-space pull towards a rest posture (keeps the elbow where a
person would leave it and away from the joint limits). Joint limits are enforced by clamping every
step; a target that cannot be reached within the limits is *reported* (``ok = False`` with the
remaining error), never silently replaced by the clamped pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import _kernel

__all__ = ["IKResult", "IKSolver", "pose_error", "solve"]

try:  # the LAPACK routine np.linalg.solve calls, without its checks (a third of its cost)
    from numpy.linalg import _umath_linalg as _lapack
except ImportError:  # pragma: no cover - a numpy without the private module
    _lapack = None


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for float64 ``a`` (n, n) and ``b`` (n,) or (n, k): the same
    LAPACK call (``gesv``), the same numbers, without the wrapper's type and shape checks.

    A singular ``a`` (a non-finite solution) is solved again by ``np.linalg.solve``, which
    raises its ``LinAlgError``. The callers' matrices are ``J J^T + lambda I``, never singular.
    """
    if _lapack is None:  # pragma: no cover
        return np.linalg.solve(a, b)
    gufunc = _lapack.solve1 if b.ndim == 1 else _lapack.solve
    x = gufunc(a, b, signature="dd->d")
    if not np.isfinite(x).all():
        return np.linalg.solve(a, b)
    return x


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK solve.

    Attributes
    ----------
    q : array, shape (7,)
        Arm joint angles (within the joint limits).
    position_error : float
        Remaining end-effector position error, metres.
    rotation_error : float
        Remaining end-effector rotation error, radians.
    ok : bool
        Whether both errors are within the solver's tolerances.
    """

    q: np.ndarray
    position_error: float
    rotation_error: float
    ok: bool


def pose_error(
    pos: np.ndarray, mat: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray
) -> np.ndarray:
    """Twist from the current site pose to the target, world frame.

    Parameters
    ----------
    pos : array, shape (3,)
    mat : array, shape (9,) or (3, 3)
        Current site rotation matrix (row-major as MuJoCo stores it).
    target_pos : array, shape (3,)
    target_quat : array, shape (4,)
        Unit quaternion ``[w, x, y, z]``.

    Returns
    -------
    array, shape (6,)
        ``[target_pos - pos, axis * angle]`` with the rotation ``R_target R^T`` as axis-angle.
    """
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(mat, dtype=float).reshape(9))
    err = np.empty(6)
    err[:3] = target_pos - pos
    # mju_subQuat gives the rotation from quat to target in quat's frame; map it to world.
    local = np.empty(3)
    mujoco.mju_subQuat(local, target_quat, quat)
    err[3:] = np.asarray(mat, dtype=float).reshape(3, 3) @ local
    return err


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """``index`` as a slice if it is a run of consecutive integers (it selects the same
    entries), else ``index`` itself."""
    index = np.asarray(index)
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


def _norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector, ``sqrt(v . v)``: ``np.linalg.norm``'s arithmetic without its
    overhead (the same number)."""
    return math.sqrt(v.dot(v))


class IKSolver:
    """Damped-least-squares IK for one site and a set of hinge joints.

    Parameters
    ----------
    model : mujoco.MjModel
    site : str
        Name of the end-effector site.
    joints : sequence of str
        Names of the joints to solve for (hinges; their dofs are the IK variables).
    q_rest : array, shape (n_joints,)
        Rest posture for the null-space pull.
    damping : float
        Levenberg damping (metres/radians).
    position_tolerance, rotation_tolerance : float
        A solve is ``ok`` when the errors are below these (m, rad).
    max_iterations : int
        Steps per solve.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        joints,
        q_rest: np.ndarray,
        damping: float = 1e-3,
        position_tolerance: float = 2e-3,
        rotation_tolerance: float = 1e-2,
        max_iterations: int = 30,
        nullspace_gain: float = 0.05,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self.site_id < 0:
            raise ValueError(f"expected a site named {site!r} in the model, got none")
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
        if min(ids) < 0:
            raise ValueError(f"expected joints {list(joints)} in the model, got ids {ids}")
        self.qpos_adr = np.array([model.jnt_qposadr[i] for i in ids])
        self.dof_adr = np.array([model.jnt_dofadr[i] for i in ids])
        self._qadr = _as_slice(self.qpos_adr)  # the same entries, cheaper to index
        self._dof = _as_slice(self.dof_adr)
        self.lower = model.jnt_range[ids, 0].copy()
        self.upper = model.jnt_range[ids, 1].copy()
        self.q_rest = np.asarray(q_rest, dtype=float).copy()
        if self.q_rest.shape != (len(ids),):
            raise ValueError(f"expected q_rest of shape ({len(ids)},), got {self.q_rest.shape}")
        self.damping = float(damping)
        self.position_tolerance = float(position_tolerance)
        self.rotation_tolerance = float(rotation_tolerance)
        self.max_iterations = int(max_iterations)
        self.nullspace_gain = float(nullspace_gain)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._eye6 = np.eye(6)
        self._eye_q = np.eye(len(ids))
        #: :meth:`solve_path` in the compiled kernel; False: :meth:`solve` in Python.
        self.compiled = True

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site position (3,) and rotation matrix (3, 3) at joint angles ``q`` (7,)."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return (
            self.data.site_xpos[self.site_id].copy(),
            self.data.site_xmat[self.site_id].reshape(3, 3).copy(),
        )

    def solve(
        self, target_pos: np.ndarray, target_quat: np.ndarray, q_init: np.ndarray
    ) -> IKResult:
        """Joint angles that put the site at the target pose.

        Parameters
        ----------
        target_pos : array, shape (3,)
        target_quat : array, shape (4,)
            Unit quaternion ``[w, x, y, z]``.
        q_init : array, shape (n_joints,)
            Warm start (e.g. the previous sample's solution).

        Returns
        -------
        IKResult
        """
        m, d = self.model, self.data
        lower, upper = self.lower, self.upper
        # np.clip's arithmetic (the same numbers for finite bounds) without its wrapper
        q = np.minimum(np.maximum(np.asarray(q_init, dtype=float), lower), upper)
        lam2 = self.damping**2
        eye6, eye_q, sid, dof = self._eye6, self._eye_q, self.site_id, self._dof
        qadr, n = self._qadr, len(self.dof_adr)
        tol_p, tol_r = 0.1 * self.position_tolerance, 0.1 * self.rotation_tolerance
        err = np.zeros(6)
        for _ in range(self.max_iterations):
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            err = pose_error(d.site_xpos[sid], d.site_xmat[sid], target_pos, target_quat)
            # |e| as np.linalg.norm computes it for a vector: sqrt(e . e)
            if _norm(err[:3]) < tol_p and _norm(err[3:]) < tol_r:
                break
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, sid)
            # a new array each time, column-major: the layout np.vstack gave the fancy-indexed
            # columns this replaced; the products' BLAS paths (and last bits) depend on it
            jac = np.empty((6, n), order="F")
            jac[:3] = self._jacp[:, dof]
            jac[3:] = self._jacr[:, dof]
            jjt = jac @ jac.T + lam2 * eye6
            dq = jac.T @ solve(jjt, err)
            # null-space pull towards the rest posture
            pinv = jac.T @ solve(jjt, eye6)
            dq += (eye_q - pinv @ jac) @ (self.nullspace_gain * (self.q_rest - q))
            step = np.abs(dq).max()
            if step > 0.3:
                dq *= 0.3 / step
            q = np.minimum(np.maximum(q + dq, lower), upper)
        else:
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            err = pose_error(d.site_xpos[sid], d.site_xmat[sid], target_pos, target_quat)
        pe, re = _norm(err[:3]), _norm(err[3:])
        ok = pe < self.position_tolerance and re < self.rotation_tolerance
        return IKResult(q=q, position_error=pe, rotation_error=re, ok=ok)

    def solve_path(self, poses: np.ndarray, q_init: np.ndarray) -> tuple[np.ndarray, int, IKResult]:
        """:meth:`solve` for each pose of a path, warm-started from the previous solution,
        up to the first pose out of reach, in the compiled kernel (:attr:`compiled`; the same
        algorithm, its solutions equal to :meth:`solve`'s up to rounding) or in Python.

        Parameters
        ----------
        poses : array, shape (T, 7)
            ``[x, y, z, qw, qx, qy, qz]`` targets.
        q_init : array, shape (n_joints,)

        Returns
        -------
        q : array, shape (T, n_joints)
            The solutions; rows past the first failed solve are zero.
        n_ok : int
            How many poses were solved within the tolerances before the first that was not
            (T if all were).
        last : IKResult
            The last solve (the failed one when ``n_ok < T``).
        """
        poses = np.asarray(poses, dtype=float)
        if self.compiled:
            q, k, pe, re = _kernel.ik_path(self, poses, q_init)
            last = q[min(k, len(poses) - 1)].copy() if len(poses) else np.asarray(q_init)
            ok = k == len(poses)
            return q, k, IKResult(q=last, position_error=pe, rotation_error=re, ok=ok)
        q = np.zeros((len(poses), len(self.dof_adr)))
        res = IKResult(q=np.asarray(q_init, dtype=float), position_error=0.0,
                       rotation_error=0.0, ok=True)  # fmt: skip
        for i, pose in enumerate(poses):
            res = self.solve(pose[:3], pose[3:], res.q)
            q[i] = res.q
            if not res.ok:
                return q, i, res
        return q, len(poses), res
