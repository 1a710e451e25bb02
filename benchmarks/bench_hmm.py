"""The goal model's monitor and the models' learning against hmmlearn, side by side in one process.

Run by hand (``make bench`` runs it): ``python benchmarks/bench_hmm.py [--rounds 200]``.

Figures (``_bench.report``):

``monitor_vs_hmmlearn_score``
    ``GoalModel.monitor(Q)``, the verdict on one execution's goal keyframes (4 keyframes, 71-D:
    the checks, the standardisation, the forward pass with the end probabilities, the
    threshold), over hmmlearn's ``score`` of the same standardised sequence with the same
    parameters (start, transitions, means, diagonal covariances; hmmlearn has no end
    probabilities). The goal model learned from 10 synthetic demonstrations
    (``bench_scaling.goal_demos``). The median over ``--rounds`` alternating rounds of the
    ratio; target <= 0.5. Also printed: the same with 20 entries of a keyframe hidden (the robot
    conditions' self-filter), and the 7-D full-covariance log-likelihood of the action model's
    kind.
``goal_learning_vs_hmmlearn`` / ``action_learning_vs_hmmlearn``
    The BIC search of ``GoalModel.learn`` / ``ActionModel.learn`` (1-8 states x 10 restarts,
    the same data as they prepare it; ``_peers.py``) against hmmlearn's ``GaussianHMM`` doing the
    same search on the same arrays: 10 demonstrations of 4 keyframes (goal, 71-D) and of 5
    keyframes (action, 7-D), the paper's counts. Target <= 1. How they scale with the data:
    ``bench_scaling.py``.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from _bench import report, side_by_side
from _peers import action_inputs, goal_inputs, hmmlearn_search, initial_parameters, our_search
from bench_scaling import action_demos, goal_demos

from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.models import GoalModel


def peer_of(model: GaussianHMM):
    """hmmlearn's GaussianHMM with our model's start, transitions and emissions."""
    from hmmlearn.hmm import GaussianHMM as PeerHMM

    cov = model.covariance_type
    peer = PeerHMM(model.n_states, cov)
    peer.startprob_ = model.startprob_
    peer.transmat_ = model.transmat_
    peer.means_ = model.means_
    peer.covars_ = np.einsum("nii->ni", model.covars_) if cov == "diag" else model.covars_
    peer.n_features = model.means_.shape[1]
    return peer


def monitor(rounds: int) -> None:
    goal = GoalModel.learn(goal_demos(10), random_state=0)
    Q = goal_demos(1, seed=7)[0]
    peer = peer_of(goal.hmm)
    z = goal.standardise(Q)
    # the same forward pass: ours is hmmlearn's plus log endprob of the last state, whose
    # share is what they differ by (checked with uniform end probabilities in tests/)
    ours_ll = goal.monitor(Q, return_log_likelihood=True)[1]
    print(
        f"monitor: {goal.hmm.n_states} states, log p(Q) ours {ours_ll:.3f} "
        f"(with end probabilities), hmmlearn {peer.score(z):.3f}"
    )
    ratio, to, tp = side_by_side(lambda: goal.monitor(Q), lambda: peer.score(z), rounds)
    report(
        "monitor_vs_hmmlearn_score",
        ratio,
        0.5,
        "hmmlearn's score of the same standardised sequence, same parameters",
        f"{len(Q)} keyframes, 71-D diagonal, {goal.hmm.n_states} states",
        ours_s=to,
        hmmlearn_s=tp,
    )
    hidden = np.zeros(Q.shape, dtype=bool)
    hidden[1, 26:46] = True
    # hmmlearn cannot score missing entries: its side scores the whole sequence
    ratio, to, tp = side_by_side(lambda: goal.monitor(Q, hidden), lambda: peer.score(z), rounds)
    print(f"  with 20 entries hidden (self-filter): {ratio:.2f}x ({1e6 * to:.0f} us)")
    # the action model's kind: 7-D, full covariances (its log-likelihood, as the baselines use)
    seqs = action_inputs(action_demos(5))
    full = GaussianHMM(3, covariance_type="full", random_state=0).fit(seqs, 2)
    pf = peer_of(full)
    ratio, to, tp = side_by_side(
        lambda: full.log_likelihood(seqs[0]), lambda: pf.score(seqs[0]), rounds
    )
    print(f"  7-D full, 3 states, log_likelihood vs score: {ratio:.2f}x ({1e6 * to:.0f} us)")


def learning(rounds: int) -> None:
    for kind, seqs in (
        ("goal", goal_inputs(goal_demos(10))),
        ("action", action_inputs(action_demos(5))),
    ):
        compare_learning(kind, seqs, rounds, f"10 demonstrations of {len(seqs[0])} keyframes")


def compare_learning(kind: str, seqs: list[np.ndarray], rounds: int, what: str, tag: str = ""):
    """Our search against hmmlearn's, whole (its own initialisation) and from our starts
    (Baum-Welch alone); report both; return the two ratios and our seconds."""
    starts = initial_parameters(kind, seqs)
    ours = our_search(kind, seqs)
    peer = hmmlearn_search(kind, seqs)
    ratio, to, tp = side_by_side(
        lambda: our_search(kind, seqs), lambda: hmmlearn_search(kind, seqs), rounds
    )
    ratio_em, _, tp_em = side_by_side(
        lambda: our_search(kind, seqs),
        lambda: hmmlearn_search(kind, seqs, starts=starts),
        rounds,
    )
    dim = seqs[0].shape[1]
    report(
        f"{kind}_learning{tag}_vs_hmmlearn",
        ratio,
        1.0,
        "hmmlearn's GaussianHMM doing the same BIC search on the same data",
        f"{what}, {dim}-D; states chosen: ours {ours.n_states}, hmmlearn {peer.n_components}",
        ours_s=to,
        hmmlearn_s=tp,
    )
    report(
        f"{kind}_learning{tag}_vs_hmmlearn_em",
        ratio_em,
        1.0,
        "the same, hmmlearn starting each restart from our initialisation (Baum-Welch alone)",
        what,
        ours_s=to,
        hmmlearn_s=tp_em,
    )
    return ratio, ratio_em, to


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=200, help="side-by-side rounds (monitor)")
    ap.add_argument("--learning-rounds", type=int, default=2, help="side-by-side searches")
    ap.add_argument("--monitor-only", action="store_true", help="skip the learning figures")
    args = ap.parse_args()
    logging.getLogger("hmmlearn").setLevel(logging.ERROR)
    monitor(args.rounds)
    if not args.monitor_only:
        learning(args.learning_rounds)


if __name__ == "__main__":
    main()
