"""Evaluate learned models in the simulator: oracle success rate, goal-model success rate, and how
often the two agree (the numbers ``keyframe-lfd evaluate`` prints).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from keyframe_lfd.dataset import Demonstration

from .env import SimEnv

__all__ = ["Evaluation", "evaluate", "learn_models"]


@dataclass(frozen=True)
class Evaluation:
    """Outcome of ``n`` executions of samples of an action model.

    Attributes
    ----------
    n : int
    oracle_success_rate : float
        Fraction of executions the simulator's oracle judged successful.
    goal_success_rate : float or None
        Fraction the goal model judged successful (None without a goal model).
    agreement : float or None
        Fraction where the goal model and the oracle agree.
    trials : list of dict
        Per execution: ``oracle`` (bool), ``goal`` (bool or None), ``log_likelihood``,
        ``reason``, ``wall_time``.
    """

    n: int
    oracle_success_rate: float
    goal_success_rate: float | None
    agreement: float | None
    trials: list[dict] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        """The summary as a JSON-able dict (keys of ``keyframe-lfd evaluate --json``)."""
        return {
            "oracle_success_rate": self.oracle_success_rate,
            "goal_success_rate": self.goal_success_rate,
            "agreement": self.agreement,
            "n": self.n,
        }


def learn_models(
    demos: Sequence[Demonstration], random_state: int = 0, threshold: float | None = None
):
    """Learn the action model and the goal model from demonstrations.

    Parameters
    ----------
    demos : sequence of Demonstration
        Their ``action_keyframes`` train the action model, their ``goal_keyframes`` the goal
        model (for bad demonstrations those come from the good executions; see
        :mod:`keyframe_lfd.sim.teacher`).
    random_state : int
    threshold : float, optional
        Explicit goal threshold ``tau_s``; calibrated from the demonstrations if None.

    Returns
    -------
    (ActionModel, GoalModel)
    """
    from keyframe_lfd.models import ActionModel, GoalModel

    if len(demos) == 0:
        raise ValueError("expected at least one demonstration, got none")
    action = ActionModel.learn([d.action_keyframes for d in demos], random_state=random_state)
    goal = GoalModel.learn(
        [d.goal_keyframes for d in demos], random_state=random_state, threshold=threshold
    )
    return action, goal


def evaluate(
    env: SimEnv,
    action,
    goal=None,
    n: int = 20,
    rng: np.random.Generator | int = 0,
    scale: float = 1.0,
) -> Evaluation:
    """Execute ``n`` samples of an action model at random object poses and score them.

    Parameters
    ----------
    env : SimEnv
    action : ActionModel
    goal : GoalModel, optional
    n : int
        Number of executions (> 0).
    rng : numpy.random.Generator or int
        Draws the samples and the object poses.
    scale : float
        Sampling step size lambda (1 = plain sampling).

    Returns
    -------
    Evaluation
    """
    if n <= 0:
        raise ValueError(f"expected n > 0 executions, got {n}")
    if isinstance(rng, (int, np.integer)):
        rng = np.random.default_rng(int(rng))
    from keyframe_lfd.improve import attempt

    trials = []
    for _ in range(n):
        rec, ex = attempt(action, goal, env, scale, rng)
        trials.append(
            {
                "oracle": bool(rec["oracle"]),
                "goal": None if rec["g"] is None else bool(rec["g"]),
                "log_likelihood": rec["log_likelihood"],
                "reason": rec["reason"],
                "wall_time": None if ex is None else ex.info.get("timing", {}).get("total"),
            }
        )
    oracle = np.array([t["oracle"] for t in trials])
    if goal is not None:
        gs = np.array([t["goal"] for t in trials])
        goal_rate, agree = float(gs.mean()), float((gs == oracle).mean())
    else:
        goal_rate, agree = None, None
    return Evaluation(n, float(oracle.mean()), goal_rate, agree, trials)
