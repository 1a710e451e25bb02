"""Self-improvement of a learned action model guided by a learned goal model (paper, Sec. IV).

:func:`step_size` is Eq. 1, :func:`self_improve` is Algorithm 1 (one screen, the paper's line
numbers as comments) and :func:`forget_user_data` its ``forgetUserData``. Lines 7-9 (sample,
execute, monitor) are :func:`keyframe_lfd.environment.attempt`. This module knows only the
:class:`~keyframe_lfd.environment.Environment` contract, never the simulator.

Algorithm 1, as the paper lists it::

    1  sigma <- D_A                       the training set starts as the user's demonstrations
    2  G <- [0, 1, ..., 0, 1]             w entries, half 0s and half 1s
    3  for 1 to n_e do
    4    for 1 to n_r do
    5      r = mean(G[end - w + 1 : end])
    6      lambda = f(r, h, alpha)        (1 for the non-adaptive variant)
    7      T = sample(theta_A, lambda)    object-frame keyframes
    8      Q = execute(T, rho_obj)        rho_obj: where env.reset put the object
    9      g = monitor(theta_G, Q)
    10     G <- g
    11-13  if g == 1: sigma <- T
    15   if forgetUserData(G, k): sigma = sigma \\ D_A
    18   theta_A = learn(sigma)

The paper's sigma, the set the action model is learned from, is :attr:`RunState.examples` here.

Choices where the paper is silent, each a field of :class:`ImproveConfig`:

- The initial G has ``window`` entries alternating 0, 1. For an even window (the paper's w = 10)
  the first r is exactly 0.5, the minimum of Eq. 1, so the first samples stay near the model;
  for an odd window (w = 5: 0, 1, 0, 1, 0) it is 0.4.
- ``forgetUserData(G, k)`` is true once the goal model has accepted ``k`` samples (the 1s in G
  beyond its initial entries), i.e. once the training set holds ``k`` robot-made examples.
  Once forgotten, always forgotten.
- After every episode the new model is evaluated with ``n_eval`` executions at ``lambda = 1``
  (the plain *sample* procedure, at new object poses), judged by the goal model and, where the
  environment knows it, the oracle; the evaluation never feeds the training set. Episode 0 is
  the evaluation of the initial model.
- The optional stopping condition ends the run after an episode whose goal-model evaluation
  acceptance rate reaches ``stop_acceptance_rate``.

Learning from failures (``ImproveConfig(use_failures=True)``, off by default)
-------------------------------------------------------------------------------
The paper names this as future work (Sec. VI): Algorithm 1 throws its failed executions away,
"however, they can be used to deter the method from sampling near the failed regions". With
``use_failures`` every executed sample is kept with its verdict (:attr:`RunState.samples`, beside
G), and lines 7-9 become: draw ``T = sample(theta_A, lambda)``; reject it and draw again, up to
``max_redraws`` times, while the failures explain it better than the executions do
(:class:`FailureModel`); execute and monitor the one kept. If every draw is rejected, the least
failure-like draw is executed. Only the goal model's verdicts are used, never the oracle.

The choice: a *failure density* with rejection, where the failure density is compared with the
density of all executed samples, not with the action model's. A candidate ``x`` is rejected iff
``p_fail(x) > p_all(x)``, the density of the failed samples against that of every executed
sample. Why this ratio: by Bayes, ``p_fail(x) / p_all(x) = P(fail | x) / P(fail)``, whatever
models drew the samples, so the rule rejects exactly the candidates whose estimated failure
probability is above the run's average: the regions where executions failed more often than
elsewhere. ``p_all`` is the mixture ``P(fail) p_fail + P(success) p_success``, so the rule is
``p_fail(x) > p_success(x)``: a two-class discriminant of failed against accepted samples
(:class:`FailureModel`: per-keyframe diagonal Gaussians over the samples of the current path
length, the action model's family, with one pooled variance and shrunken class means).

Measured on the synthetic tasks of ``tests/test_improve.py`` (not tuned on the simulation): on the
two-keyframe task whose failed region holds half of the model's samples, 0-13% of the kept
samples fall in it after 10 or 40 executions (10 fits); 4-25% without shrinkage, and 16-32% if
``p_all`` is fitted as one Gaussian instead of the mixture (that puts the boundary halfway
between the failures' mean and the overall mean, inside the failed region). On the push task
(8 seeds, 6 episodes), the samples succeed 87% of the time instead of Algorithm 1's 56% (the
median first episode at >= 80% is 2 instead of 3), and from a worse start 20% instead of 6%
(3 seeds of 8 reach 80% instead of 1). The shrinkage threshold, 1 standard error, was chosen
there among 0, 1, 2 and 3: 2 did about as well; 0 steered more from few successes (24% from the
worse start) but let noise steer on the two-keyframe task; 3 steered too little.

Why not the two examples of the issue as they stand:

- ``log p_fail(x) > log p_action(x)`` (against the action model): the failures were drawn by
  earlier models at lambda up to 1 + alpha, so while nearly every sample fails (the bad models'
  start: 0-30%), ``p_fail`` is just a wider copy of the action model, larger than it in its
  tails and smaller at its mean. The rule would then reject the far samples and keep the ones
  near the failing mean, the opposite of steering away from failures, and would cancel the
  adaptive step size. Comparing with ``p_all`` removes the sampling distribution from both
  sides: with no success at all nothing is rejected (failures alone do not say where success
  lies; the adaptive step size widens the search then).
- A mean shift away from the failures' centroid: the centroid of the failures differs from that
  of the samples only by ``P(success) / P(fail)`` times the successes' offset, which at a 5%
  success rate is far below the sampling noise of the centroid in 20-35 dimensions. Rejection
  uses the same information without moving the model: the model itself still moves only by
  relearning from accepted samples, as in Algorithm 1.

Costs and limits: rejected draws cost no execution, only draws from the one generator (so runs
stay reproducible and resumable); a fit needs at least 2 failures and 1 success of the current
path length (samples of another length, from models with another state path, are not used).

Run storage (:class:`RunStore`): after every iteration and every episode the whole
:class:`RunState` (G, the training set, the current model, the random generator's state,
counters) is written atomically to ``state.json``, after the iteration's line is appended to
``log.jsonl``. A run killed at any moment restarts from the last complete iteration (log lines
the state does not count, a torn one included, are discarded; the summary is rewritten from the
state), and because every random draw comes from the one saved generator, it ends exactly as an
uninterrupted run: ``tests/test_improve.py`` kills a run at each of its file writes in turn and
compares every file of the resumed run with the uninterrupted one, byte for byte.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.environment import Attempt, Environment, attempt, execute_keyframes
from keyframe_lfd.geometry import align_hemisphere
from keyframe_lfd.io import (
    append_jsonl,
    read_json,
    read_jsonl,
    truncate_jsonl,
    write_json,
    write_jsonl,
)
from keyframe_lfd.models import ActionModel, GoalModel
from keyframe_lfd.provenance import environment

__all__ = [
    "EpisodeRecord",
    "FailureModel",
    "ImproveConfig",
    "ImproveResult",
    "RunState",
    "RunStore",
    "forget_user_data",
    "read_log",
    "sample_avoiding_failures",
    "self_improve",
    "step_size",
]

Progress = Callable[[str, dict[str, Any]], None]


# ---------------------------------------------------------------------------------------- Eq. 1
def step_size(r: ArrayLike, h: float = 1.75, alpha: float = 0.5) -> float | np.ndarray:
    """The adaptive step size of Eq. 1, ``lambda = f(r, h, alpha)``.

    ``f(r, h, alpha) = 1 + alpha * (1 - exp(-log^2((1 - r) / r) / h))``

    Parameters
    ----------
    r : float or array
        Success ratio of the last ``w`` samples, in [0, 1]. At ``r = 0`` and ``r = 1`` the formula
        is undefined; its limit ``1 + alpha`` is returned.
    h : float
        Width, > 0 (the paper: 1.75).
    alpha : float
        Maximum extra step, >= 0 (the paper: 0.5 or 1).

    Returns
    -------
    float or array (the shape of ``r``)
        In ``[1, 1 + alpha]``; the minimum 1 is at ``r = 0.5``.
    """
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"h: expected a finite value > 0, got {h!r}")
    if not (alpha >= 0 and math.isfinite(alpha)):
        raise ValueError(f"alpha: expected a finite value >= 0, got {alpha!r}")
    ra = np.asarray(r, dtype=float)
    if not np.all(np.isfinite(ra)) or np.any((ra < 0) | (ra > 1)):
        raise ValueError(f"r: expected success ratios in [0, 1], got {r!r}")
    interior = (ra > 0) & (ra < 1)
    safe = np.where(interior, ra, 0.5)
    f = 1.0 + alpha * (1.0 - np.exp(-(np.log((1.0 - safe) / safe) ** 2) / h))
    f = np.where(interior, f, 1.0 + alpha)
    return float(f) if f.ndim == 0 else f


def forget_user_data(G: Sequence[int], k: int, n_initial: int) -> bool:
    """The paper's ``forgetUserData(G, k)``: true once ``k`` sampled executions succeeded.

    Parameters
    ----------
    G : sequence of {0, 1}
        Monitoring results, starting with ``n_initial`` entries from Alg. 1, line 2.
    k : int
        Successful samples needed before the user demonstrations are dropped.
    n_initial : int
        Length of the initial entries of G, which are not counted.
    """
    return int(sum(G[n_initial:])) >= k


# ---------------------------------------------------------------------------------- config/result
@dataclass(frozen=True)
class ImproveConfig:
    """Parameters of Algorithm 1 and its evaluation (defaults: the paper's robot experiments).

    Attributes
    ----------
    n_episodes : int
        ``n_e``.
    n_iterations : int
        ``n_r``, sampled executions per episode.
    adaptive : bool
        Adaptive sampling (Eq. 1); False samples at ``lambda = 1``.
    alpha, h : float
        Parameters of Eq. 1.
    window : int
        ``w``, the number of latest monitoring results ``r`` is computed over; also the length
        of the initial G.
    k : int
        Successful samples after which the user demonstrations are forgotten.
    n_eval : int
        Executions that evaluate the model after each episode (0 turns evaluation off).
    stop_acceptance_rate : float or None
        Stop after an episode whose evaluation the goal model accepts at this rate or more.
    n_restarts : int
        Baum-Welch restarts per state count when relearning the action model.
    use_failures : bool
        Steer sampling away from the failed samples (see "Learning from failures"); False is the
        paper's Algorithm 1.
    max_redraws : int
        With ``use_failures``: how many times a rejected sample is drawn again, >= 0.
    evaluation : {"sample", "mean"}
        How each episode's model is evaluated: ``n_eval`` samples at ``lambda = 1`` (the
        paper's *sample* procedure; every figure), or ``n_eval`` executions of its mean path
        (*optimalPath*) at new object poses, as the baselines evaluate their current mean.
    tol_per_observation : float or None
        Baum-Welch convergence per observation for every model the run learns (the initial
        action and goal models, each relearning; :class:`keyframe_lfd.hmm.GaussianHMM`); for
        large or dense demonstration sets. None (default): the absolute tolerance.
    """

    n_episodes: int = 10
    n_iterations: int = 5
    adaptive: bool = True
    alpha: float = 0.5
    h: float = 1.75
    window: int = 10
    k: int = 10
    n_eval: int = 10
    stop_acceptance_rate: float | None = None
    n_restarts: int = 10
    use_failures: bool = False
    max_redraws: int = 10
    evaluation: str = "sample"
    tol_per_observation: float | None = None

    def __post_init__(self) -> None:
        for name in ("n_episodes", "n_iterations", "window", "k", "n_restarts"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if int(self.n_eval) != self.n_eval or self.n_eval < 0:
            raise ValueError(f"n_eval: expected an integer >= 0, got {self.n_eval!r}")
        if self.evaluation not in ("sample", "mean"):
            raise ValueError(f"evaluation: expected 'sample' or 'mean', got {self.evaluation!r}")
        if int(self.max_redraws) != self.max_redraws or self.max_redraws < 0:
            raise ValueError(f"max_redraws: expected an integer >= 0, got {self.max_redraws!r}")
        if self.tol_per_observation is not None and not self.tol_per_observation > 0:
            raise ValueError(
                f"tol_per_observation: expected > 0 or None, got {self.tol_per_observation!r}"
            )
        step_size(0.5, self.h, self.alpha)  # validates h and alpha
        if self.stop_acceptance_rate is not None and not 0 <= self.stop_acceptance_rate <= 1:
            raise ValueError(
                f"stop_acceptance_rate: expected in [0, 1], got {self.stop_acceptance_rate}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class EpisodeRecord:
    """What one episode produced (episode 0 is the evaluation of the initial model).

    ``accepted_samples`` counts the accepted samples in the training set; ``mean_lambda``
    is the mean lambda of the episode's samples.
    """

    episode: int
    oracle_success_rate: float | None
    goal_acceptance_rate: float | None
    coverage: float
    accepted_samples: int
    forgotten: bool
    n_states: int
    sample_acceptance_rate: float | None
    mean_lambda: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ImproveResult:
    """The outcome of :func:`self_improve`.

    Attributes
    ----------
    action_model : ActionModel
        The final action model.
    episodes : list of EpisodeRecord
        Episode 0 (the initial model) then one per episode run.
    iterations : list of dict
        One record per sampled execution (see :func:`self_improve`).
    examples : list of array, each shape (m, 7)
        The final training set, the paper's sigma (object frame).
    G : list of int
        All monitoring results including the initial entries.
    stopped_early : bool
    """

    action_model: ActionModel
    episodes: list[EpisodeRecord]
    iterations: list[dict[str, Any]]
    examples: list[np.ndarray]
    G: list[int]
    stopped_early: bool


# ----------------------------------------------------------------------------------- Algorithm 1
def self_improve(
    goal_model: GoalModel,
    action_model: ActionModel,
    user_demos: Sequence[np.ndarray] | None,
    env: Environment,
    config: ImproveConfig | None = None,
    rng: np.random.Generator | int | None = 0,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    metadata: dict[str, Any] | None = None,
) -> ImproveResult:
    """Algorithm 1: improve ``action_model`` by sampling, executing and monitoring.

    Parameters
    ----------
    goal_model : GoalModel
        ``theta_G``, fixed during the run.
    action_model : ActionModel
        ``theta_A``, the initial action model (usually learned from ``user_demos``).
    user_demos : list of array, each shape (m_d, 7)
        ``D_A``, the user's action demonstrations in the object frame (None when resuming: the
        saved state holds them).
    env : Environment
        Where samples are executed.
    config : ImproveConfig, optional
        Defaults to ``ImproveConfig()``; when resuming, the saved config is used and a given
        ``config`` must equal it.
    rng : Generator or int
        The single source of randomness of the run (sampling, object poses, relearning seeds);
        ignored when resuming (the saved generator state continues).
    out_dir : path, optional
        Run folder (:class:`RunStore`); required for ``resume``.
    resume : bool
        Continue the run saved in ``out_dir``.
    progress : callable(kind, record), optional
        Called with ``("iteration", record)`` after each sampled execution and
        ``("episode", record)`` after each episode (episode 0 included).
    metadata : dict, optional
        JSON-serialisable facts about the run (skill, seed, where the demonstrations came from),
        written into ``config.json`` and ``summary.json``.

    Returns
    -------
    ImproveResult

    Notes
    -----
    Iteration records hold ``episode``, ``iteration`` (1-based), ``r``, ``lambda``,
    ``coverage`` (of the model that drew the sample) and :meth:`Attempt.record`'s fields.
    """
    store = RunStore(out_dir)
    if resume:
        state = store.resume(config)
    else:
        state = RunState.start(action_model, user_demos, config or ImproveConfig(), rng, metadata)
        store.start(state, goal_model)
    cfg = state.config
    if state.episode == 0:  # the initial model's evaluation is "episode 0"
        _end_episode(state, store, goal_model, env, progress)
    while not state.done:  # line 3
        while state.iteration < cfg.n_iterations:  # line 4
            r = float(np.mean(state.G[-cfg.window :]))  # line 5
            lam = step_size(r, cfg.h, cfg.alpha) if cfg.adaptive else 1.0  # line 6
            if cfg.use_failures:  # lines 7-9, away from the failed samples (FailureModel)
                a, n_rejected = _attempt_avoiding_failures(state, goal_model, env, lam)
                state.samples.append(a.sample)
            else:
                a = attempt(state.action, goal_model, env, lam, state.rng)  # lines 7-9
            state.G.append(a.g)  # line 10
            if a.g == 1:  # lines 11-13
                state.examples.append(a.sample)
            state.lambdas.append(lam)
            state.iteration += 1
            record = {
                "type": "iteration",
                "episode": state.episode,
                "iteration": state.iteration,
                "r": r,
                "lambda": lam,
                "coverage": state.action.coverage(),
                **a.record(),
            }
            if cfg.use_failures:
                record["rejected"] = n_rejected
            store.log(state, record)
            store.save_state(state)
            if progress:
                progress("iteration", record)
        if not state.forgotten and forget_user_data(state.G, cfg.k, cfg.window):  # line 15
            state.examples = state.examples[state.n_user :]  # line 16
            state.forgotten = True
        state.action = ActionModel.learn(  # line 18
            state.examples,
            random_state=int(state.rng.integers(2**31 - 1)),
            n_restarts=cfg.n_restarts,
            tol_per_observation=cfg.tol_per_observation,
        )
        _end_episode(state, store, goal_model, env, progress)
    return store.result(state)


def _end_episode(
    state: RunState,
    store: RunStore,
    goal_model: GoalModel,
    env: Environment,
    progress: Progress | None,
) -> None:
    """Evaluate the episode's model (``n_eval`` executions of samples at lambda = 1, or of its
    mean path), record the episode, check the stopping condition and move on to the next."""
    cfg = state.config
    if cfg.evaluation == "mean":
        mean = state.action.mean_keyframes()
        evaluation = [
            execute_keyframes(mean, goal_model, env, state.rng) for _ in range(cfg.n_eval)
        ]
    else:
        evaluation = [
            attempt(state.action, goal_model, env, 1.0, state.rng) for _ in range(cfg.n_eval)
        ]
    rec = state.episode_record(evaluation)
    store.log(state, {"type": "episode", **rec, "evaluation": [a.record() for a in evaluation]})
    store.save_model(state.action, f"action_episode_{state.episode:03d}")
    rate, goal = cfg.stop_acceptance_rate, rec["goal_acceptance_rate"]
    state.stopped_early = state.episode >= 1 and None not in (rate, goal) and goal >= rate
    state.episode, state.iteration = state.episode + 1, 0
    state.done = state.stopped_early or state.episode > cfg.n_episodes
    store.save_state(state)
    store.write_summary(state)
    if progress:
        progress("episode", rec)


# --------------------------------------------------------------------------- learning from failures
@dataclass(frozen=True, eq=False)
class FailureModel:
    """Where executions failed more often than elsewhere: ``p_fail`` against ``p_success``.

    A two-class Gaussian model of the executed samples of one path length (object-frame
    keyframes, the quaternions put on the hemisphere of ``reference`` first): per keyframe and
    coordinate, the failed samples are ``N(fail_mean, var)``, the accepted ones
    ``N(success_mean, var)``, with one within-class variance (linear discriminant analysis with
    diagonal covariances). The class means are shrunken centroids (Tibshirani, Hastie,
    Narasimhan & Chu, "Diagnosis of multiple cancer types by shrunken centroids of gene
    expression", PNAS 99, 2002): each coordinate's difference from the overall mean, in
    standard errors, is soft-thresholded at ``shrinkage``, so a coordinate in which failures and
    successes do not differ clearly does not steer. See "Learning from failures" in the module
    docstring for the rule and why.

    Attributes
    ----------
    reference : array, shape (m, 4)
        The quaternions the samples are aligned to (the action model's mean keyframes).
    fail_mean, success_mean : array, shape (m, 7)
        The shrunken class means.
    var : array, shape (m, 7)
        The pooled within-class variances, floored at :attr:`VAR_FLOOR`.
    n_failed, n_executed : int
        The samples behind the model.
    """

    reference: np.ndarray
    fail_mean: np.ndarray
    success_mean: np.ndarray
    var: np.ndarray
    n_failed: int
    n_executed: int

    #: Floor on every variance (metres^2, quaternion units^2): ActionModel's ``reg_covar``.
    VAR_FLOOR = 1e-6

    @classmethod
    def fit(
        cls,
        samples: Sequence[np.ndarray],
        verdicts: Sequence[int | None],
        reference: np.ndarray,
        min_failures: int = 2,
        min_successes: int = 1,
        shrinkage: float = 1.0,
    ) -> FailureModel | None:
        """Fit to the executed samples of the path length of ``reference``.

        Parameters
        ----------
        samples : list of array, each shape (m_i, 7)
            Executed samples, object frame; those with ``m_i != len(reference)`` are left out.
        verdicts : sequence of {0, 1, None}
            The goal model's verdict of each (``g``; 0 and None are failures).
        reference : array, shape (m, 4)
        min_failures, min_successes : int
            Fewer failed (accepted) samples of length m than this: None, nothing to steer by.
        shrinkage : float
            The soft threshold on the class means' t-statistics, >= 0 (0: plain class means).

        Returns
        -------
        FailureModel or None
        """
        ref = np.asarray(reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 4:
            raise ValueError(f"reference: expected shape (m, 4), got {ref.shape}")
        if not (math.isfinite(shrinkage) and shrinkage >= 0):
            raise ValueError(f"shrinkage: expected a finite value >= 0, got {shrinkage!r}")
        if len(samples) != len(verdicts):
            raise ValueError(
                f"samples and verdicts: expected one verdict per sample, got {len(samples)} "
                f"samples and {len(verdicts)} verdicts"
            )
        keep = [i for i, x in enumerate(samples) if np.shape(x) == (len(ref), 7)]
        if not keep:
            return None
        X = cls._aligned(np.stack([samples[i] for i in keep]), ref)
        failed = np.array([not verdicts[i] for i in keep])
        n, n_f = len(keep), int(failed.sum())
        if n_f < min_failures or n - n_f < min_successes:
            return None
        all_mean = X.mean(axis=0)
        means, within = [], np.zeros(X.shape[1:])
        for group in (X[failed], X[~failed]):
            means.append(group.mean(axis=0))
            within += ((group - means[-1]) ** 2).sum(axis=0)
        var = np.maximum(within / max(n - 2, 1), cls.VAR_FLOOR)
        # shrunken centroids: each class's t-statistics against the overall mean, soft-thresholded
        shrunk = []
        for mean, n_k in zip(means, (n_f, n - n_f), strict=True):
            se = np.sqrt(var * max(1.0 / n_k - 1.0 / n, 0.0))
            t = np.divide(mean - all_mean, se, out=np.zeros_like(se), where=se > 0)
            shrunk.append(all_mean + se * np.sign(t) * np.maximum(np.abs(t) - shrinkage, 0.0))
        return cls(
            reference=ref,
            fail_mean=shrunk[0],
            success_mean=shrunk[1],
            var=var,
            n_failed=n_f,
            n_executed=n,
        )

    @staticmethod
    def _aligned(X: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """(..., m, 7) with every keyframe's quaternion on its reference's hemisphere."""
        out = np.array(X, dtype=float)
        out[..., 3:] = align_hemisphere(out[..., 3:], reference)
        return out

    def log_ratio(self, x: np.ndarray) -> float | np.ndarray:
        """``log p_fail(x) - log p_success(x)``, which is > 0 iff ``P(fail | x) > P(fail)``.

        Parameters
        ----------
        x : array, shape (m, 7) or (n, m, 7)

        Returns
        -------
        float, or array of shape (n,)
        """
        X = np.asarray(x, dtype=float)
        if X.shape[-2:] != self.fail_mean.shape:
            raise ValueError(f"x: expected shape (..., {len(self.reference)}, 7), got {X.shape}")
        X = self._aligned(X, self.reference)
        # -(x - mf)^2 / 2v + (x - ms)^2 / 2v = (mf - ms) (x - (mf + ms) / 2) / v
        mf, ms = self.fail_mean, self.success_mean
        lr = np.sum((mf - ms) * (X - 0.5 * (mf + ms)) / self.var, axis=(-2, -1))
        return float(lr) if np.ndim(lr) == 0 else lr

    def rejects(self, x: np.ndarray) -> bool | np.ndarray:
        """``log p_fail(x) > log p_success(x)``: more likely a failure here than on average."""
        lr = self.log_ratio(x)
        return bool(lr > 0) if np.ndim(lr) == 0 else lr > 0


def sample_avoiding_failures(
    action: ActionModel,
    lam: float,
    rng: np.random.Generator,
    failures: FailureModel | None,
    max_redraws: int = 10,
) -> tuple[np.ndarray, int]:
    """``sample(theta_A, lambda)``, drawn again while ``failures`` rejects it.

    Parameters
    ----------
    action : ActionModel
    lam : float
    rng : numpy.random.Generator
        Every draw comes from it: ``1 + rejected`` samples (at most ``1 + max_redraws``).
    failures : FailureModel or None
        None: one plain sample.
    max_redraws : int

    Returns
    -------
    sample : array, shape (m, 7)
        The first draw not rejected; if every draw was rejected, the one with the smallest
        :meth:`FailureModel.log_ratio`.
    rejected : int
        How many draws were rejected (``1 + max_redraws`` when all were).
    """
    x = action.sample(lam, rng)
    if failures is None:
        return x, 0
    best, best_lr = x, failures.log_ratio(x)
    lr, rejected = best_lr, 0
    while lr > 0:
        rejected += 1
        if rejected > max_redraws:
            return best, rejected
        x = action.sample(lam, rng)
        lr = failures.log_ratio(x)
        if lr < best_lr:
            best, best_lr = x, lr
    return x, rejected


def _attempt_avoiding_failures(
    state: RunState, goal_model: GoalModel, env: Environment, lam: float
) -> tuple[Attempt, int]:
    """Lines 7-9 with ``use_failures``: the sample (after rejections), reset, execute, monitor."""
    failures = FailureModel.fit(
        state.samples, state.G[state.config.window :], state.action.mean_keyframes()[:, 3:]
    )
    sample, rejected = sample_avoiding_failures(
        state.action, lam, state.rng, failures, state.config.max_redraws
    )
    return execute_keyframes(sample, goal_model, env, state.rng), rejected


# ------------------------------------------------------------------------------------- run state
@dataclass(eq=False)
class RunState:
    """Everything needed to continue a run (serialised by :class:`RunStore`).

    Attributes
    ----------
    config : ImproveConfig
    rng : numpy.random.Generator
        The run's one source of randomness.
    G : list of int
        Monitoring results, the ``window`` initial entries first (Alg. 1, line 2).
    examples : list of array, each shape (m, 7)
        The paper's sigma: the user's demonstrations (until forgotten), then accepted samples.
    n_user : int
        How many of ``examples`` are the user's demonstrations (the first ones).
    forgotten : bool
        Whether the user's demonstrations have been dropped.
    episode : int
        The episode in progress (1-based); 0 before the initial model's evaluation.
    iteration : int
        Iterations completed in the episode in progress.
    action : ActionModel
        The current ``theta_A``.
    episodes : list of dict
        :class:`EpisodeRecord` of each episode done, episode 0 first.
    n_log_lines : int
        Lines of ``log.jsonl`` that belong to this state.
    lambdas : list of float
        The lambda of every sample drawn.
    samples : list of array, each shape (m, 7)
        With ``use_failures`` only: every executed sample, in the order of ``G[window:]`` (the
        failed ones included); empty otherwise.
    metadata : dict
    done, stopped_early : bool
    """

    config: ImproveConfig
    rng: np.random.Generator
    G: list[int]
    examples: list[np.ndarray]
    n_user: int
    forgotten: bool
    episode: int
    iteration: int
    action: ActionModel
    episodes: list[dict[str, Any]] = field(default_factory=list)
    n_log_lines: int = 0
    lambdas: list[float] = field(default_factory=list)
    samples: list[np.ndarray] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    done: bool = False
    stopped_early: bool = False

    @classmethod
    def start(
        cls,
        action: ActionModel,
        user_demos: Sequence[np.ndarray] | None,
        config: ImproveConfig,
        rng: np.random.Generator | int | None,
        metadata: dict[str, Any] | None,
    ) -> RunState:
        """The state before the initial evaluation (Alg. 1, lines 1-2)."""
        demos = [np.asarray(d, dtype=float) for d in (user_demos or [])]
        if not demos:
            raise ValueError("user_demos: expected at least one demonstration, got none")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        # a private copy: the caller's generator is not advanced by the run
        own = np.random.default_rng()
        own.bit_generator.state = gen.bit_generator.state
        return cls(
            config=config,
            rng=own,
            G=[i % 2 for i in range(config.window)],  # line 2
            examples=list(demos),  # line 1
            n_user=len(demos),
            forgotten=False,
            episode=0,
            iteration=0,
            action=action,
            metadata=dict(metadata or {}),
        )

    def episode_record(self, evaluation: Sequence[Attempt]) -> dict[str, Any]:
        """The :class:`EpisodeRecord` (as a dict) of the episode in progress; appended."""
        oracle_rate, goal_rate = None, None
        if evaluation:
            goal_rate = float(np.mean([a.g for a in evaluation]))
            oracle = [a.oracle for a in evaluation]
            oracle_rate = None if None in oracle else float(np.mean(oracle))
        n_pad, e = self.config.window, self.episode
        its = self.G[n_pad + (e - 1) * self.config.n_iterations :] if e else []
        rec = EpisodeRecord(
            episode=e,
            oracle_success_rate=oracle_rate,
            goal_acceptance_rate=goal_rate,
            coverage=self.action.coverage(),
            accepted_samples=len(self.examples) - (0 if self.forgotten else self.n_user),
            forgotten=self.forgotten,
            n_states=self.action.n_states,
            sample_acceptance_rate=float(np.mean(its)) if its else None,
            mean_lambda=float(np.mean(self.lambdas[-len(its) :])) if its else None,
        ).to_dict()
        self.episodes.append(rec)
        return rec

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["config"] = self.config.to_dict()
        d["rng"] = self.rng.bit_generator.state
        d["examples"] = [np.asarray(x).tolist() for x in self.examples]
        d["samples"] = [np.asarray(x).tolist() for x in self.samples]
        d["action"] = self.action.to_dict()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RunState:
        d = dict(d)
        rng = np.random.default_rng()
        rng.bit_generator.state = d["rng"]
        d["rng"] = rng
        d["config"] = ImproveConfig(**d["config"])
        d["examples"] = [np.asarray(x, dtype=float) for x in d["examples"]]
        d["samples"] = [np.asarray(x, dtype=float) for x in d.get("samples", [])]
        d["action"] = ActionModel.from_dict(d["action"])
        return cls(**d)


class RunStore:
    """A run folder, written atomically as the run goes (or nothing, for ``out_dir=None``).

    Files: ``config.json`` (the config and the run's metadata), ``log.jsonl`` (one record per
    iteration and per episode, appended), ``state.json`` (:class:`RunState`, after every step),
    ``summary.json`` (the episode records so far) and ``models/`` (``goal.json``,
    ``action_initial.json``, ``action_episode_NNN.json``, ``action_final.json``).
    """

    def __init__(self, out_dir: str | os.PathLike | None) -> None:
        self.out = Path(out_dir) if out_dir is not None else None
        self._iterations: list[dict[str, Any]] = []

    def start(self, state: RunState, goal_model: GoalModel) -> None:
        """A new run: the folder, its config, an empty log and the initial models."""
        if self.out is None:
            return
        (self.out / "models").mkdir(parents=True, exist_ok=True)
        config = {"improve": state.config.to_dict(), **state.metadata}
        write_json(self.out / "config.json", {**config, "environment": environment()})
        write_jsonl(self.out / "log.jsonl", [])
        self.save_model(state.action, "action_initial")
        goal_model.save(self.out / "models" / "goal.json")

    def resume(self, config: ImproveConfig | None) -> RunState:
        """The saved state; the folder brought back to it.

        The log is cut back to the lines the state knows of (a line appended after the last
        saved state, or torn by a crash, goes) and the summary is rewritten from the state (a
        crash between writing the state and the summary leaves the summary one episode behind).

        Raises
        ------
        ValueError
            No ``out_dir``, no saved run in it, a ``state.json`` or ``log.jsonl`` that is not
            what the run wrote (each named), or a ``config`` that differs from the saved one.
        """
        if self.out is None:
            raise ValueError("resume=True needs the out_dir of the run to resume")
        path = self.out / "state.json"
        if not path.exists():
            raise ValueError(f"resume: no run to resume in {self.out} (no state.json)")
        saved = read_json(path)
        if not isinstance(saved, dict):
            kind = "array" if isinstance(saved, list) else type(saved).__name__
            raise ValueError(f"{path}: expected the state of a run, got a JSON {kind}")
        try:
            state = RunState.from_json(saved)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"{path}: expected the state of a run, got {what}") from None
        if config is not None and config != state.config:
            changed = ", ".join(
                f"{f.name}={getattr(state.config, f.name)!r} (not {getattr(config, f.name)!r})"
                for f in fields(ImproveConfig)
                if getattr(config, f.name) != getattr(state.config, f.name)
            )
            raise ValueError(f"resume: the run in {self.out} was started with {changed}")
        truncate_jsonl(self.out / "log.jsonl", state.n_log_lines)
        self.write_summary(state)
        return state

    def log(self, state: RunState, record: dict[str, Any]) -> None:
        """Append a record to the log (and count it in the state)."""
        if record["type"] == "iteration":
            self._iterations.append(record)
        if self.out is not None:
            append_jsonl(self.out / "log.jsonl", record)
        state.n_log_lines += 1

    def save_state(self, state: RunState) -> None:
        if self.out is not None:
            write_json(self.out / "state.json", state.to_json())

    def save_model(self, action: ActionModel, name: str) -> None:
        if self.out is not None:
            action.save(self.out / "models" / f"{name}.json")

    def write_summary(self, state: RunState) -> None:
        if self.out is not None:
            write_json(
                self.out / "summary.json",
                {
                    **state.metadata,
                    "config": state.config.to_dict(),
                    "initial": state.episodes[0] if state.episodes else None,
                    "episodes": state.episodes[1:],
                    "stopped_early": state.stopped_early,
                    "done": state.done,
                },
            )

    def result(self, state: RunState) -> ImproveResult:
        """The run's :class:`ImproveResult`; its final model is saved as ``action_final``."""
        self.save_model(state.action, "action_final")
        iterations = self._iterations
        if self.out is not None:  # a resumed run also returns the iterations before it resumed
            iterations = [r for r in read_log(self.out / "log.jsonl") if r["type"] == "iteration"]
        return ImproveResult(
            action_model=state.action,
            episodes=[EpisodeRecord(**e) for e in state.episodes],
            iterations=iterations,
            examples=[np.asarray(s) for s in state.examples],
            G=list(state.G),
            stopped_early=state.stopped_early,
        )


def read_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a run's ``log.jsonl`` (iterations and episodes, in order)."""
    return read_jsonl(path)
