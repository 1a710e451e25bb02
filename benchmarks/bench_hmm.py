"""Time our Baum-Welch against hmmlearn's on keyframe-sized data, and the whole BIC selection.

Run by hand: ``python benchmarks/bench_hmm.py``. Prints, for 7-D and 71-D data (10 sequences of
4-6 keyframes), the median time of one fit (same number of states, a fixed number of iterations,
no early stop) for ours and hmmlearn's, their ratio (target <= 1), and the time of
``select_by_bic(range(1, 9), n_restarts=10)`` against its 2 s limit for 71-D.
"""

from __future__ import annotations

import logging
import statistics
import time
import warnings

import numpy as np

from keyframe_lfd.hmm import GaussianHMM, select_by_bic

N_STATES = 4
N_ITER = 20
REPEATS = 7


def keyframe_data(dim: int, rng: np.random.Generator) -> list[np.ndarray]:
    centres = rng.normal(0, 3, size=(6, dim))
    seqs = []
    for _ in range(10):
        m = int(rng.integers(4, 7))
        seqs.append(centres[:m] + 0.2 * rng.standard_normal((m, dim)))
    return seqs


def median_time(fn, repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    from hmmlearn.hmm import GaussianHMM as PeerHMM

    logging.getLogger("hmmlearn").setLevel(logging.ERROR)

    rng = np.random.default_rng(0)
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

        t_ours, t_peer = median_time(ours), median_time(peer)
        print(f"{dim:>4} {1e3 * t_ours:>10.2f} {1e3 * t_peer:>14.2f} {t_ours / t_peer:>6.2f}")
    for dim in (7, 71):
        seqs = keyframe_data(dim, rng)
        t = median_time(lambda seqs=seqs: select_by_bic(seqs, range(1, 9), n_restarts=10), 3)
        print(
            f"select_by_bic(range(1, 9), n_restarts=10), {dim}-D: {t:.2f} s "
            f"(limit 2 s, ratio {t / 2.0:.2f})"
        )


if __name__ == "__main__":
    main()
