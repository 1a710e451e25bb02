"""Tests of keyframe_lfd.baselines: parametrisation, exploration covariance, the optimisers."""

from __future__ import annotations

import dataclasses
import json

import cma
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from keyframe_lfd.baselines import (
    CMAES,
    METHODS,
    PIBB,
    REWARDS,
    BaselineConfig,
    BaselineState,
    Optimizer,
    PoWER,
    SearchStart,
    exploration_covariance,
    goal_reward,
    keyframes_to_params,
    make_optimizer,
    params_to_keyframes,
    resume_state,
    rollout_rewards,
    run_baseline,
    search_start,
)
from keyframe_lfd.geometry import quat_multiply, rotation_distance
from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.improve import read_log
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.models import ActionModel
from keyframe_lfd.runfolder import RunWriter
from synthetic_search import ROLLOUTS, UPDATES, SuccessRegion, run_search
from test_improve import (
    GRIPPER,
    CrashingEnv,
    GripperPushEnv,
    PushEnv,
    demo,
    gripper_demo,
    push_goal_model,
)

# Claims about the optimisers are medians over seeds. A run with a binary reward either finds the
# success region or does not (per seed, 76 % to 100 % of the runs end with a successful mean,
# depending on the optimiser), so a median over 4 seeds would hold or fail by luck: the binary
# claims use 12 seeds. Over 240 seeds the binary claim holds in 18 of 20 disjoint groups of 12
# for CMA-ES and in all 20 for PI^BB and PoWER; the clipped claim holds in all of 16 groups of 4
# for each (measured with a throwaway loop over the same functions; see also
# benchmarks/baselines_synthetic.py).
SEEDS = (0, 1, 2, 3)
SEEDS_BINARY = tuple(range(12))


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


def keyframe_stds(m, pos=0.01, rot=0.05):
    """Per-parameter exploration stds of m keyframes: 1 cm and 0.05 rad."""
    return np.tile([pos, pos, pos, rot, rot, rot], m)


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


@pytest.fixture(scope="module")
def gripper_action():
    rng = np.random.default_rng(1)
    return ActionModel.learn(
        [gripper_demo(rng, push_x=0.02) for _ in range(10)],
        random_state=0,
        n_restarts=2,
        layout=GRIPPER,
    )


@pytest.mark.parametrize("method", ["cma-es", "power"])
def test_the_searches_fix_a_bad_model_of_another_layout(method, push_goal, gripper_action):
    """Positions, a goal weight and a gripper command, searched as they are; the budget of
    fig8 (10 updates of 5), at least 8 of 12 seeds."""
    start = search_start(gripper_action)
    assert start.layout == GRIPPER and start.reference_quats.shape == (2, 0)
    assert_array_equal(start.mean, gripper_action.mean_keyframes().ravel())
    cfg = BaselineConfig(method, "binary", n_updates=10, n_eval=4)
    firsts = []
    for seed in range(12):
        result = run_baseline(push_goal, gripper_action, GripperPushEnv(), cfg, rng=seed)
        assert result.episodes[0]["oracle_success_rate"] == 0.0
        assert all(len(it["params"]) == 10 for it in result.iterations)
        firsts.append(first_at_80(result.episodes))
    assert sum(f is not None for f in firsts) >= 8, firsts


# ---------------------------------------------------------------------------------------------
# reward
# ---------------------------------------------------------------------------------------------


def test_goal_reward_binary_is_monitor_and_clipped_is_min():
    ll = np.array([-50.0, -10.0, -9.99, 3.0, -np.inf])
    assert_array_equal(goal_reward(ll, -10.0), [0.0, 0.0, 1.0, 1.0, 0.0])  # monitor: ll > tau
    assert_array_equal(goal_reward(ll[:4], -10.0, "clipped"), [-50.0, -10.0, -10.0, -10.0])
    assert_array_equal(goal_reward(ll, -10.0, "clipped", floor=-40.0), [-40, -10, -10, -10, -40])
    with pytest.raises(ValueError, match="-inf"):
        goal_reward(ll, -10.0, "clipped")
    with pytest.raises(ValueError, match="NaN at index 1"):
        goal_reward([0.0, np.nan], -10.0)
    with pytest.raises(ValueError, match="kind"):
        goal_reward(ll, -10.0, "likelihood")


# ---------------------------------------------------------------------------------------------
# the optimisers on synthetic success regions
# ---------------------------------------------------------------------------------------------


def problem(d, seed, **region):
    rng = np.random.default_rng(1000 + seed)
    stds = keyframe_stds(d // 6)
    start = 0.1 * rng.normal(size=d)
    return start, np.diag(stds**2), SuccessRegion.around(start, stds, rng, **region)


def success_rate_at_start(start, cov, region):
    rng = np.random.default_rng(99)
    return float(region.success(rng.multivariate_normal(start, cov, size=100_000)).mean())


def search(method, d, seed, reward_kind, n_updates, **region):
    start, cov, reg = problem(d, seed, **region)
    opts = {"reward_transform": "exp"} if (method, reward_kind) == ("power", "clipped") else {}
    opt = make_optimizer(method, start, cov, ROLLOUTS, **opts)

    def reward(X):
        return goal_reward(reg.log_likelihood(X), reg.threshold, reward_kind)

    hist = run_search(opt, reward, n_updates, np.random.default_rng(seed))
    succ = reg.success(hist.candidates.reshape(-1, d)).reshape(n_updates, -1)
    return reg, start, cov, hist, succ


# binary verdict: one keyframe (6-D), the optimum 3 exploration stds away, success region of
# radius 2.8 stds: the start mean fails and 14 % of its samples succeed.
BINARY = dict(d=6, offset=3.0, tight_radius=2.8)
# clipped log-likelihood: four keyframes (24-D), only the first keyframe's position matters
# (radius 2.5 stds, the optimum 3 stds away); the other 21 coordinates must stay within 8 stds.
# The start mean fails and 9 % of its samples succeed.
CLIPPED = dict(d=24, offset=3.0, n_tight=3, tight_radius=2.5, loose_radius=8.0)


@pytest.mark.parametrize("method", METHODS)
def test_binary_reward_concentrates_rollouts_on_the_success_region(method):
    n = UPDATES["fig8"]  # 10 updates of 5
    runs = [
        search(method, reward_kind="binary", n_updates=n, seed=s, **BINARY) for s in SEEDS_BINARY
    ]
    reg, start, cov, _, _ = runs[0]
    p0 = success_rate_at_start(start, cov, reg)
    assert 0.1 < p0 < 0.2 and not reg.success(start)[0]
    last = [float(succ[-5:].mean()) for *_, succ in runs]  # the last 25 rollouts of each run
    assert np.median(last) >= 3 * p0, (last, p0)
    final_q = [reg.q(hist.means[-1])[0] for reg, _, _, hist, _ in runs]
    assert np.median(final_q) < 1.0, final_q  # the final mean succeeds


@pytest.mark.parametrize("method", METHODS)
def test_clipped_reward_finds_the_success_region_in_24d(method):
    n = UPDATES["fig7"]  # 20 updates of 5
    runs = [search(method, reward_kind="clipped", n_updates=n, seed=s, **CLIPPED) for s in SEEDS]
    reg, start, cov, _, _ = runs[0]
    p0 = success_rate_at_start(start, cov, reg)
    q0 = reg.q(start)[0]
    assert 0.05 < p0 < 0.15 and q0 > 1.0
    final_q = [reg.q(hist.means[-1])[0] for reg, _, _, hist, _ in runs]
    assert np.median(final_q) < 1.0, final_q  # the final mean succeeds
    last = [float(succ[-5:].mean()) for *_, succ in runs]
    assert np.median(last) >= 3 * p0, (last, p0)


@pytest.mark.parametrize("method", METHODS)
def test_runs_are_reproduced_by_the_generator_alone(method):
    a = search(method, reward_kind="binary", n_updates=4, seed=7, **BINARY)[3]
    saved = np.random.get_state()  # noqa: NPY002 - the legacy generator is what is checked
    np.random.seed(123)  # noqa: NPY002 - the global generator plays no part
    b = search(method, reward_kind="binary", n_updates=4, seed=7, **BINARY)[3]
    np.random.set_state(saved)  # noqa: NPY002
    assert_array_equal(a.candidates, b.candidates)
    assert_array_equal(a.means, b.means)


# ---------------------------------------------------------------------------------------------
# the optimisers, piece by piece
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_protocol_shapes(method):
    d = 12
    cov = np.diag(keyframe_stds(2) ** 2)
    opt = make_optimizer(method, np.zeros(d), cov, n_rollouts=5)
    assert isinstance(opt, Optimizer)
    assert opt.n_rollouts == 5 and opt.dim == d
    X = opt.ask(np.random.default_rng(0))
    assert X.shape == (5, d)
    assert_allclose(opt.mean, np.zeros(d))
    assert_allclose(opt.covariance, cov, rtol=1e-3)
    opt.tell(X, np.arange(5.0))
    assert opt.mean.shape == (d,) and opt.covariance.shape == (d, d)
    assert not np.allclose(opt.mean, 0.0)


def test_cmaes_is_pycma_with_the_documented_start():
    stds = keyframe_stds(2)
    opt = CMAES(np.ones(12), np.diag(stds**2), n_rollouts=5)
    assert isinstance(opt.es, cma.CMAEvolutionStrategy)
    assert opt.es.popsize == 5
    assert opt.sigma == 1.0  # sigma0 = 1 in units of the model's stds
    # the initial distribution is N(x0, diag(stds^2)): 1 cm and 0.05 rad
    assert_allclose(np.sqrt(np.diag(opt.covariance)), stds, rtol=1e-4)
    state = np.random.get_state()[1].copy()  # noqa: NPY002 - pycma's default generator
    X = opt.ask(np.random.default_rng(0))
    opt.tell(X, np.array([0.0, 3.0, 1.0, 2.0, 4.0]))
    assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002 - untouched
    # pycma minimises -rewards: the new mean recombines the two highest rewards, X[4] and X[1]
    w = np.asarray(opt.es.sp.weights)[:2]
    assert_allclose(opt.mean, w[0] * X[4] + w[1] * X[1])
    with pytest.raises(ValueError, match="popsize"):
        CMAES(np.ones(12), np.diag(stds**2), options={"popsize": 8})
    with pytest.raises(ValueError, match="n_rollouts"):
        CMAES(np.ones(12), np.diag(stds**2), n_rollouts=1)


def test_cmaes_covariance_is_what_it_samples():
    rng = np.random.default_rng(5)
    # no mirrors: a repeated ask then draws independent samples of one distribution
    cov0 = np.diag([1e-4, 4e-4, 1e-2, 4e-2])
    opt = CMAES(np.zeros(4), cov0, n_rollouts=5, options={"CMA_mirrors": 0})
    for _ in range(6):
        X = opt.ask(rng)
        opt.tell(X, -np.sum(X**2 / np.diag(cov0) * [1, 2, 3, 4], axis=1))
    assert not np.allclose(opt.covariance, cov0, rtol=0.1)  # it has adapted
    draws = np.concatenate([opt.ask(rng) for _ in range(2000)])
    z = (draws.mean(axis=0) - opt.mean) / np.sqrt(np.diag(opt.covariance) / len(draws))
    assert np.all(np.abs(z) < 4), z
    # 10^4 draws: whitened entries have standard errors of ~0.01-0.014
    assert_allclose(whitened(np.cov(draws, rowvar=False), opt.covariance), np.eye(4), atol=0.06)


def test_pibb_update_rules():
    cov0 = np.diag([1.0, 4.0])
    opt = PIBB(np.zeros(2), cov0, n_rollouts=3, eliteness=10.0, min_std_ratio=0.1)
    X = opt.ask(np.random.default_rng(0))
    r = np.array([0.0, 1.0, 0.5])
    opt.tell(X, r)
    w = np.exp(-10.0 * (1.0 - r))
    w /= w.sum()
    assert_allclose(opt.last_weights, w)
    assert_allclose(opt.mean, w @ X)
    var = np.maximum(w @ X**2, 0.01 * np.diag(cov0))  # about the OLD mean 0, floored
    assert_allclose(opt.covariance, np.diag(var))
    # equal rewards: uniform weights
    X = opt.ask(np.random.default_rng(1))
    old = opt.mean
    opt.tell(X, np.zeros(3))
    assert_allclose(opt.last_weights, np.full(3, 1 / 3))
    assert_allclose(opt.mean, X.mean(axis=0))
    assert_allclose(np.diag(opt.covariance), np.maximum(((X - old) ** 2).mean(0), [0.01, 0.04]))


def test_pibb_floor_keeps_the_covariance_from_collapsing():
    cov0 = np.diag([1.0, 4.0, 9.0])
    for update in ("diagonal", "full"):
        opt = PIBB(np.zeros(3), cov0, n_rollouts=5, covariance_update=update, min_std_ratio=0.2)
        rng = np.random.default_rng(2)
        for _ in range(30):  # one winner per batch: the weights sit on a single sample
            X = opt.ask(rng)
            opt.tell(X, np.eye(5)[0])
        w = whitened(opt.covariance, cov0)
        assert np.linalg.eigvalsh(w).min() >= 0.2**2 - 1e-12
    opt = PIBB(np.zeros(3), cov0, covariance_update="none")
    X = opt.ask(np.random.default_rng(0))
    opt.tell(X, np.arange(5.0))
    assert_array_equal(opt.covariance, cov0)


def test_power_keeps_the_best_rollouts_and_averages_them():
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3, n_best=4)
    rng = np.random.default_rng(3)
    X1 = opt.ask(rng)
    opt.tell(X1, np.zeros(3))  # no success yet: the mean stays
    assert_array_equal(opt.mean, np.zeros(2))
    X2 = opt.ask(rng)
    opt.tell(X2, np.array([1.0, 0.0, 2.0]))
    mem_x, mem_r = opt.memory
    # the best four of six; the tie at 0 goes to the most recent rollout (X2[1])
    assert_array_equal(mem_r, [2.0, 1.0, 0.0, 0.0])
    assert_array_equal(mem_x[:3], X2[[2, 0, 1]])
    assert_allclose(opt.mean, (2 * X2[2] + X2[0]) / 3)  # sum R theta / sum R
    assert_array_equal(opt.covariance, np.eye(2))  # fixed exploration
    X3 = opt.ask(rng)
    opt.tell(X3, np.array([0.5, 0.0, 0.0]))
    mem_x, mem_r = opt.memory
    assert_array_equal(mem_r, [2.0, 1.0, 0.5, 0.0])
    assert_allclose(opt.mean, (2 * X2[2] + X2[0] + 0.5 * X3[0]) / 3.5)


def test_power_rewards_of_any_sign_need_the_exp_transform():
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3)
    X = opt.ask(np.random.default_rng(0))
    with pytest.raises(ValueError, match="rewards.*>= 0.*-2.*index 1"):
        opt.tell(X, np.array([0.0, -2.0, 1.0]))
    opt = PoWER(np.zeros(2), np.eye(2), n_rollouts=3, reward_transform="exp", eliteness=10.0)
    X = opt.ask(np.random.default_rng(0))
    r = np.array([-30.0, -2.0, -10.0])
    opt.tell(X, r)
    R = np.exp(-10.0 * (-2.0 - r) / 28.0)
    assert_allclose(opt.mean, R @ X / R.sum())


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def test_unknown_method_is_named():
    with pytest.raises(ValueError, match="unknown method 'reinforce'"):
        make_optimizer("reinforce", np.zeros(3), np.eye(3))
    assert isinstance(make_optimizer("CMA-ES", np.zeros(3), np.eye(3)), CMAES)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_updates": 0}, "n_updates.*at least one update.*got 0"),
        ({"n_updates": -3}, "n_updates"),
        ({"n_updates": 2.5}, "n_updates"),
        ({"n_updates": 10, "n_rollouts": 0}, "n_rollouts"),
    ],
)
def test_budget_below_one_update_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaselineConfig(**kwargs)


def test_the_budget_counts_executions():
    assert BaselineConfig(n_updates=20, n_rollouts=5).n_executions == 100


@pytest.mark.parametrize("method", METHODS)
def test_nan_reward_is_named(method):
    opt = make_optimizer(method, np.zeros(3), np.eye(3))
    X = opt.ask(np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"rewards.*NaN.*index 2"):
        opt.tell(X, np.array([1.0, 0.0, np.nan, 0.0, 1.0]))
    with pytest.raises(ValueError, match=r"rewards.*inf"):
        opt.tell(X, np.array([1.0, 0.0, np.inf, 0.0, 1.0]))
    with pytest.raises(ValueError, match="rewards: expected shape"):
        opt.tell(X, np.zeros(4))
    with pytest.raises(ValueError, match="candidates"):
        opt.tell(X + 1.0, np.zeros(5))
    opt.tell(X, np.zeros(5))  # the refused tells changed nothing; this one is accepted
    with pytest.raises(ValueError, match="ask"):
        opt.tell(X, np.zeros(5))  # nothing pending


@pytest.mark.parametrize(
    ("mean", "cov", "match"),
    [
        (np.zeros(3), np.eye(2), "covariance"),
        (np.zeros(3), -np.eye(3), "positive definite"),
        (np.zeros(3), np.triu(np.ones((3, 3))), "symmetric"),
        (np.array([0.0, np.nan, 0.0]), np.eye(3), "mean"),
    ],
)
def test_bad_start_is_refused(mean, cov, match):
    for method in METHODS:
        with pytest.raises(ValueError, match=match):
            make_optimizer(method, mean, cov)


# ---------------------------------------------------------------------------------------------
# runs in an environment (run_baseline), on the push task of tests/test_improve.py
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def push_goal():
    return push_goal_model()


@pytest.fixture(scope="module")
def push_action():
    """Algorithm 1's bad push model: its optimalPath pushes to 2.3 cm, success needs 3 cm."""
    rng = np.random.default_rng(1)
    return ActionModel.learn(
        [demo(rng, push_x=0.02) for _ in range(10)], random_state=0, n_restarts=2
    )


def first_at_80(episodes):
    rates = [e["oracle_success_rate"] for e in episodes]
    return next((e for e, r in enumerate(rates) if e >= 1 and r >= 0.8), None)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("reward", REWARDS)
def test_each_optimiser_fixes_the_bad_push_model_within_its_budget(
    method, reward, push_goal, push_action
):
    """The start fails; within fig8's budget (10 updates of 5) the mean succeeds on at least 8 of
    12 seeds, judged by the oracle at new object poses, rewarded by the goal model only.

    Measured over 24 seeds: CMA-ES 24 (both rewards), PoWER 24 / 23, PI^BB 20 / 19 (binary /
    clipped) reach 80%, all at a median of 1 update. PI^BB keeps no memory: after a batch of
    failures its mean and spread follow them (see PIBB)."""
    cfg = BaselineConfig(method, reward, n_updates=10, n_eval=4)
    firsts = []
    for seed in range(12):
        result = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=seed)
        assert result.episodes[0]["oracle_success_rate"] == 0.0  # the start fails
        assert len(result.iterations) == 50 and len(result.means) == 11
        firsts.append(first_at_80(result.episodes))
    assert sum(f is not None for f in firsts) >= 8, firsts
    assert np.median([99 if f is None else f for f in firsts]) <= 2, firsts


def test_a_baseline_run_is_its_seed(push_goal, push_action):
    cfg = BaselineConfig("cma-es", n_updates=3, n_eval=2)
    a = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=4)
    b = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=np.random.default_rng(4))
    assert a.iterations == b.iterations and a.episodes == b.episodes
    c = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=5)
    assert c.iterations != a.iterations
    # the object poses come from the run's generator, the candidates from the optimiser's
    poses = [it["object_pose"] for it in a.iterations]
    assert len({tuple(p) for p in poses}) == len(poses)


class ContraryGoal:
    """A goal model that disagrees with the oracle on every push: it accepts exactly the
    executions whose last observation looks like a failure (PushEnv's -1)."""

    threshold = 0.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        ll = -float(Q[-1].mean())  # > 0 where the push fell short
        return (ll > self.threshold, ll) if return_log_likelihood else ll > self.threshold


@pytest.mark.parametrize("reward", REWARDS)
def test_the_searches_are_rewarded_by_the_goal_model_not_the_oracle(reward, push_action):
    cfg = BaselineConfig("power", reward, n_updates=3, n_eval=1)
    result = run_baseline(ContraryGoal(), push_action, PushEnv(), cfg, rng=0)
    for u, episode in enumerate(result.episodes[1:], start=1):
        batch = [it for it in result.iterations if it["episode"] == u]
        g = np.array([it["g"] for it in batch])
        oracle = np.array([it["oracle"] for it in batch])
        assert_array_equal(g, ~oracle)  # the goal model says the opposite of the oracle
        told = np.array(episode["rewards"])
        if reward == "binary":
            assert_array_equal(told, g)
        else:
            lls = [it["log_likelihood"] for it in batch]
            assert_allclose(told, rollout_rewards(lls, ContraryGoal.threshold, "clipped"))


def test_a_crashed_execution_is_a_failed_rollout(push_goal, push_action):
    for reward in REWARDS:
        cfg = BaselineConfig("pi-bb", reward, n_updates=2, n_eval=1)
        result = run_baseline(push_goal, push_action, CrashingEnv(), cfg, rng=0)
        crashed = [it for it in result.iterations if it["reason"].startswith("error")]
        assert crashed and all(it["g"] == 0 and it["oracle"] is False for it in crashed)
        assert "simulated physics blow-up" in crashed[0]["reason"]
        assert len(result.episodes) == 3  # the run went on to its end
        for e in result.episodes[1:]:
            assert np.all(np.isfinite(e["rewards"]))


def test_rollout_rewards_rank_unscorable_executions_last():
    assert_array_equal(rollout_rewards([-50.0, -np.inf, 3.0], -10.0), [0.0, 0.0, 1.0])
    assert_array_equal(
        rollout_rewards([-50.0, -np.inf, 3.0], -10.0, "clipped"), [-50.0, -51.0, -10.0]
    )
    assert_array_equal(rollout_rewards([-np.inf, -np.inf], -10.0, "clipped"), [-11.0, -11.0])
    with pytest.raises(ValueError, match="NaN at index 1"):
        rollout_rewards([-5.0, np.nan], -10.0, "clipped")


class NaNGoal:
    """A goal model whose log-likelihood is NaN: the reward would be NaN."""

    threshold = -10.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        return False, float("nan")


@pytest.mark.parametrize("reward", REWARDS)
def test_a_nan_reward_is_refused_and_named(reward, push_action):
    cfg = BaselineConfig("cma-es", reward, n_updates=2, n_eval=0)
    with pytest.raises(ValueError, match="NaN at index 0"):
        run_baseline(NaNGoal(), push_action, PushEnv(), cfg, rng=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "reinforce"}, "unknown method 'reinforce'"),
        ({"n_updates": 0}, "n_updates.*at least one update.*got 0"),
        ({"reward": "likelihood"}, "reward: expected one of"),
        ({"n_rollouts": 0}, "n_rollouts"),
        ({"n_eval": -1}, "n_eval"),
    ],
)
def test_bad_baseline_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaselineConfig(**kwargs)


def test_power_with_the_clipped_reward_weights_by_exp():
    assert BaselineConfig("power", "clipped").optimizer_options() == {"reward_transform": "exp"}
    assert BaselineConfig("power").optimizer_options() == {}
    assert BaselineConfig("cma-es", options={"sigma0": 2.0}).optimizer_options() == {"sigma0": 2.0}


class Interrupt(Exception):
    pass


@pytest.mark.parametrize("method", METHODS)
def test_an_interrupted_baseline_run_resumes_exactly(method, push_goal, push_action, tmp_path):
    cfg = BaselineConfig(method, n_updates=4, n_eval=2)
    ref = tmp_path / "reference"
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=3, out_dir=ref, metadata={"seed": 3})

    def stop(kind, rec):  # mid-update: 2 of update 3's rollouts have run
        if kind == "iteration" and rec["episode"] == 3 and rec["iteration"] == 2:
            raise Interrupt

    cut = tmp_path / "cut"
    with pytest.raises(Interrupt):
        run_baseline(
            push_goal, push_action, PushEnv(), cfg, 3, cut, progress=stop, metadata={"seed": 3}
        )
    assert not json.loads((cut / "summary.json").read_text())["done"]
    result = run_baseline(push_goal, None, PushEnv(), out_dir=cut, resume=True)
    assert read_log(cut / "log.jsonl") == read_log(ref / "log.jsonl")
    assert json.loads((cut / "summary.json").read_text()) == json.loads(
        (ref / "summary.json").read_text()
    )
    assert len(result.iterations) == 20 and len(result.episodes) == 5
    with pytest.raises(ValueError, match="no run to resume"):
        run_baseline(push_goal, None, PushEnv(), out_dir=tmp_path / "none", resume=True)
    with pytest.raises(ValueError, match="started with"):
        run_baseline(push_goal, None, PushEnv(), BaselineConfig("pi-bb"), out_dir=cut, resume=True)


def test_baseline_run_folder(push_goal, push_action, tmp_path):
    cfg = BaselineConfig("cma-es", n_updates=2, n_rollouts=3, n_eval=2)
    run_baseline(
        push_goal, push_action, PushEnv(), cfg, rng=0, out_dir=tmp_path, metadata={"skill": "push"}
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["done"] and summary["skill"] == "push" and summary["method"] == "cma-es"
    assert summary["search"]["sigma0"] == 1.0 and summary["search"]["n_keyframes"] == 2
    assert [e["episode"] for e in summary["episodes"]] == [1, 2]
    log = read_log(tmp_path / "log.jsonl")
    assert [r["type"] for r in log] == ["episode"] + (["iteration"] * 3 + ["episode"]) * 2
    assert all(len(r["evaluation"]) == 2 for r in log if r["type"] == "episode")
    # a rollout's keyframes are its parameters, as keyframes
    it = log[1]
    ref = ActionModel.load(tmp_path / "models" / "action_initial.json").mean_keyframes()[:, 3:]
    assert_allclose(params_to_keyframes(np.array(it["params"]), ref), it["sample"], atol=1e-12)
    assert json.loads((tmp_path / "config.json").read_text())["baseline"] == cfg.to_dict()
    from keyframe_lfd.report import write_report

    assert "cma-es" in write_report(tmp_path).read_text()  # the run report reads it


def test_accepted_samples_count_the_accepted_rollouts_only(push_goal, push_action, tmp_path):
    """An update's ``accepted_samples`` is the running count of rollouts the goal model
    accepted, and ``sample_acceptance_rate`` the share in its batch; the evaluations of the
    mean (which the goal model also accepts) are not samples. Counted here from the log."""
    cfg = BaselineConfig("cma-es", n_updates=4, n_rollouts=5, n_eval=4)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=2, out_dir=tmp_path)
    log = read_log(tmp_path / "log.jsonl")
    episodes = [r for r in log if r["type"] == "episode"]
    accepted, counts, rates = 0, [], []
    for e in range(1, cfg.n_updates + 1):
        batch = [bool(r["g"]) for r in log if r["type"] == "iteration" and r["episode"] == e]
        assert len(batch) == cfg.n_rollouts
        accepted += sum(batch)
        counts.append(accepted)
        rates.append(sum(batch) / len(batch))
    assert [r["accepted_samples"] for r in episodes] == [0, *counts]
    assert_allclose([r["sample_acceptance_rate"] for r in episodes[1:]], rates)
    assert episodes[0]["sample_acceptance_rate"] is None
    # the test can tell: some evaluations were accepted too
    assert sum(bool(a["g"]) for r in episodes for a in r["evaluation"]) > 0


# ---------------------------------------------------------------------------------------------
# the reward and the configuration: exact messages, defaults, bounds
# ---------------------------------------------------------------------------------------------


def _message(call, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as exc:
        call(*args, **kwargs)
    return str(exc.value)


def test_goal_reward_names_what_it_expected():
    assert _message(goal_reward, [[1.0, 2.0], [3.0, 4.0]], 0.0) == (
        "log_likelihoods: expected shape (n,), got (2, 2)"
    )
    assert _message(goal_reward, "abc", 0.0) == "log_likelihoods: expected a numeric array, got str"
    # the first NaN is named
    assert _message(goal_reward, [0.0, 1.0, np.nan, np.nan], 0.0) == (
        "log_likelihoods: expected no NaN, got NaN at index 2"
    )
    assert _message(goal_reward, [0.0], np.inf) == "threshold: expected a finite tau_s, got inf"
    assert _message(goal_reward, [0.0], np.nan, "clipped") == (
        "threshold: expected a finite tau_s, got nan"
    )
    for floor in (-10.0, -5.0, np.nan):
        assert _message(goal_reward, [0.0], -10.0, "clipped", floor=floor) == (
            f"floor: expected a value below threshold -10.0, got {floor!r}"
        )
    assert _message(goal_reward, [-50.0, -np.inf], -10.0, "clipped") == (
        "clipped log-likelihood rewards (pass a finite floor): expected finite values, got 1 "
        "non-finite (-inf), first at index 1"
    )
    assert _message(goal_reward, [0.0], 0.0, "likelihood") == (
        "kind: expected 'binary' or 'clipped', got 'likelihood'"
    )


def test_goal_reward_of_one_log_likelihood_and_a_floor_just_below_the_threshold():
    assert_array_equal(goal_reward(3.0, 0.0), [1.0])  # a scalar is a batch of one
    assert_array_equal(goal_reward([-1.0, 1.0], 0.0, "binary"), [0.0, 1.0])
    out = goal_reward([-50.0, -10.5, 3.0], -10.0, "clipped", floor=-10.25)
    assert_array_equal(out, [-10.25, -10.25, -10.0])
    assert out.dtype == np.float64


def test_rollout_rewards_are_binary_by_default_and_name_bad_input():
    assert_array_equal(rollout_rewards([-1.0, 1.0, -np.inf], 0.0), [0.0, 1.0, 0.0])
    assert _message(rollout_rewards, "abc", 0.0) == (
        "log_likelihoods: expected a numeric array, got str"
    )
    assert _message(rollout_rewards, [0.0], 0.0, "likelihood") == (
        "kind: expected 'binary' or 'clipped', got 'likelihood'"
    )
    # the floor is one nat below the worst finite reward, or below the threshold if that is lower
    assert_array_equal(
        rollout_rewards([-np.inf, -5.0, 2.0], -10.0, "clipped"), [-11.0, -10.0, -10.0]
    )
    assert_array_equal(rollout_rewards(-np.inf, -3.5, "clipped"), [-4.5])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"method": 3},
            "method: expected one of ('cma-es', 'pi-bb', 'power'), got unknown method 3",
        ),
        (
            {"method": "reinforce"},
            "method: expected one of ('cma-es', 'pi-bb', 'power'), got unknown method 'reinforce'",
        ),
        (
            {"reward": "likelihood"},
            "reward: expected one of ('binary', 'clipped'), got 'likelihood'",
        ),
        (
            {"n_updates": 0},
            "n_updates: expected an integer >= 1 (a budget of at least one update), got 0",
        ),
        ({"n_rollouts": 0}, "n_rollouts: expected an integer >= 1 (executions per update), got 0"),
        ({"n_eval": -1}, "n_eval: expected an integer >= 0, got -1"),
        ({"n_eval": 1.0}, "n_eval: expected an integer >= 0, got 1.0"),
        ({"options": ["sigma0"]}, "options: expected a dict with str keys, got ['sigma0']"),
        ({"options": {1: 2}}, "options: expected a dict with str keys, got {1: 2}"),
    ],
)
def test_a_bad_baseline_config_is_refused_with_its_exact_message(kwargs, message):
    assert _message(BaselineConfig, **kwargs) == message


def test_the_smallest_budget_and_no_evaluation_are_accepted():
    cfg = BaselineConfig("Pi-BB", n_updates=1, n_rollouts=1, n_eval=0, options={"a": 1})
    assert cfg.n_executions == 1
    assert cfg.to_dict() == {
        "method": "pi-bb",
        "reward": "binary",
        "n_updates": 1,
        "n_rollouts": 1,
        "n_eval": 0,
        "options": {"a": 1},
    }
    assert BaselineConfig("CMA-ES").to_dict()["method"] == "cma-es"


def test_only_power_with_the_clipped_reward_gets_the_exp_transform():
    assert BaselineConfig("cma-es", "clipped").optimizer_options() == {}
    assert BaselineConfig("pi-bb", "clipped", options={"h": 5.0}).optimizer_options() == {"h": 5.0}
    assert BaselineConfig("PoWER", "clipped").optimizer_options() == {"reward_transform": "exp"}
    # an explicit transform is the caller's
    own = BaselineConfig("power", "clipped", options={"reward_transform": "none"})
    assert own.optimizer_options() == {"reward_transform": "none"}
    opts = own.optimizer_options()
    opts["n_best"] = 3  # a copy: the config is unchanged
    assert own.options == {"reward_transform": "none"}


# ---------------------------------------------------------------------------------------------
# the saved state and the summary of a run
# ---------------------------------------------------------------------------------------------
GRIPPER_START = SearchStart(
    reference_quats=np.zeros((2, 0)),
    mean=np.arange(10.0) / 10,
    covariance=np.diag(np.linspace(1e-4, 1e-3, 10)),
    path=(0, 2),
    layout=GRIPPER,
)


def _state(start=GRIPPER_START, config=None, **kwargs):
    return BaselineState(
        config=config or BaselineConfig("pi-bb", "clipped", 3, 4, 2, {"h": 5.0}),
        rng=np.random.default_rng(5),
        optimizer_seed=12345,
        start=start,
        **kwargs,
    )


def test_a_baseline_state_round_trips_through_json():
    """Every field, through JSON text; the optimiser's generator is the one of its seed."""
    state = _state(
        update=2,
        episodes=[{"episode": 0, "rewards": None}, {"episode": 1, "rewards": [1.0, 0.0]}],
        means=[[0.5] * 10, [0.25] * 10],
        n_log_lines=7,
        metadata={"seed": 3},
        done=True,
    )
    back = BaselineState.from_json(json.loads(json.dumps(state.to_json())))
    assert back.config == state.config
    assert back.rng.bit_generator.state == state.rng.bit_generator.state
    assert back.optimizer_seed == 12345
    assert_array_equal(back.opt_rng.random(3), np.random.default_rng(12345).random(3))
    assert back.start.layout == GRIPPER and back.start.path == (0, 2)
    for name in ("reference_quats", "mean", "covariance"):
        got, want = getattr(back.start, name), getattr(state.start, name)
        assert got.dtype == np.float64 and got.shape == want.shape, name
        assert_array_equal(got, want)
    assert (back.update, back.episodes, back.means) == (2, state.episodes, state.means)
    assert (back.n_log_lines, back.metadata, back.done) == (7, {"seed": 3}, True)
    assert BaselineState.from_json(_state().to_json()).done is False


def test_a_state_written_with_integers_loads_as_floats():
    """A hand-edited state.json may hold whole numbers; the start's arrays are floats."""
    d = _state().to_json()
    d["start"]["mean"] = list(range(10))
    d["start"]["covariance"] = np.eye(10, dtype=int).tolist()
    d["start"]["reference_quats"] = [[1, 0, 0, 0]] * 2
    d["start"]["layout"] = None  # a state written before layouts: the pose
    start = BaselineState.from_json(d).start
    assert start.layout == POSE
    for name in ("reference_quats", "mean", "covariance"):
        assert getattr(start, name).dtype == np.float64, name
    assert_array_equal(start.mean, np.arange(10.0))


@pytest.mark.parametrize(
    ("layout", "block", "rotation"),
    [(GRIPPER, 5, None), (POSE_GRIPPER, 7, slice(3, 6)), (KeyframeLayout(), 6, slice(3, 6))],
)
def test_the_summary_describes_the_search_start(layout, block, rotation, tmp_path):
    """What resume_state writes to summary.json: the method, the reward and the start's
    dimension, keyframes and exploration spreads (mm, degrees), against numpy on the
    covariance's diagonal; sigma0 for CMA-ES only."""
    m = 3
    stds = np.linspace(0.001, 0.03, block * m)
    start = SearchStart(
        reference_quats=np.tile([1.0, 0.0, 0.0, 0.0], (m, 1))
        if layout.orientation
        else np.zeros((m, 0)),
        mean=np.zeros(block * m),
        covariance=np.diag(stds**2),
        path=(0, 1, 2),
        layout=layout,
    )
    for cfg, sigma0 in (
        (BaselineConfig("CMA-ES", "clipped", options={"sigma0": 0.5}), 0.5),
        (BaselineConfig("cma-es"), 1.0),
        (BaselineConfig("power"), None),
    ):
        store = RunWriter(tmp_path / cfg.method / str(sigma0))
        state = _state(start, cfg)
        store.start(state, "baseline", {})
        store.save_state(state)
        back = resume_state(tmp_path / cfg.method / str(sigma0), None)
        assert back.config.to_dict() == cfg.to_dict()
        summary = json.loads((tmp_path / cfg.method / str(sigma0) / "summary.json").read_text())
        assert summary["method"] == cfg.method.lower() and summary["reward"] == cfg.reward
        search = summary["search"]
        assert search["dim"] == block * m and search["n_keyframes"] == m
        per = stds.reshape(m, block)
        pos = 1000 * per[:, :3]
        assert search["position_std_mm"] == pytest.approx(
            {"min": pos.min(), "median": np.median(pos), "max": pos.max()}
        )
        if rotation is None:
            assert "rotation_std_deg" not in search
        else:
            rot = np.degrees(per[:, rotation])
            assert search["rotation_std_deg"] == pytest.approx(
                {"min": rot.min(), "median": np.median(rot), "max": rot.max()}
            )
        if sigma0 is None:
            assert "sigma0" not in search
        else:
            assert search["sigma0"] == sigma0


def test_resume_state_takes_a_folder_or_its_writer(tmp_path):
    state = _state()
    store = RunWriter(tmp_path)
    store.start(state, "baseline", {})
    store.save_state(state)
    assert resume_state(tmp_path, state.config).config == state.config
    assert resume_state(str(tmp_path), None).optimizer_seed == 12345
    assert resume_state(RunWriter(tmp_path), None).start.layout == GRIPPER
    with pytest.raises(ValueError, match="started with"):
        resume_state(tmp_path, BaselineConfig())


def test_a_new_run_needs_the_initial_action_model_and_its_default_seed_is_0(push_goal, push_action):
    assert _message(run_baseline, push_goal, None, PushEnv()) == (
        "action_model: expected the initial ActionModel, got None"
    )
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=1)
    default = run_baseline(push_goal, push_action, PushEnv(), cfg)
    seeded = run_baseline(push_goal, push_action, PushEnv(), cfg, rng=0)
    assert default.iterations == seeded.iterations and default.episodes == seeded.episodes


def test_the_optimisers_seed_is_the_first_draw_of_the_runs_generator(
    push_goal, push_action, tmp_path
):
    """One draw below 2**63 - 1 seeds the optimiser's own generator (numpy's, independently)."""
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=0)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=2, out_dir=tmp_path)
    saved = json.loads((tmp_path / "state.json").read_text())
    assert saved["optimizer_seed"] == int(np.random.default_rng(2).integers(2**63 - 1))
    assert saved["optimizer_seed"] == 2412946043537042528


def its_of(log):
    """The rollouts of a run's log."""
    return [r for r in log if r["type"] == "iteration"]


class NoOracleEnv(PushEnv):
    """PushEnv that does not know the truth (as a real robot without a checker)."""

    def execute(self, keyframes_robot):
        return dataclasses.replace(super().execute(keyframes_robot), success=None)


@pytest.mark.parametrize("method", ["PI-BB", "CMA-ES"])
def test_a_runs_progress_and_records_follow_each_rollout_and_update(
    method, push_goal, push_action, tmp_path
):
    """The calls to ``progress`` are the log's records, in order; an update's record holds its
    rewards and their mean, the fixed fields of an episode record, and CMA-ES's step size."""
    cfg = BaselineConfig(method, "clipped", n_updates=2, n_rollouts=2, n_eval=1)
    calls = []
    result = run_baseline(
        push_goal,
        push_action,
        PushEnv(),
        cfg,
        rng=1,
        out_dir=tmp_path,
        progress=lambda kind, rec: calls.append((kind, rec)),
    )
    log = read_log(tmp_path / "log.jsonl")
    assert [k for k, _ in calls] == [r["type"] for r in log]
    # every execution ran in the environment (none is an error), the start's evaluation too
    evaluated = [a for r in log if r["type"] == "episode" for a in r["evaluation"]]
    assert len(evaluated) == 3 and log[0]["evaluation"]
    assert all(a["reason"] in ("reached", "short") for a in evaluated + its_of(log))
    assert [k for k, _ in calls] == ["episode"] + (["iteration"] * 2 + ["episode"]) * 2
    for (_kind, rec), line in zip(calls, log, strict=True):
        assert {k: v for k, v in line.items() if k not in ("type", "evaluation")} == {
            k: v for k, v in rec.items() if k != "type"
        }
    its = [rec for kind, rec in calls if kind == "iteration"]
    assert [(r["episode"], r["iteration"]) for r in its] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert all(r["type"] == "iteration" and r["method"] == method.lower() for r in its)
    episodes = [rec for kind, rec in calls if kind == "episode"]
    assert episodes == result.episodes
    assert [e["episode"] for e in episodes] == [0, 1, 2]
    assert episodes[0]["rewards"] is None and episodes[0]["mean_reward"] is None
    for e in episodes:
        assert (e["coverage"], e["forgotten"], e["mean_lambda"]) == (None, False, None)
        assert e["n_states"] == len(result.start.path) == 2
        step = e["step_size"]
        assert (step is None) == (method == "PI-BB"), step
    for e in episodes[1:]:
        assert len(e["rewards"]) == 2 and e["mean_reward"] == pytest.approx(np.mean(e["rewards"]))
        batch = [r for r in its if r["episode"] == e["episode"]]
        assert_allclose(
            e["rewards"],
            rollout_rewards([r["log_likelihood"] for r in batch], push_goal.threshold, "clipped"),
        )
    assert_allclose(result.means[0], result.start.mean)
    assert result.means.dtype == np.float64 and result.means.shape == (3, result.start.mean.size)
    assert (tmp_path / "models" / "goal.json").exists()
    assert (tmp_path / "models" / "action_initial.json").exists()


def test_without_evaluations_or_an_oracle_the_rates_are_unknown(push_goal, push_action):
    result = run_baseline(
        push_goal, push_action, PushEnv(), BaselineConfig("pi-bb", n_updates=1, n_eval=0)
    )
    for e in result.episodes:
        assert (e["oracle_success_rate"], e["goal_acceptance_rate"]) == (None, None)
    result = run_baseline(
        push_goal, push_action, NoOracleEnv(), BaselineConfig("pi-bb", n_updates=1, n_eval=3)
    )
    for e in result.episodes:
        assert e["oracle_success_rate"] is None
        assert e["goal_acceptance_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)


def test_a_crashed_rollout_gets_the_lowest_clipped_reward(push_goal, push_action):
    """An execution the goal model cannot score ranks last: one nat below the batch's worst."""
    cfg = BaselineConfig("pi-bb", "clipped", n_updates=2, n_rollouts=5, n_eval=0)
    result = run_baseline(push_goal, push_action, CrashingEnv(), cfg, rng=0)
    seen = 0
    for e in result.episodes[1:]:
        batch = [it for it in result.iterations if it["episode"] == e["episode"]]
        crashed = [it["reason"].startswith("error") for it in batch]
        scored = [r for r, c in zip(e["rewards"], crashed, strict=True) if not c]
        for r, c in zip(e["rewards"], crashed, strict=True):
            if c:
                seen += 1
                assert r == min(min(scored), push_goal.threshold) - 1.0
    assert seen > 0


@pytest.mark.parametrize(("episode", "iteration"), [(1, 1), (2, 2)])
def test_a_run_interrupted_in_its_first_updates_resumes_exactly(
    episode, iteration, push_goal, push_action, tmp_path
):
    """Cut after the start's evaluation, within update 1 (the start is not evaluated again) or
    update 2."""
    cfg = BaselineConfig("cma-es", n_updates=2, n_rollouts=2, n_eval=1)
    ref = tmp_path / "reference"
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=3, out_dir=ref)

    def stop(kind, rec):
        if kind == "iteration" and (rec["episode"], rec["iteration"]) == (episode, iteration):
            raise Interrupt

    cut = tmp_path / "cut"
    with pytest.raises(Interrupt):
        run_baseline(push_goal, push_action, PushEnv(), cfg, 3, cut, progress=stop)
    result = run_baseline(push_goal, None, PushEnv(), cfg, out_dir=cut, resume=True)
    assert read_log(cut / "log.jsonl") == read_log(ref / "log.jsonl")
    assert [e["episode"] for e in result.episodes] == [0, 1, 2]


class UnscoredGoal:
    """A goal model that gives no log-likelihood (None) for a push that fell short."""

    threshold = 0.0

    def monitor(self, Q, hidden=None, return_log_likelihood=False):
        ok = float(Q[-1].mean()) > 0
        return (ok, 1.0 if ok else None) if return_log_likelihood else ok


@pytest.mark.parametrize("reward", REWARDS)
def test_a_rollout_without_a_log_likelihood_is_rewarded_as_impossible(reward, push_action):
    """None is -inf: the worst reward of its batch (0, or one nat below the worst finite)."""
    cfg = BaselineConfig("pi-bb", reward, n_updates=3, n_rollouts=4, n_eval=0)
    result = run_baseline(UnscoredGoal(), push_action, PushEnv(), cfg, rng=0)
    unscored = 0
    for e in result.episodes[1:]:
        batch = [it for it in result.iterations if it["episode"] == e["episode"]]
        for it, r in zip(batch, e["rewards"], strict=True):
            if it["log_likelihood"] is None:
                unscored += 1
                assert r == (0.0 if reward == "binary" else -1.0)
            else:
                assert r == (1.0 if reward == "binary" else 0.0)
    assert unscored > 0


def test_a_resumed_runs_means_are_floats_even_if_saved_as_whole_numbers(
    push_goal, push_action, tmp_path
):
    """A state.json whose means were written as integers (by hand, by another tool) still gives
    BaselineResult.means as a float array."""
    cfg = BaselineConfig("pi-bb", n_updates=1, n_rollouts=2, n_eval=0)
    run_baseline(push_goal, push_action, PushEnv(), cfg, rng=0, out_dir=tmp_path)
    path = tmp_path / "state.json"
    saved = json.loads(path.read_text())
    saved["means"] = [[round(v) for v in m] for m in saved["means"]]
    path.write_text(json.dumps(saved))
    result = run_baseline(push_goal, None, PushEnv(), out_dir=tmp_path, resume=True)
    assert result.means.dtype == np.float64
    assert_array_equal(result.means, np.array(saved["means"], dtype=float))
