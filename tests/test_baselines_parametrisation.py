"""Tests of keyframe_lfd.baselines.parametrisation: keyframes <-> search parameters, the
exploration covariance and the search's start, for poses and other keyframe layouts."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from keyframe_lfd.baselines import (
    exploration_covariance,
    keyframes_to_params,
    params_to_keyframes,
    search_start,
)
from keyframe_lfd.geometry import quat_multiply, rotation_distance
from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.models import ActionModel
from test_improve import (
    GRIPPER,
)


def rotvec_to_quat(rotvec):
    """Quaternions [w, x, y, z] of rotation vectors (..., 3), by scipy (geometry has none)."""
    rv = np.asarray(rotvec, dtype=float)
    q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat(scalar_first=True)
    return q.reshape(*rv.shape[:-1], 4)


def random_quats(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_spd(rng, d, scales):
    """A random SPD matrix with standard deviations ``scales`` and correlations up to ~0.5."""
    A = rng.standard_normal((d, d))
    C = A @ A.T + d * np.eye(d)
    s = np.sqrt(np.diag(C))
    return (C / np.outer(s, s)) * np.outer(scales, scales)


# ---------------------------------------------------------------------------------------------
# parametrisation
# ---------------------------------------------------------------------------------------------


def test_keyframes_params_round_trip():
    rng = np.random.default_rng(0)
    m = 4
    ref = random_quats(rng, m)
    # keyframes within ~1 rad of their references, on the references' hemispheres
    rv = 0.6 * rng.standard_normal((3, m, 3))
    quats = quat_multiply(ref, rotvec_to_quat(rv))
    quats *= np.where(np.sum(quats * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    keyframes = np.concatenate([rng.normal(size=(3, m, 3)), quats], axis=-1)

    params = keyframes_to_params(keyframes, ref)
    assert params.shape == (3, 6 * m)
    assert_allclose(params_to_keyframes(params, ref), keyframes, atol=1e-12, rtol=0)
    for k in range(3):  # one sequence at a time gives the same
        assert_allclose(keyframes_to_params(keyframes[k], ref), params[k], atol=1e-12, rtol=0)

    # params -> keyframes -> params, rotation vectors of norm < pi
    p = rng.normal(size=(5, 6 * m))
    p.reshape(5, m, 6)[..., 3:] *= 0.8
    assert_allclose(keyframes_to_params(params_to_keyframes(p, ref), ref), p, atol=1e-12, rtol=0)


def test_params_are_positions_and_body_frame_rotation_vectors():
    rng = np.random.default_rng(1)
    ref = random_quats(rng, 2)
    p = np.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.4, -0.5, 0.0, 0.25, 0.1, -0.2, 0.3])
    kf = params_to_keyframes(p, ref)
    assert kf.shape == (2, 7)
    assert_allclose(kf[:, :3], p.reshape(2, 6)[:, :3])
    assert_allclose(np.linalg.norm(kf[:, 3:], axis=1), 1.0, atol=1e-15)
    # R_keyframe = R_ref @ exp(rotvec): the project's own Hamilton product, scalar first
    expected = quat_multiply(ref, rotvec_to_quat(p.reshape(2, 6)[:, 3:]))
    assert_allclose(rotation_distance(kf[:, 3:], expected), 0.0, atol=1e-7)
    assert np.all(np.sum(kf[:, 3:] * ref, axis=1) >= 0)  # on the references' hemispheres
    # zero rotation vectors give the references; their sign is kept, the norm made 1
    z = params_to_keyframes(np.zeros(12), -2.0 * ref)
    assert_allclose(z[:, 3:], -ref, atol=1e-15)


def test_params_ignore_quaternion_sign_and_norm():
    rng = np.random.default_rng(2)
    ref = random_quats(rng, 3)
    kf = np.concatenate([rng.normal(size=(3, 3)), random_quats(rng, 3)], axis=1)
    flipped = kf.copy()
    flipped[:, 3:] *= np.array([[-1.0], [3.0], [-0.5]])
    assert_allclose(keyframes_to_params(flipped, -ref), keyframes_to_params(kf, ref), atol=1e-12)


@pytest.mark.parametrize(
    ("keyframes", "ref", "match"),
    [
        (np.zeros((2, 6)), np.tile([1.0, 0, 0, 0], (2, 1)), "keyframes"),
        (np.zeros((2, 7)), np.tile([1.0, 0, 0, 0], (3, 1)), "reference_quats"),
        (np.hstack([np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1))]), np.zeros((2, 4)), "zero"),
        (np.full((2, 7), np.nan), np.tile([1.0, 0, 0, 0], (2, 1)), "keyframes"),
    ],
)
def test_keyframes_to_params_rejects_bad_input(keyframes, ref, match):
    with pytest.raises(ValueError, match=match):
        keyframes_to_params(keyframes, ref)


def test_params_to_keyframes_rejects_bad_input():
    ref = np.tile([1.0, 0, 0, 0], (2, 1))
    with pytest.raises(ValueError, match="params"):
        params_to_keyframes(np.zeros(11), ref)
    with pytest.raises(ValueError, match="reference_quats"):
        params_to_keyframes(np.zeros(18), ref)
    with pytest.raises(ValueError, match="NaN"):
        params_to_keyframes(np.r_[np.zeros(11), np.nan], ref)


# ---------------------------------------------------------------------------------------------
# exploration covariance
# ---------------------------------------------------------------------------------------------


def whitened(emp, pred):
    """``L^-1 emp L^-T`` with ``L L^T = pred``: the identity when emp == pred."""
    L = np.linalg.cholesky(pred)
    return np.linalg.solve(L, np.linalg.solve(L, emp).T)


@pytest.mark.parametrize("mean_norm", [1.0, 0.97])
def test_exploration_covariance_matches_monte_carlo(mean_norm):
    """Sample the action model's way (normalise mean + dq), map to params, compare."""
    rng = np.random.default_rng(3)
    m, n = 3, 200_000
    mu_q = mean_norm * random_quats(rng, m)
    # full 7x7 covariances: 1 cm positions, quaternion components ~0.02 (rotations of ~2 deg),
    # correlated within and across the position and quaternion blocks
    covs = np.stack([random_spd(rng, 7, np.r_[[0.01] * 3, [0.02] * 4]) for _ in range(m)])
    pos = rng.normal(size=(m, 3))
    samples = np.empty((n, m, 7))
    for k in range(m):
        x = rng.multivariate_normal(np.r_[pos[k], mu_q[k]], covs[k], size=n)
        x[:, 3:] /= np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
        samples[:, k] = x
    params = keyframes_to_params(samples, mu_q)
    emp = np.cov(params, rowvar=False)
    pred = exploration_covariance(covs, mu_q)
    assert pred.shape == (6 * m, 6 * m)
    assert_allclose(pred, pred.T)
    # sampling error of a covariance estimate ~ sqrt(2 / n) = 0.3 %; linearisation ~ 0.1 %
    assert_allclose(whitened(emp, pred), np.eye(6 * m), atol=0.02)
    # the params are centred on the references to first order
    assert_allclose(params.mean(axis=0).reshape(m, 6)[:, 3:], 0.0, atol=3e-3)


def test_exploration_covariance_radial_quaternion_variance_is_no_rotation():
    q = np.array([[np.cos(0.3), np.sin(0.3), 0.0, 0.0]])
    cov = np.zeros((1, 7, 7))
    cov[0, :3, :3] = np.diag([1e-4, 2e-4, 3e-4])
    cov[0, 3:, 3:] = 1e-4 * np.outer(q[0], q[0])  # variance only along q itself
    out = exploration_covariance(cov, q)
    assert_allclose(out[:3, :3], cov[0, :3, :3])
    assert_allclose(out[3:, 3:], 0.0, atol=1e-20)
    # the same quaternion spread in the orthogonal directions: rotvec variance 4 * var
    cov[0, 3:, 3:] = 1e-4 * (np.eye(4) - np.outer(q[0], q[0]))
    assert_allclose(exploration_covariance(cov, q)[3:, 3:], 4e-4 * np.eye(3), atol=1e-18)
    assert_allclose(exploration_covariance(cov, -q), exploration_covariance(cov, q))


def test_exploration_covariance_rejects_bad_shapes():
    with pytest.raises(ValueError, match="state_covariances"):
        exploration_covariance(np.zeros((2, 6, 6)), np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(ValueError, match="reference_quats"):
        exploration_covariance(np.tile(np.eye(7), (2, 1, 1)), np.tile([1.0, 0, 0, 0], (3, 1)))


def test_search_start_from_an_action_model():
    """The start is optimalPath; its covariance is that of the model's own samples."""
    rng = np.random.default_rng(4)
    m = 3
    quats = random_quats(rng, m)
    quats[:, 0] = np.abs(quats[:, 0])
    # unnormalised quaternion means, as a fitted HMM has them
    means = np.hstack([rng.normal(size=(m, 3)), 0.98 * quats])
    var = np.tile(np.r_[[1e-4] * 3, [4e-4] * 4], (m, 1))
    hmm = GaussianHMM.from_params(
        startprob=np.eye(m)[0],
        transmat=np.vstack([np.eye(m)[1:], np.eye(m)[-1:]]),
        endprob=np.eye(m)[-1],
        means=means,
        covars=var,
    )
    model = ActionModel(hmm=hmm, min_path_length=m)
    start = search_start(model)
    assert start.path == (0, 1, 2)
    assert_allclose(start.reference_quats, quats, atol=1e-12)
    assert_allclose(start.mean.reshape(m, 6)[:, :3], means[:, :3])
    assert_allclose(start.mean.reshape(m, 6)[:, 3:], 0.0, atol=1e-12)
    assert_allclose(params_to_keyframes(start.mean, start.reference_quats), model.mean_keyframes())
    draws = np.stack([model.sample(rng=rng) for _ in range(3000)])
    emp = np.cov(keyframes_to_params(draws, start.reference_quats), rowvar=False)
    # 3000 draws: each whitened entry has a standard error of ~1/sqrt(3000) = 0.018
    assert_allclose(whitened(emp, start.covariance), np.eye(6 * m), atol=0.1)


# ---------------------------------------------------------------------------------------------
# other keyframe layouts: positions and extra dimensions as they are, a quaternion as before
# ---------------------------------------------------------------------------------------------
POSE_GRIPPER = KeyframeLayout(extra=("gripper",))


def test_without_orientation_the_parameters_are_the_keyframes():
    rng = np.random.default_rng(0)
    kf = rng.normal(size=(2, 3, 5))
    ref = np.zeros((3, 0))
    params = keyframes_to_params(kf, ref, GRIPPER)
    assert_array_equal(params, kf.reshape(2, 15))
    assert_array_equal(params_to_keyframes(params, ref, GRIPPER), kf)
    with pytest.raises(ValueError, match=r"reference_quats: expected shape \(3, 0\)"):
        keyframes_to_params(kf, np.zeros((3, 4)), GRIPPER)
    with pytest.raises(ValueError, match=r"\(\.\.\., m, 5\) \(x, y, z, w_goal, gripper\)"):
        keyframes_to_params(np.zeros((3, 7)), ref, GRIPPER)
    with pytest.raises(ValueError, match=r"\(\.\.\., 5 m\)"):
        params_to_keyframes(np.zeros(7), ref, GRIPPER)


def test_a_pose_with_extra_dimensions_adds_them_after_the_rotation_vector():
    rng = np.random.default_rng(1)
    m = 3
    ref = random_quats(rng, m)
    poses = np.hstack([rng.normal(size=(m, 3)), random_quats(rng, m)])
    kf = np.hstack([poses, rng.uniform(-1, 1, (m, 1))])
    params = keyframes_to_params(kf, ref, POSE_GRIPPER).reshape(m, 7)
    assert_allclose(params[:, :6], keyframes_to_params(poses, ref).reshape(m, 6))
    assert_array_equal(params[:, 6], kf[:, 7])
    back = params_to_keyframes(params.ravel(), ref, POSE_GRIPPER)
    assert_allclose(back[:, :7], params_to_keyframes(params[:, :6].ravel(), ref))
    assert_array_equal(back[:, 7], kf[:, 7])


def test_exploration_covariance_of_other_layouts():
    rng = np.random.default_rng(2)
    m = 2
    covs5 = np.stack([random_spd(rng, 5, np.full(5, 0.01)) for _ in range(m)])
    out = exploration_covariance(covs5, np.zeros((m, 0)), GRIPPER)
    assert out.shape == (10, 10)
    assert_array_equal(out[:5, :5], covs5[0])
    assert_array_equal(out[:5, 5:], 0.0)
    # a pose with a gripper: the pose block is the 7-D one, the gripper keeps its variance and
    # its covariance with the position
    covs8 = np.stack([random_spd(rng, 8, np.full(8, 0.01)) for _ in range(m)])
    mu_q = 0.97 * random_quats(rng, m)
    out = exploration_covariance(covs8, mu_q, POSE_GRIPPER)
    pose = exploration_covariance(covs8[:, :7, :7], mu_q)
    assert out.shape == (14, 14)
    for k in range(m):
        assert_allclose(
            out[7 * k : 7 * k + 6, 7 * k : 7 * k + 6], pose[6 * k : 6 * k + 6, 6 * k : 6 * k + 6]
        )
        assert out[7 * k + 6, 7 * k + 6] == pytest.approx(covs8[k, 7, 7])
        assert_allclose(out[7 * k + 6, 7 * k : 7 * k + 3], covs8[k, 7, :3])
