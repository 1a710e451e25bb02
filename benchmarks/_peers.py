"""The searches the HMM benchmarks time: ours and hmmlearn's doing the same on the same data.

``GoalModel.learn`` and ``ActionModel.learn`` each run :func:`keyframe_lfd.hmm.select_by_bic`
(Baum-Welch, 10 restarts per state count, 1 to 8 states, the count chosen by BIC) on data they
prepare (the goal model standardises its 71-D keyframes, the action model aligns and projects
its poses); :func:`goal_search` and :func:`action_search` are exactly those calls, and
:func:`hmmlearn_search` is hmmlearn's ``GaussianHMM`` searching the same state counts with the same
restarts, iteration cap, convergence tolerance (ours per observation: the same absolute value)
and covariance floor, on the same arrays, keeping the best restart by its training
log-likelihood and the state count by hmmlearn's own ``bic``. hmmlearn has no end probabilities
and initialises by scikit-learn's k-means: the work is the same, not the numbers.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence

import numpy as np

from keyframe_lfd.geometry import align_sequences, project_pose
from keyframe_lfd.hmm import GaussianHMM, select_by_bic
from keyframe_lfd.models import TOL_PER_OBSERVATION

__all__ = [
    "SEARCHES",
    "action_inputs",
    "goal_inputs",
    "hmmlearn_search",
    "initial_parameters",
    "our_search",
]

N_STATES = range(1, 9)
N_RESTARTS = 10
#: What each model's search passes to select_by_bic besides the data (models.py's defaults).
SEARCHES = {
    "goal": {"covariance_type": "diag", "reg_covar": 3e-2},
    "action": {"covariance_type": "diag", "reg_covar": 1e-6},
}


def goal_inputs(demos: Sequence[np.ndarray], min_std: float = 1e-2) -> list[np.ndarray]:
    """The standardised keyframes ``GoalModel.learn`` searches (complete demonstrations)."""
    X = np.concatenate(demos)
    mean, scale = X.mean(axis=0), np.maximum(X.std(axis=0), min_std)
    return [(d - mean) / scale for d in demos]


def action_inputs(demos: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The aligned, projected poses ``ActionModel.learn`` searches."""
    return [project_pose(d) for d in align_sequences([np.asarray(d, float) for d in demos])]


def our_search(kind: str, seqs: list[np.ndarray], random_state: int = 0):
    """:func:`select_by_bic` as ``GoalModel.learn`` / ``ActionModel.learn`` call it."""
    return select_by_bic(
        seqs,
        n_states=N_STATES,
        n_restarts=N_RESTARTS,
        random_state=random_state,
        tol_per_observation=TOL_PER_OBSERVATION,
        **SEARCHES[kind],
    )


def initial_parameters(kind: str, seqs: list[np.ndarray], random_state: int = 0) -> dict:
    """Our initialisations, ``{n_states: [params per restart]}``: the k-means starts
    :func:`our_search` begins its restarts from (its seeds, drawn as ``select_by_bic`` draws
    them), as hmmlearn's ``startprob_, transmat_, means_, covars_`` (diagonal variances)."""
    opts = SEARCHES[kind]
    X = np.concatenate(seqs)
    rng = np.random.default_rng(random_state)
    out = {}
    for n in N_STATES:
        if n > len(X):
            continue
        model = GaussianHMM(n, random_state=rng, **opts)
        seeds = rng.integers(0, 2**63 - 1, size=N_RESTARTS)  # as GaussianHMM.fit draws them
        starts = []
        for seed in seeds:
            model._init_params(X, seqs, np.random.default_rng(seed))
            starts.append(
                {
                    "startprob_": model.startprob_,
                    "transmat_": model.transmat_,
                    "means_": model.means_,
                    "covars_": np.einsum("nii->ni", model.covars_),
                }
            )
        out[n] = starts
    return out


def hmmlearn_search(
    kind: str, seqs: list[np.ndarray], random_state: int = 0, starts: dict | None = None
):
    """hmmlearn's ``GaussianHMM`` doing :func:`our_search`'s search; returns the chosen model.

    With ``starts`` (:func:`initial_parameters`) each restart begins from our initialisation
    (hmmlearn's ``init_params=""``) instead of hmmlearn's own (scikit-learn's ``KMeans``, 10
    initialisations each, most of hmmlearn's time on keyframe data): Baum-Welch against
    Baum-Welch from the same starting points.
    """
    from hmmlearn.hmm import GaussianHMM as PeerHMM

    logging.getLogger("hmmlearn").setLevel(logging.ERROR)
    X = np.concatenate(seqs)
    lengths = [len(s) for s in seqs]
    opts = SEARCHES[kind]
    tol = TOL_PER_OBSERVATION * len(X)
    rng = np.random.default_rng(random_state)
    best, best_bic = None, np.inf
    for n in N_STATES:
        if n > len(X):
            continue
        top, top_ll = None, -np.inf
        for r in range(N_RESTARTS):
            m = PeerHMM(
                n,
                opts["covariance_type"],
                min_covar=opts["reg_covar"],
                n_iter=100,
                tol=tol,
                random_state=int(rng.integers(2**31 - 1)),
                init_params="stmc" if starts is None else "",
            )
            if starts is not None:
                for k, v in starts[n][r].items():
                    setattr(m, k, v.copy())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m.fit(X, lengths)
            ll = m.monitor_.history[-1]
            if ll > top_ll:
                top, top_ll = m, ll
        # a state that only ever ends a sequence leaves hmmlearn a zero transition row, which
        # its own bic refuses: score it with that row uniform (ours keeps the previous row)
        trans = top.transmat_
        empty = trans.sum(axis=1) == 0
        if empty.any():
            trans[empty] = 1.0 / n
            top.transmat_ = trans
        bic = top.bic(X, lengths)
        if bic < best_bic:
            best, best_bic = top, bic
    return best
