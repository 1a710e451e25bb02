"""A baseline run in an environment: Algorithm 1's protocol and budget, rewarded by the goal model.

:func:`run_baseline` starts at the action model's ``optimalPath`` (:func:`search_start`), then
``n_updates`` times asks the optimiser (:class:`BaselineConfig`) for ``n_rollouts`` candidates,
executes each at a new object pose, monitored by the goal model
(:func:`keyframe_lfd.environment.execute_keyframes`), tells their rewards (the goal model's
verdict or its clipped log-likelihood: :func:`goal_reward`, :func:`rollout_rewards`; the oracle is
recorded, never rewarded) and evaluates the new mean with ``n_eval`` executions. Run folders and
records are those of :func:`keyframe_lfd.improve.self_improve`; a run resumes from its last
complete update (:class:`BaselineState`, :func:`resume_state`), its optimiser rebuilt by replaying
the log.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from keyframe_lfd.baselines.optimisers import CMAES, METHODS, Optimizer, make_optimizer
from keyframe_lfd.baselines.parametrisation import SearchStart, _param_dim, search_start
from keyframe_lfd.baselines.validation import _check_finite, _check_positive_int, _float_array
from keyframe_lfd.environment import Attempt, Environment, execute_keyframes
from keyframe_lfd.improve import private_copy, rates
from keyframe_lfd.layout import KeyframeLayout
from keyframe_lfd.runfolder import RunWriter

if TYPE_CHECKING:  # pragma: no cover
    from keyframe_lfd.models import ActionModel, GoalModel


# ---------------------------------------------------------------------------------------------
# the reward
# ---------------------------------------------------------------------------------------------

#: The rewards :class:`BaselineConfig` accepts (see :func:`goal_reward`).
REWARDS = ("binary", "clipped")


def goal_reward(
    log_likelihoods: ArrayLike, threshold: float, kind: str = "binary", floor: float = -math.inf
) -> np.ndarray:
    """The baselines' reward from the goal model: its verdict, or its clipped log-likelihood.

    Parameters
    ----------
    log_likelihoods : array_like, shape (n,)
        ``log p(Q; theta_G)`` of each execution (``-inf``: impossible under the goal model).
    threshold : float
        ``tau_s``.
    kind : {"binary", "clipped"}
        ``"binary"``: 1 if ``log p > tau_s`` else 0, :meth:`GoalModel.monitor`. ``"clipped"``:
        ``min(log p, tau_s)``, graded below the threshold, equal for every success.
    floor : float
        ``"clipped"``: the smallest reward (default none: a ``-inf`` raises ``ValueError``, as do an
        unknown kind and NaNs).

    Returns
    -------
    rewards : ndarray, shape (n,)
    """
    ll = np.atleast_1d(_float_array(log_likelihoods, "log_likelihoods"))
    if ll.ndim != 1:
        raise ValueError(f"log_likelihoods: expected shape (n,), got {ll.shape}")
    if np.any(np.isnan(ll)):
        first = int(np.flatnonzero(np.isnan(ll))[0])
        raise ValueError(f"log_likelihoods: expected no NaN, got NaN at index {first}")
    if not math.isfinite(threshold):
        raise ValueError(f"threshold: expected a finite tau_s, got {threshold!r}")
    if kind == "binary":
        return (ll > threshold).astype(float)
    if kind == "clipped":
        if math.isnan(floor) or floor >= threshold:
            raise ValueError(f"floor: expected a value below threshold {threshold}, got {floor!r}")
        out = np.clip(ll, floor, threshold)
        _check_finite(out, "clipped log-likelihood rewards (pass a finite floor)")
        return out
    raise ValueError(f"kind: expected 'binary' or 'clipped', got {kind!r}")


def rollout_rewards(
    log_likelihoods: ArrayLike, threshold: float, kind: str = "binary"
) -> np.ndarray:
    """The rewards of one batch of executions (see :attr:`BaselineConfig.reward`), finite.

    ``log_likelihoods`` (n,) are ``log p(Q; theta_G)``, ``-inf`` where the goal model cannot
    score an execution; with ``kind="clipped"`` those get one nat less than the batch's worst
    finite reward (than ``threshold`` if none is finite), so they rank last without stretching
    the reward range. A NaN (named with its index) or an unknown kind raises ``ValueError``.
    """
    ll = np.atleast_1d(_float_array(log_likelihoods, "log_likelihoods"))
    if kind != "clipped":
        return goal_reward(ll, threshold, kind)
    finite = ll[np.isfinite(ll)]
    floor = min(float(finite.min()) if finite.size else math.inf, float(threshold)) - 1.0
    return goal_reward(ll, threshold, "clipped", floor=floor)


# ---------------------------------------------------------------------------------------------
# the configuration and the result of a run
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BaselineConfig:
    """One baseline run: the optimiser, its reward, Algorithm 1's budget and evaluation.

    Attributes
    ----------
    method : {"cma-es", "pi-bb", "power"}
    reward : {"binary", "clipped"}
        See :func:`goal_reward` and :func:`rollout_rewards`.
    n_updates, n_rollouts : int
        Algorithm 1's ``n_e`` (>= 1) and ``n_r`` (>= 2 for CMA-ES).
    n_eval : int
        Executions of the current mean after each update (and of the start), >= 0: measured, not
        told to the optimiser, not counted as its budget.
    evaluation : {"mean", "both"}
        ``"both"``: also ``n_eval`` samples of the search distribution, ``N(mean, covariance)``
        of the optimiser (Algorithm 1's samples at lambda = 1 are its model's), first.
    options : dict
        For :func:`make_optimizer`; PoWER gets ``reward_transform="exp"`` with ``"clipped"``.
    """

    method: str = "cma-es"
    reward: str = "binary"
    n_updates: int = 10
    n_rollouts: int = 5
    n_eval: int = 10
    options: dict[str, Any] = field(default_factory=dict)
    evaluation: str = "mean"

    def __post_init__(self) -> None:
        if not isinstance(self.method, str) or self.method.lower() not in METHODS:
            raise ValueError(
                f"method: expected one of {METHODS}, got unknown method {self.method!r}"
            )
        # one name whatever its case, so that a run started as "CMA-ES" resumes as its config
        # (which keeps the lower case) says
        object.__setattr__(self, "method", self.method.lower())
        if self.reward not in REWARDS:
            raise ValueError(f"reward: expected one of {REWARDS}, got {self.reward!r}")
        _check_positive_int(self.n_updates, "n_updates", 1, " (a budget of at least one update)")
        _check_positive_int(self.n_rollouts, "n_rollouts", 1, " (executions per update)")
        _check_positive_int(self.n_eval, "n_eval", 0)
        if self.evaluation not in ("mean", "both"):
            raise ValueError(f"evaluation: expected 'mean' or 'both', got {self.evaluation!r}")
        if not isinstance(self.options, Mapping) or not all(
            isinstance(k, str) for k in self.options
        ):
            raise ValueError(f"options: expected a dict with str keys, got {self.options!r}")

    @property
    def n_executions(self) -> int:
        """The executions the optimiser may use, ``n_updates * n_rollouts``."""
        return self.n_updates * self.n_rollouts

    def optimizer_options(self) -> dict[str, Any]:
        """The options :func:`make_optimizer` gets."""
        opts = dict(self.options)
        if self.method.lower() == "power" and self.reward == "clipped":
            opts.setdefault("reward_transform", "exp")
        return opts

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method.lower(),
            "reward": self.reward,
            "n_updates": self.n_updates,
            "n_rollouts": self.n_rollouts,
            "n_eval": self.n_eval,
            "options": dict(self.options),
            "evaluation": self.evaluation,
        }


@dataclass(frozen=True)
class BaselineResult:
    """What :func:`run_baseline` did.

    Attributes
    ----------
    start : SearchStart
    means : ndarray, shape (n_updates + 1, d)
        The optimiser's mean at the start and after each update.
    episodes, iterations : list of dict
        One record per update (0: the start's evaluation), with the fields of
        :class:`keyframe_lfd.improve.EpisodeRecord`, ``rewards``, ``mean_reward`` and ``step_size``;
        one per rollout, with ``params`` and :meth:`keyframe_lfd.environment.Attempt.record`'s.
    """

    start: SearchStart
    means: np.ndarray
    episodes: list[dict[str, Any]]
    iterations: list[dict[str, Any]]


# ---------------------------------------------------------------------------------------------
# the run: its start, its updates, their evaluations
# ---------------------------------------------------------------------------------------------


def run_baseline(
    goal_model: GoalModel,
    action_model: ActionModel | None,
    env: Environment,
    config: BaselineConfig | None = None,
    rng: np.random.Generator | int | None = 0,
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    progress: Callable[[str, dict[str, Any]], None] | None = None,
    metadata: Mapping[str, Any] | None = None,
    eval_rng: np.random.Generator | int | None = None,
) -> BaselineResult:
    """A black-box search over the keyframes, rewarded by the goal model, as Algorithm 1 runs.

    Start at ``action_model``'s ``optimalPath`` (:func:`search_start`) and evaluate it; then
    ``n_updates`` times: ask ``n_rollouts`` candidates, execute and monitor each at a new object
    pose (a crash is a failed rollout), tell their rewards (:func:`rollout_rewards`), evaluate the
    new mean with ``n_eval`` executions. The oracle is recorded, never used.

    Parameters
    ----------
    goal_model : GoalModel
    action_model : ActionModel or None
        The (bad) initial model; None when resuming.
    env : Environment
    config : BaselineConfig, optional
        When resuming, a given config must equal the saved one.
    rng : Generator or int
        Object poses, and one draw that seeds the optimiser's generator (a resumed run rebuilds the
        optimiser by replaying the log). Ignored when resuming.
    out_dir : path, optional
        Run folder, written atomically, with the records of
        :func:`keyframe_lfd.improve.self_improve`.
    resume : bool
        Continue the run in ``out_dir`` from its last complete update.
    progress : callable(kind, record), optional
        ``("iteration", record)`` after each rollout, ``("episode", record)`` after each update.
    metadata : dict, optional
        JSON-able facts for ``config.json`` and ``summary.json``.
    eval_rng : Generator or int, optional
        The evaluations' own randomness (object poses, samples); None: they draw from ``rng``.
        Ignored when resuming.

    Returns
    -------
    BaselineResult
        ``ValueError`` for a bad config, a NaN log-likelihood, or resuming without a run or
        with another config.
    """
    store = RunWriter(out_dir)
    if resume:
        state = resume_state(store, config)
        opt = _rebuild(state, store.iterations())
    else:
        state, opt = _new_run(goal_model, action_model, config, rng, store, metadata, eval_rng)
    cfg = state.config
    if state.update == 0 and not state.episodes:
        rec = _evaluate(state, store, opt, goal_model, env, [], None)
        if progress:
            progress("episode", rec)
    while state.update < cfg.n_updates:
        rec = _update(state, store, opt, goal_model, env, progress)
        if progress:
            progress("episode", rec)
    return BaselineResult(
        start=state.start,
        means=np.array(state.means, dtype=float),
        episodes=list(state.episodes),
        iterations=store.iterations(),
    )


def _new_run(
    goal_model: GoalModel,
    action_model: ActionModel | None,
    config: BaselineConfig | None,
    rng: np.random.Generator | int | None,
    store: RunWriter,
    metadata: Mapping[str, Any] | None,
    eval_rng: np.random.Generator | int | None = None,
) -> tuple[BaselineState, Optimizer]:
    """A new search's state and optimiser, its run folder started: the start is the action
    model's, the generator a copy of ``rng``'s (the caller's is not advanced) whose first draw
    seeds the optimiser's."""
    if action_model is None:
        raise ValueError("action_model: expected the initial ActionModel, got None")
    cfg = config or BaselineConfig()
    own = private_copy(rng)  # the caller's generator is not advanced
    start = search_start(action_model)
    state = BaselineState(
        config=cfg,
        rng=own,
        optimizer_seed=int(own.integers(2**63 - 1)),
        start=start,
        metadata=dict(metadata or {}),
        eval_rng=None if eval_rng is None else private_copy(eval_rng),
    )
    opt = _make(state)
    store.start(state, "baseline", {"action_initial": action_model, "goal": goal_model})
    store.save_state(state)
    return state, opt


def _update(
    state: BaselineState,
    store: RunWriter,
    opt: Optimizer,
    goal_model: GoalModel,
    env: Environment,
    progress: Callable[[str, dict[str, Any]], None] | None,
) -> dict[str, Any]:
    """One update: the optimiser's candidates executed (:func:`_rollouts`), their rewards told,
    the new mean evaluated (:func:`_evaluate`); the update's record."""
    cfg = state.config
    X = opt.ask(state.opt_rng)
    batch = _rollouts(state, store, X, goal_model, env, progress)
    lls = [-math.inf if a.log_likelihood is None else a.log_likelihood for a in batch]
    rewards = rollout_rewards(lls, goal_model.threshold, cfg.reward)
    opt.tell(X, rewards)
    state.update += 1
    return _evaluate(state, store, opt, goal_model, env, batch, rewards)


def _rollouts(
    state: BaselineState,
    store: RunWriter,
    X: np.ndarray,
    goal_model: GoalModel,
    env: Environment,
    progress: Callable[[str, dict[str, Any]], None] | None,
) -> list[Attempt]:
    """Each candidate of the coming update executed and monitored at a new object pose (a crash
    is a failed rollout), and logged."""
    cfg = state.config
    batch = []
    for j, x in enumerate(X):
        a = execute_keyframes(state.start.keyframes(x), goal_model, env, state.rng)
        record = {
            "type": "iteration",
            "episode": state.update + 1,
            "iteration": j + 1,
            "method": cfg.method.lower(),
            "params": x.tolist(),
            **a.record(),
        }
        store.log(state, record)
        batch.append(a)
        if progress:
            progress("iteration", record)
    return batch


def _evaluate(
    state: BaselineState,
    store: RunWriter,
    opt: Optimizer,
    goal_model: GoalModel,
    env: Environment,
    batch: list[Attempt],
    rewards: np.ndarray | None,
) -> dict[str, Any]:
    """Evaluate the current mean (``n_eval`` executions; with ``"both"``, ``n_eval`` samples of
    the search distribution first), record the update, save the state."""
    cfg = state.config
    rng = state.rng if state.eval_rng is None else state.eval_rng
    mean = opt.mean
    samples = []
    if cfg.evaluation == "both":
        draws = search_samples(mean, opt.covariance, cfg.n_eval, rng)
        samples = [execute_keyframes(state.start.keyframes(x), goal_model, env, rng) for x in draws]
    keyframes = state.start.keyframes(mean)
    evaluation = [execute_keyframes(keyframes, goal_model, env, rng) for _ in range(cfg.n_eval)]
    oracle_rate, goal_rate = rates(evaluation)
    sample_oracle, sample_goal = rates(samples)  # (None, None) without samples
    rec: dict[str, Any] = {
        "episode": state.update,
        "oracle_success_rate": oracle_rate,
        "goal_acceptance_rate": goal_rate,
        "coverage": None,
        "accepted_samples": (state.episodes[-1]["accepted_samples"] if state.episodes else 0)
        + sum(int(a.g or 0) for a in batch),
        "forgotten": False,
        "n_states": len(state.start.path),
        "sample_acceptance_rate": float(np.mean([a.g or 0 for a in batch])) if batch else None,
        "mean_lambda": None,
        "rewards": None if rewards is None else [float(r) for r in rewards],
        "mean_reward": None if rewards is None else float(np.mean(rewards)),
        "step_size": float(opt.sigma) if isinstance(opt, CMAES) else None,
        "sample_oracle_success_rate": sample_oracle,
        "sample_goal_acceptance_rate": sample_goal,
        "mean_oracle_success_rate": oracle_rate,
        "mean_goal_acceptance_rate": goal_rate,
    }
    line = {"type": "episode", **rec, "evaluation": [a.record() for a in evaluation]}
    if cfg.evaluation == "both":
        line["sample_evaluation"] = [a.record() for a in samples]
    store.log(state, line)
    state.episodes.append(rec)
    state.means.append(mean.tolist())
    state.done = state.update >= cfg.n_updates
    store.save_state(state)
    store.write_summary(state, **_summary_extra(state))
    return rec


# ---------------------------------------------------------------------------------------------
# the saved state, resuming, the summary
# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class BaselineState:
    """What :func:`run_baseline` saves after every update (the optimiser is rebuilt by replay)."""

    config: BaselineConfig
    rng: np.random.Generator
    optimizer_seed: int
    start: SearchStart
    update: int = 0
    episodes: list[dict[str, Any]] = field(default_factory=list)
    means: list[list[float]] = field(default_factory=list)
    n_log_lines: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)
    done: bool = False
    eval_rng: np.random.Generator | None = None
    opt_rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.opt_rng = np.random.default_rng(self.optimizer_seed)

    def to_json(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "rng": self.rng.bit_generator.state,
            "optimizer_seed": self.optimizer_seed,
            "start": {
                "reference_quats": self.start.reference_quats.tolist(),
                "mean": self.start.mean.tolist(),
                "covariance": self.start.covariance.tolist(),
                "path": list(self.start.path),
                "layout": self.start.layout.to_dict(),
            },
            "update": self.update,
            "episodes": self.episodes,
            "means": self.means,
            "n_log_lines": self.n_log_lines,
            "metadata": self.metadata,
            "done": self.done,
            "eval_rng": None if self.eval_rng is None else self.eval_rng.bit_generator.state,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> BaselineState:
        rng = np.random.default_rng()
        rng.bit_generator.state = d["rng"]
        s = d["start"]
        start = SearchStart(
            reference_quats=np.array(s["reference_quats"], dtype=float),
            mean=np.array(s["mean"], dtype=float),
            covariance=np.array(s["covariance"], dtype=float),
            path=tuple(s["path"]),
            layout=KeyframeLayout.from_dict(s.get("layout")),
        )
        return cls(
            config=BaselineConfig(**d["config"]),
            rng=rng,
            optimizer_seed=int(d["optimizer_seed"]),
            start=start,
            update=int(d["update"]),
            episodes=list(d["episodes"]),
            means=list(d["means"]),
            n_log_lines=int(d["n_log_lines"]),
            metadata=dict(d["metadata"]),
            done=bool(d["done"]),
            eval_rng=_generator(d.get("eval_rng")),
        )


def _generator(state: dict[str, Any] | None) -> np.random.Generator | None:
    """A generator in a saved state; None for None."""
    if state is None:
        return None
    gen = np.random.default_rng()
    gen.bit_generator.state = state
    return gen


def search_samples(
    mean: np.ndarray, covariance: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` draws of ``N(mean, covariance)``, shape (n, d): the search distribution's samples
    (a covariance that is only semi-definite through rounding is clipped at 0)."""
    w, V = np.linalg.eigh(np.asarray(covariance, dtype=float))
    z = rng.standard_normal((n, len(mean)))
    return np.asarray(mean, dtype=float) + (z * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def resume_state(
    store: RunWriter | str | os.PathLike, config: BaselineConfig | None
) -> BaselineState:
    """The saved state of the search in a run folder (or a :class:`RunWriter` of it), the folder
    brought back to it; ``config``, if given, must be the saved one (else a ``ValueError``)."""
    writer = store if isinstance(store, RunWriter) else RunWriter(store)
    state = writer.resume(BaselineState.from_json, config)
    writer.write_summary(state, **_summary_extra(state))
    return state


def _make(state: BaselineState) -> Optimizer:
    cfg = state.config
    return make_optimizer(
        cfg.method,
        state.start.mean,
        state.start.covariance,
        cfg.n_rollouts,
        **cfg.optimizer_options(),
    )


def _rebuild(state: BaselineState, rollouts: list[dict[str, Any]]) -> Optimizer:
    """The optimiser after ``state.update`` updates: its asks replayed, the logged rewards told."""
    opt = _make(state)
    for u in range(1, state.update + 1):
        X = opt.ask(state.opt_rng)
        logged = np.array([r["params"] for r in rollouts if r["episode"] == u], dtype=float)
        if logged.shape != X.shape or not np.array_equal(logged, X):
            raise ValueError(
                f"resume: the replayed candidates of update {u} differ from the log; the run "
                "cannot be continued exactly (was it written by other code?)"
            )
        opt.tell(X, state.episodes[u]["rewards"])
    return opt


def _summary_extra(state: BaselineState) -> dict[str, Any]:
    """What a baseline's summary says beside the episodes: the method, the reward and the
    search's start (dimension, exploration standard deviations, CMA-ES's sigma0)."""
    cfg = state.config
    layout = state.start.layout
    stds = np.sqrt(np.diag(state.start.covariance)).reshape(-1, _param_dim(layout))
    search = {
        "dim": int(state.start.mean.size),
        "n_keyframes": len(state.start.path),
        "position_std_mm": _spread(1000 * stds[:, :3]),
    }
    if layout.is_pose:
        search["rotation_std_deg"] = _spread(np.degrees(stds[:, 3:]))
    elif layout.orientation:
        search["rotation_std_deg"] = _spread(np.degrees(stds[:, 3:6]))
    if cfg.method.lower() == "cma-es":
        search["sigma0"] = float(cfg.options.get("sigma0", 1.0))
    return {"method": cfg.method.lower(), "reward": cfg.reward, "search": search}


def _spread(x: np.ndarray) -> dict[str, float]:
    """min, median and max of an array's entries."""
    return {"min": float(x.min()), "median": float(np.median(x)), "max": float(x.max())}
