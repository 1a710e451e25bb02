"""Tests of keyframe_lfd.models on synthetic skills whose truth is known."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.stats import norm

from keyframe_lfd import models
from keyframe_lfd.geometry import (
    quat_from_axis_angle,
    quat_multiply,
    rotation_distance,
    to_object_frame,
)
from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.models import ActionModel, Calibration, GoalModel, learn_models

# a 4-keyframe skill in the object frame: approach, above, push, retreat; gripper pointing down
TRUE_POS = np.array([[0.0, -0.15, 0.25], [0.0, -0.10, 0.12], [0.0, 0.02, 0.10], [0.0, 0.05, 0.2]])
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # 180 degrees about x
TRUE_QUAT = np.stack(
    [quat_multiply(quat_from_axis_angle([0, 0, 1], a), DOWN) for a in (0.0, 0.2, 0.4, 0.4)]
)
POS_NOISE = 0.01
ROT_NOISE = 0.05  # rad


def noisy_demo(rng):
    pos = TRUE_POS + POS_NOISE * rng.standard_normal(TRUE_POS.shape)
    rot = np.stack(
        [
            quat_multiply(quat_from_axis_angle(rng.normal(size=3), ROT_NOISE * rng.normal()), q)
            for q in TRUE_QUAT
        ]
    )
    return np.hstack([pos, rot])


def demos(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return [noisy_demo(rng) for _ in range(n)]


@pytest.fixture(scope="module")
def action_model():
    return ActionModel.learn(demos(), random_state=0)


def test_mean_keyframes_within_noise_of_truth(action_model):
    mk = action_model.mean_keyframes()
    assert mk.shape == (4, 7)
    # 12 demos with 1 cm noise: the mean is within ~3 standard errors (9 mm)
    assert_allclose(mk[:, :3], TRUE_POS, atol=0.009)
    assert np.all(rotation_distance(mk[:, 3:], TRUE_QUAT) < 0.05)
    assert_allclose(np.linalg.norm(mk[:, 3:], axis=1), 1.0)


def test_sample_spread_matches_demos_and_scale_widens(action_model):
    rng = np.random.default_rng(1)
    s1 = np.stack([action_model.sample(1.0, rng) for _ in range(2000)])
    s3 = np.stack([action_model.sample(3.0, rng) for _ in range(2000)])
    demo_std = np.stack(demos())[:, :, :3].std(axis=0)
    # the maximum-likelihood covariance of 12 demos: spread within ~35% of the demos'
    assert_allclose(s1[:, :, :3].std(axis=0), demo_std, rtol=0.35)
    assert_allclose(s3[:, :, :3].std(axis=0) / s1[:, :, :3].std(axis=0), np.sqrt(3), rtol=0.1)
    assert_allclose(np.linalg.norm(s1[:, :, 3:], axis=2), 1.0)


def test_bic_finds_one_state_per_keyframe():
    for seed in range(3):
        model = ActionModel.learn(demos(seed=seed), random_state=0)
        assert model.n_states == 4
        assert len(model.hmm.most_likely_path()) == 4


def test_sign_flipped_demos_give_the_same_model():
    original = demos()
    rng = np.random.default_rng(9)
    flipped = []
    for d in original:
        f = d.copy()
        f[:, 3:] *= rng.choice([-1.0, 1.0], size=(len(d), 1))
        flipped.append(f)
    assert any((f[:, 3:] != o[:, 3:]).any() for f, o in zip(flipped, original, strict=True))
    a = ActionModel.learn(original, random_state=0).mean_keyframes()
    b = ActionModel.learn(flipped, random_state=0).mean_keyframes()
    assert_allclose(a[:, :3], b[:, :3], atol=1e-9)
    assert np.all(rotation_distance(a[:, 3:], b[:, 3:]) < 1e-6)


def test_to_robot_frame_inverts_to_object_frame(action_model):
    obj = np.array([0.5, 0.1, 0.02, *quat_from_axis_angle([0, 0, 1], 0.3)])
    kf = action_model.mean_keyframes()
    robot = action_model.to_robot_frame(kf, obj)
    assert_allclose(to_object_frame(robot, obj)[:, :3], kf[:, :3], atol=1e-9)


def test_action_model_save_load(tmp_path, action_model):
    action_model.save(tmp_path / "a.json")
    loaded = ActionModel.load(tmp_path / "a.json")
    assert_allclose(loaded.mean_keyframes(), action_model.mean_keyframes(), rtol=0, atol=0)
    assert loaded.coverage() == action_model.coverage()


def test_action_model_rejects_bad_demos():
    with pytest.raises(ValueError, match="at least one demonstration"):
        ActionModel.learn([])
    with pytest.raises(ValueError, match=r"action_demos\[1\]"):
        ActionModel.learn([np.zeros((3, 7)) + [0, 0, 0, 1, 0, 0, 0], np.zeros((3, 6))])


# --------------------------------------------------------- a layout without orientation, two frames
GRIPPER = KeyframeLayout(orientation=False, frames=("object", "goal"), extra=("gripper",))
# approach above the object (open), grasp (closed), carry to 2 cm above the goal (closed)
TRUE_GRIPPER = np.array(
    [[0.0, 0.0, 0.1, 0.0, -1.0], [0.0, 0.0, 0.01, 0.0, 1.0], [0.0, 0.0, 0.02, 1.0, 1.0]]
)


def gripper_demos(n=12, seed=0):
    rng = np.random.default_rng(seed)
    noise = np.array([POS_NOISE, POS_NOISE, POS_NOISE, 0.01, 0.05])
    return [TRUE_GRIPPER + noise * rng.standard_normal(TRUE_GRIPPER.shape) for _ in range(n)]


@pytest.fixture(scope="module")
def gripper_model():
    return ActionModel.learn(gripper_demos(), random_state=0, layout=GRIPPER)


def test_a_layout_without_orientation_is_learned_as_it_is(gripper_model):
    mk = gripper_model.mean_keyframes()
    assert mk.shape == (3, 5) and gripper_model.layout == GRIPPER
    # the means are the demonstrations' column means: nothing normalised, nothing aligned
    path = gripper_model.path()
    assert len(path) == 3
    assert_allclose(mk, np.mean(gripper_demos(), axis=0), atol=2e-3)
    # one state per keyframe: each state's variances are the demonstrations' (ddof 0), the
    # gripper's included, plus reg_covar
    var = np.stack([np.diag(c) for c in gripper_model.hmm.covars_[path]])
    assert_allclose(var, np.var(gripper_demos(), axis=0) + 1e-6, rtol=1e-3)
    rng = np.random.default_rng(0)
    s = np.stack([gripper_model.sample(1.0, rng) for _ in range(4000)])
    assert s.shape == (4000, 3, 5)
    assert_allclose(s.var(axis=0), var, rtol=0.1)


def test_a_layout_model_goes_to_the_robot_frame_through_its_frames(gripper_model):
    obj = np.array([0.1, 0.6, 0.0, 1.0, 0.0, 0.0, 0.0])
    goal = np.array([-0.1, 0.8, 0.1, 1.0, 0.0, 0.0, 0.0])
    kf = gripper_model.mean_keyframes()
    robot = ActionModel.to_robot_frame(kf, np.stack([obj, goal]), GRIPPER)
    # by hand: origin = (1 - w) obj + w goal, the frames are not rotated
    origin = (1 - kf[:, 3:4]) * obj[:3] + kf[:, 3:4] * goal[:3]
    assert_allclose(robot[:, :3], origin + kf[:, :3])
    assert_array_equal(robot[:, 3:], kf[:, 3:])
    with pytest.raises(ValueError, match=r"frames \['object', 'goal'\]"):
        ActionModel.to_robot_frame(kf, obj, GRIPPER)


def test_a_layout_model_saves_its_layout_and_old_files_are_poses(tmp_path, gripper_model):
    gripper_model.save(tmp_path / "g.json")
    loaded = ActionModel.load(tmp_path / "g.json")
    assert loaded.layout == GRIPPER
    assert_array_equal(loaded.mean_keyframes(), gripper_model.mean_keyframes())
    old = ActionModel.learn(demos(4), random_state=0, n_states=[4], n_restarts=1).to_dict()
    del old["layout"]  # written before layouts
    assert ActionModel.from_dict(old).layout == POSE
    wrong = gripper_model.to_dict()
    wrong["layout"] = POSE.to_dict()
    with pytest.raises(ValueError, match="the HMM has 5 columns"):
        ActionModel.from_dict(wrong)


def test_a_layout_model_rejects_keyframes_of_another_layout():
    with pytest.raises(ValueError, match=r"action_demos\[0\].*\(m, 5\)"):
        ActionModel.learn(demos(2), layout=GRIPPER)


# ---------------------------------------------------------------------------------- goal model
D = 71


def goal_process(rng, n_keyframes=4, shift=0.0):
    """Goal keyframes of one successful execution: a fixed feature path with noise, whose
    features have wildly different scales (as the perception's do)."""
    base_rng = np.random.default_rng(123)
    scales = np.concatenate([np.full(20, 0.05), np.full(6, 1000.0), np.full(45, 0.1)])
    path = base_rng.normal(size=(4, D)) * scales * 3
    path[:, -5:] = 0.0  # always-empty histogram bins: a constant feature
    z = path[:n_keyframes] + 0.3 * scales * rng.standard_normal((n_keyframes, D))
    z[:, -5:] = 0.0
    return z + shift * scales


@pytest.fixture(scope="module")
def goal_model():
    rng = np.random.default_rng(2)
    return GoalModel.learn([goal_process(rng) for _ in range(10)], random_state=0)


def test_goal_model_prefers_complete_sequences(goal_model):
    rng = np.random.default_rng(3)
    good = [goal_model.log_likelihood(goal_process(rng)) for _ in range(20)]
    unfinished = [goal_model.log_likelihood(goal_process(rng, n_keyframes=3)) for _ in range(20)]
    shifted = [goal_model.log_likelihood(goal_process(rng, shift=2.0)) for _ in range(20)]
    assert min(good) > max(unfinished)
    assert min(good) > max(shifted)
    assert np.isfinite(good).all()


def test_calibrated_threshold_separates_success_from_failure(goal_model):
    rng = np.random.default_rng(4)
    cal = goal_model.calibration
    assert cal is not None and cal.rule == "contrast" and len(cal.loo_log_likelihoods) == 10
    loo, null = cal.loo_log_likelihoods, cal.null_log_likelihoods
    assert np.median(null) < np.median(loo) - 100  # nothing happened is far less likely
    # the default contrast: 0.3 of the way from a held-out success to nothing happening
    expected = np.median(loo) - 0.3 * (np.median(loo) - np.median(null))
    assert cal.contrast == 0.3 and goal_model.threshold == pytest.approx(expected)
    accepted = np.mean([goal_model.monitor(goal_process(rng)) for _ in range(50)])
    unfinished = np.mean([goal_model.monitor(goal_process(rng, n_keyframes=3)) for _ in range(50)])
    shifted = np.mean([goal_model.monitor(goal_process(rng, shift=2.0)) for _ in range(50)])
    assert accepted >= 0.95
    assert unfinished == 0.0
    assert shifted == 0.0


def test_calibration_scores_match_independently_fitted_held_out_models():
    rng = np.random.default_rng(11)
    demos = [goal_process(rng) for _ in range(5)]
    model = GoalModel.learn(demos, random_state=3, n_restarts=2)
    cal = model.calibration
    z = [model.standardise(d) for d in demos]
    for i in (0, 4):
        held_out = GaussianHMM(
            model.hmm.n_states,
            covariance_type="diag",
            reg_covar=model.hmm.reg_covar,
            random_state=3,
        ).fit([s for j, s in enumerate(z) if j != i], n_restarts=2)
        nothing = np.tile(z[i][0], (len(z[i]), 1))
        assert_allclose(cal.loo_log_likelihoods[i], held_out.log_likelihood(z[i]))
        assert_allclose(cal.null_log_likelihoods[i], held_out.log_likelihood(nothing))


def test_k_fold_calibration_is_leave_one_out_up_to_k_demonstrations():
    rng = np.random.default_rng(13)
    demos = [goal_process(rng) for _ in range(6)]
    loo = GoalModel.learn(demos, random_state=3, n_restarts=2, folds=None).calibration
    for k in (6, 10):
        kf = GoalModel.learn(demos, random_state=3, n_restarts=2, folds=k).calibration
        assert_array_equal(kf.loo_log_likelihoods, loo.loo_log_likelihoods)
        assert_array_equal(kf.null_log_likelihoods, loo.null_log_likelihoods)
        assert kf.threshold == loo.threshold


def test_k_fold_calibration_holds_out_each_fold():
    rng = np.random.default_rng(14)
    demos = [goal_process(rng) for _ in range(7)]
    model = GoalModel.learn(demos, random_state=3, n_restarts=2, folds=3)
    cal = model.calibration
    z = [model.standardise(d) for d in demos]
    for i in (1, 6):  # folds 1 and 0 (d mod 3)
        rest = [s for j, s in enumerate(z) if j % 3 != i % 3]
        held_out = GaussianHMM(
            model.hmm.n_states,
            covariance_type="diag",
            reg_covar=model.hmm.reg_covar,
            random_state=3,
        ).fit(rest, n_restarts=2)
        assert_allclose(cal.loo_log_likelihoods[i], held_out.log_likelihood(z[i]))
    with pytest.raises(ValueError, match="folds"):
        GoalModel.learn(demos, random_state=3, n_restarts=1, folds=1)


def test_fence_rule():
    rng = np.random.default_rng(12)
    demos = [goal_process(rng) for _ in range(10)]
    model = GoalModel.learn(demos, random_state=0, rule="fence", margin=2.0)
    loo = model.calibration.loo_log_likelihoods
    mad = np.median(np.abs(loo - np.median(loo)))
    assert model.calibration.rule == "fence"
    assert model.threshold == pytest.approx(np.median(loo) - 2.0 * 1.4826 * mad)
    with pytest.raises(ValueError, match="rule: expected one of"):
        GoalModel.learn(demos, rule="midpoint")


def test_contrast_falls_back_to_fence_when_nothing_changes(caplog):
    # a "skill" whose scene never changes: the nothing-happened sequence is the demonstration
    rng = np.random.default_rng(13)
    base = rng.normal(size=71)
    demos = [np.tile(base + 0.1 * rng.normal(size=71), (3, 1)) for _ in range(6)]
    with caplog.at_level("WARNING", logger="keyframe_lfd.models"):
        model = GoalModel.learn(demos, random_state=0, n_restarts=2)
    assert model.calibration.rule == "fence"
    assert "using the fence rule" in caplog.text
    loo = model.calibration.loo_log_likelihoods
    mad = np.median(np.abs(loo - np.median(loo)))
    assert model.threshold == pytest.approx(np.median(loo) - 3.0 * 1.4826 * mad)


def test_non_finite_observation_is_a_failure(goal_model):
    Q = goal_process(np.random.default_rng(5))
    Q[1, 3] = np.nan
    assert goal_model.log_likelihood(Q) == -np.inf
    assert not goal_model.monitor(Q)


def test_hidden_entries_are_integrated_out_not_failures(goal_model):
    rng = np.random.default_rng(7)
    Q = goal_process(rng)
    hidden = np.zeros(Q.shape, dtype=bool)
    hidden[2, 20:] = True  # the robot hides most features of the third keyframe
    holed = Q.copy()
    holed[hidden] = np.nan
    ll = goal_model.log_likelihood(holed, hidden)
    assert np.isfinite(ll)
    # the value is the HMM's, with the hidden entries at their expected log-density
    z = goal_model.standardise(holed)
    assert ll == pytest.approx(goal_model.hmm.log_likelihood(z, missing="expected"))
    # a success with a keyframe partly hidden is still accepted; a NaN nobody hid is a failure
    assert goal_model.monitor(holed, hidden)
    assert goal_model.log_likelihood(holed) == -np.inf
    # hiding does not shift the score much on average (the expected completion)
    full = [goal_model.log_likelihood(goal_process(rng)) for _ in range(30)]
    part = []
    for _ in range(30):
        q = goal_process(rng)
        q[hidden] = np.nan
        part.append(goal_model.log_likelihood(q, hidden))
    spread = np.std(full)
    assert abs(np.median(part) - np.median(full)) < spread + 0.1 * abs(np.median(full))


def test_nothing_observed_scores_minus_inf_and_bad_masks_are_named(goal_model):
    Q = np.full((4, D), np.nan)
    assert goal_model.log_likelihood(Q, np.ones(Q.shape, dtype=bool)) == -np.inf
    with pytest.raises(ValueError, match=r"hidden: expected shape \(4, 71\)"):
        goal_model.log_likelihood(goal_process(np.random.default_rng(8)), np.zeros((4, 70), bool))


def test_goal_model_learns_from_demonstrations_with_hidden_features():
    rng = np.random.default_rng(9)
    demos = []
    for _ in range(10):
        q = goal_process(rng)
        q[2, 20:] = np.nan  # every demonstration's third keyframe is mostly hidden
        demos.append(q)
    model = GoalModel.learn(demos, random_state=0)
    assert np.isfinite(model.threshold) and np.all(np.isfinite(model.mean))
    hidden = np.isnan(demos[0])
    good = goal_process(rng)
    good[hidden] = np.nan
    bad = goal_process(rng, shift=2.0)
    bad[hidden] = np.nan
    assert model.monitor(good, hidden) and not model.monitor(bad, hidden)


def test_explicit_threshold_and_wrong_shape(goal_model):
    rng = np.random.default_rng(6)
    explicit = GoalModel.learn([goal_process(rng) for _ in range(5)], threshold=-600.0)
    assert explicit.threshold == -600.0 and explicit.calibration is None
    with pytest.raises(ValueError, match=r"expected shape \(p >= 1, 71\)"):
        goal_model.log_likelihood(np.zeros((3, 70)))
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        GoalModel.learn([goal_process(rng)])


def test_goal_model_save_load(tmp_path, goal_model):
    goal_model.save(tmp_path / "g.json")
    loaded = GoalModel.load(tmp_path / "g.json")
    Q = goal_process(np.random.default_rng(7))
    assert loaded.log_likelihood(Q) == goal_model.log_likelihood(Q)
    assert loaded.threshold == goal_model.threshold
    assert loaded.calibration.rule == goal_model.calibration.rule
    assert_allclose(
        loaded.calibration.null_log_likelihoods, goal_model.calibration.null_log_likelihoods
    )


def test_one_atypical_demonstration_does_not_open_the_fence():
    # (under "contrast" an execution like the atypical demonstration is, rightly, accepted: it
    # is far closer to a demonstration than to nothing happening)
    rng = np.random.default_rng(8)
    demos = [goal_process(rng) for _ in range(9)] + [goal_process(rng, shift=1.5)]
    model = GoalModel.learn(demos, random_state=0, rule="fence")
    loo = model.calibration.loo_log_likelihoods
    assert loo[-1] < np.median(loo) - 100  # the atypical one is far below the others
    assert np.mean([model.monitor(goal_process(rng)) for _ in range(30)]) >= 0.9
    assert not any(model.monitor(goal_process(rng, shift=2.0)) for _ in range(30))
    # a fence built on the minimum held-out score would have accepted the failures
    assert all(model.log_likelihood(goal_process(rng, shift=2.0)) > loo.min() for _ in range(5))


def test_optional_first_stop_like_the_retreat_does_not_collapse_the_skill():
    # half of the demonstrations stop first near where every demonstration ends (the retreat):
    # whether BIC merges the two depends on the last bits of the EM's arithmetic (it does on
    # some CPUs, not on others), so this checks what must hold either way; the merged case
    # itself is built by hand below
    rng = np.random.default_rng(10)
    out = []
    for i in range(10):
        d = noisy_demo(rng)
        if i % 2:
            extra = d[-1].copy()
            extra[:3] += 0.005 * rng.standard_normal(3)
            d = np.vstack([extra, d])
        out.append(d)
    model = ActionModel.learn(out, random_state=0)
    assert model.min_path_length == 4
    mk = model.mean_keyframes()
    assert len(mk) >= 4
    assert_allclose(mk[-1, :3], TRUE_POS[-1], atol=0.01)
    assert_allclose(mk[-4:, :3][1:3], TRUE_POS[1:3], atol=0.01)
    assert ActionModel.from_dict(model.to_dict()).path() == model.path()


def test_a_state_that_is_both_prior_and_terminal_does_not_collapse_the_path():
    # state 0 is the optional first stop merged with the retreat: a prior and a terminal state,
    # so the one-state path [0] (probability 0.6) beats the whole skill [1, 2, 3, 0] (0.4)
    start = np.array([0.6, 0.4, 0.0, 0.0])
    trans = np.array(
        [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]]
    )
    end = np.array([1.0, 0.0, 0.0, 0.0])
    means = np.hstack([TRUE_POS[[3, 0, 1, 2]], TRUE_QUAT[[3, 0, 1, 2]]])
    hmm = GaussianHMM.from_params(start, trans, end, means, np.full((4, 7), 1e-4))
    assert hmm.most_likely_path() == [0]  # the degenerate case, as the paper's rule takes it
    model = ActionModel(hmm=hmm, min_path_length=4)
    assert model.path() == [1, 2, 3, 0]
    assert_allclose(model.mean_keyframes()[:, :3], TRUE_POS)
    assert ActionModel.from_dict(model.to_dict()).path() == [1, 2, 3, 0]


def test_learn_models_passes_the_convergence_rule_to_both_models():
    from types import SimpleNamespace

    from keyframe_lfd.models import TOL_PER_OBSERVATION, learn_models

    rng = np.random.default_rng(3)
    pairs = [
        SimpleNamespace(action_keyframes=a, goal_keyframes=goal_process(rng)) for a in demos(6)
    ]
    action, goal = learn_models(pairs, random_state=0, tol_per_observation=1e-3)
    assert action.hmm.tol_per_observation == goal.hmm.tol_per_observation == 1e-3
    default_action, default_goal = learn_models(pairs, random_state=0)
    assert default_action.hmm.tol_per_observation == TOL_PER_OBSERVATION
    assert default_goal.hmm.tol_per_observation == TOL_PER_OBSERVATION
    absolute, _ = learn_models(pairs, random_state=0, tol_per_observation=None)
    assert absolute.hmm.tol_per_observation is None  # the HMM's absolute tol


# ============================================================================================
# contract details checked against closed forms (scipy), hand arithmetic and spies
# ============================================================================================


# ----------------------------------------------- small models whose numbers have closed forms
def one_state_hmm(mean, var, reg_covar=0.03) -> GaussianHMM:
    """A fitted 1-state diagonal HMM: ``log p(seq)`` is the sum of its rows' Gaussian
    log-densities (start, transition and end probabilities are all 1)."""
    mean = np.atleast_2d(np.asarray(mean, dtype=float))
    var = np.atleast_2d(np.asarray(var, dtype=float))
    return GaussianHMM.from_params([1.0], [[1.0]], [1.0], mean, var, reg_covar=reg_covar)


def one_state_goal_model(n_features=3, reg_covar=0.03, threshold=0.0) -> GoalModel:
    """A 1-state goal model in unit coordinates (mean 0, scale 1): its held-out models are
    1-state too, whose maximum-likelihood fit is the other demonstrations' mean and variance
    (plus ``reg_covar``), so the calibration has a closed form (:func:`held_out_by_hand`)."""
    hmm = one_state_hmm(np.zeros(n_features), np.ones(n_features), reg_covar)
    zeros, ones = np.zeros(n_features), np.ones(n_features)
    return GoalModel(hmm=hmm, mean=zeros, scale=ones, threshold=threshold)


def first_keyframe_differs(n, seed=0):
    """Goal keyframes [A, B, B] with noise: the scene changes after the first keyframe, so the
    nothing-happened sequence [A, A, A] is far less likely than a demonstration."""
    rng = np.random.default_rng(seed)
    base = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, -1.0], [2.0, 1.0, -1.0]])
    return [base + 0.2 * rng.standard_normal(base.shape) for _ in range(n)]


def held_out_by_hand(z, folds, reg_covar=0.03):
    """loo_d and null_d under 1-state held-out models, by scipy: each fold's model is the
    Gaussian of the other folds' observations (population variance + reg_covar)."""
    k = len(z) if folds is None else min(folds, len(z))
    loo, null = [], []
    for i, zi in enumerate(z):
        rest = np.concatenate([s for j, s in enumerate(z) if j % k != i % k])
        mu, sd = rest.mean(axis=0), np.sqrt(rest.var(axis=0) + reg_covar)
        loo.append(norm.logpdf(zi, mu, sd).sum())
        null.append(norm.logpdf(np.repeat(zi[:1], len(zi), axis=0), mu, sd).sum())
    return np.array(loo), np.array(null)


def fence_by_hand(loo, margin):
    centre = np.median(loo)
    mad = np.median(np.abs(loo - centre))
    return centre - margin * (1.4826 * mad if mad > 0 else np.std(loo))


class TestCalibrationClosedForm:
    def test_default_calibration_is_the_contrast_rule_at_0_3_over_10_folds(self) -> None:
        """12 demonstrations, all defaults: folds d mod 10 (demos 0 and 10, 1 and 11 held out
        together), and 0.3 of the way from the median held-out score to the median null."""
        z = first_keyframe_differs(12)
        cal = one_state_goal_model().calibrate_threshold(z)
        loo, null = held_out_by_hand(z, folds=10)
        assert_allclose(cal.loo_log_likelihoods, loo, rtol=1e-9)
        assert_allclose(cal.null_log_likelihoods, null, rtol=1e-9)
        assert np.median(null) < np.median(loo) - 2
        expected = np.median(loo) - 0.3 * (np.median(loo) - np.median(null))
        assert cal.threshold == pytest.approx(expected, rel=1e-9)
        assert cal.rule == "contrast" and cal.contrast == 0.3 and cal.margin == 3.0
        assert type(cal.threshold) is float and type(cal.margin) is float

    @pytest.mark.parametrize("folds", [None, 2, 3])
    def test_held_out_scores_match_the_closed_form_for_any_folds(self, folds) -> None:
        z = first_keyframe_differs(7, seed=1)
        cal = one_state_goal_model().calibrate_threshold(z, folds=folds)
        loo, null = held_out_by_hand(z, folds=folds)
        assert_allclose(cal.loo_log_likelihoods, loo, rtol=1e-9)
        assert_allclose(cal.null_log_likelihoods, null, rtol=1e-9)

    @pytest.mark.parametrize("margin", [0, 2, 3.5])
    def test_fence_rule_is_the_median_less_margin_robust_sigmas(self, margin) -> None:
        z = first_keyframe_differs(7, seed=2)
        cal = one_state_goal_model().calibrate_threshold(z, rule="fence", margin=margin)
        loo, _ = held_out_by_hand(z, folds=10)
        assert cal.rule == "fence" and cal.margin == margin and type(cal.margin) is float
        assert cal.threshold == pytest.approx(fence_by_hand(loo, margin), rel=1e-9)

    def test_contrast_one_puts_the_threshold_at_the_median_null_score(self) -> None:
        z = first_keyframe_differs(5, seed=3)
        cal = one_state_goal_model().calibrate_threshold(z, contrast=1, folds=None)
        _, null = held_out_by_hand(z, folds=None)
        assert cal.threshold == pytest.approx(np.median(null), rel=1e-9)
        assert cal.contrast == 1.0 and type(cal.contrast) is float

    def test_a_zero_mad_fence_uses_the_standard_deviation(self) -> None:
        """Three identical demonstrations of five have equal held-out scores (the same other
        demonstrations), so the MAD is 0 and the fence falls back to the standard deviation."""
        z = first_keyframe_differs(3, seed=4)
        z = [z[0], z[0].copy(), z[0].copy(), z[1], z[2]]
        cal = one_state_goal_model().calibrate_threshold(z, rule="fence", margin=2.0, folds=None)
        loo, _ = held_out_by_hand(z, folds=None)
        assert np.median(np.abs(loo - np.median(loo))) == 0.0 and np.std(loo) > 0.1
        assert cal.threshold == pytest.approx(np.median(loo) - 2.0 * np.std(loo), rel=1e-9)

    def test_contrast_without_contrast_warns_and_falls_back_to_the_fence(self, caplog) -> None:
        """The first keyframe is the typical one (two of three are alike): the nothing-happened
        sequences are *more* likely than the demonstrations, so there is nothing to contrast."""
        rng = np.random.default_rng(5)
        base = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        z = [base + 0.1 * rng.standard_normal(base.shape) for _ in range(6)]
        with caplog.at_level("WARNING", logger="keyframe_lfd.models"):
            cal = one_state_goal_model().calibrate_threshold(z, folds=None)
        loo, null = held_out_by_hand(z, folds=None)
        assert np.median(null) > np.median(loo) + 0.5
        assert caplog.messages == [
            f"goal calibration: the nothing-happened sequences (median {np.median(null):.1f}) "
            f"are not less likely than the demonstrations (median {np.median(loo):.1f}); "
            "using the fence rule"
        ]
        assert cal.rule == "fence" and cal.contrast == 0.3
        assert cal.threshold == pytest.approx(fence_by_hand(loo, 3.0), rel=1e-9)

    def test_a_fence_calibration_does_not_warn(self, caplog) -> None:
        rng = np.random.default_rng(5)
        base = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        z = [base + 0.1 * rng.standard_normal(base.shape) for _ in range(4)]
        with caplog.at_level("WARNING", logger="keyframe_lfd.models"):
            cal = one_state_goal_model().calibrate_threshold(z, rule="fence")
        assert caplog.messages == [] and cal.rule == "fence"

    def test_held_out_models_have_no_more_states_than_their_observations(self) -> None:
        """A 2-state model calibrated on demonstrations of 1 and 2 keyframes: the model held
        out of the 2-keyframe one has a single observation, so every held-out model has
        min(2, 1) = 1 state (its variance is reg_covar alone)."""
        hmm = GaussianHMM.from_params(
            [0.5, 0.5],
            [[0.5, 0.5], [0.5, 0.5]],
            [0.5, 0.5],
            [[0.0, 0.0], [1.0, 1.0]],
            [[1.0, 1.0], [1.0, 1.0]],
            reg_covar=0.03,
        )
        gm = GoalModel(hmm=hmm, mean=np.zeros(2), scale=np.ones(2), threshold=0.0)
        z = [np.array([[0.3, -0.2]]), np.array([[0.0, 0.1], [0.4, 0.5]])]
        cal = gm.calibrate_threshold(z, rule="fence")
        mu1, sd1 = z[1].mean(axis=0), np.sqrt(z[1].var(axis=0) + 0.03)
        loo0 = norm.logpdf(z[0], mu1, sd1).sum()
        loo1 = norm.logpdf(z[1], z[0][0], np.sqrt(0.03)).sum()
        assert_allclose(cal.loo_log_likelihoods, [loo0, loo1], rtol=1e-9)

    def test_held_out_models_are_built_like_the_model(self, monkeypatch) -> None:
        """Each held-out HMM takes the model's covariance type, regularisation, convergence
        rule and topology, the calibration's seed, and ``n_restarts`` restarts (default 10)."""
        built = []

        class Recording(GaussianHMM):
            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)
                built.append({"args": args, **kwargs})

            def fit(self, sequences, n_restarts=10):
                built[-1]["n_restarts"] = n_restarts
                built[-1]["n_sequences"] = len(sequences)
                return super().fit(sequences, n_restarts=n_restarts)

        monkeypatch.setattr(models, "GaussianHMM", Recording)
        gm = one_state_goal_model(reg_covar=0.07)
        gm.hmm.tol_per_observation = 1e-3
        gm.hmm.topology = "left-right"
        z = first_keyframe_differs(3)
        gm.calibrate_threshold(z)
        gm.calibrate_threshold(z, random_state=7, n_restarts=2, folds=None)
        common = {
            "args": (1,),
            "covariance_type": "diag",
            "reg_covar": 0.07,
            "tol_per_observation": 1e-3,
            "topology": "left-right",
            "n_sequences": 2,
        }
        assert (
            built
            == [{**common, "random_state": 0, "n_restarts": 10}] * 3
            + [{**common, "random_state": 7, "n_restarts": 2}] * 3
        )

    @pytest.mark.parametrize(
        "n, kw, message",
        [
            (1, {}, "calibration needs at least 2 demonstrations, got 1"),
            (3, {"margin": -1.0}, "margin: expected >= 0, got -1.0"),
            (3, {"margin": math.nan}, "margin: expected >= 0, got nan"),
            (3, {"contrast": 0.0}, "contrast: expected in (0, 1], got 0.0"),
            (3, {"contrast": 1.5}, "contrast: expected in (0, 1], got 1.5"),
            (3, {"rule": "Fence"}, "rule: expected one of ('contrast', 'fence'), got 'Fence'"),
            (3, {"folds": 1}, "folds: expected an integer >= 2 or None, got 1"),
            (3, {"folds": 2.5}, "folds: expected an integer >= 2 or None, got 2.5"),
        ],
    )
    def test_bad_calibration_settings_are_refused_with_what_was_expected(
        self, n, kw, message
    ) -> None:
        with pytest.raises(ValueError) as excinfo:
            one_state_goal_model().calibrate_threshold(first_keyframe_differs(n), **kw)
        assert str(excinfo.value) == message


# ------------------------------------------------------------------------ GoalModel.learn
def small_goal_demos(n=4, seed=0):
    """3 keyframes of 3 features on different scales; feature 2 is constant (an empty bin)."""
    rng = np.random.default_rng(seed)
    base = np.array([[10.0, 0.1, 5.0], [30.0, 0.3, 5.0], [50.0, 0.2, 5.0]])
    out = []
    for _ in range(n):
        d = base + [2.0, 0.05, 0.0] * rng.standard_normal(base.shape)
        out.append(d)
    return out


class TestGoalModelLearn:
    def test_features_are_standardised_by_the_demonstrations_mean_and_floored_spread(self):
        demos = small_goal_demos()
        X = np.concatenate(demos)
        for min_std, kw in ((1e-2, {}), (0.5, {"min_std": 0.5})):
            gm = GoalModel.learn(demos, threshold=-1, n_states=[1], n_restarts=1, **kw)
            assert_allclose(gm.mean, X.mean(axis=0), rtol=1e-12)
            assert_allclose(gm.scale, np.maximum(X.std(axis=0), min_std), rtol=1e-12)
            assert gm.scale[2] == min_std  # the constant feature: the floor
            assert_allclose(gm.standardise(demos[1]), (demos[1] - gm.mean) / gm.scale)
        # the one state is the standardised data's Gaussian: variance 1 (0 where constant) plus
        # the default reg_covar 0.03
        gm = GoalModel.learn(demos, threshold=-1, n_states=[1], n_restarts=1)
        assert_allclose(np.diag(gm.hmm.covars_[0]), [1.03, 1.03, 0.03], rtol=1e-9)
        assert_allclose(gm.hmm.means_[0], 0.0, atol=1e-9)

    def test_hidden_features_are_standardised_by_what_was_seen(self):
        demos = small_goal_demos()
        demos[0][1, 0] = np.nan
        demos[2][:, 1] = np.nan
        for d in demos:
            d[:, 2] = np.nan  # never seen: mean 0, spread min_std
        X = np.ma.masked_invalid(np.concatenate(demos))
        gm = GoalModel.learn(demos, threshold=-1, n_states=[1], n_restarts=1, min_std=0.25)
        assert_allclose(gm.mean, [X[:, 0].mean(), X[:, 1].mean(), 0.0], rtol=1e-12)
        assert_allclose(gm.scale, [X[:, 0].std(), 0.25, 0.25], rtol=1e-12)  # X[:, 1].std() < 0.25
        assert X[:, 1].std() < 0.25 and X[:, 0].std() > 0.25

    def test_an_explicit_threshold_needs_one_demonstration_and_is_a_float(self):
        gm = GoalModel.learn(small_goal_demos(1), threshold=-600, n_states=[1], n_restarts=1)
        assert gm.threshold == -600.0 and type(gm.threshold) is float
        assert gm.calibration is None

    def test_calibrating_needs_two_demonstrations_and_two_suffice(self):
        with pytest.raises(ValueError) as excinfo:
            GoalModel.learn(small_goal_demos(1), n_states=[1], n_restarts=1)
        assert str(excinfo.value) == (
            "calibrating a threshold needs at least 2 demonstrations, got 1; "
            "pass threshold= explicitly"
        )
        gm = GoalModel.learn(small_goal_demos(2), n_states=[1], n_restarts=1)
        assert gm.calibration is not None and len(gm.calibration.loo_log_likelihoods) == 2
        assert gm.threshold == gm.calibration.threshold

    def test_learn_passes_its_documented_defaults_on(self, monkeypatch):
        """Without arguments: BIC over 1..8 states, 10 restarts, seed 0, diagonal covariances,
        reg_covar 0.03, the per-observation tolerance, ergodic; the calibration by the contrast
        rule at 0.3 with margin 3 over 10 folds, with the same seed and restarts."""
        demos = small_goal_demos()
        seen = {}

        def fake_select(z, **kw):
            seen["z"], seen["bic"] = z, kw
            return one_state_hmm(np.zeros(3), np.ones(3))

        def fake_calibrate(self, goal_demos, **kw):
            seen["demos"], seen["cal"] = goal_demos, kw
            return Calibration(np.array([1.0, 2.0]), 3.0, -4.5)

        monkeypatch.setattr(models, "select_by_bic", fake_select)
        monkeypatch.setattr(GoalModel, "calibrate_threshold", fake_calibrate)
        gm = GoalModel.learn(demos)
        assert seen["bic"] == {
            "n_states": range(1, 9),
            "n_restarts": 10,
            "random_state": 0,
            "covariance_type": "diag",
            "reg_covar": 0.03,
            "tol_per_observation": 1e-4,
            "topology": "ergodic",
        }
        assert seen["cal"] == {
            "margin": 3.0,
            "rule": "contrast",
            "contrast": 0.3,
            "random_state": 0,
            "n_restarts": 10,
            "folds": 10,
        }
        X = np.concatenate(demos)
        scale = np.maximum(X.std(axis=0), 1e-2)
        for z, d in zip(seen["z"], demos, strict=True):
            assert_allclose(z, (d - X.mean(axis=0)) / scale)
        for c, d in zip(seen["demos"], demos, strict=True):
            assert_array_equal(c, d)
        assert gm.threshold == -4.5 and gm.calibration.loo_log_likelihoods.tolist() == [1, 2]
        # and what is given is passed on
        GoalModel.learn(
            demos,
            random_state=5,
            margin=1.5,
            rule="fence",
            contrast=0.7,
            n_states=[2, 3],
            n_restarts=4,
            covariance_type="full",
            reg_covar=0.2,
            folds=None,
            tol_per_observation=None,
            topology="left-right",
        )
        assert seen["bic"] == {
            "n_states": [2, 3],
            "n_restarts": 4,
            "random_state": 5,
            "covariance_type": "full",
            "reg_covar": 0.2,
            "tol_per_observation": None,
            "topology": "left-right",
        }
        assert seen["cal"] == {
            "margin": 1.5,
            "rule": "fence",
            "contrast": 0.7,
            "random_state": 5,
            "n_restarts": 4,
            "folds": None,
        }


# ------------------------------------------------------------- GoalModel scoring and files
def scoring_model(threshold=-5.0) -> GoalModel:
    """1 state (mean mu, variance v in standardised units) over features standardised by
    ``mean`` and ``scale``."""
    hmm = one_state_hmm([0.5, -1.0, 0.0], [0.5, 2.0, 1.5])
    return GoalModel(
        hmm=hmm,
        mean=np.array([10.0, 0.0, 1.0]),
        scale=np.array([2.0, 0.1, 4.0]),
        threshold=threshold,
    )


MU, VAR = np.array([0.5, -1.0, 0.0]), np.array([0.5, 2.0, 1.5])


def by_hand(Q, hidden=None):
    """log p(Q) under scoring_model(), by scipy; a hidden entry scores its expected
    log-density, -0.5 (log(2 pi v) + 1)."""
    z = (np.asarray(Q, float) - [10.0, 0.0, 1.0]) / [2.0, 0.1, 4.0]
    dens = norm.logpdf(z, MU, np.sqrt(VAR))
    if hidden is not None:
        hidden = np.asarray(hidden, bool)
        dens = np.where(hidden, -0.5 * (np.log(2 * np.pi * VAR) + 1.0), dens)
    return float(dens.sum())


class TestGoalModelScoring:
    def test_log_likelihood_is_the_standardised_gaussian_density(self):
        gm = scoring_model()
        Q = [[11, 0, 3], [9, -1, -2]]  # integers: converted
        assert gm.log_likelihood(Q) == pytest.approx(by_hand(Q), rel=1e-12)
        assert_allclose(gm.standardise(Q), [[0.5, 0.0, 0.5], [-0.5, -10.0, -0.75]])

    def test_hidden_entries_score_their_expected_log_density(self):
        gm = scoring_model()
        Q = np.array([[11.0, np.nan, 3.0], [9.0, -0.1, 7.0]])
        hidden = [[0, 1, 0], [0, 0, 1]]  # integers: converted to a mask
        # a hidden entry is integrated out whatever it holds (7.0 is not used)
        assert gm.log_likelihood(Q, hidden) == pytest.approx(by_hand(Q, hidden), rel=1e-12)
        assert gm.log_likelihood(Q, np.array(hidden, bool)) == gm.log_likelihood(Q, hidden)

    @pytest.mark.parametrize(
        "entry, value, hide",
        [
            ((0, 1), np.nan, False),  # not seen and not hidden: the perception failed
            ((0, 1), np.inf, False),
            ((0, 1), -np.inf, True),  # not a number even where hidden
        ],
    )
    def test_unseen_or_infinite_entries_are_impossible(self, entry, value, hide):
        gm = scoring_model()
        Q = np.array([[11.0, 0.0, 3.0], [9.0, -0.1, 7.0]])
        Q[entry] = value
        hidden = np.zeros(Q.shape, bool)
        hidden[entry] = hide
        assert gm.log_likelihood(Q, hidden) == -math.inf
        if not hide:
            assert gm.log_likelihood(Q) == -math.inf
        assert gm.monitor(Q, hidden) is False

    def test_nothing_seen_is_impossible_but_one_entry_seen_is_evidence(self):
        gm = scoring_model()
        Q = np.full((2, 3), np.nan)
        assert gm.log_likelihood(Q, np.ones((2, 3), bool)) == -math.inf
        Q[1, 0] = 11.0
        hidden = np.ones((2, 3), bool)
        hidden[1, 0] = False
        assert gm.log_likelihood(Q, hidden) == pytest.approx(by_hand(Q, hidden), rel=1e-12)

    def test_a_standardised_overflow_is_refused_by_the_hmm(self):
        """1e308 / 0.1 overflows to inf: not scored as a number (the HMM's check names it)."""
        gm = scoring_model()
        Q = np.array([[11.0, 1e308, 3.0]])
        with (
            np.errstate(over="ignore"),
            pytest.raises(ValueError, match=r"non-finite value inf at observation 0, feature 1"),
        ):
            gm.log_likelihood(Q)
        with (
            np.errstate(over="ignore"),
            pytest.raises(ValueError, match=r"non-finite value inf at observation 0, feature 1"),
        ):
            gm.log_likelihood(Q, np.zeros(Q.shape, bool))

    @pytest.mark.parametrize("shape", [(0, 3), (2, 2), (3,)])
    def test_a_wrong_shape_is_refused_with_the_expected_one(self, shape):
        with pytest.raises(ValueError) as excinfo:
            scoring_model().log_likelihood(np.zeros(shape))
        assert str(excinfo.value) == f"Q: expected shape (p >= 1, 3), got {shape}"

    def test_a_mask_of_another_shape_is_refused(self):
        with pytest.raises(ValueError) as excinfo:
            scoring_model().log_likelihood(np.zeros((2, 3)), np.zeros((2, 2), bool))
        assert str(excinfo.value) == "hidden: expected shape (2, 3) (that of Q), got (2, 2)"

    def test_monitor_accepts_strictly_above_the_threshold(self):
        Q = np.array([[11.0, 0.0, 3.0]])
        ll = by_hand(Q)
        gm = scoring_model()
        assert gm.monitor(Q, return_log_likelihood=True) == (True, pytest.approx(ll))
        exact = gm.log_likelihood(Q)
        assert gm.with_threshold(exact).monitor(Q) is False  # equal is not above
        assert gm.with_threshold(np.nextafter(exact, -np.inf)).monitor(Q) is True
        verdict = gm.with_threshold(ll + 1).monitor(Q)
        assert verdict is False  # a bool, not a tuple, by default

    def test_with_threshold_is_a_float_copy(self):
        gm = scoring_model()
        other = gm.with_threshold(-7)
        assert other.threshold == -7.0 and type(other.threshold) is float
        assert gm.threshold == -5.0 and other.hmm is gm.hmm


def calibrated(null=True) -> GoalModel:
    cal = Calibration(
        loo_log_likelihoods=np.array([-1.5, -2.25, -3.0]),
        margin=2.0,
        threshold=-6.5,
        rule="contrast",
        null_log_likelihoods=np.array([-20.0, -30.5, -40.0]) if null else None,
        contrast=0.4,
    )
    return GoalModel(
        hmm=scoring_model().hmm,
        mean=scoring_model().mean,
        scale=scoring_model().scale,
        threshold=-6.5,
        calibration=cal,
    )


class TestGoalModelFiles:
    def test_the_file_holds_every_number_of_the_model_and_its_calibration(self):
        d = json.loads(json.dumps(calibrated().to_dict()))
        assert d["format"] == "keyframe_lfd.GoalModel" and d["format_version"] == 1
        assert d["mean"] == [10.0, 0.0, 1.0] and d["scale"] == [2.0, 0.1, 4.0]
        assert d["threshold"] == -6.5
        assert d["calibration"] == {
            "loo_log_likelihoods": [-1.5, -2.25, -3.0],
            "margin": 2.0,
            "threshold": -6.5,
            "rule": "contrast",
            "null_log_likelihoods": [-20.0, -30.5, -40.0],
            "contrast": 0.4,
        }
        loaded = GoalModel.from_dict(d)
        cal = loaded.calibration
        assert_array_equal(cal.loo_log_likelihoods, [-1.5, -2.25, -3.0])
        assert_array_equal(cal.null_log_likelihoods, [-20.0, -30.5, -40.0])
        assert (cal.margin, cal.threshold, cal.rule, cal.contrast) == (2.0, -6.5, "contrast", 0.4)
        assert loaded.threshold == -6.5
        assert_array_equal(loaded.mean, [10.0, 0.0, 1.0])
        assert_array_equal(loaded.scale, [2.0, 0.1, 4.0])
        Q = np.array([[11.0, 0.0, 3.0]])
        assert loaded.log_likelihood(Q) == calibrated().log_likelihood(Q)

    def test_a_calibration_without_null_scores_round_trips(self, tmp_path):
        model = calibrated(null=False)
        assert model.to_dict()["calibration"]["null_log_likelihoods"] is None
        model.save(tmp_path / "g.json")
        assert GoalModel.load(tmp_path / "g.json").calibration.null_log_likelihoods is None

    def test_older_files_default_to_the_fence_rule_and_no_threshold(self):
        d = calibrated().to_dict()
        for key in ("rule", "null_log_likelihoods", "contrast"):
            del d["calibration"][key]  # written before the contrast rule
        cal = GoalModel.from_dict(d).calibration
        assert (cal.rule, cal.contrast, cal.null_log_likelihoods) == ("fence", 0.5, None)
        d["threshold"] = None
        d["calibration"] = None
        loaded = GoalModel.from_dict(d)
        assert loaded.threshold == -math.inf and loaded.calibration is None
        assert scoring_model().to_dict()["calibration"] is None


@pytest.mark.parametrize("cls", [ActionModel, GoalModel])
def test_a_file_of_another_format_or_version_is_refused(cls):
    name = f"keyframe_lfd.{cls.__name__}"
    cases = [
        (
            {"format": "keyframe_lfd.Other"},
            f"expected a {name} file, got format 'keyframe_lfd.Other'",
        ),
        ({}, f"expected a {name} file, got format None"),
        ({"format": name, "format_version": 2}, f"{name}: expected format_version 1, got 2"),
        ({"format": name}, f"{name}: expected format_version 1, got None"),
    ]
    for d, message in cases:
        with pytest.raises(ValueError) as excinfo:
            cls.from_dict(d)
        assert str(excinfo.value) == message


# ------------------------------------------------------------------------------ ActionModel
def pose_hmm() -> GaussianHMM:
    """Two states, one after the other: positions 0.1 m apart, quaternions not unit."""
    return GaussianHMM.from_params(
        [1.0, 0.0],
        [[0.0, 1.0], [0.5, 0.5]],
        [0.0, 1.0],
        [[0.0, 0.0, 0.1, 2.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0]],
        [[1e-4, 2e-4, 3e-4, 1e-2, 1e-2, 1e-2, 1e-2], [4e-4, 1e-4, 1e-4, 2e-2, 1e-2, 1e-2, 1e-2]],
    )


class TestActionModelDetails:
    def test_mean_keyframes_and_samples_are_projected_poses(self):
        model = ActionModel(hmm=pose_hmm())
        assert_array_equal(
            model.mean_keyframes(), [[0, 0, 0.1, 1, 0, 0, 0], [0.1, 0, 0.1, 0, 0, 0, 1]]
        )
        s = model.sample(rng=3)
        assert s.shape == (2, 7)
        assert_allclose(np.linalg.norm(s[:, 3:], axis=1), 1.0, rtol=1e-15)

    def test_sample_scales_the_covariance_and_defaults_to_one(self):
        """Same draws: scale 4 puts each position twice as far from its mean as scale 1."""
        model = ActionModel(hmm=pose_hmm())
        mu = pose_hmm().means_[:, :3]
        s1, s4, s_default = model.sample(1.0, rng=5), model.sample(4.0, rng=5), model.sample(rng=5)
        assert_allclose(s4[:, :3] - mu, 2.0 * (s1[:, :3] - mu), rtol=1e-12)
        assert_array_equal(s_default, s1)

    def test_coverage_is_the_sum_of_the_covariance_determinants(self):
        model = ActionModel(hmm=pose_hmm())
        v = np.array(
            [[1e-4, 2e-4, 3e-4, 1e-2, 1e-2, 1e-2, 1e-2], [4e-4, 1e-4, 1e-4, 2e-2, 1e-2, 1e-2, 1e-2]]
        )
        assert model.coverage() == pytest.approx(np.prod(v, axis=1).sum(), rel=1e-12)
        assert model.n_states == 2

    def test_min_path_length_is_saved_and_older_files_have_one(self):
        model = ActionModel(hmm=pose_hmm(), min_path_length=2)
        d = model.to_dict()
        assert d["min_path_length"] == 2 and d["format"] == "keyframe_lfd.ActionModel"
        assert d["format_version"] == 1 and d["layout"] == POSE.to_dict()
        assert ActionModel.from_dict(d).min_path_length == 2
        del d["min_path_length"]
        assert ActionModel.from_dict(d).min_path_length == 1

    def test_a_file_whose_hmm_does_not_fit_its_layout_is_refused(self):
        d = ActionModel(hmm=pose_hmm()).to_dict()
        d["layout"] = GRIPPER.to_dict()
        with pytest.raises(ValueError) as excinfo:
            ActionModel.from_dict(d)
        assert str(excinfo.value) == (
            "keyframe_lfd.ActionModel: the HMM has 7 columns, the layout "
            "['x', 'y', 'z', 'w_goal', 'gripper'] 5"
        )

    def test_learn_refuses_no_demonstrations_and_names_a_bad_one(self):
        with pytest.raises(ValueError) as excinfo:
            ActionModel.learn([])
        assert str(excinfo.value) == "action_demos: expected at least one demonstration, got none"
        good = np.zeros((3, 7)) + [0, 0, 0, 1, 0, 0, 0]
        with pytest.raises(ValueError, match=r"^action_demos\[1\]: expected poses of shape"):
            ActionModel.learn([good, np.zeros((3, 6))])
        with pytest.raises(ValueError, match=r"^action_demos\[0\]: expected keyframes of shape"):
            ActionModel.learn([good], layout=GRIPPER)

    def test_learn_passes_its_documented_defaults_on_and_aligns_the_demos(self, monkeypatch):
        seen = {}

        def fake_select(demos, **kw):
            seen["demos"], seen["kw"] = demos, kw
            return pose_hmm()

        monkeypatch.setattr(models, "select_by_bic", fake_select)
        q = np.array([0.0, 2.0, 0.0, 0.0])  # not unit; the second demo has it as -q
        d0 = np.array([[0.0, 0, 0, *q], [0.1, 0, 0, *q], [0.2, 0, 0, *q]])
        d1 = np.array([[0.0, 0, 0, *(-q)], [0.1, 0, 0, *q]])
        model = ActionModel.learn([d0, d1])
        assert seen["kw"] == {
            "n_states": range(1, 9),
            "n_restarts": 10,
            "random_state": 0,
            "covariance_type": "diag",
            "reg_covar": 1e-6,
            "tol_per_observation": 1e-4,
            "topology": "ergodic",
        }
        # fitted on unit quaternions of one hemisphere
        for fitted, d in zip(seen["demos"], (d0, d1), strict=True):
            assert_array_equal(fitted[:, :3], d[:, :3])
            assert_array_equal(fitted[:, 3:], np.tile([0.0, 1.0, 0.0, 0.0], (len(d), 1)))
        assert model.min_path_length == 2 and model.layout == POSE
        ActionModel.learn(
            [d0[:, [0, 1, 2, 0, 1]]],
            random_state=4,
            n_states=[2],
            n_restarts=3,
            covariance_type="full",
            reg_covar=1e-3,
            tol_per_observation=None,
            layout=GRIPPER,
            topology="left-right",
        )
        assert seen["kw"] == {
            "n_states": [2],
            "n_restarts": 3,
            "random_state": 4,
            "covariance_type": "full",
            "reg_covar": 1e-3,
            "tol_per_observation": None,
            "topology": "left-right",
        }

    @pytest.mark.parametrize(
        "layout, keyframes, frames, pattern",
        [
            (POSE, np.zeros((2, 6)), [0, 0, 0, 1, 0, 0, 0], r"^keyframes: expected poses"),
            (POSE, [[0, 0, 0, 1, 0, 0, 0]], [0, 0, 0, 1, 0, 0], r"^object_pose: "),
            (GRIPPER, np.zeros((2, 7)), np.eye(2, 7), r"^keyframes: expected keyframes"),
            (GRIPPER, np.zeros((2, 5)), [0, 0, 0, 1, 0, 0, 0], r"^object_pose: expected"),
        ],
    )
    def test_to_robot_frame_names_what_is_wrong(self, layout, keyframes, frames, pattern):
        with pytest.raises(ValueError, match=pattern):
            ActionModel.to_robot_frame(
                np.asarray(keyframes, float), np.asarray(frames, float), layout
            )

    def test_to_robot_frame_of_poses_rotates_and_translates(self):
        """By hand: the object turned a quarter-turn about z at (1, 2, 0)."""
        s = np.sqrt(0.5)
        obj = np.array([1.0, 2.0, 0.0, s, 0.0, 0.0, s])
        kf = np.array([[0.1, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]])
        robot = ActionModel.to_robot_frame(kf, obj)
        assert_allclose(robot, [[1.0, 2.1, 0.3, s, 0.0, 0.0, s]], atol=1e-15)


# ------------------------------------------------------------------------------ learn_models
def test_learn_models_passes_each_model_its_demonstrations_and_settings(monkeypatch):
    seen = {}

    def fake(kind):
        def learn(demos, **kw):
            seen[kind] = (demos, kw)
            return kind

        return learn

    monkeypatch.setattr(ActionModel, "learn", staticmethod(fake("action")))
    monkeypatch.setattr(GoalModel, "learn", staticmethod(fake("goal")))
    a, g = np.zeros((2, 7)), np.ones((3, 4))
    pairs = [SimpleNamespace(action_keyframes=a, goal_keyframes=g)] * 2
    assert learn_models(pairs) == ("action", "goal")
    assert seen["action"][1] == {
        "random_state": 0,
        "tol_per_observation": 1e-4,
        "layout": POSE,
        "topology": "ergodic",
    }
    assert seen["goal"][1] == {
        "random_state": 0,
        "threshold": None,
        "tol_per_observation": 1e-4,
        "topology": "ergodic",
    }
    assert [x is a for x in seen["action"][0]] == [True, True]
    assert [x is g for x in seen["goal"][0]] == [True, True]
    learn_models(
        pairs,
        random_state=3,
        threshold=-9.0,
        tol_per_observation=None,
        layout=GRIPPER,
        topology="left-right",
    )
    assert seen["action"][1] == {
        "random_state": 3,
        "tol_per_observation": None,
        "layout": GRIPPER,
        "topology": "left-right",
    }
    assert seen["goal"][1] == {
        "random_state": 3,
        "threshold": -9.0,
        "tol_per_observation": None,
        "topology": "left-right",
    }
    with pytest.raises(ValueError) as excinfo:
        learn_models([])
    assert str(excinfo.value) == "demos: expected at least one demonstration, got none"


def test_calibration_refuses_demonstrations_of_another_dimension():
    with pytest.raises(ValueError) as excinfo:
        one_state_goal_model().calibrate_threshold([np.zeros((2, 2)), np.zeros((2, 2))])
    assert str(excinfo.value) == "sequence 0: expected 3 features per observation, got 2"


def test_goal_observations_of_any_real_number_type_are_scored():
    """E.g. ``json.loads(..., parse_float=Decimal)``: converted to floats, same score."""
    from decimal import Decimal

    gm = scoring_model()
    Q = [[11.0, 0.25, 3.0], [9.5, -0.1, -2.0]]
    exact = [[Decimal(str(v)) for v in row] for row in Q]
    assert gm.log_likelihood(exact) == gm.log_likelihood(Q) == pytest.approx(by_hand(Q))
    assert_array_equal(gm.standardise(exact), gm.standardise(Q))
    assert gm.standardise(exact).dtype == np.float64


def test_a_sample_follows_the_executed_path_of_at_least_min_path_length_states():
    """State 1 is a prior and a terminal state: alone it is the most likely path (0.6), but a
    model learned from 2-keyframe demonstrations executes [0, 1] (0.4)."""
    hmm = GaussianHMM.from_params(
        [0.4, 0.6],
        [[0.0, 1.0], [1.0, 0.0]],
        [0.0, 1.0],
        [[0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]],
        np.full((2, 7), 1e-6),
    )
    assert hmm.most_likely_path() == [1]
    model = ActionModel(hmm=hmm, min_path_length=2)
    s = model.sample(1.0, rng=0)
    assert s.shape == (2, 7)
    assert_allclose(s[:, :3], [[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]], atol=1e-2)


def test_a_hand_written_goal_file_with_integers_loads_as_floats():
    d = calibrated().to_dict()
    d["mean"], d["scale"], d["threshold"] = [10, 0, 1], [2, 1, 4], -6
    d["calibration"].update(margin=2, threshold=-6, contrast=1)
    loaded = GoalModel.from_dict(json.loads(json.dumps(d)))
    assert loaded.mean.dtype == np.float64 and loaded.scale.dtype == np.float64
    assert_array_equal(loaded.mean, [10.0, 0.0, 1.0])
    assert_array_equal(loaded.scale, [2.0, 1.0, 4.0])
    cal = loaded.calibration
    values = (loaded.threshold, cal.margin, cal.threshold, cal.contrast)
    assert values == (-6.0, 2.0, -6.0, 1.0)
    assert all(type(v) is float for v in values)


class ScriptedHMM(GaussianHMM):
    """A held-out model whose scores are given: ``SCORES[i] = (loo_i, null_i)`` for the
    demonstration whose first entry is ``i`` (what the calibration does with them is then
    hand arithmetic)."""

    SCORES: dict[int, tuple[float, float]] = {}
    missing_rules: list[str] = []

    def fit(self, sequences, n_restarts=10):
        return self

    def log_likelihoods(self, sequences, missing="marginalise"):
        held, nothing = sequences
        assert_array_equal(nothing, np.repeat(held[:1], len(held), axis=0))
        type(self).missing_rules.append(missing)
        return np.array(self.SCORES[int(held[0, 0])])


def scripted_calibration(monkeypatch, loo, null, **kw):
    monkeypatch.setattr(models, "GaussianHMM", ScriptedHMM)
    monkeypatch.setattr(ScriptedHMM, "SCORES", dict(enumerate(zip(loo, null, strict=True))))
    monkeypatch.setattr(ScriptedHMM, "missing_rules", [])
    z = [np.array([[float(i), 0.0, 0.0], [float(i), 1.0, 0.0]]) for i in range(len(loo))]
    return one_state_goal_model().calibrate_threshold(z, **kw)


class TestCalibrationArithmetic:
    LOO = [-1.0, -2.0, -math.inf, -4.0, -5.0]
    NULL = [-10.0, -20.0, -30.0, -40.0, -math.inf]

    def test_the_contrast_rule_centres_on_the_finite_held_out_scores(self, monkeypatch):
        cal = scripted_calibration(monkeypatch, self.LOO, self.NULL)
        # median of the finite scores -3, of the null scores -30: 0.3 of the way is -11.1
        assert cal.threshold == pytest.approx(-3.0 - 0.3 * 27.0, rel=1e-12)
        assert cal.rule == "contrast"
        assert_array_equal(cal.loo_log_likelihoods, self.LOO)
        assert_array_equal(cal.null_log_likelihoods, self.NULL)
        # hidden entries are scored as the goal model scores them (expected log-density)
        assert ScriptedHMM.missing_rules == ["expected"] * 5

    def test_the_fence_uses_the_finite_held_out_scores(self, monkeypatch):
        cal = scripted_calibration(monkeypatch, self.LOO, self.NULL, rule="fence", margin=2.0)
        # |finite - (-3)| = 2, 1, 1, 2: MAD 1.5
        assert cal.threshold == pytest.approx(-3.0 - 2.0 * 1.4826 * 1.5, rel=1e-12)
        assert cal.rule == "fence"

    def test_a_zero_mad_uses_the_standard_deviation_of_the_finite_scores(self, monkeypatch):
        loo = [-2.0, -2.0, -2.0, -math.inf, -6.0, -10.0]
        cal = scripted_calibration(monkeypatch, loo, [-50.0] * 6, rule="fence", margin=1.0)
        assert cal.threshold == pytest.approx(-2.0 - np.std([-2.0, -2.0, -2.0, -6.0, -10.0]))

    def test_an_impossible_null_median_falls_back_to_the_fence(self, monkeypatch, caplog):
        null = [-math.inf, -math.inf, -math.inf, -1.0, -2.0]
        with caplog.at_level("WARNING", logger="keyframe_lfd.models"):
            cal = scripted_calibration(monkeypatch, self.LOO, null, margin=1.0)
        assert cal.rule == "fence"
        assert cal.threshold == pytest.approx(-3.0 - 1.4826 * 1.5, rel=1e-12)
        assert "(median -inf) are not less likely than the demonstrations (median -3.0)" in (
            caplog.text
        )

    @pytest.mark.parametrize("rule", ["contrast", "fence"])
    def test_no_possible_held_out_demonstration_gives_a_threshold_of_minus_infinity(
        self, monkeypatch, rule
    ):
        cal = scripted_calibration(monkeypatch, [-math.inf] * 3, [-1.0] * 3, rule=rule)
        assert cal.threshold == -math.inf and cal.rule == rule

    def test_one_possible_held_out_demonstration_is_the_centre(self, monkeypatch):
        loo = [-math.inf, -4.0, -math.inf]
        cal = scripted_calibration(monkeypatch, loo, [-10.0] * 3, contrast=0.5)
        assert cal.threshold == pytest.approx(-7.0) and cal.rule == "contrast"
