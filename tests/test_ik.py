"""Tests of the IK's path solve (:meth:`keyframe_lfd.sim.ik.IKSolver.solve_path`): the compiled
kernel against the Python solver, one solve at a time."""

from __future__ import annotations

import numpy as np
import pytest

from keyframe_lfd.perception import N_FEATURES as GOAL_DIM
from keyframe_lfd.sim import make_env
from keyframe_lfd.trajectory import QuinticTrajectory


@pytest.fixture(scope="module")
def env():
    e = make_env("close-box", observe=lambda *a: np.zeros(GOAL_DIM))
    yield e
    e.close()


def _paths(env, n: int, seed: int):
    """Spline samples from the home pose to random goals within 30 cm: some out of reach."""
    rng = np.random.default_rng(seed)
    start = env.ee_pose()
    for _ in range(n):
        goal = start.copy()
        goal[:3] += rng.uniform(-0.3, 0.3, 3)
        _, poses = QuinticTrajectory.fit(np.vstack([start, goal]), max_linear_speed=0.3).sample(50)
        yield poses


def test_compiled_path_solve_is_the_python_solve(env):
    """Solution for solution within 1e-12 rad, the same first unreachable sample, the same
    errors: the compiled kernel runs :meth:`IKSolver.solve`'s algorithm."""
    ik = env.ik
    q0 = env.data.qpos[env._arm_qadr].copy()
    failed = 0
    for poses in _paths(env, 20, 55):
        ik.compiled = False
        qp, kp, rp = ik.solve_path(poses, q0)
        ik.compiled = True
        qc, kc, rc = ik.solve_path(poses, q0)
        assert kc == kp
        np.testing.assert_allclose(qc[: kp + 1], qp[: kp + 1], rtol=0, atol=1e-12)
        assert rc.ok == rp.ok == (kp == len(poses))
        np.testing.assert_allclose(
            [rc.position_error, rc.rotation_error], [rp.position_error, rp.rotation_error],
            rtol=0, atol=1e-12,
        )  # fmt: skip
        failed += kp < len(poses)
    assert 0 < failed < 20  # both cases were met


def test_python_path_solve_is_one_solve_after_another(env):
    ik = env.ik
    ik.compiled = False
    poses = next(_paths(env, 1, 56))
    q, k, last = ik.solve_path(poses, env.q_home)
    ik.compiled = True
    expected = env.q_home
    for i in range(k):
        res = ik.solve(poses[i, :3], poses[i, 3:], expected)
        np.testing.assert_array_equal(q[i], res.q)
        expected = res.q
    assert last.ok == (k == len(poses))


def test_an_empty_path_solves_nothing(env):
    q, k, last = env.ik.solve_path(np.zeros((0, 7)), env.q_home)
    assert q.shape == (0, 7) and k == 0 and last.ok
