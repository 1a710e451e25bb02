"""Tests of keyframe_lfd.hmm against independent computations (brute force, hmmlearn)."""

from __future__ import annotations

import itertools
import json

import hmmlearn.hmm
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import linear_sum_assignment
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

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
    """One Baum-Welch restart on its own: initialisation, then E- and M-steps to convergence."""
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


@pytest.mark.parametrize("cov, n", [("full", 3), ("diag", 8)])
def test_restarts_in_step_equal_restarts_one_by_one(cov, n):
    """fit runs its restarts' recursions batched; each restart's numbers are its own alone."""
    rng = np.random.default_rng(9)
    centres = rng.normal(0, 3, size=(9, 4))
    seqs = [centres[:m] + 0.3 * rng.standard_normal((m, 4)) for m in rng.integers(5, 10, 8)]
    model = GaussianHMM(n, covariance_type=cov, n_iter=15)
    batched = model._fit_restarts(seqs, [np.random.default_rng(s) for s in range(3)])
    for s, result in enumerate(batched):
        params, history = _fit_alone(
            GaussianHMM(n, covariance_type=cov, n_iter=15), seqs, np.random.default_rng(s)
        )
        assert result["history_"] == history
        for k, v in params.items():
            assert_array_equal(result[k], v)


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
    ok = dict(
        startprob=[0.5, 0.5],
        transmat=[[0.5, 0.5], [0.5, 0.5]],
        endprob=[0.5, 0.5],
        means=np.zeros((2, 2)),
        covars=np.stack([np.eye(2)] * 2),
    )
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


def brute_force_em_step(model, seqs):
    """One Baum-Welch update by enumerating every state path of every sequence."""
    n, d = model.n_states, model.n_features
    first, last = np.zeros(n), np.zeros(n)
    trans = np.zeros((n, n))
    gammas = []
    for seq in seqs:
        terms = brute_force_loglik(model, seq)
        lps = np.array([lp for lp, _ in terms])
        post = np.exp(lps - logsumexp(lps))
        gamma = np.zeros((len(seq), n))
        for w, (_, path) in zip(post, terms, strict=True):
            first[path[0]] += w
            last[path[-1]] += w
            for t, s in enumerate(path):
                gamma[t, s] += w
            for a, b in itertools.pairwise(path):
                trans[a, b] += w
        gammas.append(gamma)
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
    transmat = model.transmat_.copy()
    rows = trans.sum(axis=1)
    transmat[rows > 1e-12] = trans[rows > 1e-12] / rows[rows > 1e-12, None]
    return {
        "startprob_": first / len(seqs),
        "endprob_": last / len(seqs),
        "transmat_": transmat,
        "means_": means,
        "covars_": covars,
    }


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
    assert_allclose(model.log_likelihood_, model.score(seqs), rtol=1e-9)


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
