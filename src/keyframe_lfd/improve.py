"""Self-improvement of a learned action model guided by a learned goal model.

Implements Sec. IV of Akgun & Thomaz: the adaptive step size (:func:`step_size`, Eq. 1),
Algorithm 1 (:func:`self_improve`), the forgetting of the user's demonstrations
(:func:`forget_user_data`), the per-episode evaluation and the run log. This module depends only on
the :class:`Environment` protocol defined here, never on the simulator.

Algorithm 1, as implemented (line numbers are the paper's)::

    1  sigma <- D_A                       the user's action demonstrations
    2  G <- [0, 1, ..., 0, 1]             ``window`` entries, half 0s and 1s: r starts at 0.5
    3  for episode in 1..n_e:
    4    for iteration in 1..n_r:
    5      r = mean(G[-w:])
    6      lambda = f(r, h, alpha)        (1 for the non-adaptive variant)
    7      T = sample(theta_A, lambda)    object-frame keyframes; object pose from env.reset(rng)
    8      Q = execute(T, rho_obj)        env.execute(to_robot_frame(T, rho_obj))
    9      g = monitor(theta_G, Q)
    10     G <- g
    11-13  if g: sigma <- T
    15   if forgetUserData(G, k): sigma = sigma minus D_A     (once forgotten, always forgotten)
    18   theta_A = learn(sigma)
         then the new model is evaluated with ``n_eval`` executions (goal model and oracle)

Choices where the paper is silent, each a field of :class:`ImproveConfig`:

- The length of the initial G is ``window`` (so the first ``r`` is exactly 0.5, the minimum of
  Eq. 1, and the first samples stay near the model).
- ``forgetUserData(G, k)`` is true once ``k`` monitored samples have succeeded (the successes in
  G beyond its initial padding), i.e. once sigma holds ``k`` robot-made examples.
- Evaluation after each episode executes ``n_eval`` samples at ``lambda = 1`` (the plain *sample*
  procedure, at new random object poses); it is recorded but never feeds sigma. Episode 0 is the
  evaluation of the initial model.
- The optional stopping condition ends the run after an episode whose goal-model evaluation
  success rate reaches ``stop_success_rate``.

Resumability: after every iteration and every episode, the whole state (G, sigma, the current
model, the random generator's state, counters) is written atomically to ``state.json`` in the run
folder, after the iteration's line is appended to ``log.jsonl``. A run killed at any moment
restarts from the last complete iteration (a partial log line is discarded), and because every
random draw comes from the one saved generator, it ends exactly as an uninterrupted run.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.hmm import _strict, write_json_atomic
from keyframe_lfd.models import ActionModel, GoalModel

__all__ = [
    "Environment",
    "EpisodeRecord",
    "Execution",
    "ImproveConfig",
    "ImproveResult",
    "attempt",
    "forget_user_data",
    "read_log",
    "self_improve",
    "step_size",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Execution:
    """What one execution of a keyframe sequence produced.

    Attributes
    ----------
    observations : array, shape (m, 71)
        The goal keyframes Q, one per execution keyframe reached, in the order reached.
    trajectory : array, shape (T, 7)
        The commanded end-effector poses that ran, robot frame.
    success : bool or None
        Ground-truth outcome where the environment knows it (simulation's oracle), else None.
    reason : str
        Why the oracle decided as it did, or why the execution was aborted.
    info : dict
        Anything else the environment wants to report (measured quantities, timings).
    """

    observations: np.ndarray
    trajectory: np.ndarray
    success: bool | None = None
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)


class Environment(Protocol):
    """Where an action model is executed: a simulation or a real robot."""

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start a new trial; return the target object's pose (7,) in the robot frame."""
        ...

    def execute(self, keyframes_robot: np.ndarray) -> Execution:
        """Run a trajectory through the execution keyframes (m, 7), robot frame."""
        ...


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
        Monitoring results, starting with ``n_initial`` padding entries (Alg. 1, line 2).
    k : int
        Successful samples needed before the user demonstrations are dropped.
    n_initial : int
        Length of the padding at the start of G, which is not counted.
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
    stop_success_rate : float or None
        Stop after an episode whose goal-model evaluation success rate reaches this.
    n_restarts : int
        Baum-Welch restarts per state count when relearning the action model.
    """

    n_episodes: int = 10
    n_iterations: int = 5
    adaptive: bool = True
    alpha: float = 0.5
    h: float = 1.75
    window: int = 10
    k: int = 10
    n_eval: int = 10
    stop_success_rate: float | None = None
    n_restarts: int = 10

    def __post_init__(self) -> None:
        for name in ("n_episodes", "n_iterations", "window", "k", "n_restarts"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if int(self.n_eval) != self.n_eval or self.n_eval < 0:
            raise ValueError(f"n_eval: expected an integer >= 0, got {self.n_eval!r}")
        step_size(0.5, self.h, self.alpha)  # validates h and alpha
        if self.stop_success_rate is not None and not 0 <= self.stop_success_rate <= 1:
            raise ValueError(f"stop_success_rate: expected in [0, 1], got {self.stop_success_rate}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class EpisodeRecord:
    """What one episode produced (episode 0 is the evaluation of the initial model)."""

    episode: int
    oracle_success_rate: float | None
    goal_success_rate: float | None
    coverage: float
    successful_samples: int
    forgotten: bool
    n_states: int
    sampling_success_rate: float | None
    mean_step_size: float | None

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
    sigma : list of array, each shape (m, 7)
        The final set of successful examples (object frame).
    G : list of int
        All monitoring results including the initial padding.
    stopped_early : bool
    """

    action_model: ActionModel
    episodes: list[EpisodeRecord]
    iterations: list[dict[str, Any]]
    sigma: list[np.ndarray]
    G: list[int]
    stopped_early: bool


# ---------------------------------------------------------------------------------------- run state
@dataclass
class _State:
    """Everything needed to continue a run; serialised to state.json after every step."""

    config: dict[str, Any]
    rng_state: dict[str, Any]
    G: list[int]
    sigma: list[list[list[float]]]
    n_user: int
    forgotten: bool
    episode: int  # the episode in progress (1-based); 0 = initial evaluation not done yet
    iteration: int  # iterations completed in the episode in progress
    action_model: dict[str, Any]
    episodes: list[dict[str, Any]]
    n_log_lines: int
    lambdas: list[float]
    metadata: dict[str, Any] = field(default_factory=dict)
    done: bool = False
    stopped_early: bool = False


def _evaluate(
    action: ActionModel,
    goal: GoalModel,
    env: Environment,
    n: int,
    rng: np.random.Generator,
) -> list[dict[str, Any]]:
    """Execute ``n`` samples at ``lambda = 1`` (the model as it stands); nothing is learned."""
    return [attempt(action, goal, env, 1.0, rng)[0] for _ in range(n)]


def attempt(
    action: ActionModel,
    goal: GoalModel | None,
    env: Environment,
    scale: float,
    rng: np.random.Generator,
) -> tuple[dict[str, Any], Execution | None]:
    """Lines 7-9 of Algorithm 1: sample, execute at a new object pose, monitor.

    The random draws, in order: the sample (``action.sample(scale, rng)``), then the object pose
    (``env.reset(rng)``). An execution that raises is a failure with the error as its reason (one
    bad sample never ends a run); so is a goal model that cannot score the observations.

    Parameters
    ----------
    action : ActionModel
    goal : GoalModel or None
        None: not monitored (``log_likelihood`` and ``g`` are None).
    env : Environment
    scale : float
        Sampling step size lambda.
    rng : numpy.random.Generator

    Returns
    -------
    record : dict
        ``sample`` (list, shape (m, 7), object frame), ``object_pose`` (list, shape (7,)),
        ``log_likelihood``, ``g`` (0/1), ``oracle`` (bool or None), ``reason``: the log's
        iteration fields.
    execution : Execution or None
        None if the execution raised.
    """
    sample = action.sample(scale, rng)
    object_pose = np.asarray(env.reset(rng), dtype=float)
    execution: Execution | None = None
    try:
        execution = env.execute(action.to_robot_frame(sample, object_pose))
        reason, oracle = execution.reason, execution.success
    except Exception as exc:
        logger.warning("execution failed: %s", exc)
        reason, oracle = f"error: {type(exc).__name__}: {exc}", False
    ll: float | None = None
    g: int | None = None
    if goal is not None:
        ll = -math.inf
        if execution is not None:
            try:
                ll = float(goal.log_likelihood(execution.observations))
            except ValueError as exc:
                logger.warning("goal model could not score the observations: %s", exc)
        g = int(ll > goal.threshold)
    record = {
        "sample": sample.tolist(),
        "object_pose": object_pose.tolist(),
        "log_likelihood": ll,
        "g": g,
        "oracle": None if oracle is None else bool(oracle),
        "reason": reason,
    }
    return record, execution


def _append_line(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(_strict(record), allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _truncate_lines(path: Path, n: int) -> None:
    """Keep the first n complete lines of a JSON-lines file (drops a torn last line too)."""
    if not path.exists():
        return
    with open(path) as f:
        lines = f.readlines()
    kept = [ln for ln in lines[:n] if ln.endswith("\n")]
    with open(path, "w") as f:
        f.writelines(kept)


def read_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a run's ``log.jsonl`` (iterations and episodes, in order)."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def self_improve(
    goal_model: GoalModel,
    action_model: ActionModel,
    user_demos: Sequence[np.ndarray] | None,
    env: Environment,
    config: ImproveConfig | None = None,
    rng: np.random.Generator | int | None = 0,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    progress: Callable[[str, dict[str, Any]], None] | None = None,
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
        ``D_A``, the user's action demonstrations in the object frame (may be None when
        resuming: the saved state holds them).
    env : Environment
        Where samples are executed.
    config : ImproveConfig, optional
    rng : Generator or int
        The single source of randomness of the run (sampling, object poses, relearning seeds).
    out_dir : path, optional
        Run folder: ``config.json``, ``log.jsonl``, ``state.json``, ``summary.json`` and
        ``models/``, all written atomically as the run goes. Required for ``resume``.
    resume : bool
        Continue the run saved in ``out_dir`` (its config and generator state are used; the
        ``config`` and ``rng`` arguments are ignored, and a different config is an error).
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
    Iteration records hold ``episode``, ``iteration`` (1-based), ``r``, ``lambda``, ``sample``
    (object frame, (m, 7) as lists), ``object_pose``, ``log_likelihood``, ``g``, ``oracle``,
    ``reason`` and ``coverage`` (of the model that drew the sample).
    """
    config = config or ImproveConfig()
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is None:
        raise ValueError("resume=True needs the out_dir of the run to resume")
    demos = [np.asarray(d, dtype=float) for d in (user_demos or [])]
    if not demos and not resume:
        raise ValueError("user_demos: expected at least one demonstration, got none")

    state: _State
    if resume and out is not None and (out / "state.json").exists():
        with open(out / "state.json") as f:
            state = _State(**json.load(f))
        saved = ImproveConfig(**state.config)
        if config != ImproveConfig() and config != saved:
            raise ValueError(f"resume: the run was started with {saved}, not {config}")
        config = saved
        _truncate_lines(out / "log.jsonl", state.n_log_lines)
    else:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        state = _State(
            config=config.to_dict(),
            rng_state=gen.bit_generator.state,
            G=[i % 2 for i in range(config.window)],
            sigma=[d.tolist() for d in demos],
            n_user=len(demos),
            forgotten=False,
            episode=0,
            iteration=0,
            action_model=action_model.to_dict(),
            episodes=[],
            n_log_lines=0,
            lambdas=[],
            metadata=dict(metadata or {}),
        )
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "models").mkdir(exist_ok=True)
            write_json_atomic(
                out / "config.json", {"improve": config.to_dict(), **(metadata or {})}
            )
            (out / "log.jsonl").write_text("")
            action_model.save(out / "models" / "action_initial.json")
            goal_model.save(out / "models" / "goal.json")

    gen = np.random.default_rng()
    gen.bit_generator.state = state.rng_state
    action = ActionModel.from_dict(state.action_model)
    n_pad = config.window

    def save_state() -> None:
        state.rng_state = gen.bit_generator.state
        state.action_model = action.to_dict()
        if out is not None:
            write_json_atomic(out / "state.json", asdict(state))

    this_run: list[dict[str, Any]] = []

    def log(record: dict[str, Any]) -> None:
        if record["type"] == "iteration":
            this_run.append(record)
        if out is not None:
            _append_line(out / "log.jsonl", record)
        state.n_log_lines += 1

    def finish_episode(episode: int, eval_records: list[dict[str, Any]]) -> dict[str, Any]:
        oracle_rate, goal_rate = None, None
        if eval_records:
            goal_rate = float(np.mean([r["g"] for r in eval_records]))
            oracle = [r["oracle"] for r in eval_records]
            oracle_rate = None if None in oracle else float(np.mean(oracle))
        its = state.G[n_pad + (episode - 1) * config.n_iterations :] if episode else []
        rec = EpisodeRecord(
            episode=episode,
            oracle_success_rate=oracle_rate,
            goal_success_rate=goal_rate,
            coverage=action.coverage(),
            successful_samples=len(state.sigma) - (0 if state.forgotten else state.n_user),
            forgotten=state.forgotten,
            n_states=action.n_states,
            sampling_success_rate=float(np.mean(its)) if its else None,
            mean_step_size=float(np.mean(state.lambdas[-len(its) :])) if its else None,
        ).to_dict()
        state.episodes.append(rec)
        log({"type": "episode", **rec, "evaluation": eval_records})
        if out is not None:
            action.save(out / "models" / f"action_episode_{episode:03d}.json")
        return rec

    def write_summary() -> None:
        if out is not None:
            write_json_atomic(
                out / "summary.json",
                {
                    **state.metadata,
                    "config": config.to_dict(),
                    "initial": state.episodes[0] if state.episodes else None,
                    "episodes": state.episodes[1:],
                    "stopped_early": state.stopped_early,
                    "done": state.done,
                },
            )

    if state.episode == 0:  # evaluate the initial model
        recs = _evaluate(action, goal_model, env, config.n_eval, gen)
        rec = finish_episode(0, recs)
        state.episode, state.iteration = 1, 0
        save_state()
        write_summary()
        if progress:
            progress("episode", rec)

    while not state.done and state.episode <= config.n_episodes:
        e = state.episode
        while state.iteration < config.n_iterations:
            r = float(np.mean(state.G[-config.window :]))  # line 5
            lam = step_size(r, config.h, config.alpha) if config.adaptive else 1.0  # line 6
            rec, _ = attempt(action, goal_model, env, lam, gen)  # lines 7-9
            state.G.append(rec["g"])  # line 10
            if rec["g"] == 1:  # lines 11-13
                state.sigma.append(rec["sample"])
            state.lambdas.append(lam)
            state.iteration += 1
            full = {
                "type": "iteration",
                "episode": e,
                "iteration": state.iteration,
                "r": r,
                "lambda": lam,
                "coverage": action.coverage(),
                **rec,
            }
            log(full)
            save_state()
            if progress:
                progress("iteration", full)
        # lines 15-17: forget the user data once there are k successful samples
        if not state.forgotten and forget_user_data(state.G, config.k, n_pad):
            state.sigma = state.sigma[state.n_user :]
            state.forgotten = True
        # line 18: relearn
        action = ActionModel.learn(
            [np.asarray(s) for s in state.sigma],
            random_state=int(gen.integers(2**31 - 1)),
            n_restarts=config.n_restarts,
        )
        recs = _evaluate(action, goal_model, env, config.n_eval, gen)
        rec = finish_episode(e, recs)
        stop = (
            config.stop_success_rate is not None
            and rec["goal_success_rate"] is not None
            and rec["goal_success_rate"] >= config.stop_success_rate
        )
        state.episode, state.iteration = e + 1, 0
        if stop:
            state.stopped_early = True
            state.done = True
        if state.episode > config.n_episodes:
            state.done = True
        save_state()
        write_summary()
        if progress:
            progress("episode", rec)

    if out is not None:
        action.save(out / "models" / "action_final.json")
    iterations = this_run
    if out is not None:  # a resumed run also returns the iterations done before it resumed
        iterations = [r for r in read_log(out / "log.jsonl") if r["type"] == "iteration"]
    return ImproveResult(
        action_model=action,
        episodes=[EpisodeRecord(**e) for e in state.episodes],
        iterations=iterations,
        sigma=[np.asarray(s) for s in state.sigma],
        G=list(state.G),
        stopped_early=state.stopped_early,
    )
