"""Tests of keyframe_lfd.models on synthetic skills whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.geometry import (
    quat_from_axis_angle,
    quat_multiply,
    rotation_distance,
    to_object_frame,
)
from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.models import ActionModel, GoalModel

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
