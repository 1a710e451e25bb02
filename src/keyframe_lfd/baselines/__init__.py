"""Black-box policy search over the keyframes of the executed path: baselines for Algorithm 1.

Instead of sampling and relearning the action model, a baseline searches, episodically, over one
fixed-length vector, the object-frame keyframes of the executed state path, rewarded by the goal
model only (its verdict, or its log-likelihood clipped at ``tau_s``: :func:`goal_reward`). The
optimiser core is independent of the simulator.

- :mod:`~keyframe_lfd.baselines.parametrisation`: keyframes <-> search parameters (positions and
  rotation vectors about the action model's mean orientations, :func:`keyframes_to_params`,
  :func:`params_to_keyframes`) and the search's start, the model's ``optimalPath`` explored with
  its own state covariances (:func:`search_start`, :func:`exploration_covariance`).
- :mod:`~keyframe_lfd.baselines.optimisers`: one ask/tell :class:`Optimizer` protocol, maximising,
  and its three optimisers by name (:func:`make_optimizer`): ``"cma-es"`` (:class:`CMAES`, pycma),
  ``"pi-bb"`` (:class:`PIBB`) and ``"power"`` (:class:`PoWER`).
- :mod:`~keyframe_lfd.baselines.loop`: a run in an environment with Algorithm 1's protocol and
  budget (:class:`BaselineConfig`, :func:`run_baseline`), its rewards (:func:`rollout_rewards`),
  run folder and resumption (:class:`BaselineState`, :func:`resume_state`).
- :mod:`~keyframe_lfd.baselines.validation`: the argument checks they share.

Every optimiser draws only from the ``numpy.random.Generator`` handed to :meth:`Optimizer.ask`
(neither pycma's ``seed`` option nor the global numpy generator is used). The choices and their
evidence: docs/decisions/baselines.md.
"""

from keyframe_lfd.baselines.loop import (
    REWARDS,
    BaselineConfig,
    BaselineResult,
    BaselineState,
    goal_reward,
    resume_state,
    rollout_rewards,
    run_baseline,
)
from keyframe_lfd.baselines.optimisers import CMAES, METHODS, PIBB, Optimizer, PoWER, make_optimizer
from keyframe_lfd.baselines.parametrisation import (
    SearchStart,
    exploration_covariance,
    keyframes_to_params,
    params_to_keyframes,
    search_start,
)

__all__ = [
    "CMAES",
    "METHODS",
    "PIBB",
    "REWARDS",
    "BaselineConfig",
    "BaselineResult",
    "BaselineState",
    "Optimizer",
    "PoWER",
    "SearchStart",
    "exploration_covariance",
    "goal_reward",
    "keyframes_to_params",
    "make_optimizer",
    "params_to_keyframes",
    "resume_state",
    "rollout_rewards",
    "run_baseline",
    "search_start",
]
