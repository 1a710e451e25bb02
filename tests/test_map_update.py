"""Tests of keyframe_lfd.map_update: the posterior against pooled pseudo-data, the structure kept,
quaternion signs, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.map_update import MapPrior, map_update
from keyframe_lfd.models import ActionModel

POS = KeyframeLayout(orientation=False)  # 3-D positions: no quaternion to project


def chain_model(means, variances, layout=POS, covariance_type="diag", loop=False):
    """A left-to-right chain over the states (prior state 0, terminal the last), or with
    ``loop`` the path 0, 1, 0 through a two-state model."""
    means = np.asarray(means, dtype=float)
    n = len(means)
    if loop:  # 0 -> 1 -> 0, then the end: state 0 is emitted twice
        start, trans, end = np.eye(2)[0], np.array([[0.0, 1.0], [1.0, 0.0]]), np.eye(2)[0]
    else:
        start = np.eye(n)[0]
        trans = np.eye(n, k=1)
        trans[-1, -1] = 1.0
        end = np.eye(n)[-1]
    hmm = GaussianHMM.from_params(
        start, trans, end, means, np.asarray(variances, dtype=float), covariance_type
    )
    return ActionModel(hmm=hmm, min_path_length=3 if loop else 1, layout=layout)


def pseudo_points(mu, var):
    """4 points whose mean is ``mu`` (3,) and whose population covariance is ``diag(var)``: the
    zero-mean, mutually orthogonal columns of a 4 x 4 Hadamard matrix, scaled."""
    signs = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], dtype=float)
    return mu + signs * np.sqrt(var)


def test_the_posterior_is_the_pooled_estimate_of_prior_pseudo_points_and_data():
    # kappa = nu = c: the prior is worth c keyframes with the prior's mean and spread, so the
    # posterior mean and covariance are the mean and population covariance of the pooled set
    rng = np.random.default_rng(0)
    mu0 = np.array([[0.0, 0.1, 0.2], [0.3, -0.1, 0.05]])
    var0 = np.array([[1e-4, 4e-4, 9e-4], [2e-4, 1e-4, 3e-4]])
    prior = chain_model(mu0, var0, covariance_type="full")
    samples = [mu0 + [0.02, -0.01, 0.03] + 0.01 * rng.standard_normal(mu0.shape) for _ in range(7)]
    c = 4  # the pseudo-points
    model = map_update(prior, samples, MapPrior(mean_strength=c, cov_strength=c))
    for state in range(2):
        pooled = np.vstack([pseudo_points(mu0[state], var0[state])] + [s[state] for s in samples])
        assert_allclose(model.hmm.means_[state], pooled.mean(axis=0), rtol=1e-12, atol=1e-15)
        assert_allclose(
            model.hmm.covars_[state], np.cov(pooled.T, bias=True), rtol=1e-10, atol=1e-15
        )


def test_strengths_trade_the_prior_against_the_evidence():
    mu0, var0 = np.zeros((2, 3)), np.full((2, 3), 1e-4)
    prior = chain_model(mu0, var0)
    x = np.full((2, 3), 0.05)
    # one accepted sample, kappa 1: half way; kappa 0.01: almost all the way
    assert_allclose(map_update(prior, [x], MapPrior(1.0, 5.0)).hmm.means_, 0.025)
    assert_allclose(map_update(prior, [x], MapPrior(0.01, 5.0)).hmm.means_, 0.05 / 1.01)
    # the spread: (nu var0 + kappa n / (kappa + n) d^2) / (nu + n), by hand
    var = map_update(prior, [x], MapPrior(1.0, 5.0)).hmm.covars_[0].diagonal()
    assert_allclose(var, (5 * 1e-4 + 0.5 * 0.05**2) / 6)


def test_no_data_gives_back_the_prior_and_the_structure_is_always_the_priors():
    mu0 = [[0.0, 0.1, 0.2], [0.3, -0.1, 0.05], [0.1, 0.1, 0.1]]
    prior = chain_model(mu0, np.full((3, 3), 1e-4))
    same = map_update(prior, [])
    assert_array_equal(same.hmm.means_, prior.hmm.means_)
    assert_array_equal(same.hmm.covars_, prior.hmm.covars_)
    moved = map_update(prior, [np.asarray(mu0) + 0.01] * 3)
    for name in ("startprob_", "transmat_", "endprob_"):
        assert_array_equal(getattr(moved.hmm, name), getattr(prior.hmm, name))
    assert moved.path() == prior.path()
    assert moved.min_path_length == prior.min_path_length and moved.layout == prior.layout


def test_a_state_emitted_twice_pools_both_keyframes_and_an_unvisited_state_is_untouched():
    prior = chain_model([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], np.full((2, 3), 1e-4), loop=True)
    assert prior.path() == [0, 1, 0]
    x = np.array([[0.1, 0.0, 0.0], [1.0, 1.0, 1.0], [0.3, 0.0, 0.0]])
    model = map_update(prior, [x], MapPrior(mean_strength=2.0, cov_strength=2.0))
    # state 0 saw 0.1 and 0.3 (mean 0.2, n 2): (2 * 0 + 2 * 0.2) / 4
    assert_allclose(model.hmm.means_[0], [0.1, 0.0, 0.0], atol=1e-15)
    # state 1 saw its own mean: mean kept, spread shrunk by nu / (nu + 1)
    assert_allclose(model.hmm.means_[1], [1.0, 1.0, 1.0])
    assert_allclose(model.hmm.covars_[1].diagonal(), 2 * 1e-4 / 3)


def test_a_diagonal_model_stays_diagonal():
    rng = np.random.default_rng(3)
    prior = chain_model(np.zeros((2, 3)), np.full((2, 3), 1e-4))
    samples = [rng.standard_normal((2, 3)) * 0.01 + [0.01, 0.02, 0.0] for _ in range(5)]
    cov = map_update(prior, samples).hmm.covars_
    assert_array_equal(cov - np.stack([np.diag(np.diag(c)) for c in cov]), 0.0)
    assert np.all(np.diagonal(cov, axis1=1, axis2=2) > 0)


def pose_prior():
    """Two pose keyframes about the identity rotation."""
    mu0 = np.array([[0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.05, 1.0, 0.0, 0.0, 0.0]])
    return chain_model(mu0, np.full((2, 7), 1e-4), layout=KeyframeLayout())


def test_a_quaternion_and_its_negative_give_the_same_update_and_the_means_are_unit():
    prior = pose_prior()
    yaw = 0.2
    q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    x = np.array([[0.01, 0.0, 0.1, *q], [0.12, 0.0, 0.05, *q]])
    flipped = x.copy()
    flipped[1, 3:] *= -1  # the same rotation
    a, b = map_update(prior, [x, x]), map_update(prior, [x, flipped])
    assert_allclose(a.hmm.means_, b.hmm.means_, atol=1e-15)
    assert_allclose(np.linalg.norm(a.hmm.means_[:, 3:], axis=1), 1.0)
    # the mean's rotation lies between the prior's (identity) and the sample's, about z
    angle = 2 * np.arctan2(a.hmm.means_[1, 6], a.hmm.means_[1, 3])
    assert 0 < angle < yaw


def test_map_prior_names_what_it_expected():
    for bad in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="mean_strength: expected a finite value > 0"):
            MapPrior(mean_strength=bad)
        with pytest.raises(ValueError, match="cov_strength: expected a finite value > 0"):
            MapPrior(cov_strength=bad)


def test_a_sample_of_another_shape_or_not_finite_is_refused():
    prior = pose_prior()
    good = prior.mean_keyframes()
    with pytest.raises(ValueError, match=r"accepted\[1\]: expected shape \(2, 7\).*got \(3, 7\)"):
        map_update(prior, [good, np.vstack([good, good[:1]])])
    bad = good.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"accepted\[0\]: expected finite values"):
        map_update(prior, [bad])


def test_the_models_kind_is_kept_topology_covariance_type_floor_and_path_length():
    prior = chain_model([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], np.full((2, 3), 1e-4), loop=True)
    prior.hmm.topology = "left-right"
    prior = ActionModel(hmm=prior.hmm, min_path_length=3, layout=POS)
    x = np.array([[0.1, 0.0, 0.0], [1.0, 1.0, 1.0], [0.3, 0.0, 0.0]])
    model = map_update(prior, [x])
    assert model.hmm.topology == "left-right" and model.min_path_length == 3
    assert model.hmm.covariance_type == "diag" and model.hmm.reg_covar == prior.hmm.reg_covar
    full = chain_model(np.zeros((2, 3)), np.full((2, 3), 1e-4), covariance_type="full")
    full.hmm.reg_covar = 1e-5
    moved = map_update(full, [np.full((2, 3), 0.01)])
    assert moved.hmm.covariance_type == "full" and moved.hmm.reg_covar == 1e-5


def test_extra_columns_are_averaged_and_left_out_of_the_quaternions_sign():
    layout = KeyframeLayout(extra=("gripper",))  # a pose, then a gripper command
    mu0 = np.array([[0.0, 0.0, 0.1, 1, 0, 0, 0, 1.0], [0.1, 0.0, 0.05, 1, 0, 0, 0, 1.0]])
    prior = chain_model(mu0, np.full((2, 8), 1e-4), layout=layout)
    x = mu0.copy()
    x[:, 3:7] *= -1  # the same rotation; with the gripper's column the dot would be positive
    x[:, 7] = 2.0
    model = map_update(prior, [x], MapPrior(mean_strength=1.0))
    assert_allclose(model.hmm.means_[:, 7], 1.5)  # half way, not rescaled with the quaternion
    assert_allclose(model.hmm.means_[:, 3:7], np.tile([1.0, 0, 0, 0], (2, 1)), atol=1e-12)


def test_without_orientation_no_column_is_sign_aligned():
    layout = KeyframeLayout(
        orientation=False, extra=("a", "b", "c", "d")
    )  # 7 columns, no quaternion
    mu0 = np.array([[0.0, 0.0, 0.1, 0.5, 0.5, 0.5, 0.5], [0.1, 0.0, 0.05, 0.5, 0.5, 0.5, 0.5]])
    prior = chain_model(mu0, np.full((2, 7), 1e-4), layout=layout)
    x = mu0.copy()
    x[:, 3:] = -0.5  # taken as they are, not flipped as a quaternion would be
    model = map_update(prior, [x], MapPrior(mean_strength=1.0))
    assert_allclose(model.hmm.means_[:, 3:], 0.0, atol=1e-15)
