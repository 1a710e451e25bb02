"""Time our HMM against hmmlearn's on keyframe-sized data, and the whole BIC selection.

Run by hand (``make bench`` runs it): ``python benchmarks/bench_hmm.py [--rounds 30]``.

Figures (see ``_bench.report``):

``hmm_loglik_vs_hmmlearn_71d_diag`` / ``..._7d_full``
    The time of one sequence's log-likelihood, ours (``GaussianHMM.log_likelihood``) over
    hmmlearn's (``score``), on the same parameters and the same 10 sequences of 4-6 keyframes:
    the goal model's case (71-D, diagonal, 4 states) and the action model's (7-D, full).
    hmmlearn has no end probabilities; ours are set uniform, so that ours is hmmlearn's minus
    ``log n`` exactly (checked), and both do the same work: one forward pass per sequence.
    Measured side by side: each round times ours and hmmlearn's on all 10 sequences, the
    figure is the median over rounds of the ratio. Target 0.5.
``select_by_bic_71d``
    ``select_by_bic(range(1, 9), n_restarts=10)`` on 10 sequences of 4-6 standardised 71-D
    goal keyframes with the goal model's settings (diagonal, ``reg_covar`` 0.03), median
    seconds. Target 0.5 s.

Also printed: one Baum-Welch fit against hmmlearn's (same states, 20 iterations, no early
stop), and the 71-D selection with full covariances.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
import warnings

import numpy as np
from _bench import median_time, report

from keyframe_lfd.hmm import GaussianHMM, select_by_bic

N_STATES = 4
N_ITER = 20


def keyframe_data(dim: int, rng: np.random.Generator, n: int = 10) -> list[np.ndarray]:
    centres = rng.normal(0, 3, size=(6, dim))
    seqs = []
    for _ in range(n):
        m = int(rng.integers(4, 7))
        seqs.append(centres[:m] + 0.2 * rng.standard_normal((m, dim)))
    return seqs


def peer_of(model: GaussianHMM, cov: str):
    """hmmlearn's GaussianHMM with our model's parameters."""
    from hmmlearn.hmm import GaussianHMM as PeerHMM

    peer = PeerHMM(model.n_states, cov)
    peer.startprob_ = model.startprob_
    peer.transmat_ = model.transmat_
    peer.means_ = model.means_
    peer.covars_ = np.einsum("nii->ni", model.covars_) if cov == "diag" else model.covars_
    return peer


def loglik_ratio(dim: int, cov: str, rounds: int, rng: np.random.Generator) -> float:
    seqs = keyframe_data(dim, rng)
    fitted = GaussianHMM(N_STATES, covariance_type=cov, random_state=0).fit(seqs, 2)
    n = fitted.n_states
    ours = GaussianHMM.from_params(
        fitted.startprob_,
        fitted.transmat_,
        np.full(n, 1.0 / n),
        fitted.means_,
        fitted.covars_,
        covariance_type=cov,
    )
    peer = peer_of(ours, cov)
    a = np.array([ours.log_likelihood(s) for s in seqs])
    b = np.array([peer.score(s) for s in seqs]) - np.log(n)
    np.testing.assert_allclose(a, b, rtol=1e-9)  # the same numbers
    t_ours, t_peer, ratios = [], [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for s in seqs:
            ours.log_likelihood(s)
        t1 = time.perf_counter()
        for s in seqs:
            peer.score(s)
        t2 = time.perf_counter()
        t_ours.append((t1 - t0) / len(seqs))
        t_peer.append((t2 - t1) / len(seqs))
        ratios.append((t1 - t0) / (t2 - t1))
    to, tp = statistics.median(t_ours), statistics.median(t_peer)
    print(
        f"log-likelihood of one sequence, {dim}-D {cov}, {n} states: ours {1e6 * to:.0f} us, "
        f"hmmlearn {1e6 * tp:.0f} us"
    )
    return statistics.median(ratios)


def fit_table(rng: np.random.Generator) -> None:
    from hmmlearn.hmm import GaussianHMM as PeerHMM

    print(f"one fit: {N_STATES} states, {N_ITER} iterations, full covariances, 10 sequences")
    print(f"{'dim':>4} {'ours (ms)':>10} {'hmmlearn (ms)':>14} {'ratio':>6}")
    for dim in (7, 71):
        seqs = keyframe_data(dim, rng)
        X = np.concatenate(seqs)
        lengths = [len(s) for s in seqs]

        def ours(seqs=seqs):
            GaussianHMM(N_STATES, n_iter=N_ITER, tol=-np.inf, random_state=0).fit(seqs, 1)

        def peer(X=X, lengths=lengths):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                PeerHMM(
                    N_STATES, "full", n_iter=N_ITER, tol=-np.inf, min_covar=1e-6, random_state=0
                ).fit(X, lengths)

        t_ours, t_peer = median_time(ours, 5), median_time(peer, 5)
        print(f"{dim:>4} {1e3 * t_ours:>10.2f} {1e3 * t_peer:>14.2f} {t_ours / t_peer:>6.2f}")


def goal_like(rng: np.random.Generator) -> list[np.ndarray]:
    """10 standardised 71-D goal-keyframe sequences (4-6 keyframes, as the goal model sees)."""
    seqs = keyframe_data(71, rng)
    X = np.concatenate(seqs)
    mean, scale = X.mean(axis=0), np.maximum(X.std(axis=0), 1e-2)
    return [(s - mean) / scale for s in seqs]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30, help="side-by-side rounds")
    ap.add_argument("--repeats", type=int, default=5, help="BIC selections timed")
    args = ap.parse_args()
    logging.getLogger("hmmlearn").setLevel(logging.ERROR)
    rng = np.random.default_rng(0)
    for dim, cov in ((71, "diag"), (7, "full")):
        r = loglik_ratio(dim, cov, args.rounds, rng)
        report(f"hmm_loglik_vs_hmmlearn_{dim}d_{cov}", r, 0.5, "x", "time ratio, side by side")
    seqs = goal_like(rng)
    t = median_time(
        lambda: select_by_bic(
            seqs, range(1, 9), n_restarts=10, covariance_type="diag", reg_covar=3e-2
        ),
        args.repeats,
    )
    report("select_by_bic_71d", t, 0.5, "s", "1-8 states x 10 restarts, 10 sequences, diag")
    t_full = median_time(lambda: select_by_bic(seqs, range(1, 9), n_restarts=10), 3)
    print(f"select_by_bic 71-D with full covariances: {t_full:.2f} s")
    fit_table(rng)


if __name__ == "__main__":
    main()
