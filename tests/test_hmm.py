"""Tests of keyframe_lfd.hmm against independent computations (brute force, hmmlearn)."""

from __future__ import annotations

import itertools
import json
import warnings

import hmmlearn.hmm
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import linear_sum_assignment
from scipy.special import logsumexp
from scipy.stats import multivariate_normal, norm

from keyframe_lfd import _hmm_kernels as _kernels
from keyframe_lfd import hmm as hmm_module
from keyframe_lfd.hmm import GaussianHMM, check_sequences, select_by_bic


def random_model(rng, n=3, d=2, diag=False, uniform_end=False):
    start = rng.dirichlet(np.ones(n))
    trans = rng.dirichlet(np.ones(n), size=n)
    end = np.full(n, 1.0 / n) if uniform_end else rng.dirichlet(np.ones(n))
    means = rng.normal(0, 2, size=(n, d))
    if diag:
        covars = rng.uniform(0.3, 2.0, size=(n, d))
    else:
        a = rng.normal(size=(n, d, d))
        covars = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(d)
    return GaussianHMM.from_params(start, trans, end, means, covars)


def brute_force_loglik(model, seq):
    """log p(seq) by enumerating every state path, with start and end factors."""
    n = model.n_states
    logb = np.array(
        [
            [multivariate_normal(model.means_[i], model.covars_[i]).logpdf(x) for i in range(n)]
            for x in seq
        ]
    )
    terms = []
    for path in itertools.product(range(n), repeat=len(seq)):
        lp = np.log(model.startprob_[path[0]]) + logb[0, path[0]]
        for t in range(1, len(seq)):
            lp += np.log(model.transmat_[path[t - 1], path[t]]) + logb[t, path[t]]
        lp += np.log(model.endprob_[path[-1]])
        terms.append((lp, path))
    return terms


def left_to_right_data(rng, n_seq=10, length=5, noise=0.25):
    means = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    seqs = []
    for _ in range(n_seq):
        # a left-to-right chain 0 -> 1 -> 2 with self-loops, always ending in state 2
        states = np.sort(rng.choice(3, size=length))
        states[0], states[-1] = 0, 2
        states = np.sort(states)
        seqs.append(means[states] + noise * rng.standard_normal((length, 2)))
    return means, seqs


@pytest.mark.parametrize("diag", [False, True])
def test_forward_matches_brute_force(diag):
    rng = np.random.default_rng(1)
    model = random_model(rng, n=3, d=2, diag=diag)
    for T in (1, 2, 4):
        seq = rng.normal(0, 2, size=(T, 2))
        expected = logsumexp([lp for lp, _ in brute_force_loglik(model, seq)])
        assert_allclose(model.log_likelihood(seq), expected, rtol=1e-10)


def test_several_lengths_at_once_match_one_at_a_time():
    rng = np.random.default_rng(2)
    model = random_model(rng, n=3, d=2)
    seqs = [rng.normal(size=(T, 2)) for T in (1, 5, 3, 2)]
    together = model.log_likelihoods(seqs)
    alone = [model.log_likelihood(s) for s in seqs]
    assert_allclose(together, alone, rtol=1e-12)


def test_state_posteriors_of_the_e_step_match_brute_force():
    # the forward-backward pass behind Baum-Welch's E-step: P(s_t = i | seq) by enumeration
    rng = np.random.default_rng(3)
    model = random_model(rng, n=3, d=2)
    seq = rng.normal(0, 2, size=(4, 2))
    terms = brute_force_loglik(model, seq)
    lps = np.array([lp for lp, _ in terms])
    total = logsumexp(lps)
    marg = np.zeros((4, 3))
    for lp, path in terms:
        for t, s in enumerate(path):
            marg[t, s] += np.exp(lp - total)
    la, lb, ll, *_ = model._forward_backward([seq])
    assert_allclose(ll[0], total, rtol=1e-12)
    assert_allclose(np.exp(la[0] + lb[0] - ll[0]), marg, atol=1e-10)


def test_uniform_end_equals_hmmlearn_score_minus_log_n():
    rng = np.random.default_rng(4)
    ours = random_model(rng, n=4, d=3, uniform_end=True)
    theirs = hmmlearn.hmm.GaussianHMM(n_components=4, covariance_type="full")
    theirs.startprob_ = ours.startprob_
    theirs.transmat_ = ours.transmat_
    theirs.means_ = ours.means_
    theirs.covars_ = ours.covars_
    for T in (1, 3, 6):
        seq = rng.normal(size=(T, 3))
        assert_allclose(ours.log_likelihood(seq), theirs.score(seq) - np.log(4), rtol=1e-9)


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_baum_welch_never_decreases_likelihood(covariance_type):
    rng = np.random.default_rng(5)
    _, seqs = left_to_right_data(rng)
    model = GaussianHMM(3, covariance_type=covariance_type, n_iter=50, tol=0.0, random_state=0)
    model.fit(seqs, n_restarts=3)
    h = np.array(model.history_)
    assert len(h) > 2
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[:-1]))
    assert_allclose(model.log_likelihood_, model.score(seqs), rtol=1e-10)


def test_recovers_known_left_to_right_model_and_bic_picks_three():
    rng = np.random.default_rng(6)
    true_means, seqs = left_to_right_data(rng, n_seq=10, length=5)
    model = GaussianHMM(3, random_state=0).fit(seqs, n_restarts=10)
    cost = ((model.means_[:, None] - true_means[None]) ** 2).sum(-1)
    rows, cols = linear_sum_assignment(cost)
    # 50 points, noise 0.25 per axis: each mean within 0.3 (>3 standard errors)
    assert_allclose(model.means_[rows], true_means[cols], atol=0.3)
    # the fitted start and end concentrate on the true first and last states
    assert model.startprob_[rows[cols == 0][0]] > 0.95
    assert model.endprob_[rows[cols == 2][0]] > 0.95
    best = select_by_bic(seqs, n_states=range(1, 9), n_restarts=10, random_state=0)
    assert best.n_states == 3
    assert set(best.bic_scores_) == set(range(1, 9))


def test_select_by_bic_skips_unsupported_counts(caplog):
    seqs = [np.array([[0.0], [1.0]]), np.array([[0.1], [1.1]])]
    with caplog.at_level("INFO", logger="keyframe_lfd.hmm"):
        best = select_by_bic(seqs, n_states=range(1, 7), n_restarts=2)
    assert set(best.bic_scores_) == {1, 2, 3, 4}
    assert "skipping 5 states" in caplog.text


def test_high_dimensional_fit_stays_finite_and_positive_definite():
    rng = np.random.default_rng(7)
    centres = rng.normal(0, 3, size=(4, 71))
    seqs = [centres + 0.1 * rng.standard_normal((4, 71)) for _ in range(10)]
    model = GaussianHMM(4, reg_covar=1e-6, random_state=0).fit(seqs, n_restarts=3)
    assert np.all(np.isfinite(model.log_likelihoods(seqs)))
    for c in model.covars_:
        assert np.linalg.eigvalsh(c).min() > 0
    new = centres + 0.1 * rng.standard_normal((4, 71))
    assert np.isfinite(model.log_likelihood(new))


def test_most_likely_path_by_hand():
    # 0 -> 1 -> 3 has prob 0.9 * 0.6 * 0.5 * 0.9 = 0.243; 0 -> 2 -> 3 has 0.9 * 0.4 * 1.0 * 0.9 =
    # 0.324; 0 -> 3 directly is impossible; starting in 1 gives 0.1 * 0.5 * 0.9 = 0.045.
    start = np.array([0.9, 0.1, 0.0, 0.0])
    trans = np.array(
        [[0.0, 0.6, 0.4, 0.0], [0.0, 0.5, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
    )
    end = np.array([0.0, 0.1, 0.0, 0.9])
    model = GaussianHMM.from_params(start, trans, end, np.zeros((4, 1)), np.ones((4, 1)))
    # no self-loops: the heavy self-transition of state 1 is never taken
    assert model.most_likely_path() == [0, 2, 3]


def test_sample_scale_four_doubles_the_spread():
    rng = np.random.default_rng(8)
    model = random_model(rng, n=3, d=2)
    path = model.most_likely_path()
    s1 = np.stack([model.sample(1.0, rng) for _ in range(4000)])
    s4 = np.stack([model.sample(4.0, rng) for _ in range(4000)])
    assert s1.shape == (4000, len(path), 2)
    assert_allclose(s4.std(axis=0) / s1.std(axis=0), 2.0, rtol=0.08)
    assert_allclose(s1.mean(axis=0), model.mean_path(), atol=0.15)
    assert_allclose(model.mean_path(), model.means_[path])


def test_sample_is_reproducible_with_a_seed():
    model = random_model(np.random.default_rng(9))
    assert_array_equal(model.sample(1.5, rng=3), model.sample(1.5, rng=3))


def test_coverage_is_sum_of_determinants():
    model = random_model(np.random.default_rng(10), n=3, d=2, diag=True)
    by_hand = sum(np.prod(np.diag(c)) for c in model.covars_)
    assert_allclose(model.coverage(), by_hand, rtol=1e-12)


def test_free_parameter_count():
    rng = np.random.default_rng(11)
    _, seqs = left_to_right_data(rng)
    full = GaussianHMM(2, "full", random_state=0).fit(seqs, n_restarts=1)
    diag = GaussianHMM(2, "diag", random_state=0).fit(seqs, n_restarts=1)
    # start 1 + end 1 + transitions 2 + means 4 + covariances 2*3 (full) or 2*2 (diag)
    assert full.n_free_parameters() == 1 + 1 + 2 + 4 + 6
    assert diag.n_free_parameters() == 1 + 1 + 2 + 4 + 4
    n_obs = sum(len(s) for s in seqs)
    assert_allclose(full.bic(seqs), -2 * full.score(seqs) + 14 * np.log(n_obs))
    assert np.allclose(diag.covars_ - np.einsum("nii->ni", diag.covars_)[:, :, None] * np.eye(2), 0)


def test_save_load_round_trips_exactly(tmp_path):
    rng = np.random.default_rng(12)
    _, seqs = left_to_right_data(rng)
    model = GaussianHMM(3, random_state=0).fit(seqs, n_restarts=2)
    path = tmp_path / "m.json"
    model.save(path)
    loaded = GaussianHMM.load(path)
    for name in ("startprob_", "endprob_", "transmat_", "means_", "covars_"):
        assert_array_equal(getattr(loaded, name), getattr(model, name))
    assert loaded.log_likelihood(seqs[0]) == model.log_likelihood(seqs[0])
    assert json.loads(path.read_text())["format_version"] == 1
    assert not [p for p in tmp_path.iterdir() if p.name != "m.json"]  # no temporary left
    assert path.stat().st_mode & 0o044  # readable by others, like any file the user writes


def test_load_rejects_another_format_version(tmp_path):
    model = random_model(np.random.default_rng(13))
    d = model.to_dict()
    d["format_version"] = 99
    path = tmp_path / "m.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="format_version"):
        GaussianHMM.load(path)


def test_tolerance_per_observation_stops_earlier_on_more_data():
    rng = np.random.default_rng(5)
    centres = rng.normal(0, 3, size=(4, 5))
    seqs = [centres + 0.3 * rng.standard_normal((4, 5)) for _ in range(40)]
    absolute = GaussianHMM(6, covariance_type="diag", random_state=0).fit(seqs, 2)
    relative = GaussianHMM(6, covariance_type="diag", random_state=0, tol_per_observation=1e-4).fit(
        seqs, 2
    )
    assert relative.n_iter_ <= absolute.n_iter_
    diffs = np.abs(np.diff(relative.history_))
    if relative.converged_:
        assert diffs[-1] < 1e-4 * 160
    with pytest.raises(ValueError, match="tol_per_observation"):
        GaussianHMM(2, tol_per_observation=0.0)


def test_one_blas_thread_gives_the_same_products():
    """Baum-Welch runs BLAS on one thread: the same numbers as on all of them, for data of the
    size the experiments learn from (up to 100 observations)."""
    from keyframe_lfd.hmm import _one_blas_thread

    rng = np.random.default_rng(8)
    for n in (10, 50, 100):
        pts = rng.normal(size=(n, 71))
        w = rng.random(n)
        with _one_blas_thread():
            one = np.cov(pts, rowvar=False, bias=True), w @ pts, (pts * w[:, None]).T @ pts
        full = np.cov(pts, rowvar=False, bias=True), w @ pts, (pts * w[:, None]).T @ pts
        for a, b in zip(one, full, strict=True):
            assert_array_equal(a, b)


def test_lean_logsumexp_matches_scipy_with_minus_inf_rows():
    from keyframe_lfd.hmm import logsumexp as lean

    a = np.array([[[0.5, -np.inf, 2.0], [-np.inf, -np.inf, -np.inf], [-1e3, -1e3, 7.0]]] * 2)
    with np.errstate(divide="ignore"):
        for axis in (1, 2):
            assert_allclose(lean(a.copy(), axis), logsumexp(a, axis=axis), rtol=1e-15)
        assert np.isneginf(lean(a.copy(), 2)[0, 1])


def _fit_alone(model, seqs, rng):
    """One Baum-Welch restart on its own, in log space: initialisation, then E- and M-steps
    (:meth:`_forward_backward`, :meth:`_m_step`) to convergence."""
    X = np.concatenate(seqs)
    model._init_params(X, seqs, rng)
    history = []
    for _ in range(model.n_iter):
        la, lb, ll, logb, lengths, mask = model._forward_backward(seqs)
        history.append(float(ll.sum()))
        if len(history) > 1 and abs(history[-1] - history[-2]) < model.tol:
            break
        model._m_step(X, la, lb, ll, logb, lengths, mask)
    else:
        history.append(float(model._forward_backward(seqs)[2].sum()))
    return {k: getattr(model, k) for k in model._PARAMS}, history


def _restart_data():
    rng = np.random.default_rng(9)
    centres = rng.normal(0, 3, size=(9, 4))
    return [centres[:m] + 0.3 * rng.standard_normal((m, 4)) for m in rng.integers(5, 10, 8)]


@pytest.mark.parametrize("cov, n", [("full", 3), ("diag", 8), ("diag", 11)])
def test_restarts_in_step_equal_restarts_one_by_one(cov, n):
    """fit runs its restarts in step, with the restarts of other state counts (select_by_bic);
    each restart's numbers are its own alone, bit for bit."""
    seqs = _restart_data()
    model = GaussianHMM(n, covariance_type=cov, n_iter=15)
    batched = model._fit_restarts(seqs, [np.random.default_rng(s) for s in range(3)])
    others = [GaussianHMM(m, covariance_type=cov, n_iter=15) for m in (1, 2, 5)]
    jobs = [(o, np.random.default_rng(7)) for o in others] + [(model, np.random.default_rng(1))]
    mixed = hmm_module._baum_welch(jobs, seqs)[-1]
    for s, result in enumerate(batched):
        (alone,) = GaussianHMM(n, covariance_type=cov, n_iter=15)._fit_restarts(
            seqs, [np.random.default_rng(s)]
        )
        for k in (*model._PARAMS, "history_", "n_iter_", "converged_"):
            assert_array_equal(result[k], alone[k], err_msg=k)
            if s == 1:
                assert_array_equal(mixed[k], alone[k], err_msg=k)


@pytest.mark.parametrize("cov, n", [("full", 3), ("diag", 8)])
def test_restarts_follow_log_space_baum_welch(cov, n):
    """The rescaled E-step and the M-step from it follow log-space Baum-Welch
    (:meth:`_forward_backward`, :meth:`_m_step`) to rounding: the same iterations, the
    same likelihoods and parameters to 1e-9."""
    seqs = _restart_data()
    model = GaussianHMM(n, covariance_type=cov, n_iter=15)
    for s, result in enumerate(
        model._fit_restarts(seqs, [np.random.default_rng(s) for s in range(3)])
    ):
        params, history = _fit_alone(
            GaussianHMM(n, covariance_type=cov, n_iter=15), seqs, np.random.default_rng(s)
        )
        assert_allclose(result["history_"], history, rtol=1e-12)
        for k, v in params.items():
            assert_allclose(result[k], v, rtol=1e-9, atol=1e-12, err_msg=k)


def test_fit_is_reproducible():
    _, seqs = left_to_right_data(np.random.default_rng(14))
    a = GaussianHMM(3, random_state=5).fit(seqs, n_restarts=3)
    b = GaussianHMM(3, random_state=5).fit(seqs, n_restarts=3)
    assert_array_equal(a.means_, b.means_)


@pytest.mark.parametrize(
    "seqs, match",
    [
        ([], "at least one sequence"),
        ([np.zeros((0, 2))], "sequence 0 is empty"),
        ([np.zeros((3, 2)), np.zeros((3, 3))], "sequence 1: expected 2 features"),
        ([np.zeros((3, 2)), np.array([[0.0, 1.0], [np.nan, 0.0]])], "sequence 1 .* observation 1"),
        ([np.array([[0.0, np.inf]])], "non-finite"),
        ([np.zeros(3)], r"expected shape \(T, D\)"),
        (np.zeros((3, 2)), "list of sequences"),
    ],
)
def test_bad_sequences_raise(seqs, match):
    with pytest.raises(ValueError, match=match):
        check_sequences(seqs)


def test_more_states_than_observations_raises():
    with pytest.raises(ValueError, match="5 states need at least 5 observations, got 2"):
        GaussianHMM(5).fit([np.zeros((2, 1))])


def test_wrong_dimension_for_a_fitted_model_raises():
    model = random_model(np.random.default_rng(15), d=2)
    with pytest.raises(ValueError, match="expected 2 features"):
        model.log_likelihood(np.zeros((3, 4)))


def test_from_params_validates():
    ok = _two_state_params()
    GaussianHMM.from_params(**ok)
    with pytest.raises(ValueError, match="not positive definite"):
        GaussianHMM.from_params(**{**ok, "covars": np.stack([np.eye(2), -np.eye(2)])})
    with pytest.raises(ValueError, match="transmat: expected rows summing to 1"):
        GaussianHMM.from_params(**{**ok, "transmat": [[0.5, 0.6], [0.5, 0.5]]})
    with pytest.raises(ValueError, match="startprob: expected shape"):
        GaussianHMM.from_params(**{**ok, "startprob": [1.0]})
    with pytest.raises(ValueError, match="covars: expected shape"):
        GaussianHMM.from_params(**{**ok, "covars": np.zeros((2, 3, 3))})


def most_probable(model, candidates):
    """The candidate state sequence of highest start * transitions * end probability."""
    best, arg = -np.inf, None
    for path in candidates:
        with np.errstate(divide="ignore"):
            lp = np.log(model.startprob_[path[0]]) + np.log(model.endprob_[path[-1]])
            lp += sum(np.log(model.transmat_[a, b]) for a, b in itertools.pairwise(path))
        if lp > best:
            best, arg = lp, list(path)
    return arg


def brute_force_best_path(model, min_length):
    n = model.n_states
    lengths = range(min_length, n + 1)
    return most_probable(model, (p for L in lengths for p in itertools.permutations(range(n), L)))


def test_min_length_path_avoids_the_one_state_shortcut():
    # state 1 is both a prior and the terminal state (an optional first keyframe merged with the
    # final one): the one-state path [1] ties with the whole skill 0 -> 2 -> 3 -> 1
    start = np.array([0.5, 0.5, 0.0, 0.0])
    end = np.array([0.0, 1.0, 0.0, 0.0])
    trans = np.array(
        [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]]
    )
    model = GaussianHMM.from_params(start, trans, end, np.zeros((4, 1)), np.ones((4, 1)))
    assert model.most_likely_path() == [1]
    assert model.most_likely_path(min_length=4) == [0, 2, 3, 1]
    # no simple path has 9 states: the best walk cycles through the skill again
    assert model.most_likely_path(min_length=9) == brute_force_best_walk(model, 9, 12)
    assert len(model.most_likely_path(min_length=9)) == 9


def brute_force_best_walk(model, lo, hi):
    """The most probable walk (no self-loops) of lo..hi states, every one of them scored: the
    first best in order of length, then lexicographically (as :func:`most_probable` scans)."""
    n = model.n_states
    with np.errstate(divide="ignore"):
        log_start, log_end = np.log(model.startprob_), np.log(model.endprob_)
        log_a = np.log(model.transmat_)
    best, arg = -np.inf, None
    for L in range(lo, hi + 1):
        # walk k: its first state and, at each step, the j-th of the n - 1 other states (in
        # increasing order), read off the digits of k: lexicographic in the states
        k = np.arange(n * (n - 1) ** (L - 1))
        walks = np.empty((k.size, L), dtype=np.int64)
        for t in range(L - 1, 0, -1):
            k, walks[:, t] = np.divmod(k, n - 1)
        walks[:, 0] = k
        for t in range(1, L):
            walks[:, t] += walks[:, t] >= walks[:, t - 1]
        lp = log_start[walks[:, 0]] + log_end[walks[:, -1]]
        lp += log_a[walks[:, :-1], walks[:, 1:]].sum(axis=1)
        i = int(np.argmax(lp))
        if lp[i] > best:
            best, arg = lp[i], walks[i].tolist()
    return arg


def test_brute_force_best_walk_scores_every_walk():
    # the vectorised enumeration against the plain one, on walks short enough for both
    rng = np.random.default_rng(18)
    for _ in range(5):
        model = random_model(rng, n=4, d=1)
        plain = (
            w
            for L in range(2, 6)
            for w in itertools.product(range(4), repeat=L)
            if all(a != b for a, b in itertools.pairwise(w))
        )
        assert brute_force_best_walk(model, 2, 5) == most_probable(model, plain)


def test_merged_approach_and_retreat_closes_a_cycle_the_path_goes_round():
    # a pour whose approach and retreat were learned as one state (1, the only prior and the
    # only terminal state): 1 -> 3 -> 2 -> 0 -> 1. No simple path from a prior to a terminal
    # state has more than one state, so the demonstrations' 5 keyframes need the walk.
    start = np.array([0.0, 1.0, 0.0, 0.0])
    end = np.array([0.0, 1.0, 0.0, 0.0])
    trans = np.zeros((4, 4))
    trans[1, 3] = trans[3, 2] = trans[2, 0] = trans[0, 1] = 1.0
    model = GaussianHMM.from_params(start, trans, end, np.zeros((4, 1)), np.ones((4, 1)))
    assert model.most_likely_path() == [1]
    assert model.most_likely_path(min_length=5) == [1, 3, 2, 0, 1]
    assert model.most_likely_path(min_length=4) == [1, 3, 2, 0, 1]


def test_min_length_walk_matches_brute_force():
    rng = np.random.default_rng(17)
    for _ in range(10):
        model = random_model(rng, n=3, d=1)
        for L in (4, 5):  # longer than any simple path
            assert model.most_likely_path(min_length=L) == brute_force_best_walk(model, L, L + 2)


def test_min_length_path_matches_brute_force():
    rng = np.random.default_rng(16)
    for _ in range(20):
        model = random_model(rng, n=5, d=1)
        for L in (1, 2, 3, 5):
            expected = brute_force_best_path(model, L)
            assert model.most_likely_path(min_length=L) == expected


# ------------------------------------------------------------------------ missing entries
def brute_force_missing(model, seq, expected=False):
    """log p(seq) by enumeration, each emission the marginal density of the observed entries
    (scipy), plus with ``expected`` the conditional entropy term of the missing ones."""
    n = model.n_states
    logb = np.zeros((len(seq), n))
    for t, x in enumerate(seq):
        o = ~np.isnan(x)
        m = ~o
        for i in range(n):
            mu, cov = model.means_[i], model.covars_[i]
            if o.any():
                logb[t, i] = multivariate_normal(mu[o], cov[np.ix_(o, o)]).logpdf(x[o])
            if expected and m.any():
                cond = cov[np.ix_(m, m)]
                if o.any():
                    cross = cov[np.ix_(m, o)]
                    cond = cond - cross @ np.linalg.inv(cov[np.ix_(o, o)]) @ cross.T
                # E[log N(y; c, C)] for y ~ N(c, C) is minus the entropy of N(c, C)
                logb[t, i] -= multivariate_normal(np.zeros(m.sum()), cond).entropy()
    total = []
    for path in itertools.product(range(n), repeat=len(seq)):
        lp = np.log(model.startprob_[path[0]]) + logb[0, path[0]]
        for t in range(1, len(seq)):
            lp += np.log(model.transmat_[path[t - 1], path[t]]) + logb[t, path[t]]
        total.append(lp + np.log(model.endprob_[path[-1]]))
    return logsumexp(total)


@pytest.mark.parametrize("diag", [False, True])
@pytest.mark.parametrize("expected", [False, True])
def test_missing_entries_are_marginalised_as_brute_force(diag, expected):
    rng = np.random.default_rng(11)
    model = random_model(rng, n=3, d=3, diag=diag)
    seq = rng.normal(0, 2, size=(4, 3))
    seq[0, 1] = seq[2, [0, 2]] = np.nan  # entries of two rows
    seq[3] = np.nan  # a row with nothing observed
    missing = "expected" if expected else "marginalise"
    assert_allclose(
        model.log_likelihood(seq, missing=missing),
        brute_force_missing(model, seq, expected),
        rtol=1e-10,
    )


def test_a_row_with_nothing_observed_contributes_one():
    rng = np.random.default_rng(12)
    model = random_model(rng, n=3, d=2)
    seq = rng.normal(size=(3, 2))
    gap = seq.copy()
    gap[1] = np.nan
    # summing the middle row out leaves start, two transitions, two emissions and the end
    logb = lambda x: np.array(  # noqa: E731
        [multivariate_normal(model.means_[i], model.covars_[i]).logpdf(x) for i in range(3)]
    )
    A2 = model.transmat_ @ model.transmat_
    p = (model.startprob_ * np.exp(logb(seq[0]))) @ A2 @ (np.exp(logb(seq[2])) * model.endprob_)
    assert_allclose(model.log_likelihood(gap), np.log(p), rtol=1e-12)
    nothing = np.full((2, 2), np.nan)
    # nothing seen: the probability that a 2-long path starts and ends where the model allows
    both = model.startprob_ @ model.transmat_ @ model.endprob_
    assert_allclose(model.log_likelihood(nothing), np.log(both), rtol=1e-12)


def test_complete_rows_are_unchanged_by_the_missing_path():
    rng = np.random.default_rng(13)
    model = random_model(rng, n=3, d=3)
    seq = rng.normal(size=(4, 3))
    with_gap = seq.copy()
    with_gap[2, 0] = np.nan
    emissions = model._log_emission(with_gap)
    assert_allclose(emissions[[0, 1, 3]], model._log_emission(seq[[0, 1, 3]]), rtol=1e-12)


def test_fit_with_missing_entries_recovers_the_model():
    rng = np.random.default_rng(14)
    means, seqs = left_to_right_data(rng, n_seq=30, noise=0.25)
    holed = []
    for s in seqs:
        s = s.copy()
        s[rng.random(s.shape) < 0.25] = np.nan  # a quarter of the entries unseen
        holed.append(s)
    model = GaussianHMM(3, covariance_type="diag", random_state=0).fit(holed, n_restarts=3)
    order = linear_sum_assignment(((model.means_[:, None] - means[None]) ** 2).sum(-1))[1]
    assert_allclose(model.means_[np.argsort(order)], means, atol=0.2)
    assert np.all(np.isfinite(model.covars_)) and np.all(np.linalg.eigvalsh(model.covars_) > 0)
    # the fit scores the complete data almost as well as a fit on the complete data
    full = GaussianHMM(3, covariance_type="diag", random_state=0).fit(seqs, n_restarts=3)
    assert model.score(seqs) > full.score(seqs) - 0.05 * abs(full.score(seqs))
    assert np.all(np.diff(model.history_) > -1e-6)  # EM still climbs


def test_missing_entries_need_diag_to_fit_and_inf_is_refused():
    rng = np.random.default_rng(15)
    seqs = [rng.normal(size=(4, 2)) for _ in range(4)]
    seqs[0][1, 0] = np.nan
    with pytest.raises(ValueError, match="covariance_type='diag' only"):
        GaussianHMM(2, covariance_type="full").fit(seqs)
    seqs[1][0, 0] = np.inf
    with pytest.raises(ValueError, match="non-finite value inf"):
        GaussianHMM(2, covariance_type="diag").fit(seqs)
    model = random_model(rng, n=2, d=2)
    with pytest.raises(ValueError, match="missing: expected one of"):
        model.log_likelihood(np.full((2, 2), np.nan), missing="ignore")


# --------------------------------------------------------------- Baum-Welch: end probabilities
def test_end_probabilities_of_sequences_that_end_at_different_lengths_and_states():
    # 6 sequences 0 -> 1 (2 long) and 4 sequences 0 -> 1 -> 2 -> 2 (4 long), states far apart:
    # the last state is 1 for 60% of the sequences and 2 for 40%. Reading the state posteriors
    # of the padded last column instead of each sequence's own last keyframe gives 0% and 100%.
    rng = np.random.default_rng(20)
    means = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    paths = [[0, 1]] * 6 + [[0, 1, 2, 2]] * 4
    seqs = [means[p] + 0.1 * rng.standard_normal((len(p), 2)) for p in paths]
    model = GaussianHMM(3, covariance_type="diag", random_state=0).fit(seqs, n_restarts=3)
    order = np.argmin(((means[:, None] - model.means_[None]) ** 2).sum(-1), axis=1)
    assert sorted(order) == [0, 1, 2]
    assert_allclose(model.endprob_[order], [0.0, 0.6, 0.4], atol=1e-6)
    assert_allclose(model.startprob_[order], [1.0, 0.0, 0.0], atol=1e-6)
    # 0 -> 1 ten times; 1 -> 2 four times out of 10 visits that go on; 2 -> 2 four of four
    assert_allclose(model.transmat_[order[1], order[2]], 1.0, atol=1e-6)
    assert_allclose(model.transmat_[order[2], order[2]], 1.0, atol=1e-6)


def accumulate_posteriors(terms, T, n, first, last, trans):
    """The posterior of each state path (``terms``: (log p(path, seq), path) of every path)
    added into the first-state, last-state and transition counts; returns gamma (T, n)."""
    lps = np.array([lp for lp, _ in terms])
    post = np.exp(lps - logsumexp(lps))
    gamma = np.zeros((T, n))
    for w, (_, path) in zip(post, terms, strict=True):
        first[path[0]] += w
        last[path[-1]] += w
        for t, s in enumerate(path):
            gamma[t, s] += w
        for a, b in itertools.pairwise(path):
            trans[a, b] += w
    return gamma


def em_parameters(model, first, last, trans, n_seqs, means, covars):
    """The parameters of an EM step from its expected counts: start and end the mean first
    and last posteriors, each transition row normalised (a row never left keeps the model's)."""
    transmat = model.transmat_.copy()
    rows = trans.sum(axis=1)
    transmat[rows > 1e-12] = trans[rows > 1e-12] / rows[rows > 1e-12, None]
    return {
        "startprob_": first / n_seqs,
        "endprob_": last / n_seqs,
        "transmat_": transmat,
        "means_": means,
        "covars_": covars,
    }


def brute_force_em_step(model, seqs):
    """One Baum-Welch update by enumerating every state path of every sequence."""
    n, d = model.n_states, model.n_features
    first, last = np.zeros(n), np.zeros(n)
    trans = np.zeros((n, n))
    gammas = []
    for seq in seqs:
        terms = brute_force_loglik(model, seq)
        gammas.append(accumulate_posteriors(terms, len(seq), n, first, last, trans))
    G, X = np.concatenate(gammas), np.concatenate(seqs)
    weights = G.sum(axis=0)
    # the documented rule: a state with (numerically) no posterior mass keeps its parameters
    means, covars = model.means_.copy(), model.covars_.copy()
    for i in np.flatnonzero(weights >= 1e-10):
        means[i] = G[:, i] @ X / weights[i]
        diff = X - means[i]
        covars[i] = (G[:, i, None] * diff).T @ diff / weights[i]
        if model.covariance_type == "diag":
            covars[i] = np.diag(np.diag(covars[i]))
        covars[i] += model.reg_covar * np.eye(d)
    return em_parameters(model, first, last, trans, len(seqs), means, covars)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    lengths=st.lists(st.integers(1, 4), min_size=2, max_size=4),
    diag=st.booleans(),
)
def test_one_baum_welch_step_is_the_brute_force_em_step(seed, lengths, diag):
    assume(len(set(lengths)) > 1 and max(lengths) > 1)  # sequences of different lengths
    rng = np.random.default_rng(seed)
    model = random_model(rng, n=3, d=2, diag=diag)
    seqs = [model.sample(1.0, rng, path=rng.integers(3, size=T)) for T in lengths]
    expected = brute_force_em_step(model, seqs)
    model._m_step(np.concatenate(seqs), *model._forward_backward(seqs))  # the E-step's output
    for name, value in expected.items():
        assert_allclose(getattr(model, name), value, rtol=1e-7, atol=1e-10, err_msg=name)


# ------------------------------------------------------------------------- property tests
finite = st.floats(-6.0, 6.0, allow_nan=False, allow_infinity=False)


@st.composite
def stochastic(draw, shape):
    """Probabilities of the given shape (rows sum to 1), zeros allowed."""
    w = draw(hnp.arrays(float, shape, elements=st.floats(0.0, 1.0)))
    w = w.reshape(-1, shape[-1])
    for row in w:
        if row.sum() < 1e-3:
            row[draw(st.integers(0, shape[-1] - 1))] = 1.0
    w /= w.sum(axis=1, keepdims=True)
    return w.reshape(shape)


@st.composite
def hmms(draw, max_states=3, max_features=3):
    """A valid GaussianHMM: any probabilities, means and (full or diagonal) covariances."""
    n = draw(st.integers(1, max_states))
    d = draw(st.integers(1, max_features))
    means = draw(hnp.arrays(float, (n, d), elements=finite))
    if draw(st.booleans()):
        covars = draw(hnp.arrays(float, (n, d), elements=st.floats(0.05, 5.0)))
    else:
        a = draw(hnp.arrays(float, (n, d, d), elements=st.floats(-2.0, 2.0)))
        covars = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d)
    return GaussianHMM.from_params(
        draw(stochastic((n,))), draw(stochastic((n, n))), draw(stochastic((n,))), means, covars
    )


@settings(max_examples=60, deadline=None)
@given(model=hmms(), data=st.data())
def test_log_likelihood_is_brute_force_for_any_model(model, data):
    T = data.draw(st.integers(1, 4), label="T")
    seq = data.draw(hnp.arrays(float, (T, model.n_features), elements=finite), label="seq")
    missing = data.draw(st.booleans(), label="missing")  # NaN: missing, integrated out
    if missing:
        seq[data.draw(hnp.arrays(bool, seq.shape), label="gaps")] = np.nan
    with np.errstate(divide="ignore"):  # log 0 for a zero probability: -inf, as meant
        if missing:
            expected = brute_force_missing(model, seq)
        else:
            expected = logsumexp([lp for lp, _ in brute_force_loglik(model, seq)])
    got = model.log_likelihood(seq)
    if np.isneginf(expected):  # no path both allowed and able to end
        assert got == -np.inf
    else:
        assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


@st.composite
def training_sets(draw):
    d = draw(st.integers(1, 3))
    lengths = draw(st.lists(st.integers(1, 5), min_size=1, max_size=5))
    # wide or degenerate values: repeated points, a constant feature, 1e3 apart
    scale = draw(st.sampled_from([0.0, 1e-3, 1.0, 1e3]))
    elements = st.floats(-1.0, 1.0).map(lambda v: v * scale) | st.sampled_from([0.0, 1.0])
    return [draw(hnp.arrays(float, (T, d), elements=elements)) for T in lengths]


@settings(max_examples=60, deadline=None)
@given(seqs=training_sets(), data=st.data())
def test_fit_never_returns_nan_or_a_covariance_that_is_not_positive_definite(seqs, data):
    n_obs = sum(len(s) for s in seqs)
    n = data.draw(st.integers(1, min(3, n_obs)), label="n_states")
    covariance_type = data.draw(st.sampled_from(["full", "diag"]), label="covariance_type")
    if covariance_type == "diag" and data.draw(st.booleans(), label="missing"):
        for s in seqs:  # diagonal fits integrate missing entries out
            s[data.draw(hnp.arrays(bool, s.shape), label="gaps")] = np.nan
    model = GaussianHMM(n, covariance_type=covariance_type, n_iter=15, random_state=0)
    model.fit(seqs, n_restarts=2)
    for name in ("startprob_", "endprob_", "transmat_", "means_", "covars_"):
        assert np.all(np.isfinite(getattr(model, name))), name
    for p in (model.startprob_, model.endprob_, *model.transmat_):
        assert np.all(p >= 0) and abs(p.sum() - 1) < 1e-9
    assert_allclose(model.covars_, model.covars_.transpose(0, 2, 1))
    assert np.all(np.linalg.eigvalsh(model.covars_) > 0)
    np.linalg.cholesky(model.covars_)  # what sampling and scoring need
    assert np.isfinite(model.log_likelihood_)
    # atol: a sequence whose every entry is missing has log-likelihood 0, up to rounding
    assert_allclose(model.log_likelihood_, model.score(seqs), rtol=1e-9, atol=1e-9)


def bad_sequences(n_features):
    """Inputs that are not a list of (T, n_features) arrays of numbers without inf."""
    ok = hnp.arrays(float, st.tuples(st.integers(1, 3), st.just(n_features)), elements=finite)
    d = n_features
    return st.one_of(
        st.just([]),  # no sequences
        st.just([np.zeros((0, d))]),  # an empty one
        st.tuples(ok, st.integers(1, 3)).map(lambda t: [t[0], np.zeros((2, d + t[1]))]),  # D
        ok.map(lambda a: [a.ravel()]),  # 1-D
        ok.map(lambda a: [a[None]]),  # 3-D
        ok.map(lambda a: a),  # one array, not a list of them
        st.just([[[0.0] * d, [0.0] * (d + 1)]]),  # ragged rows
        st.tuples(ok, st.sampled_from([np.inf, -np.inf])).map(
            lambda t: [np.r_[t[0], [[t[1]] * d]]]
        ),
        st.just([[["a"] * d]]),  # not numbers
        st.just(3.5),  # not a list
    )


@settings(max_examples=60, deadline=None)
@given(model=hmms(max_states=2), data=st.data())
def test_bad_input_to_fit_and_log_likelihood_raises_value_error(model, data):
    seqs = data.draw(bad_sequences(model.n_features), label="sequences")
    with pytest.raises(ValueError):
        model.log_likelihoods(seqs)
    with pytest.raises(ValueError):
        GaussianHMM(1, covariance_type=data.draw(st.sampled_from(["full", "diag"]))).fit(seqs)
    with pytest.raises(ValueError):
        check_sequences(seqs, n_features=model.n_features, allow_missing=True)


@settings(max_examples=30, deadline=None)
@given(model=hmms(max_states=2), data=st.data())
def test_nan_is_missing_for_diag_fits_and_an_error_for_full_ones(model, data):
    d = model.n_features
    seq = data.draw(hnp.arrays(float, (3, d), elements=finite))
    seq[data.draw(st.integers(0, 2)), data.draw(st.integers(0, d - 1))] = np.nan
    # missing: integrated out, so the score is finite wherever the model has a path of length 3
    # (its probabilities may be zero: then -inf, never NaN)
    s, a, e = (x > 0 for x in (model.startprob_, model.transmat_, model.endprob_))
    has_path = bool(s.astype(int) @ a.astype(int) @ a.astype(int) @ e.astype(int) > 0)
    with np.errstate(divide="ignore"):
        ll = model.log_likelihood(seq)
    assert not np.isnan(ll)
    assert np.isfinite(ll) == has_path
    with pytest.raises(ValueError, match="covariance_type='diag' only"):
        GaussianHMM(1, covariance_type="full").fit([seq])
    fitted = GaussianHMM(1, covariance_type="diag").fit([seq], n_restarts=1)
    assert np.all(np.isfinite(fitted.means_)) and np.all(np.isfinite(fitted.covars_))
    # a feature seen in no row keeps its initial estimate, finite
    with pytest.raises(ValueError, match="non-finite value"):
        check_sequences([np.where(np.isnan(seq), np.inf, seq)], allow_missing=True)


# ---------------------------------------------------------------------- left-right topology
def _down_and_back_up(rng: np.random.Generator, n: int = 12) -> list[np.ndarray]:
    """A hand above a handle (0), down to it (1), back up to where it was (0), away (2): the
    visit twice of one place that an ergodic model learns as a loop."""
    places = np.array([[0.0, 0.10], [0.0, 0.0], [0.0, 0.10], [0.3, 0.10]])
    return [places + rng.normal(scale=0.005, size=places.shape) for _ in range(n)]


def test_left_right_keeps_its_transitions_upper_triangular():
    seqs = _down_and_back_up(np.random.default_rng(0))
    model = GaussianHMM(4, "diag", random_state=0, topology="left-right").fit(seqs, n_restarts=3)
    assert_array_equal(np.tril(model.transmat_, -1), 0.0)
    assert_allclose(model.transmat_.sum(axis=1), 1.0)


def test_left_right_learns_a_place_visited_twice_as_two_states_in_order():
    seqs = _down_and_back_up(np.random.default_rng(1))
    model = GaussianHMM(4, "diag", random_state=0, topology="left-right").fit(seqs, n_restarts=3)
    path = model.most_likely_path(min_length=4)
    assert path == [0, 1, 2, 3]
    assert_allclose(model.mean_path(path), [[0, 0.1], [0, 0], [0, 0.1], [0.3, 0.1]], atol=0.01)


def test_left_right_free_parameters_count_only_the_forward_transitions():
    seqs = _down_and_back_up(np.random.default_rng(2))
    lr = GaussianHMM(4, "diag", random_state=0, topology="left-right").fit(seqs, n_restarts=1)
    # start 3 + end 3 + transitions 4*3/2 + means 4*2 + variances 4*2
    assert lr.n_free_parameters() == 3 + 3 + 6 + 8 + 8
    n_obs = sum(len(s) for s in seqs)
    assert_allclose(lr.bic(seqs), -2 * lr.score(seqs) + 28 * np.log(n_obs))


def test_left_right_round_trips_and_bad_topology_raises(tmp_path):
    seqs = _down_and_back_up(np.random.default_rng(3))
    model = GaussianHMM(3, "diag", random_state=0, topology="left-right").fit(seqs, n_restarts=1)
    path = tmp_path / "m.json"
    model.save(path)
    again = GaussianHMM.load(path)
    assert again.topology == "left-right"
    assert_array_equal(again.transmat_, model.transmat_)
    with pytest.raises(ValueError, match="topology: expected one of"):
        GaussianHMM(3, topology="bakis")


def test_ergodic_is_the_default_and_unchanged_by_the_option():
    seqs = _down_and_back_up(np.random.default_rng(4))
    a = GaussianHMM(3, "diag", random_state=7).fit(seqs, n_restarts=2)
    b = GaussianHMM(3, "diag", random_state=7, topology="ergodic").fit(seqs, n_restarts=2)
    assert a.topology == "ergodic"
    assert_array_equal(a.transmat_, b.transmat_)
    assert_array_equal(a.means_, b.means_)


# ------------------------------------------------------------ sampling, paths, persistence
@pytest.mark.parametrize("diag", [False, True])
def test_a_draw_is_the_mean_plus_the_scaled_cholesky_factor_times_standard_normals(diag):
    """sample draws z ~ N(0, I) from the generator, one row per step of the path, and returns
    mu + sqrt(scale) L z with L the lower Cholesky factor of Sigma (here scipy's)."""
    from scipy.linalg import cholesky

    model = random_model(np.random.default_rng(21), n=3, d=3, diag=diag)
    path = [2, 0, 2, 1]
    z = np.random.default_rng(7).standard_normal((len(path), 3))
    expected = [
        model.means_[s] + np.sqrt(2.5) * cholesky(model.covars_[s], lower=True) @ z[t]
        for t, s in enumerate(path)
    ]
    assert_allclose(model.sample(2.5, rng=7, path=path), expected, rtol=1e-12, atol=1e-12)
    # the default scale is 1
    assert_array_equal(model.sample(rng=7, path=path), model.sample(1.0, rng=7, path=path))


@pytest.mark.parametrize("scale", [0.0, -1.0, float("inf"), float("nan")])
def test_a_scale_that_is_not_finite_and_positive_raises(scale):
    model = random_model(np.random.default_rng(22))
    with pytest.raises(ValueError) as excinfo:
        model.sample(scale, rng=0)
    assert str(excinfo.value) == f"scale: expected a finite value > 0, got {scale!r}"


@pytest.mark.parametrize("path", [[], [-1], [0, -1], [3], [0, 3]])
def test_a_path_outside_the_states_raises(path):
    model = random_model(np.random.default_rng(23), n=3)
    for draw in (model.sample, model.mean_path):
        with pytest.raises(ValueError) as excinfo:
            draw(path=path)
        assert str(excinfo.value) == "path: expected a non-empty list of states in [0, 3)"


def test_the_mean_path_follows_a_given_path():
    model = random_model(np.random.default_rng(23), n=3)
    path = [2, 0, 2]
    assert model.most_likely_path() != path
    expected = np.stack([model.means_[2], model.means_[0], model.means_[2]])
    assert_array_equal(model.mean_path(path), expected)


def test_repr_names_the_settings_and_whether_fitted():
    model = GaussianHMM(4, covariance_type="diag", reg_covar=0.01)
    assert repr(model) == (
        "GaussianHMM(n_states=4, covariance_type='diag', reg_covar=0.01, not fitted)"
    )
    fitted = random_model(np.random.default_rng(24), n=2)
    assert repr(fitted) == (
        "GaussianHMM(n_states=2, covariance_type='full', reg_covar=1e-06, fitted)"
    )


def test_the_free_parameter_count_is_an_integer_for_every_structure():
    # n = 3, D = 2: start 2 + end 2 + transitions 6 (left-right 3) + means 6 + covariances 9 / 6
    for covariance_type, topology, expected in [
        ("full", "ergodic", 25),
        ("full", "left-right", 22),
        ("diag", "ergodic", 22),
        ("diag", "left-right", 19),
    ]:
        model = random_model(np.random.default_rng(25), n=3, d=2, diag=covariance_type == "diag")
        model.topology = topology
        count = model.n_free_parameters()
        assert type(count) is int and count == expected, (covariance_type, topology)


def test_a_description_round_trips_the_settings_and_the_training_record():
    rng = np.random.default_rng(25)
    _, seqs = left_to_right_data(rng)
    model = GaussianHMM(
        2, "diag", reg_covar=1e-3, n_iter=1, tol=0.5, topology="left-right", random_state=0
    ).fit(seqs, n_restarts=1)
    d = model.to_dict()
    assert set(d) == {
        "format", "format_version", "n_states", "covariance_type", "reg_covar", "n_iter",
        "tol", "topology", "startprob", "endprob", "transmat", "means", "covars",
        "log_likelihood", "n_iter_run", "converged",
    }  # fmt: skip
    loaded = GaussianHMM.from_dict(json.loads(json.dumps(d)))
    assert (loaded.n_states, loaded.covariance_type, loaded.topology) == (2, "diag", "left-right")
    assert (loaded.reg_covar, loaded.n_iter, loaded.tol) == (1e-3, 1, 0.5)
    assert loaded.log_likelihood_ == model.log_likelihood_ == model.history_[-1]
    assert loaded.n_iter_ == model.n_iter_ == 1
    assert loaded.converged_ is False and model.converged_ is False
    assert loaded.history_ == []
    # what an older description leaves out: the defaults
    for key in ("topology", "log_likelihood", "n_iter_run", "converged"):
        del d[key]
    old = GaussianHMM.from_dict(d)
    assert old.topology == "ergodic"
    assert np.isnan(old.log_likelihood_)
    assert old.n_iter_ == 0 and type(old.n_iter_) is int
    assert old.converged_ is True
    assert np.isnan(GaussianHMM.from_dict({**d, "log_likelihood": None}).log_likelihood_)


def test_a_description_with_integer_lists_gives_float_parameters():
    d = random_model(np.random.default_rng(26), n=2, d=1).to_dict()
    d.update(
        startprob=[1, 0],
        endprob=[0, 1],
        transmat=[[0, 1], [0, 1]],
        means=[[0], [3]],
        covars=[[[1]], [[2]]],
    )
    model = GaussianHMM.from_dict(d)
    for name in model._PARAMS:
        assert getattr(model, name).dtype == np.float64, name
    # the only path is 0 -> 1: log N(0; 0, 1) + log N(3; 3, 2)
    expected = -0.5 * np.log(2 * np.pi) - 0.5 * np.log(2 * np.pi * 2)
    assert_allclose(model.log_likelihood(np.array([[0.0], [3.0]])), expected, rtol=1e-12)


def test_a_description_of_another_format_raises_naming_what_came():
    d = random_model(np.random.default_rng(27)).to_dict()
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_dict({**d, "format": "other"})
    assert str(excinfo.value) == (
        "expected a keyframe_lfd.GaussianHMM description, got format 'other'"
    )
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_dict({**d, "format_version": 99})
    assert str(excinfo.value) == "expected format_version 1, got 99"


# ------------------------------------------------------------------------ model selection
def _hmm_records(caplog):
    return [r.getMessage() for r in caplog.records if r.name == "keyframe_lfd.hmm"]


def test_select_by_bic_by_default_fits_ten_restarts_per_count_from_seed_zero():
    """select_by_bic(seqs, counts) is GaussianHMM(n, random_state=rng).fit(seqs, 10) for each
    count in turn, one generator default_rng(0) for all of them, keeping the lowest BIC."""
    _, seqs = left_to_right_data(np.random.default_rng(28), n_seq=4, length=4)
    best = select_by_bic(seqs, n_states=[1, 2])
    rng = np.random.default_rng(0)
    fits = {n: GaussianHMM(n, random_state=rng).fit(seqs, n_restarts=10) for n in (1, 2)}
    bics = {n: m.bic(seqs) for n, m in fits.items()}
    assert best.bic_scores_ == bics
    assert best.n_states == min(bics, key=bics.get)
    assert_array_equal(best.means_, fits[best.n_states].means_)
    # ten seeds per count were drawn from the generator, and nothing else
    gen = np.random.default_rng(3)
    select_by_bic(seqs, n_states=[1], random_state=gen)
    ref = np.random.default_rng(3)
    ref.integers(0, 2**63 - 1, size=10)
    assert gen.integers(2**62) == ref.integers(2**62)


def test_select_by_bic_passes_its_settings_and_logs_each_count(caplog):
    _, seqs = left_to_right_data(np.random.default_rng(29), n_seq=4, length=4)
    seqs[0][1, 0] = np.nan  # missing entries: accepted, the fits are diagonal
    with caplog.at_level("DEBUG", logger="keyframe_lfd.hmm"):
        best = select_by_bic(
            seqs, [4, 99, 1, 2], n_restarts=2, random_state=5, covariance_type="diag", n_iter=3
        )
    rng = np.random.default_rng(5)
    bics = {
        n: GaussianHMM(n, "diag", n_iter=3, random_state=rng).fit(seqs, n_restarts=2).bic(seqs)
        for n in (4, 1, 2)
    }
    assert best.bic_scores_ == bics
    assert best.covariance_type == "diag" and best.n_iter == 3
    assert _hmm_records(caplog) == [
        f"select_by_bic: 4 states, BIC {bics[4]:.3f}",
        "select_by_bic: skipping 99 states: only 16 observations",
        f"select_by_bic: 1 states, BIC {bics[1]:.3f}",
        f"select_by_bic: 2 states, BIC {bics[2]:.3f}",
    ]


def test_select_by_bic_with_no_count_that_fits_raises():
    with pytest.raises(ValueError) as excinfo:
        select_by_bic([np.zeros((2, 1))], n_states=[3, 4])
    assert str(excinfo.value) == "no state count in the range can be fitted with 2 observations"


def test_bic_counts_the_rows_with_missing_entries():
    rng = np.random.default_rng(30)
    model = random_model(rng, n=2, d=2, diag=True)
    seqs = [rng.normal(size=(3, 2)), rng.normal(size=(2, 2))]
    seqs[0][1, 0] = np.nan
    seqs[1][0] = np.nan
    # start 1 + end 1 + transitions 2 + means 4 + variances 4 = 12 parameters, 5 observations
    loglik = sum(brute_force_missing(model, s) for s in seqs)
    assert_allclose(model.bic(seqs), -2 * loglik + 12 * np.log(5), rtol=1e-10)


# ------------------------------------------------------------------------ scoring details
def test_the_missing_rule_reaches_every_scoring_path_and_marginalise_is_the_default():
    rng = np.random.default_rng(31)
    model = random_model(rng, n=3, d=3)
    seqs = [rng.normal(size=(3, 3)), rng.normal(size=(2, 3))]
    seqs[0][0, 1] = np.nan
    seqs[1][1] = np.nan
    for rule, expected in (("marginalise", False), ("expected", True)):
        want = [brute_force_missing(model, s, expected) for s in seqs]
        assert_allclose(model.log_likelihoods(seqs, missing=rule), want, rtol=1e-10)
        assert_allclose(model._forward_backward(seqs, missing=rule)[2], want, rtol=1e-10)
        assert_allclose(model._log_likelihood_checked(seqs[0], rule), want[0], rtol=1e-10)
    want = [brute_force_missing(model, s) for s in seqs]
    assert_allclose(model._forward_backward(seqs)[2], want, rtol=1e-10)
    assert_allclose(model._log_likelihood_checked(seqs[0]), want[0], rtol=1e-10)


def test_scoring_checks_the_dimension_against_the_model():
    """The model's dimension, not the first sequence's, is the one expected."""
    model = random_model(np.random.default_rng(32), d=2)
    for seqs in ([np.zeros((2, 3))], [np.zeros((2, 3)), np.zeros((2, 4))]):
        for score in (model.log_likelihoods, model.bic):
            with pytest.raises(ValueError) as excinfo:
                score(seqs)
            assert str(excinfo.value) == "sequence 0: expected 2 features per observation, got 3"


def test_a_diagonal_model_uses_only_the_diagonals_of_its_covariances():
    """from_params accepts full (n, D, D) matrices with covariance_type="diag": scoring (with
    and without missing entries) and sampling then use their diagonals only."""
    rng = np.random.default_rng(33)
    full = random_model(rng, n=2, d=3)
    assert np.abs(full.covars_[:, 0, 1]).min() > 0.01  # off-diagonal entries to ignore
    p = dict(startprob=full.startprob_, transmat=full.transmat_, endprob=full.endprob_)
    as_diag = GaussianHMM.from_params(
        **p, means=full.means_, covars=full.covars_, covariance_type="diag"
    )
    var = np.einsum("nii->ni", full.covars_)
    variances = GaussianHMM.from_params(**p, means=full.means_, covars=var)
    seq = rng.normal(size=(3, 3))
    holed = seq.copy()
    holed[1, 0] = np.nan
    for s in (seq, holed):
        for expected in (False, True):
            missing = "expected" if expected else "marginalise"
            assert_allclose(
                as_diag.log_likelihood(s, missing=missing),
                brute_force_missing(variances, s, expected),
                rtol=1e-10,
            )
    z = np.random.default_rng(1).standard_normal((2, 3))
    draw = as_diag.sample(rng=1, path=[1, 0])
    assert_allclose(draw, full.means_[[1, 0]] + np.sqrt(var[[1, 0]]) * z, rtol=1e-12)


def test_scoring_derives_the_emission_terms_once_per_set_of_read_only_parameters(monkeypatch):
    """The terms a score needs are kept while the parameters are the same read-only arrays;
    new arrays are derived again, and writable ones (changeable in place) every time."""
    rng = np.random.default_rng(34)
    model = random_model(rng, n=2, d=2)
    seq = rng.normal(size=(3, 2))
    calls = []
    derive = model._emission_terms
    monkeypatch.setattr(model, "_emission_terms", lambda: calls.append(1) or derive())

    def by_enumeration():
        return logsumexp([lp for lp, _ in brute_force_loglik(model, seq)])

    assert model.log_likelihood(seq) == model.log_likelihood(seq)
    assert len(calls) == 1
    for k in model._PARAMS:  # every parameter replaced, read-only as fit leaves them
        v = getattr(model, k).copy()
        if k == "means_":
            v += 1.0
        v.setflags(write=False)
        setattr(model, k, v)
    assert_allclose(model.log_likelihood(seq), by_enumeration(), rtol=1e-12)
    assert len(calls) == 2
    model.means_ = model.means_.copy()  # writable
    model.log_likelihood(seq)
    model.means_[0] += 1.0
    assert_allclose(model.log_likelihood(seq), by_enumeration(), rtol=1e-12)


# ------------------------------------------------------------------------ initialisation
def test_distinct_rows_are_counted_as_numbers():
    from keyframe_lfd.hmm import _n_distinct_rows

    assert _n_distinct_rows(np.array([[0.0, 1.0], [-0.0, 1.0]]), 5) == 1  # -0.0 == 0.0
    assert _n_distinct_rows(np.array([[0.0], [1e-17]]), 5) == 2
    assert _n_distinct_rows(np.array([[1.0], [2.0], [1.0]]), 5) == 2
    assert _n_distinct_rows(np.arange(6.0)[:, None], 4) == 4  # enough: the count stops


def test_kmeans_is_scipys_kmeans2_with_ten_lloyd_iterations():
    from scipy.cluster.vq import kmeans2

    from keyframe_lfd.hmm import _kmeans

    X = np.random.default_rng(2).uniform(size=(200, 1))  # Lloyd still moving at iteration 10
    ten, _ = kmeans2(X, 6, iter=10, minit="++", seed=np.random.default_rng(0))
    eleven, _ = kmeans2(X, 6, iter=11, minit="++", seed=np.random.default_rng(0))
    assert not np.array_equal(ten, eleven)
    assert_array_equal(_kmeans(X, 6, np.random.default_rng(0)), ten)


@pytest.mark.parametrize("n_iter", [1, 3, 10])
def test_lean_kmeans_is_scipys_kmeans2_on_varied_data(n_iter):
    """The lean k-means (its own k-means++ draws, scipy's kernels, no iterations once the
    labels repeat) against kmeans2 itself: the same centres, bit for bit, on data with fewer
    and more than 5 features (scipy's two distance kernels), repeated rows, ties and empty
    clusters."""
    from scipy.cluster.vq import kmeans2

    checked = 0
    for seed in range(60):
        rng = np.random.default_rng(seed)
        N, D, n = int(rng.integers(5, 120)), int(rng.integers(1, 10)), int(rng.integers(1, 9))
        X = rng.normal(size=(N, D)) * rng.uniform(0.01, 100, D)
        if seed % 3 == 0:
            X = np.round(X)  # ties
        if seed % 4 == 0:
            X = np.concatenate([X, X[:5]])  # repeated rows
        if len(np.unique(X, axis=0)) < n:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy's "One of the clusters is empty"
            want, _ = kmeans2(X, n, iter=n_iter, minit="++", seed=np.random.default_rng(seed))
        assert_array_equal(_kernels.kmeans(X, n, np.random.default_rng(seed), n_iter), want)
        checked += 1
    assert checked > 40


def test_scatter_is_numpys_biased_covariance_bit_for_bit():
    for seed in range(30):
        rng = np.random.default_rng(seed)
        m, d = int(rng.integers(2, 80)), int(rng.integers(1, 72))
        pts = rng.normal(size=(m, d)) * rng.uniform(1e-3, 1e3, d) + 100 * rng.normal(size=d)
        want = np.cov(pts, rowvar=False, bias=True).reshape(d, d)
        assert_array_equal(_kernels.scatter(pts.copy()), want)


def test_rescaling_with_state_counts_writes_the_padding_states_zeros():
    """Rescaled emissions with the state counts given (padding states written, not taken
    through exp) are those without, bit for bit, padded steps included."""
    for mask in (np.ones((4, 6), dtype=bool), np.arange(6)[None] < np.array([[6], [4], [6], [1]])):
        rng = np.random.default_rng(3)
        n = np.array([1, 1, 3, 8, 8, 2])
        logb = rng.normal(size=(6, 8, mask.sum())) * 30
        logb[np.arange(8)[None, :] >= n[:, None]] = -np.inf
        padded = None if mask.all() else mask
        b, shift = _kernels.rescaled_rows(logb, mask.sum(1), padded)
        b2, shift2 = _kernels.rescaled_rows(logb, mask.sum(1), padded, n_states=n)
        assert_array_equal(b2, b)
        assert_array_equal(shift2, shift)
        for r, k in enumerate(n):
            assert np.all(b[:, r, k:].transpose(0, 2, 1)[mask.T] == 0.0)
        assert np.all(b.transpose(1, 2, 0, 3)[:, :, ~mask.T] == 1.0)  # padded steps


def test_initialisation_fills_a_missing_entry_with_its_features_mean():
    """k-means starts from complete rows: a missing entry takes the mean of its feature over
    the rows that saw it, and a feature no row saw takes 0."""
    X = np.array([[1.0, np.nan, np.nan], [3.0, 4.0, np.nan], [np.nan, 8.0, np.nan]])
    model = GaussianHMM(1, "diag", reg_covar=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice"
        model._init_params(X, [X], np.random.default_rng(0))
    filled = np.array([[1.0, 6.0, 0.0], [3.0, 4.0, 0.0], [2.0, 8.0, 0.0]])
    assert_allclose(model.means_, [[2.0, 6.0, 0.0]], rtol=1e-12)
    # one state: half its own spread, half the global one (the same here), plus reg_covar
    v = filled.var(axis=0)
    assert_allclose(np.diag(model.covars_[0]), v + 1.5e-3, rtol=1e-12)


def test_left_right_initial_means_are_the_runs_means_jittered_by_a_tenth_of_the_spread():
    """Each sequence cut into n equal runs in time: state k starts at the mean of the k-th
    runs (the mean of all rows if no sequence has a k-th run) plus 0.1 * N(0, 1) times the
    feature's standard deviation, the normals drawn from the restart's generator."""
    rng = np.random.default_rng(35)
    seqs = [rng.normal(size=(4, 2)) for _ in range(2)]
    X = np.concatenate(seqs)
    model = GaussianHMM(2, "diag", topology="left-right")
    model._init_params(X, seqs, np.random.default_rng(3))
    runs = np.stack([X[[0, 1, 4, 5]].mean(axis=0), X[[2, 3, 6, 7]].mean(axis=0)])
    jitter = 0.1 * np.random.default_rng(3).normal(size=(2, 2)) * np.sqrt(X.var(axis=0) + 1e-6)
    assert_allclose(model.means_, runs + jitter, rtol=1e-12)
    # sequences of one keyframe: no second run, the second state starts at the mean of all rows
    short = [np.array([[0.0, 0.0]]), np.array([[2.0, 4.0]])]
    X = np.concatenate(short)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model._init_params(X, short, np.random.default_rng(4))
    jitter = 0.1 * np.random.default_rng(4).normal(size=(2, 2)) * np.sqrt(X.var(axis=0) + 1e-6)
    assert_allclose(model.means_, [[1.0, 2.0], [1.0, 2.0]] + jitter, rtol=1e-12)


# -------------------------------------------------------- Baum-Welch with missing entries
def brute_force_em_step_missing(model, seqs):
    """One Baum-Welch update of a diagonal model from incomplete rows by enumerating every
    state path: each feature's mean and variance weighted over the rows that saw it; a state
    without posterior mass, or a feature a state never saw, keeps its estimate."""
    n, d = model.n_states, model.n_features
    var0 = np.einsum("nii->ni", model.covars_)
    first, last, trans = np.zeros(n), np.zeros(n), np.zeros((n, n))
    gammas = []
    for seq in seqs:
        seen = ~np.isnan(seq)
        sd = np.sqrt(var0)
        logb = np.array(
            [
                [norm.logpdf(x[o], model.means_[i, o], sd[i, o]).sum() for i in range(n)]
                for x, o in zip(seq, seen, strict=True)
            ]
        )
        terms = []
        with np.errstate(divide="ignore"):
            for path in itertools.product(range(n), repeat=len(seq)):
                lp = np.log(model.startprob_[path[0]]) + np.log(model.endprob_[path[-1]])
                lp += sum(np.log(model.transmat_[a, b]) for a, b in itertools.pairwise(path))
                terms.append((lp + sum(logb[t, s] for t, s in enumerate(path)), path))
        gammas.append(accumulate_posteriors(terms, len(seq), n, first, last, trans))
    G, X = np.concatenate(gammas), np.concatenate(seqs)
    seen = ~np.isnan(X)
    means, var = model.means_.copy(), var0.copy()
    for i in range(n):
        if G[:, i].sum() < 1e-10:
            continue
        for f in range(d):
            w, x = G[seen[:, f], i], X[seen[:, f], f]
            if w.sum() > 1e-10:
                means[i, f] = w @ x / w.sum()
                var[i, f] = w @ (x - means[i, f]) ** 2 / w.sum() + model.reg_covar
    return em_parameters(
        model, first, last, trans, len(seqs), means, np.stack([np.diag(v) for v in var])
    )


@pytest.mark.parametrize("seed", range(4))
def test_one_baum_welch_step_from_incomplete_rows_is_the_brute_force_em_step(seed):
    """State 0 is unreachable (no start, no transition into it): it keeps its parameters,
    and the states after it are still updated; feature 2 is seen in no row: every state keeps
    its estimate of it. With five rows, the states' and features' masses are below 1."""
    rng = np.random.default_rng(40 + seed)
    start = np.r_[0.0, rng.dirichlet(np.ones(2))]
    trans = rng.dirichlet(np.ones(3), size=3)
    trans[:, 0] = 0.0
    trans /= trans.sum(axis=1, keepdims=True)
    model = GaussianHMM.from_params(
        start,
        trans,
        rng.dirichlet(np.ones(3)),
        rng.normal(0, 2, size=(3, 3)),
        rng.uniform(0.3, 2.0, size=(3, 3)),
        reg_covar=1e-3,
    )
    seqs = [rng.normal(0, 2, size=(3, 3)), rng.normal(0, 2, size=(2, 3))]
    seqs[0][1, 0] = seqs[1][0, 1] = np.nan
    for s in seqs:
        s[:, 2] = np.nan
    expected = brute_force_em_step_missing(model, seqs)
    model._m_step(np.concatenate(seqs), *model._forward_backward(seqs))
    for name, value in expected.items():
        assert_allclose(getattr(model, name), value, rtol=1e-9, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_ergodic_initialisation_is_kmeans_then_counts_of_the_hard_assignment(covariance_type):
    """Centres by scipy's k-means (k-means++, 10 Lloyd iterations), each row assigned to its
    nearest centre; a cluster of two or more rows starts at half its own biased covariance
    (its diagonal for "diag") plus half the global variances over n, a lone row at the global
    variances, both plus reg_covar; start, end and transitions count the assignment's first,
    last and consecutive states of each sequence, plus one."""
    from scipy.cluster.vq import kmeans2

    rng = np.random.default_rng(36)
    a, b, c = [0.0, 0.0], [10.0, 0.0], [0.0, 10.0]
    seqs = [
        np.array(p) + 0.5 * rng.standard_normal((len(p), 2)) for p in ([a, a, c, b], [a, b], [a, a])
    ]
    X, n, reg = np.concatenate(seqs), 3, 1e-3
    model = GaussianHMM(n, covariance_type, reg_covar=reg)
    model._init_params(X, seqs, np.random.default_rng(5))
    centres, _ = kmeans2(X, n, iter=10, minit="++", seed=np.random.default_rng(5))
    labels = np.array([np.argmin([np.sum((x - m) ** 2) for m in centres]) for x in X])
    assert sorted(np.bincount(labels, minlength=n)) == [1, 2, 5]
    global_var = X.var(axis=0) + reg
    covars = []
    for k in range(n):
        pts = X[labels == k]
        if len(pts) > 1:
            diff = pts - pts.mean(axis=0)
            cov = diff.T @ diff / len(pts)
            if covariance_type == "diag":
                cov = np.diag(np.diag(cov))
            cov = 0.5 * cov + 0.5 * np.diag(global_var) / n
        else:
            cov = np.diag(global_var)
        covars.append(cov + reg * np.eye(2))
    start, end, trans = np.ones(n), np.ones(n), np.ones((n, n))
    offset = 0
    for s in seqs:
        lab = labels[offset : offset + len(s)]
        offset += len(s)
        start[lab[0]] += 1
        end[lab[-1]] += 1
        for i, j in itertools.pairwise(lab):
            trans[i, j] += 1
    assert_allclose(model.means_, centres, rtol=1e-12)
    assert_allclose(model.covars_, covars, rtol=1e-12, atol=1e-15)
    assert_allclose(model.startprob_, start / start.sum(), rtol=1e-12)
    assert_allclose(model.endprob_, end / end.sum(), rtol=1e-12)
    assert_allclose(model.transmat_, trans / trans.sum(axis=1, keepdims=True), rtol=1e-12)


def test_select_by_bic_keeps_the_first_of_equally_good_candidates():
    """Two 2-state fits from different seeds reach the same optimum with the states in
    another order: the BICs are equal and the candidate fitted first is kept."""
    _, seqs = left_to_right_data(np.random.default_rng(1), n_seq=4, length=4)
    rng = np.random.default_rng(0)
    first = GaussianHMM(2, random_state=rng).fit(seqs, n_restarts=1)
    second = GaussianHMM(2, random_state=rng).fit(seqs, n_restarts=1)
    assert first.bic(seqs) == second.bic(seqs)
    assert not np.array_equal(first.means_, second.means_)
    best = select_by_bic(seqs, n_states=[2, 2], n_restarts=1)
    assert_array_equal(best.means_, first.means_)


# ------------------------------------------------------------------ Baum-Welch: restarts
def test_fit_keeps_the_first_most_likely_of_ten_restarts_seeded_from_random_state():
    """fit draws one seed per restart (by default 10), integers in [0, 2**63 - 1) from
    random_state, runs Baum-Welch from each, and keeps the most likely restart: the first one
    on a tie (here six restarts reach the same likelihood, the first and the last with their
    states in another order)."""
    _, seqs = left_to_right_data(np.random.default_rng(2), n_seq=4, length=4)
    gen = np.random.default_rng(0)
    model = GaussianHMM(2, random_state=gen).fit(seqs)
    seeds = np.random.default_rng(0).integers(0, 2**63 - 1, size=10)
    results = GaussianHMM(2)._fit_restarts(seqs, [np.random.default_rng(s) for s in seeds])
    lls = [r["log_likelihood_"] for r in results]
    tied = [i for i, ll in enumerate(lls) if ll == max(lls)]
    assert not np.array_equal(results[tied[0]]["means_"], results[tied[-1]]["means_"])
    for k in (*model._PARAMS, "history_", "n_iter_", "converged_"):
        assert_array_equal(getattr(model, k), results[tied[0]][k], err_msg=k)
    # ten seeds, and nothing else, were drawn from the generator
    ref = np.random.default_rng(0)
    ref.integers(0, 2**63 - 1, size=10)
    assert gen.integers(2**62) == ref.integers(2**62)


def test_a_restart_is_seeded_by_the_drawn_integer_itself():
    """A left-right restart jitters its initial means with normals of its own generator:
    one iteration from one restart shows which seed it had."""
    seqs = _down_and_back_up(np.random.default_rng(5))
    model = GaussianHMM(3, "diag", n_iter=1, random_state=11, topology="left-right")
    model.fit(seqs, n_restarts=1)
    (seed,) = np.random.default_rng(11).integers(0, 2**63 - 1, size=1)
    alone = GaussianHMM(3, "diag", n_iter=1, topology="left-right")
    (result,) = alone._fit_restarts(seqs, [np.random.default_rng(seed)])
    assert_array_equal(model.means_, result["means_"])
    (other,) = alone._fit_restarts(seqs, [np.random.default_rng(seed + 1)])
    assert not np.array_equal(model.means_, other["means_"])


def test_a_tolerance_above_any_improvement_stops_after_one_m_step():
    _, seqs = left_to_right_data(np.random.default_rng(1), n_seq=4, length=4)
    model = GaussianHMM(2, tol=1e9, random_state=0).fit(seqs, n_restarts=1)
    assert model.n_iter_ == 1 and len(model.history_) == 2
    assert model.converged_ is True


def test_with_zero_tolerance_an_unchanged_likelihood_is_not_convergence():
    """One state: the first M-step reaches the maximum and the likelihood stays the same bit
    for bit; an improvement of 0 is not below a tolerance of 0, so all iterations run."""
    _, seqs = left_to_right_data(np.random.default_rng(1), n_seq=4, length=4)
    model = GaussianHMM(1, tol=0.0, n_iter=4).fit(seqs, n_restarts=1)
    assert model.history_[1] == model.history_[2] == model.history_[3]
    assert model.n_iter_ == 4 and model.converged_ is False


def test_a_tolerance_per_observation_replaces_tol():
    _, seqs = left_to_right_data(np.random.default_rng(1), n_seq=4, length=4)
    n_obs = sum(len(s) for s in seqs)
    relative = GaussianHMM(2, tol=0.0, tol_per_observation=1e-3, random_state=0).fit(seqs, 1)
    absolute = GaussianHMM(2, tol=1e-3 * n_obs, random_state=0).fit(seqs, 1)
    assert relative.history_ == absolute.history_
    assert relative.converged_ and relative.n_iter_ < relative.n_iter


def test_fitting_with_zero_probabilities_and_padded_sequences_warns_nothing():
    """log 0 (a left-right model's zero transitions) is the intended -inf, and the padded
    steps of shorter sequences are masked out: no RuntimeWarning reaches the caller."""
    rng = np.random.default_rng(3)
    lengths = [4, 3, 4, 2, 4, 3, 4, 4, 4, 4, 3, 4]
    seqs = [s[:k] for s, k in zip(_down_and_back_up(rng), lengths, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for cov in ("diag", "full"):
            model = GaussianHMM(3, cov, topology="left-right", random_state=0).fit(seqs, 2)
            assert model.transmat_[2, 0] == 0.0


def test_fit_errors_say_what_was_expected_and_what_came():
    seqs = [np.array([[0.0, np.nan], [1.0, 2.0]])]
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM(1, "full").fit(seqs)
    assert str(excinfo.value) == (
        "missing (NaN) entries: Baum-Welch estimates them with covariance_type='diag' only; "
        "got covariance_type='full'"
    )
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM(1, "diag").fit(seqs, n_restarts=0)
    assert str(excinfo.value) == "n_restarts: expected >= 1, got 0"
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM(3).fit([np.zeros((1, 2)), np.zeros((1, 2))])
    assert str(excinfo.value) == "3 states need at least 3 observations, got 2 in 2 sequences"


# ---------------------------------------------------------------- parameters: validation
def _two_state_params(**change):
    ok = dict(
        startprob=[0.5, 0.5],
        transmat=[[0.5, 0.5], [0.5, 0.5]],
        endprob=[0.5, 0.5],
        means=np.zeros((2, 2)),
        covars=np.stack([np.eye(2)] * 2),
    )
    return {**ok, **change}


def test_probabilities_within_the_tolerance_are_renormalised_row_by_row():
    """Sums within 1e-6 + 1e-5 (np.allclose with atol=1e-6) of 1 are accepted, and each row
    is divided by its own sum."""
    start = np.array([0.5, 0.5 + 1.05e-5])
    trans = np.array([[0.3, 0.7 + 1.05e-5], [0.6, 0.4]])
    model = GaussianHMM.from_params(**_two_state_params(startprob=start, transmat=trans))
    assert_allclose(model.startprob_, start / start.sum(), rtol=1e-14)
    assert_allclose(model.transmat_, trans / trans.sum(axis=1)[:, None], rtol=1e-14)
    assert_allclose(model.transmat_.sum(axis=1), 1.0, rtol=1e-15)
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_params(**_two_state_params(startprob=[0.5, 0.5 + 2e-5]))
    assert str(excinfo.value) == (
        f"startprob: expected rows summing to 1, got sums {np.array([0.5, 0.5 + 2e-5]).sum()}"
    )


@pytest.mark.parametrize(
    "name, value",
    [
        ("startprob", [2, -1]),  # sums to 1, negative: integers shown as the floats checked
        ("endprob", [np.nan, 1.0]),
        ("transmat", [[0.5, 0.5], [np.inf, 0.0]]),
    ],
)
def test_probabilities_that_are_negative_or_not_finite_raise(name, value):
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_params(**_two_state_params(**{name: value}))
    shown = np.asarray(value, dtype=float)
    assert str(excinfo.value) == (
        f"{name}: expected finite non-negative probabilities, got {shown}"
    )


def test_a_slightly_asymmetric_covariance_raises():
    """Symmetric means within rtol 1e-8 (and atol 1e-12): an asymmetry of 1e-6 relative is not."""
    c = np.array([[1.0, 0.1], [0.1 * (1 + 1e-6), 1.0]])
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_params(**_two_state_params(covars=np.stack([np.eye(2), c])))
    assert str(excinfo.value) == "covars[1] is not symmetric"
    # and within atol 1e-12 for small entries: 5e-9 apart is not symmetric
    small = np.array([[1.0, 1e-3], [1e-3 + 5e-9, 1.0]])
    with pytest.raises(ValueError) as excinfo:
        GaussianHMM.from_params(**_two_state_params(covars=np.stack([small, np.eye(2)])))
    assert str(excinfo.value) == "covars[0] is not symmetric"
    c[1, 0] = 0.1 * (1 + 1e-9)
    GaussianHMM.from_params(**_two_state_params(covars=np.stack([np.eye(2), c])))


@pytest.mark.parametrize("diag", [False, True])
def test_one_baum_welch_step_with_an_unreachable_state_is_the_brute_force_em_step(diag):
    """State 0 has no start probability and no transition into it: no posterior mass. It
    keeps its parameters and the states after it are still updated."""
    rng = np.random.default_rng(50)
    start = np.r_[0.0, rng.dirichlet(np.ones(2))]
    trans = rng.dirichlet(np.ones(3), size=3)
    trans[:, 0] = 0.0
    trans /= trans.sum(axis=1, keepdims=True)
    covars = rng.uniform(0.3, 2.0, size=(3, 2))
    if not diag:
        a = rng.normal(size=(3, 2, 2))
        covars = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(2)
    means = rng.normal(0, 2, size=(3, 2))
    model = GaussianHMM.from_params(start, trans, rng.dirichlet(np.ones(3)), means, covars)
    seqs = [rng.normal(0, 2, size=(3, 2)), rng.normal(0, 2, size=(2, 2))]
    with np.errstate(divide="ignore"):  # log 0: the paths through state 0 have probability 0
        expected = brute_force_em_step(model, seqs)
    model._m_step(np.concatenate(seqs), *model._forward_backward(seqs))
    for name, value in expected.items():
        assert_allclose(getattr(model, name), value, rtol=1e-9, atol=1e-12, err_msg=name)
    assert_array_equal(model.means_[0], means[0])


# ------------------------------------------------------------------- messages and settings
def _message(call, *args, error=ValueError, **kwargs):
    with pytest.raises(error) as excinfo:
        call(*args, **kwargs)
    return str(excinfo.value)


def test_bad_sequences_raise_naming_the_sequence_and_what_was_expected():
    ragged = [[0.0, 1.0], [2.0]]
    try:
        np.asarray(ragged, dtype=float)
    except ValueError as exc:
        why = str(exc)
    nan = np.array([[0.0, 1.0], [2.0, np.nan]])
    cases = [
        (np.zeros((3, 2)), "expected a list of sequences, each of shape (T_i, D); got one array "
         "of shape (3, 2) (wrap a single sequence in a list)"),
        (3.5, "expected a list of sequences, each of shape (T_i, D); got float"),
        ([], "expected at least one sequence, got none"),
        ([np.zeros((1, 2)), ragged], f"sequence 1: expected an array of numbers of shape (T, D), "
         f"got {why}"),
        ([np.zeros(3)], "sequence 0: expected shape (T, D), got shape (3,)"),
        ([np.zeros((1, 2)), np.zeros((0, 2))], "sequence 1 is empty: expected at least 1 "
         "observation"),
        ([np.zeros((3, 2)), np.zeros((3, 3))], "sequence 1: expected 2 features per "
         "observation, got 3"),
        ([np.zeros((3, 2)), nan], "sequence 1 has a non-finite value nan at observation 1, "
         "feature 1"),
    ]  # fmt: skip
    for seqs, message in cases:
        assert _message(check_sequences, seqs) == message
    assert _message(check_sequences, [np.zeros((2, 3))], 2) == (
        "sequence 0: expected 2 features per observation, got 3"
    )
    inf = np.array([[0.0, np.nan], [-np.inf, 0.0]])
    assert _message(check_sequences, [inf], allow_missing=True) == (
        "sequence 0 has a non-finite value -inf at observation 1, feature 0"
    )
    (out,) = check_sequences([nan], allow_missing=True)
    assert_array_equal(out, nan)
    (ints,) = check_sequences([[[1, 2], [3, 4]]])
    assert ints.dtype == np.float64 and ints.tolist() == [[1.0, 2.0], [3.0, 4.0]]


def test_bad_settings_raise_saying_what_was_expected():
    cases = [
        (dict(n_states=0), "n_states: expected a positive integer, got 0"),
        (dict(n_states=2.5), "n_states: expected a positive integer, got 2.5"),
        (
            dict(covariance_type="spherical"),
            "covariance_type: expected one of ('full', 'diag'), got 'spherical'",
        ),
        (dict(reg_covar=-1e-3), "reg_covar: expected a finite value >= 0, got -0.001"),
        (dict(reg_covar=float("inf")), "reg_covar: expected a finite value >= 0, got inf"),
        (dict(reg_covar=float("nan")), "reg_covar: expected a finite value >= 0, got nan"),
        (dict(n_iter=0), "n_iter: expected >= 1, got 0"),
        (dict(tol_per_observation=0.0), "tol_per_observation: expected > 0 or None, got 0.0"),
        (dict(tol_per_observation=-1), "tol_per_observation: expected > 0 or None, got -1"),
        (
            dict(topology="bakis"),
            "topology: expected one of ('ergodic', 'left-right'), got 'bakis'",
        ),
    ]
    for kwargs, message in cases:
        assert _message(GaussianHMM, **kwargs) == message, kwargs


def test_settings_are_kept_as_numbers_of_their_kind():
    model = GaussianHMM(np.int64(2), "diag", reg_covar=0, n_iter=1, tol=1, random_state=7)
    assert type(model.n_states) is int and model.n_states == 2
    assert type(model.reg_covar) is float and model.reg_covar == 0.0
    assert type(model.n_iter) is int and model.n_iter == 1
    assert type(model.tol) is float and model.tol == 1.0
    assert model.random_state == 7 and model.tol_per_observation is None
    assert model.topology == "ergodic" and model.covariance_type == "diag"
    default = GaussianHMM()
    assert (default.n_states, default.covariance_type, default.reg_covar) == (3, "full", 1e-6)
    assert (default.n_iter, default.tol, default.random_state) == (100, 1e-4, None)
    assert GaussianHMM(1, tol_per_observation=1e-3).tol_per_observation == 1e-3


def test_bad_parameters_raise_saying_what_was_expected():
    p = _two_state_params
    cases = [
        (p(means=np.zeros(2)), "means: expected shape (n, D), got (2,)"),
        (p(means=[[0.0, np.nan], [0.0, 0.0]]), "means: expected finite values"),
        (
            p(covars=[[1.0, 1.0], [1.0, 0.0]]),
            "covars: diagonal variances must be > 0 (positive definite)",
        ),
        (
            p(covars=np.zeros((2, 3, 3))),
            "covars: expected shape (2, 2, 2) or (2, 2), got (2, 3, 3)",
        ),
        (
            p(covars=np.stack([np.eye(2), np.diag([1.0, -0.5])])),
            "covars[1] is not positive definite (smallest eigenvalue -0.5)",
        ),
        (p(startprob=[1.0]), "startprob: expected shape (2,), got (1,)"),
        (p(endprob=[[0.5, 0.5]]), "endprob: expected shape (2,), got (1, 2)"),
        (p(transmat=[0.5, 0.5]), "transmat: expected shape (2, 2), got (2,)"),
    ]
    for kwargs, message in cases:
        assert _message(GaussianHMM.from_params, **kwargs) == message, message


def test_a_built_model_holds_read_only_copies_and_an_empty_training_record():
    params = _two_state_params(means=np.array([[1.0, 2.0], [3.0, 4.0]]))
    model = GaussianHMM.from_params(**params, reg_covar=0.5)
    assert model.covariance_type == "full" and model.reg_covar == 0.5
    assert model.n_states == 2 and model.n_features == 2
    params["means"][0, 0] = 9.0  # the caller's array is not the model's
    assert model.means_[0, 0] == 1.0
    for k in model._PARAMS:
        assert not getattr(model, k).flags.writeable, k
    assert np.isnan(model.log_likelihood_) and model.n_iter_ == 0
    assert model.converged_ is True and model.history_ == []
    diag = GaussianHMM.from_params(**_two_state_params(covars=[[1.0, 2.0], [3.0, 4.0]]))
    assert diag.covariance_type == "diag"
    assert_array_equal(diag.covars_, [np.diag([1.0, 2.0]), np.diag([3.0, 4.0])])
    full_as_diag = GaussianHMM.from_params(**_two_state_params(), covariance_type="diag")
    assert full_as_diag.covariance_type == "diag"
    # integer parameters are taken as the floats they stand for
    for covars in ([[1, 2], [3, 4]], [np.eye(2, dtype=int)] * 2):
        ints = GaussianHMM.from_params([1, 0], [[0, 1], [0, 1]], [0, 1], [[0, 1], [2, 3]], covars)
        for k in ints._PARAMS:
            assert getattr(ints, k).dtype == np.float64, k


def test_an_unfitted_model_says_so():
    model = GaussianHMM(2)
    message = "this GaussianHMM is not fitted yet: call fit() or from_params()"
    for call in (
        lambda: model.n_features,
        lambda: model.log_likelihood(np.zeros((1, 1))),
        lambda: model.log_likelihoods([np.zeros((1, 1))]),
        model.most_likely_path,
        model.sample,
        model.mean_path,
        model.coverage,
        model.to_dict,
    ):
        assert _message(call, error=RuntimeError) == message


def test_scoring_a_model_with_zero_probabilities_warns_nothing():
    """log 0 is the intended -inf when scoring too, for one sequence or several of different
    lengths, and a single sequence takes the missing rule like several."""
    rng = np.random.default_rng(60)
    model = GaussianHMM.from_params(
        [1.0, 0.0, 0.0],
        [[0.0, 1.0, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]],
        [0.0, 0.0, 1.0],
        rng.normal(size=(3, 2)),
        rng.uniform(0.5, 2.0, size=(3, 2)),
    )
    seqs = [rng.normal(size=(3, 2)), rng.normal(size=(5, 2))]
    seqs[1][2, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = model.log_likelihood(seqs[0])
        several = model.log_likelihoods(seqs)
        model._forward_backward(seqs)
        model._forward_backward(seqs[:1])
    with np.errstate(divide="ignore"):
        assert_allclose(one, logsumexp([lp for lp, _ in brute_force_loglik(model, seqs[0])]))
        assert_allclose(several, [brute_force_missing(model, s) for s in seqs], rtol=1e-10)
        for rule, expected in (("marginalise", False), ("expected", True)):
            want = brute_force_missing(model, seqs[1], expected)
            assert_allclose(model.log_likelihoods(seqs[1:], missing=rule), [want], rtol=1e-10)
            assert_allclose(model._forward_backward(seqs[1:], rule)[2], [want], rtol=1e-10)
    assert np.isneginf(model.log_likelihood(seqs[0][:1]))  # one step: 0 is not an end


# ------------------------------------------------------------------ Baum-Welch: the kernels
def _padded_problem(rng, R=3, S=4, T=6, n=3, scale=20.0):
    lengths = np.array([T, T - 2, T, 1])[:S]
    mask = np.arange(T)[None] < lengths[:, None]
    logb = np.where(mask[..., None], rng.normal(size=(R, S, T, n)) * scale, 0.0)
    start, end = rng.dirichlet(np.ones(n), R), rng.dirichlet(np.ones(n), R)
    trans = rng.dirichlet(np.ones(n), (R, n))
    return logb, start, trans, end, mask


def _time_major(logb, mask):
    """The real steps' log emissions (R, n, N) of ``logb`` (R, S, T, n), time step after time
    step, as the kernels take their rows."""
    return logb.transpose(0, 2, 1, 3)[:, mask.T].transpose(0, 2, 1)


def _scaled(logb, start, trans, end, mask, P=8):
    """The kernel's inputs padded to P states, as Baum-Welch builds them."""
    R, S, T, n = logb.shape
    rows = np.full((R, P, mask.sum()), -np.inf)
    rows[:, :n] = _time_major(logb, mask)
    b, shift = _kernels.rescaled_rows(rows, mask.sum(1), None if mask.all() else mask)
    pad = np.zeros((R, P))
    pad_t = np.zeros((R, P, P))
    pad_t[:, :n, :n] = trans
    s, e = pad.copy(), pad.copy()
    s[:, :n], e[:, :n] = start, end
    return _kernels.scaled_posteriors(b, shift, s, pad_t, e, None if mask.all() else mask)


def test_rescaled_posteriors_equal_the_log_space_ones():
    """The rescaled forward-backward pass (padded states and steps) against the log-space
    recursions: log-likelihoods, state and transition posteriors to 1e-12."""
    logb, start, trans, end, mask = _padded_problem(np.random.default_rng(1))
    gamma, xi_sum, ll, ok = _scaled(logb, start, trans, end, mask)
    assert ok.all()
    n = logb.shape[-1]
    for r in range(len(logb)):
        la, ll0 = hmm_module._forward_pass(
            np.log(start[r]), np.log(trans[r]), np.log(end[r]), logb[r], mask
        )
        lb = hmm_module._backward_pass(np.log(trans[r]), np.log(end[r]), logb[r], mask)
        g, first, last, xi = _kernels.log_posteriors(la, lb, ll0, logb[r], np.log(trans[r]), mask)
        assert_allclose(ll[r], ll0, rtol=1e-13)
        assert_allclose(gamma[r].transpose(2, 1, 0)[mask][:, :n], g, atol=1e-12)
        assert_allclose(xi_sum[r, :n, :n], xi, atol=1e-12)
        assert np.all(xi_sum[r, n:] == 0) and np.all(gamma[r, n:] == 0)


def test_rescaled_posteriors_match_brute_force_enumeration():
    """One sequence, every state path enumerated: its likelihood and state posteriors."""
    rng = np.random.default_rng(4)
    logb, start, trans, end, _ = _padded_problem(rng, R=1, S=1, T=4, n=2, scale=3.0)
    gamma, _, ll, ok = _scaled(logb, start, trans, end, np.ones((1, 4), dtype=bool))
    paths = list(itertools.product(range(2), repeat=4))
    lps = np.array(
        [
            np.log(start[0, p[0]] * end[0, p[-1]])
            + sum(np.log(trans[0, a, b]) for a, b in itertools.pairwise(p))
            + sum(logb[0, 0, t, s] for t, s in enumerate(p))
            for p in paths
        ]
    )
    assert ok.all()
    assert_allclose(ll[0, 0], logsumexp(lps), rtol=1e-13)
    post = np.exp(lps - logsumexp(lps))
    for t in range(4):
        want = [post[[p[t] == s for p in paths]].sum() for s in range(2)]
        assert_allclose(gamma[0, :2, t, 0], want, atol=1e-13)


def test_lost_rescaled_numbers_fall_back_to_log_space():
    """A step no reachable state can emit (to double precision) is flagged, and Baum-Welch
    runs that restart's E-step in log space: the same fit as log-space Baum-Welch."""
    logb, start, trans, end, mask = _padded_problem(np.random.default_rng(2))
    trans[0] = np.eye(3)  # restart 0 can never leave its start state
    logb[0, 0, 2] = [-1e4, 0.0, 0.0]
    start[0] = [1.0, 0.0, 0.0]
    *_, ok = _scaled(logb, start, trans, end, mask)
    assert not ok[0] and ok[1:].all()
    # a left-right model whose last state is out of reach of the first observations' states
    seqs = [np.array([[0.0], [0.0], [50.0]]), np.array([[0.0], [50.0], [50.0]])]
    model = GaussianHMM(2, "diag", reg_covar=1e-6, n_iter=5, topology="left-right")
    (result,) = model._fit_restarts(seqs, [np.random.default_rng(0)])
    params, history = _fit_alone(
        GaussianHMM(2, "diag", reg_covar=1e-6, n_iter=5, topology="left-right"),
        seqs,
        np.random.default_rng(0),
    )
    assert_allclose(result["history_"], history, rtol=1e-12)
    for k, v in params.items():
        assert_allclose(result[k], v, rtol=1e-9, atol=1e-12, err_msg=k)


def _diag_restarts(rng, R=4, P=8, D=3, N=30):
    X = rng.normal(size=(N, D)) * [1.0, 100.0, 1e-3]
    n = rng.integers(1, P + 1, R)
    means = np.where(np.arange(P)[None, :, None] < n[:, None, None], X[:P][None], 0.0)
    means = means + rng.normal(size=(R, P, D)) * [0.1, 10.0, 1e-4]
    var = rng.uniform(0.5, 2.0, size=(R, P, D)) * [1.0, 1e4, 1e-6]
    return X, n, means, var


def test_batched_diagonal_emissions_are_each_states_gaussian_density():
    """The batched emissions against scipy's normal densities, feature by feature; -inf for a
    padding state."""
    X, n, means, var = _diag_restarts(np.random.default_rng(5))
    logb = _kernels.diag_log_emissions(np.ascontiguousarray(X.T), means, var, n)
    for r, k in enumerate(n):
        for i in range(means.shape[1]):
            if i < k:
                want = norm(means[r, i], np.sqrt(var[r, i])).logpdf(X).sum(axis=1)
                assert_allclose(logb[r, i], want, rtol=1e-12)
            else:
                assert np.all(logb[r, i] == -np.inf)


def test_batched_diagonal_m_step_is_each_states_weighted_mean_and_spread():
    """Means and variances against np.average state by state; a state without posterior mass
    (every padding state) keeps its parameters."""
    rng = np.random.default_rng(6)
    X, n, means, var = _diag_restarts(rng)
    g = rng.dirichlet(np.ones(8), (len(n), len(X)))
    g[:, :, 1] = 0.0  # no mass on state 1
    g = np.where(np.arange(8) < n[:, None, None], g, 0.0)
    reg = np.full(len(n), 1e-3)
    X_T, g_T = np.ascontiguousarray(X.T), np.ascontiguousarray(g.transpose(0, 2, 1))
    mu, v, logb = _kernels.diag_m_step(X, X_T, g_T, means, var, n, reg)
    # the emissions of the new parameters, left for the next E-step: the same numbers
    assert_array_equal(logb, _kernels.diag_log_emissions(X_T, mu, v, n))
    for r in range(len(n)):
        for i in range(8):
            if i >= n[r] or i == 1:
                assert_array_equal(mu[r, i], means[r, i])
                assert_array_equal(v[r, i], var[r, i])
                continue
            m = np.average(X, axis=0, weights=g[r, :, i])
            assert_allclose(mu[r, i], m, rtol=1e-12, atol=1e-15)
            spread = np.average((X - m) ** 2, axis=0, weights=g[r, :, i]) + 1e-3
            assert_allclose(v[r, i], spread, rtol=1e-12)


def test_batched_diagonal_m_step_re_estimates_a_state_whose_mass_is_at_the_threshold():
    """A state with posterior mass 1e-10 is re-estimated, as GaussianHMM's model-by-model
    M-step re-estimates it (``weights >= 1e-10``): its mean is the one row it holds."""
    X = np.arange(10.0).reshape(5, 2)
    g = np.zeros((1, 5, 2))
    g[0, :, 0] = 1.0
    g[0, 3, 1] = 1e-10  # state 1: all of its mass, exactly the threshold, on row 3
    means, var = np.full((1, 2, 2), 7.0), np.ones((1, 2, 2))
    X_T, g_T = np.ascontiguousarray(X.T), np.ascontiguousarray(g.transpose(0, 2, 1))
    mu, v, _ = _kernels.diag_m_step(X, X_T, g_T, means, var, np.array([2]), np.array([1e-3]))
    assert_allclose(mu[0, 1], X[3], rtol=1e-12)
    assert_allclose(v[0, 1], [1e-3, 1e-3], rtol=1e-9)


def test_log_space_posteriors_of_one_step_sequences_count_no_transition():
    """The log-space fallback on sequences of one step: no transition to count (zeros of the
    states' shape), each step's posterior normalised, the first step the last."""
    from scipy.special import logsumexp

    rng = np.random.default_rng(8)
    la, lb = rng.normal(size=(4, 1, 3)), np.zeros((4, 1, 3))
    ll = logsumexp(la[:, 0] + lb[:, 0], axis=1)
    mask = np.ones((4, 1), dtype=bool)
    g, first, last, xi = _kernels.log_posteriors(
        la, lb, ll, rng.normal(size=(4, 1, 3)), np.log(np.full((3, 3), 1 / 3)), mask
    )
    assert_array_equal(xi, np.zeros((3, 3)))
    assert_allclose(g.sum(axis=1), 1.0, rtol=1e-12)
    assert_array_equal(first, last)


def test_batched_transition_m_step_normalises_counts_and_keeps_empty_rows():
    rng = np.random.default_rng(7)
    first, last = rng.dirichlet(np.ones(3), (2, 5)), rng.dirichlet(np.ones(3), (2, 5))
    xi = rng.uniform(size=(2, 3, 3))
    xi[1, 2] = 0.0
    old = rng.dirichlet(np.ones(3), (2, 3))
    start, end, trans = _kernels.transitions_m_step(first, last, xi, old)
    assert_allclose(start, first.mean(axis=1) / first.mean(axis=1).sum(-1, keepdims=True))
    assert_allclose(end, last.mean(axis=1) / last.mean(axis=1).sum(-1, keepdims=True))
    assert_allclose(trans[0], xi[0] / xi[0].sum(1, keepdims=True))
    assert_allclose(trans[1, :2], xi[1, :2] / xi[1, :2].sum(1, keepdims=True))
    assert_array_equal(trans[1, 2], old[1, 2])


def test_a_reused_workspace_gives_the_numbers_of_fresh_arrays():
    """Buffers kept from one call to the next (smaller, then larger problems) change no
    number."""
    work = _kernels.Workspace()
    for seed, T in ((1, 6), (2, 4), (3, 9)):
        logb, start, trans, end, mask = _padded_problem(np.random.default_rng(seed), T=T)
        R, S, _, n = logb.shape
        rows = np.full((R, 8, mask.sum()), -np.inf)
        rows[:, :n] = _time_major(logb, mask)
        pad = np.zeros((R, 8))
        s, e, a = pad.copy(), pad.copy(), np.zeros((R, 8, 8))
        s[:, :n], e[:, :n], a[:, :n, :n] = start, end, trans
        fresh = _kernels.scaled_posteriors(
            *_kernels.rescaled_rows(rows, mask.sum(1), mask), s, a, e, mask
        )
        b, shift = _kernels.rescaled_rows(rows, mask.sum(1), mask, work)
        kept = _kernels.scaled_posteriors(b, shift, s, a, e, mask, work)
        for x, y in zip(fresh, kept, strict=True):
            assert_array_equal(x, y)
