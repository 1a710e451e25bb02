"""Self-improvement of a learned action model guided by a learned goal model (paper, Sec. IV).

:func:`step_size` is Eq. 1, :func:`self_improve` is Algorithm 1 (the paper's line numbers as
comments) and :func:`forget_user_data` its ``forgetUserData``; lines 7-9 are
:func:`keyframe_lfd.environment.attempt`. Only the :class:`~keyframe_lfd.environment.Environment`
contract is known here, never the simulator. Algorithm 1, as the paper lists it::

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

sigma is :attr:`RunState.examples`. Where the paper is silent (:class:`ImproveConfig`): G starts
alternating 0, 1 (the first r is 0.5 for an even ``window``, 0.4 for w = 5); ``forgetUserData``
is true, for good, once ``k`` samples were accepted; after every episode ``n_eval`` executions at
lambda = 1 (and/or of the mean path, ``evaluation``) evaluate the model (episode 0: the initial
one) and never feed the training set; they draw from a generator of their own when given one
(``eval_rng``), so that how a run is evaluated does not change what it does;
``stop_acceptance_rate`` may end the run early.

With ``use_failures`` (the paper's future work, Sec. VI; off by default) every executed sample is
kept with its verdict, and a sample that :class:`FailureModel` rejects, ``p_fail(x) >
p_success(x)``, is drawn again up to ``max_redraws`` times (docs/decisions/algorithm1.md,
"Learning from failures"). The whole :class:`RunState` is saved atomically after every iteration
and episode, so a killed run resumes from its last complete iteration and ends as an
uninterrupted run would.

With ``update="map"`` (our method, :mod:`keyframe_lfd.map_update`; off by default) line 18 is
the posterior of the demonstrations' model given the accepted samples, updated as each is
accepted, and line 15 does not apply: the prior fades by the weight of the evidence.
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
from keyframe_lfd.io import read_jsonl
from keyframe_lfd.layout import POSE, KeyframeLayout
from keyframe_lfd.map_update import MapPrior, map_update
from keyframe_lfd.models import TOL_PER_OBSERVATION, ActionModel, GoalModel
from keyframe_lfd.runfolder import RunFolder, RunWriter

#: How an episode's model can be evaluated (:attr:`ImproveConfig.evaluation`).
EVALUATIONS = ("sample", "mean", "both")

#: How the action model is learned from the training set (:attr:`ImproveConfig.update`).
UPDATES = ("relearn", "map")

#: With :attr:`ImproveConfig.lambda_doubling`: lambda grows by at most ``2 **`` this (the
#: samples' spread by at most 4 times).
MAX_DOUBLINGS = 4

__all__ = [
    "EVALUATIONS",
    "EpisodeRecord",
    "FailureModel",
    "ImproveConfig",
    "ImproveResult",
    "MAX_DOUBLINGS",
    "RunState",
    "UPDATES",
    "forget_user_data",
    "read_log",
    "rejected_in_a_row",
    "resume_state",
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


def rejected_in_a_row(G: Sequence[int | None]) -> int:
    """How many of the latest monitoring results are rejections (0 or None), back to the last
    acceptance."""
    n = 0
    for g in reversed(G):
        if g == 1:
            break
        n += 1
    return n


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
        Steer sampling away from the failed samples (:class:`FailureModel`); False is the
        paper's Algorithm 1.
    max_redraws : int
        With ``use_failures``: how many times a rejected sample is drawn again, >= 0.
    evaluation : {"sample", "mean", "both"}
        How each episode's model is evaluated, at new object poses: ``n_eval`` samples at
        ``lambda = 1`` (the paper's procedure: "the average success over 5 executions" of a
        model), ``n_eval`` executions of its mean path (*optimalPath*, what a user deploys, as
        the baselines evaluate their current mean), or both, samples first
        (:class:`EpisodeRecord`).
    tol_per_observation : float or None
        Baum-Welch convergence per observation for every model the run learns (the initial
        action and goal models, each relearning; :class:`keyframe_lfd.hmm.GaussianHMM`);
        default :data:`keyframe_lfd.models.TOL_PER_OBSERVATION`; None: the absolute tolerance.
    update : {"relearn", "map"}
        Line 18: ``"relearn"`` the paper's (Baum-Welch and BIC on the training set, after
        ``forgetUserData``), ``"map"`` the posterior of the initial model given the accepted
        samples, after each accepted sample (:func:`keyframe_lfd.map_update.map_update`; not
        with ``use_failures``).
    prior_mean_strength, prior_cov_strength : float
        With ``update="map"``: ``kappa`` and ``nu`` of :class:`~keyframe_lfd.map_update.MapPrior`.
    lambda_doubling : int or None
        Line 6 for a model that finds nothing: lambda is multiplied by ``2 ** (s / n)``, ``s``
        the samples rejected in a row (since the last accepted one), ``n`` this setting, so the
        search widens until a sample is accepted; at most by ``2 ** MAX_DOUBLINGS`` (a bound on
        how far a robot is sent, not a tuned value). None (the paper's): Eq. 1 alone.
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
    tol_per_observation: float | None = TOL_PER_OBSERVATION
    update: str = "relearn"
    prior_mean_strength: float = MapPrior.mean_strength
    prior_cov_strength: float = MapPrior.cov_strength
    lambda_doubling: int | None = None

    def __post_init__(self) -> None:
        for name in ("n_episodes", "n_iterations", "window", "k", "n_restarts"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if int(self.n_eval) != self.n_eval or self.n_eval < 0:
            raise ValueError(f"n_eval: expected an integer >= 0, got {self.n_eval!r}")
        if self.evaluation not in EVALUATIONS:
            raise ValueError(f"evaluation: expected one of {EVALUATIONS}, got {self.evaluation!r}")
        if int(self.max_redraws) != self.max_redraws or self.max_redraws < 0:
            raise ValueError(f"max_redraws: expected an integer >= 0, got {self.max_redraws!r}")
        if self.tol_per_observation is not None and not self.tol_per_observation > 0:
            raise ValueError(
                f"tol_per_observation: expected > 0 or None, got {self.tol_per_observation!r}"
            )
        step_size(0.5, self.h, self.alpha)  # validates h and alpha
        if self.update not in UPDATES:
            raise ValueError(f"update: expected one of {UPDATES}, got {self.update!r}")
        if self.update == "map" and self.use_failures:
            raise ValueError("update='map' and use_failures: expected one of them, got both")
        self.map_prior()  # validates the strengths
        d = self.lambda_doubling
        if d is not None and (isinstance(d, bool) or int(d) != d or d < 1):
            raise ValueError(f"lambda_doubling: expected a positive integer or None, got {d!r}")
        if self.stop_acceptance_rate is not None and not 0 <= self.stop_acceptance_rate <= 1:
            raise ValueError(
                f"stop_acceptance_rate: expected in [0, 1], got {self.stop_acceptance_rate}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def map_prior(self) -> MapPrior:
        """The strengths of the MAP update's prior (:attr:`prior_mean_strength`, ...)."""
        return MapPrior(self.prior_mean_strength, self.prior_cov_strength)


@dataclass(frozen=True)
class EpisodeRecord:
    """What one episode produced (episode 0 is the evaluation of the initial model).

    ``oracle_success_rate`` and ``goal_acceptance_rate`` are those of the configured evaluation
    (the samples' with ``"sample"`` and ``"both"``, the mean path's with ``"mean"``); the
    ``sample_*`` and ``mean_*`` fields are each evaluation's by name, None when it did not run.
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
    sample_oracle_success_rate: float | None = None
    sample_goal_acceptance_rate: float | None = None
    mean_oracle_success_rate: float | None = None
    mean_goal_acceptance_rate: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def rates(evaluation: Sequence[Attempt]) -> tuple[float | None, float | None]:
    """``(oracle success rate, goal acceptance rate)`` of some executions: None for none (and
    the oracle's None when an execution has no oracle)."""
    if not evaluation:
        return None, None
    oracle = [a.oracle for a in evaluation]
    oracle_rate = None if None in oracle else float(np.mean(oracle))
    return oracle_rate, float(np.mean([a.g for a in evaluation]))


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
    examples : list of array, each shape (m, D)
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
    eval_rng: np.random.Generator | int | None = None,
) -> ImproveResult:
    """Algorithm 1: improve ``action_model`` by sampling, executing and monitoring.

    Parameters
    ----------
    goal_model : GoalModel
        ``theta_G``, fixed during the run.
    action_model : ActionModel
        ``theta_A``, the initial action model (usually learned from ``user_demos``).
    user_demos : list of array, each shape (m_d, D)
        ``D_A``, the user's action demonstrations in the object frame, in ``action_model``'s
        layout (None when resuming: the saved state holds them).
    env : Environment
        Where samples are executed.
    config : ImproveConfig, optional
        Defaults to ``ImproveConfig()``; when resuming, the saved config is used and a given
        ``config`` must equal it.
    rng : Generator or int
        The source of randomness of the run (sampling, object poses, relearning seeds);
        ignored when resuming (the saved generator state continues).
    out_dir : path, optional
        Run folder (:class:`keyframe_lfd.runfolder.RunFolder`); required for ``resume``.
    resume : bool
        Continue the run saved in ``out_dir``.
    progress : callable(kind, record), optional
        Called with ``("iteration", record)`` after each sampled execution and
        ``("episode", record)`` after each episode (episode 0 included).
    metadata : dict, optional
        JSON-serialisable facts about the run (skill, seed, where the demonstrations came from),
        written into ``config.json`` and ``summary.json``.
    eval_rng : Generator or int, optional
        The evaluations' own randomness (their samples and object poses), so that the run does
        the same whatever its evaluation; None: they draw from ``rng``. Ignored when resuming.

    Returns
    -------
    ImproveResult

    Notes
    -----
    Iteration records hold ``episode``, ``iteration`` (1-based), ``r``, ``lambda``,
    ``coverage`` (of the model that drew the sample) and :meth:`Attempt.record`'s fields.
    """
    store = RunWriter(out_dir)
    if resume:
        state = resume_state(store, config)
    else:
        state = RunState.start(
            action_model, user_demos, config or ImproveConfig(), rng, metadata, eval_rng
        )
        store.start(state, "improve", {"action_initial": action_model, "goal": goal_model})
    cfg = state.config
    if state.episode == 0:  # the initial model's evaluation is "episode 0"
        _end_episode(state, store, goal_model, env, progress)
    while not state.done:  # line 3
        while state.iteration < cfg.n_iterations:  # line 4
            r = float(np.mean(state.G[-cfg.window :]))  # line 5
            lam = step_size(r, cfg.h, cfg.alpha) if cfg.adaptive else 1.0  # line 6
            if cfg.lambda_doubling is not None:
                streak = rejected_in_a_row(state.G[cfg.window :]) / cfg.lambda_doubling
                lam *= 2.0 ** min(streak, MAX_DOUBLINGS)
            coverage = state.action.coverage()  # of the model that draws the sample
            a, rejected = _sample_execute_monitor(state, goal_model, env, lam)  # lines 7-9
            state.G.append(a.g)  # line 10
            if a.g == 1:  # lines 11-13
                state.examples.append(a.sample)
                if cfg.update == "map":  # the MAP variant's line 18, at once
                    state.action = _map(state)
            _end_iteration(state, store, progress, r, lam, a, rejected, coverage)
        if cfg.update == "relearn":
            if not state.forgotten and forget_user_data(state.G, cfg.k, cfg.window):  # line 15
                state.examples = state.examples[state.n_user :]  # line 16
                state.forgotten = True
            state.action = _learn(state)  # line 18
        _end_episode(state, store, goal_model, env, progress)
    return ImproveResult(
        action_model=state.action,
        episodes=[EpisodeRecord(**e) for e in state.episodes],
        iterations=store.iterations(),
        examples=[np.asarray(s) for s in state.examples],
        G=list(state.G),
        stopped_early=state.stopped_early,
    )


def _sample_execute_monitor(
    state: RunState, goal_model: GoalModel, env: Environment, lam: float
) -> tuple[Attempt, int | None]:
    """Lines 7-9, ``T = sample(theta_A, lambda)``, ``Q = execute(T, rho_obj)``, ``g =
    monitor(theta_G, Q)``: the attempt and None; with ``use_failures`` the sample is drawn away
    from the failed ones (:class:`FailureModel`) and kept, and the number of rejected draws
    comes with the attempt."""
    if not state.config.use_failures:
        return attempt(state.action, goal_model, env, lam, state.rng), None
    a, rejected = _attempt_avoiding_failures(state, goal_model, env, lam)
    state.samples.append(a.sample)
    return a, rejected


def _end_iteration(
    state: RunState,
    store: RunWriter,
    progress: Progress | None,
    r: float,
    lam: float,
    a: Attempt,
    rejected: int | None,
    coverage: float,
) -> None:
    """Record the iteration's sample (its ``lambda``, the log record, the saved state) and move
    on to the next; ``rejected``, if not None, goes into the record, ``coverage`` is the
    drawing model's."""
    state.lambdas.append(lam)
    state.iteration += 1
    record = {
        "type": "iteration",
        "episode": state.episode,
        "iteration": state.iteration,
        "r": r,
        "lambda": lam,
        "coverage": coverage,
        **a.record(),
    }
    if rejected is not None:
        record["rejected"] = rejected
    store.log(state, record)
    store.save_state(state)
    if progress:
        progress("iteration", record)


def _learn(state: RunState) -> ActionModel:
    """Line 18, ``theta_A = learn(sigma)``: the same kind of model as ``state.action``, relearned
    on the training set with a seed drawn from the run's generator."""
    return ActionModel.learn(
        state.examples,
        random_state=int(state.rng.integers(2**31 - 1)),
        n_restarts=state.config.n_restarts,
        tol_per_observation=state.config.tol_per_observation,
        layout=state.action.layout,
        topology=state.action.hmm.topology,
    )


def _map(state: RunState) -> ActionModel:
    """The MAP variant's line 18: the initial model's posterior given the accepted samples."""
    if state.prior is None:
        raise ValueError("update='map': the run state holds no prior model")
    return map_update(state.prior, state.examples[state.n_user :], state.config.map_prior())


def resume_state(store: RunWriter | str | os.PathLike, config: ImproveConfig | None) -> RunState:
    """The saved state of the run in a folder (or a :class:`RunWriter` of it), the folder
    brought back to it (:meth:`RunWriter.resume`); ``config``, if given, must be the saved one.

    Raises
    ------
    ValueError
        No run there, a state or log that is not what a run wrote, or other settings (named).
    """
    writer = store if isinstance(store, RunWriter) else RunWriter(store)
    state = writer.resume(RunState.from_json, config, _config_changes)
    writer.write_summary(state)
    return state


def _config_changes(saved: ImproveConfig, given: ImproveConfig) -> str:
    """The settings of ``given`` that differ from the ``saved`` ones, for an error message."""
    return ", ".join(
        f"{f.name}={getattr(saved, f.name)!r} (not {getattr(given, f.name)!r})"
        for f in fields(ImproveConfig)
        if getattr(given, f.name) != getattr(saved, f.name)
    )


def _end_episode(
    state: RunState,
    store: RunWriter,
    goal_model: GoalModel,
    env: Environment,
    progress: Progress | None,
) -> None:
    """Evaluate the episode's model (``n_eval`` executions of samples at lambda = 1, or of its
    mean path), record the episode, check the stopping condition and move on to the next."""
    cfg = state.config
    rng = state.rng if state.eval_rng is None else state.eval_rng
    samples: list[Attempt] = []
    means: list[Attempt] = []
    if cfg.evaluation in ("sample", "both"):
        samples = [attempt(state.action, goal_model, env, 1.0, rng) for _ in range(cfg.n_eval)]
    if cfg.evaluation in ("mean", "both"):
        mean = state.action.mean_keyframes()
        means = [execute_keyframes(mean, goal_model, env, rng) for _ in range(cfg.n_eval)]
    rec = state.episode_record(samples, means)
    primary = means if cfg.evaluation == "mean" else samples
    line = {"type": "episode", **rec, "evaluation": [a.record() for a in primary]}
    if cfg.evaluation == "both":
        line["mean_evaluation"] = [a.record() for a in means]
    store.log(state, line)
    store.save_model(state.action, f"action_episode_{state.episode:03d}")
    rate, goal = cfg.stop_acceptance_rate, rec["goal_acceptance_rate"]
    state.stopped_early = state.episode >= 1 and None not in (rate, goal) and goal >= rate
    state.episode, state.iteration = state.episode + 1, 0
    state.done = state.stopped_early or state.episode > cfg.n_episodes
    if state.done:  # before the state and summary say so: a done run has its final model
        store.save_model(state.action, "action_final")
    store.save_state(state)
    store.write_summary(state)
    if progress:
        progress("episode", rec)


# --------------------------------------------------------------------------- learning from failures
@dataclass(frozen=True, eq=False)
class FailureModel:
    """Where executions failed more often than elsewhere: ``p_fail`` against ``p_success``.

    A two-class Gaussian model of the executed samples of one path length (object-frame
    keyframes of any layout, their quaternions, if they have any, put on the hemisphere of
    ``reference`` first): per keyframe and
    coordinate, the failed samples are ``N(fail_mean, var)``, the accepted ones
    ``N(success_mean, var)``, with one within-class variance (linear discriminant analysis with
    diagonal covariances). The class means are shrunken centroids (Tibshirani, Hastie,
    Narasimhan & Chu, "Diagnosis of multiple cancer types by shrunken centroids of gene
    expression", PNAS 99, 2002): each coordinate's difference from the overall mean, in
    standard errors, is soft-thresholded at ``shrinkage``, so a coordinate in which failures and
    successes do not differ clearly does not steer (docs/decisions/algorithm1.md, "Learning from
    failures").

    Attributes
    ----------
    reference : array, shape (m, 4), or (m, 0) for a layout without orientation
        The quaternions the samples are aligned to (the action model's mean keyframes).
    fail_mean, success_mean : array, shape (m, D)
        The shrunken class means.
    var : array, shape (m, D)
        The pooled within-class variances, floored at :attr:`VAR_FLOOR`.
    n_failed, n_executed : int
        The samples behind the model.
    layout : KeyframeLayout
        The columns of the samples (default: the 7-D pose).
    """

    reference: np.ndarray
    fail_mean: np.ndarray
    success_mean: np.ndarray
    var: np.ndarray
    n_failed: int
    n_executed: int
    layout: KeyframeLayout = POSE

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
        layout: KeyframeLayout = POSE,
    ) -> FailureModel | None:
        """Fit to the executed samples of the path length of ``reference``.

        Parameters
        ----------
        samples : list of array, each shape (m_i, D)
            Executed samples, object frame; those with ``m_i != len(reference)`` are left out.
        verdicts : sequence of {0, 1, None}
            The goal model's verdict of each (``g``; 0 and None are failures).
        reference : array, shape (m, 4), or (m, 0) without orientation
            ``layout.quaternions`` of the action model's mean keyframes.
        min_failures, min_successes : int
            Fewer failed (accepted) samples of length m than this: None, nothing to steer by.
            At least 1 each: a class without samples has no mean.
        shrinkage : float
            The soft threshold on the class means' t-statistics, >= 0 (0: plain class means).
        layout : KeyframeLayout
            The columns of the samples.

        Returns
        -------
        FailureModel or None
        """
        ref = np.asarray(reference, dtype=float)
        n_quat = 4 if layout.orientation else 0
        if ref.ndim != 2 or ref.shape[1] != n_quat:
            raise ValueError(f"reference: expected shape (m, {n_quat}), got {ref.shape}")
        if not (math.isfinite(shrinkage) and shrinkage >= 0):
            raise ValueError(f"shrinkage: expected a finite value >= 0, got {shrinkage!r}")
        for name, least in (("min_failures", min_failures), ("min_successes", min_successes)):
            if isinstance(least, bool) or int(least) != least or least < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {least!r}")
        if len(samples) != len(verdicts):
            raise ValueError(
                f"samples and verdicts: expected one verdict per sample, got {len(samples)} "
                f"samples and {len(verdicts)} verdicts"
            )
        keep = [i for i, x in enumerate(samples) if np.shape(x) == (len(ref), layout.dim)]
        if not keep:
            return None
        X = cls._aligned(np.stack([samples[i] for i in keep]), ref, layout)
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
            layout=layout,
        )

    @staticmethod
    def _aligned(X: np.ndarray, reference: np.ndarray, layout: KeyframeLayout) -> np.ndarray:
        """(..., m, D) with every keyframe's quaternion (if any) on its reference's hemisphere."""
        out = np.array(X, dtype=float)
        if layout.is_pose:
            out[..., 3:] = align_hemisphere(out[..., 3:], reference)
        elif layout.orientation:
            out[..., 3:7] = align_hemisphere(out[..., 3:7], reference)
        return out

    def log_ratio(self, x: np.ndarray) -> float | np.ndarray:
        """``log p_fail(x) - log p_success(x)``, which is > 0 iff ``P(fail | x) > P(fail)``.

        Parameters
        ----------
        x : array, shape (m, D) or (n, m, D)

        Returns
        -------
        float, or array of shape (n,)
        """
        X = np.asarray(x, dtype=float)
        if X.shape[-2:] != self.fail_mean.shape:
            raise ValueError(
                f"x: expected shape (..., {len(self.reference)}, {self.layout.dim}), got {X.shape}"
            )
        X = self._aligned(X, self.reference, self.layout)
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
    sample : array, shape (m, D)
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
    layout = state.action.layout
    failures = FailureModel.fit(
        state.samples,
        state.G[state.config.window :],
        layout.quaternions(state.action.mean_keyframes()),
        layout=layout,
    )
    sample, rejected = sample_avoiding_failures(
        state.action, lam, state.rng, failures, state.config.max_redraws
    )
    return execute_keyframes(sample, goal_model, env, state.rng), rejected


# ------------------------------------------------------------------------------------- run state
@dataclass(eq=False)
class RunState:
    """Everything needed to continue a run (serialised into ``state.json``).

    Attributes
    ----------
    config : ImproveConfig
    rng : numpy.random.Generator
        The run's source of randomness (and its evaluations' without ``eval_rng``).
    G : list of int
        Monitoring results, the ``window`` initial entries first (Alg. 1, line 2).
    examples : list of array, each shape (m, D)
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
    samples : list of array, each shape (m, D)
        With ``use_failures`` only: every executed sample, in the order of ``G[window:]`` (the
        failed ones included); empty otherwise.
    metadata : dict
    done, stopped_early : bool
    eval_rng : numpy.random.Generator or None
        The evaluations' own generator (object poses, samples), None: they draw from ``rng``.
    prior : ActionModel or None
        With ``update="map"``: the initial model, the prior of every update; None otherwise.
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
    eval_rng: np.random.Generator | None = None
    prior: ActionModel | None = None

    @classmethod
    def start(
        cls,
        action: ActionModel,
        user_demos: Sequence[np.ndarray] | None,
        config: ImproveConfig,
        rng: np.random.Generator | int | None,
        metadata: dict[str, Any] | None,
        eval_rng: np.random.Generator | int | None = None,
    ) -> RunState:
        """The state before the initial evaluation (Alg. 1, lines 1-2)."""
        demos = [np.asarray(d, dtype=float) for d in (user_demos or [])]
        if not demos:
            raise ValueError("user_demos: expected at least one demonstration, got none")
        return cls(
            config=config,
            rng=private_copy(rng),
            eval_rng=None if eval_rng is None else private_copy(eval_rng),
            G=[i % 2 for i in range(config.window)],  # line 2
            examples=list(demos),  # line 1
            n_user=len(demos),
            forgotten=False,
            episode=0,
            iteration=0,
            action=action,
            metadata=dict(metadata or {}),
            prior=action if config.update == "map" else None,
        )

    def episode_record(
        self, samples: Sequence[Attempt], means: Sequence[Attempt] = ()
    ) -> dict[str, Any]:
        """The :class:`EpisodeRecord` (as a dict) of the episode in progress, from its
        evaluations (the samples' and the mean path's executions); appended."""
        sample_oracle, sample_goal = rates(samples)
        mean_oracle, mean_goal = rates(means)
        primary = self.config.evaluation != "mean"
        oracle_rate, goal_rate = (
            (sample_oracle, sample_goal) if primary else (mean_oracle, mean_goal)
        )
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
            sample_oracle_success_rate=sample_oracle,
            sample_goal_acceptance_rate=sample_goal,
            mean_oracle_success_rate=mean_oracle,
            mean_goal_acceptance_rate=mean_goal,
        ).to_dict()
        self.episodes.append(rec)
        return rec

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["config"] = self.config.to_dict()
        d["rng"] = self.rng.bit_generator.state
        d["eval_rng"] = None if self.eval_rng is None else self.eval_rng.bit_generator.state
        d["examples"] = [np.asarray(x).tolist() for x in self.examples]
        d["samples"] = [np.asarray(x).tolist() for x in self.samples]
        d["action"] = self.action.to_dict()
        d["prior"] = None if self.prior is None else self.prior.to_dict()
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RunState:
        d = dict(d)
        rng = np.random.default_rng()
        rng.bit_generator.state = d["rng"]
        d["rng"] = rng
        if d.get("eval_rng") is not None:
            own = np.random.default_rng()
            own.bit_generator.state = d["eval_rng"]
            d["eval_rng"] = own
        d["config"] = ImproveConfig(**d["config"])
        d["examples"] = [np.asarray(x, dtype=float) for x in d["examples"]]
        d["samples"] = [np.asarray(x, dtype=float) for x in d.get("samples", [])]
        d["action"] = ActionModel.from_dict(d["action"])
        if d.get("prior") is not None:
            d["prior"] = ActionModel.from_dict(d["prior"])
        return cls(**d)


def private_copy(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A generator of its own in ``rng``'s state (or seeded by it): a run never advances its
    caller's generator."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    own = np.random.default_rng()
    own.bit_generator.state = gen.bit_generator.state
    return own


def read_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a run's ``log.jsonl`` (iterations and episodes, in order); ``path`` is
    the log or its run folder."""
    p = Path(path)
    return RunFolder(p).log() if p.is_dir() else read_jsonl(p)
