"""The paper's experiments (Sec. V), reproduced in simulation over many seeds.

Each experiment is a list of runs (:class:`RunSpec`: a skill, a kind of initial demonstrations,
an :class:`~keyframe_lfd.improve.ImproveConfig` and a seed). Runs go to a local process pool by
default or to a Ray cluster, each writes its own run folder (so a stopped experiment loses only
the runs in progress, and a run whose worker process dies resumes in another: :func:`run_specs`),
and the experiment aggregates them into ``summary.json``, PNG figures and
``report.md`` beside the paper's numbers.

=============  ==============================================================================
``fig5``       Eq. 1: lambda against r for the paper's alpha and h (no runs).
``fig7``       Close the box from the CLB-sim bad model (bias 0.027 m) with alpha in {0.5, 1},
               w in {5, 10}, h = 1.75, and non-adaptive; and from the good model; k = 10,
               n_e = 20, n_r = 5.
``fig8``       Close the box from the robot-style bad model and pour from its bad model,
               alpha = 0.5, w = 10, h = 1.75, k = 10, n_e = 10, n_r = 5, adaptive vs not.
``recognition`` The goal model's verdict against the oracle over every monitored execution of
               fig8-style runs (sampled iterations and evaluations), per skill.
``baselines``  How many executions each method needs to fix the same bad model: Algorithm 1
               (adaptive, and failure-aware) against CMA-ES, PI^BB and PoWER rewarded by the goal
               model only, on fig7's bad close-box model (20 updates) and fig8's two (10), with
               the same demonstrations, models and seeds (:data:`BASELINE_SETTINGS`).
``metaworld``  Meta-World v3 tasks (``--tasks``, default :data:`METAWORLD_TASKS`), demonstrated
               by their scripted experts: per task the good model's success, the bad model
               under Algorithm 1 (fig8's settings) and the searches beside it, and the goal
               model's recognition; ``summary.json``'s ``tasks`` is keyed by Meta-World's names.
=============  ==============================================================================

Seeds: run seed ``s`` draws its demonstrations with ``SeedSequence(s)`` child 0 and runs
Algorithm 1 with child 1 (:func:`seed_streams`), so variants of one seed start from the same
demonstrations and models; ``keyframe-lfd improve --seed s`` is the same run.

Each experiment is a list of :class:`Variant` records (a skill, a kind of initial
demonstrations, the Algorithm 1 settings and what the paper reports for it), run over seeds.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
import signal
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from keyframe_lfd.baselines import METHODS as SEARCHES
from keyframe_lfd.improve import ImproveConfig, step_size
from keyframe_lfd.io import write_json
from keyframe_lfd.metrics import (
    best_threshold_correct,
    bootstrap_median,
    curve,
    episode_held,
    episodes_to_reach,
    median,
    paired_test,
    wilson_interval,
)
from keyframe_lfd.paper import PAPER
from keyframe_lfd.provenance import environment
from keyframe_lfd.report import pct, write_report
from keyframe_lfd.run import (
    ROBOT,
    SIMULATION,
    Conditions,
    RunFolder,
    RunSpec,
    method_config,
    run_one,
)
from keyframe_lfd.runfolder import CONFIG, CRASH_AT_WRITE, SUMMARY, monitored_executions

if TYPE_CHECKING:  # pragma: no cover
    from keyframe_lfd.sim.skills import OutcomeBins

__all__ = [
    "BASELINE_SETTINGS",
    "EXPERIMENTS",
    "MAX_RESTARTS",
    "METAWORLD_TASKS",
    "Variant",
    "run_experiment",
    "run_in_worker",
    "run_specs",
]

logger = logging.getLogger(__name__)


#: How many times a run whose worker process died (a segfault, ``kill -9``, the OOM killer) is
#: restarted in a new worker, resuming from its last saved state, before it is reported as an
#: error: a run that kills every worker it gets does not loop for ever.
MAX_RESTARTS = 3


def run_in_worker(spec: RunSpec, out_root: str | os.PathLike, attempt: int = 1) -> dict[str, Any]:
    """:func:`keyframe_lfd.run.run_one` into ``out_root/<variant>/seed_<seed>``, as a pool or
    Ray worker calls it: the run's summary with ``"status": "ok"``, or ``{"status": "error",
    ...}`` with the traceback (a failing run never stops the others).

    ``attempt`` > 1: the run is restarted after its worker died; it resumes from its run
    folder, and the test-only crash hook (:data:`keyframe_lfd.runfolder.CRASH_AT_WRITE`) is off.
    """
    if attempt > 1:
        os.environ.pop(CRASH_AT_WRITE, None)
    try:
        summary = run_one(spec, Path(out_root) / spec.name)
        if attempt > 1:  # it was not done when the experiment started: not an earlier run's
            summary.pop("reused", None)
        return {"status": "ok", "spec": spec.to_dict(), **summary}
    except Exception as exc:
        return {
            "status": "error",
            "spec": spec.to_dict(),
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
        }


def _count_episodes(out_root: Path, specs: Sequence[RunSpec]) -> int:
    n = 0
    for s in specs:
        try:
            n += len(RunFolder(out_root / s.name).summary()["episodes"])
        except (OSError, ValueError, KeyError):
            pass
    return n


def run_specs(
    specs: Sequence[RunSpec],
    out_root: str | os.PathLike,
    workers: int | None = None,
    ray_address: str | None = None,
    show_progress: bool = True,
    max_restarts: int = MAX_RESTARTS,
) -> list[dict[str, Any]]:
    """Run specs in parallel: a local process pool, or Ray when ``ray_address`` is given.

    A run whose worker process dies is restarted in a new worker (it resumes from its run
    folder's last saved state, so it ends as if it had not been interrupted), up to
    ``max_restarts`` times; then it is an error result. The other runs go on.

    Parameters
    ----------
    workers : int, optional
        Pool size (default: all cores). Ignored with Ray. With 1, the runs run in this process,
        one after the other (nothing to restart: a crash ends the experiment, which a second
        invocation resumes).
    ray_address : str, optional
        ``"local"`` starts a Ray instance on this machine; anything else is passed to
        ``ray.init(address=...)``.
    max_restarts : int
        Restarts of one run whose worker died (:data:`MAX_RESTARTS`).

    Returns
    -------
    list of dict
        :func:`run_one`'s results, in the order of ``specs``. A restarted run's result has
        ``"restarts"``: one ``{"attempt", "why"}`` per restart (``attempt`` 2 is the first).
    """
    out = Path(out_root)
    out.mkdir(parents=True, exist_ok=True)
    total_eps = sum(s.n_episodes for s in specs)
    bars = _Progress(len(specs), total_eps, show_progress)
    results: list[dict[str, Any] | None] = [None] * len(specs)
    restarts: dict[int, list[dict[str, Any]]] = {}

    def done(i: int, res: dict[str, Any]) -> None:
        if restarts.get(i):
            res["restarts"] = restarts[i]
        results[i] = res
        if res["status"] != "ok":
            bars.write(f"run {specs[i].name} failed: {res['error']}")
        bars.update_runs(1)

    def died(i: int, attempt: int, why: str) -> bool:
        """Record that attempt ``attempt`` of run ``i`` died; whether to restart it."""
        if attempt > max_restarts:
            error = f"{why}; given up after {max_restarts} restarts"
            done(i, {"status": "error", "spec": specs[i].to_dict(), "error": error})
            return False
        restarts.setdefault(i, []).append({"attempt": attempt + 1, "why": why})
        bars.write(f"run {specs[i].name}: {why}; restarting it (attempt {attempt + 1})")
        return True

    def tick() -> None:
        bars.set_episodes(_count_episodes(out, specs))

    if ray_address is not None:
        _run_on_ray(specs, out, ray_address, done, died, tick)
    else:
        n = workers or os.cpu_count() or 1
        if n == 1:
            for i, s in enumerate(specs):
                done(i, run_in_worker(s, out))
                tick()
        else:
            _run_on_pool(specs, out, min(n, len(specs)), done, died, tick)
    tick()
    bars.close()
    return [r for r in results if r is not None]


def _run_on_ray(
    specs: Sequence[RunSpec],
    out: Path,
    ray_address: str,
    done: Callable[[int, dict[str, Any]], None],
    died: Callable[[int, int, str], bool],
    tick: Callable[[], None],
) -> None:
    """The specs as Ray tasks. A task whose worker died (any Ray error: the task itself never
    raises) is submitted again if ``died`` says so; Ray's own retries are off, so that each
    restart is known and its reason kept."""
    import ray

    # the workers render offscreen as this process does (and see the test-only crash hook)
    env_vars = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    if os.environ.get(CRASH_AT_WRITE):
        env_vars[CRASH_AT_WRITE] = os.environ[CRASH_AT_WRITE]
    ray.init(
        address=None if ray_address == "local" else ray_address,
        ignore_reinit_error=True,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": env_vars},
    )
    # the task's own runtime environment too: a Ray started earlier in this process keeps its own
    remote = ray.remote(num_cpus=1, max_retries=0, runtime_env={"env_vars": env_vars})(
        run_in_worker
    )
    refs = {remote.remote(s, str(out)): (i, 1) for i, s in enumerate(specs)}
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
        for r in ready:
            i, attempt = refs.pop(r)
            try:
                res = ray.get(r)
            except ray.exceptions.RayError as exc:
                lines = str(exc).strip().splitlines() or [""]
                why = f"Ray worker failed ({type(exc).__name__}: {lines[0][:200]})"
                if died(i, attempt, why):
                    refs[remote.remote(specs[i], str(out), attempt + 1)] = (i, attempt + 1)
                continue
            done(i, res)
        tick()


def _worker_loop(conn: Any) -> None:
    """A pool worker: runs ``(spec, out_root, attempt)`` tasks from ``conn`` until it closes
    or sends None, answering each with :func:`run_in_worker`'s result."""
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        conn.send(run_in_worker(*task))


def _exit_reason(process: Any) -> str:
    """Why a worker process ended: ``"worker died (exit code -9, SIGKILL)"``."""
    code = process.exitcode
    if code is None:
        return "worker died (its connection closed)"
    try:
        sig = f", {signal.Signals(-code).name}" if code < 0 else ""
    except ValueError:
        sig = ""
    return f"worker died (exit code {code}{sig})"


def _run_on_pool(
    specs: Sequence[RunSpec],
    out: Path,
    n: int,
    done: Callable[[int, dict[str, Any]], None],
    died: Callable[[int, int, str], bool],
    tick: Callable[[], None],
) -> None:
    """The specs on ``n`` spawned worker processes (fresh interpreters: no inherited GL
    context), each holding one run at a time, so a worker that dies costs only its own run a
    restart (``died``): a new worker takes the place of the dead one."""
    import collections
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    queue = collections.deque((i, 1) for i in range(len(specs)))
    idle: list[tuple[Any, Any]] = []  # (process, connection)
    busy: dict[Any, tuple[Any, int, int]] = {}  # connection -> (process, run, attempt)

    def start() -> tuple[Any, Any]:
        ours, theirs = ctx.Pipe()
        p = ctx.Process(target=_worker_loop, args=(theirs,), daemon=True)
        p.start()
        theirs.close()
        return p, ours

    try:
        while queue or busy:
            while queue and (idle or len(busy) < n):
                p, conn = idle.pop() if idle else start()
                i, attempt = queue[0]
                try:
                    conn.send((specs[i], str(out), attempt))
                except OSError:  # it died while idle: another takes the task
                    conn.close()
                    continue
                queue.popleft()
                busy[conn] = (p, i, attempt)
            sentinels = {p.sentinel: conn for conn, (p, _, _) in busy.items()}
            for ready in wait([*busy, *sentinels], timeout=1.0):
                conn = sentinels.get(ready, ready)
                if conn not in busy:  # its result and its end both came
                    continue
                p, i, attempt = busy.pop(conn)
                try:
                    res = conn.recv() if conn.poll() else None
                except (EOFError, OSError):
                    res = None
                if res is not None:
                    done(i, res)
                    if p.is_alive():
                        idle.append((p, conn))
                    else:
                        conn.close()
                    continue
                conn.close()
                p.join(5.0)
                if died(i, attempt, _exit_reason(p)):
                    queue.appendleft((i, attempt + 1))
            tick()
    finally:
        for conn in [c for _, c in idle] + list(busy):
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for p, _ in idle:
            p.join(5.0)
        for p in [p for p, _ in idle] + [p for p, _, _ in busy.values()]:
            if p.is_alive():
                p.terminate()
                p.join()


class _Progress:
    def __init__(self, n_runs: int, n_episodes: int, enabled: bool) -> None:
        self.enabled = enabled
        if enabled:
            from tqdm import tqdm

            self.runs = tqdm(total=n_runs, desc="runs", unit="run", position=0)
            self.eps = tqdm(total=n_episodes, desc="episodes", unit="ep", position=1)

    def update_runs(self, n: int) -> None:
        if self.enabled:
            self.runs.update(n)

    def set_episodes(self, n: int) -> None:
        if self.enabled:
            self.eps.n = n
            self.eps.refresh()

    def write(self, msg: str) -> None:
        if self.enabled:
            self.runs.write(msg)
        else:
            logger.warning(msg)

    def close(self) -> None:
        if self.enabled:
            self.eps.close()
            self.runs.close()


# ------------------------------------------------------------------------------------ analysis
Logs = dict[str, list[dict[str, Any]]]


def _read_logs(out_root: Path, results: list[dict[str, Any]]) -> Logs:
    """The ``log.jsonl`` records of every successful run, by run name: read once, used by the
    aggregation, the recognition table and the coverage curves."""
    return {
        r["spec"]["name"]: RunFolder(out_root / r["spec"]["name"]).log()
        for r in results
        if r["status"] == "ok"
    }


def _sample_counts(records: list[dict[str, Any]]) -> dict[str, int]:
    """How many samples a run executed (Alg. 1, lines 7-9), and how many of them succeeded by
    the oracle and by the goal model (line 10): the goal model's count is what decides when the
    user data is forgotten (line 15)."""
    its = [x for x in records if x["type"] == "iteration"]
    return {
        "n": len(its),
        "oracle_successes": sum(1 for x in its if x.get("oracle")),
        "goal_accepted": sum(1 for x in its if x.get("g")),
    }


def _aggregate(results: list[dict[str, Any]], logs: Logs | None = None) -> dict[str, Any]:
    """Per variant: each run's curves, and medians over seeds. With ``logs``
    (:func:`_read_logs`), also each run's sample counts (:func:`_sample_counts`)."""
    variants: dict[str, dict[str, Any]] = {}
    for r in results:
        v = variants.setdefault(r["spec"]["variant"], {"runs": [], "errors": []})
        if r["status"] != "ok":
            v["errors"].append({"seed": r["spec"]["seed"], "error": r["error"]})
            continue
        oracle = curve(r, "oracle_success_rate")
        goal = curve(r, "goal_acceptance_rate")
        v["runs"].append(
            {
                "seed": r["spec"]["seed"],
                "skill": r["spec"]["skill"],
                "kind": r["spec"]["kind"],
                "oracle_success_rate": oracle,
                "goal_acceptance_rate": goal,
                "coverage": [e["coverage"] for e in r["episodes"]],
                "forgotten_at": next((e["episode"] for e in r["episodes"] if e["forgotten"]), None),
                "episode_first_80_oracle": episodes_to_reach(oracle),
                "episode_held_80_oracle": episode_held(oracle),
                "episode_first_80_goal": episodes_to_reach(goal),
                "wall_time_s": r.get("wall_time_s"),
                "k": r.get("config", {}).get("k"),
                "n_eval": r.get("config", {}).get("n_eval"),
            }
        )
        if logs is not None:
            v["runs"][-1]["samples"] = _sample_counts(logs[r["spec"]["name"]])
    for v in variants.values():
        _aggregate_runs(v)
    return variants


def _pooled(rates: Sequence[tuple[float | None, int | None]]) -> dict[str, Any] | None:
    """Successes and executions of the seeds' final evaluations together, with the Wilson
    interval of the pooled rate; None if a run's evaluation count is unknown."""
    if not rates or any(x is None or n is None or n < 1 for x, n in rates):
        return None
    k = sum(round(x * n) for x, n in rates)
    n = sum(n for _, n in rates)
    return {"k": int(k), "n": int(n), "rate": k / n, "ci": wilson_interval(k, n)}


def _aggregate_runs(v: dict[str, Any]) -> dict[str, Any]:
    """A variant's medians over its runs (in place); the variant."""
    runs = v["runs"]
    firsts = [r["episode_first_80_oracle"] for r in runs]
    helds = [r.get("episode_held_80_oracle") for r in runs]
    for key, values in (("first", firsts), ("held", helds)):
        v[f"median_episode_{key}_80_oracle"] = (
            float(np.median([math.inf if f is None else f for f in values])) if runs else None
        )
        v[f"median_episode_{key}_80_oracle_ci"] = bootstrap_median(values)
    v["seeds_reaching_80_within_10"] = sum(1 for f in firsts if f is not None and f <= 10)
    v["seeds_holding_80"] = sum(1 for f in helds if f is not None)
    for key, index in (("initial", 0), ("final", -1)):
        rates = [r["oracle_success_rate"][index] for r in runs]
        v[f"median_{key}_oracle"] = median(rates)
        v[f"median_{key}_oracle_ci"] = bootstrap_median([x for x in rates if x is not None])
    v["final_oracle_pooled"] = _pooled(
        [(r["oracle_success_rate"][-1], r.get("n_eval")) for r in runs]
    )
    v["min_oracle_after_start"] = min(
        (x for r in runs for x in r["oracle_success_rate"][1:] if x is not None), default=None
    )
    forgot = [r["forgotten_at"] for r in runs if r["forgotten_at"] is not None]
    v["seeds_forgetting_user_data"] = len(forgot)
    v["median_episode_forgotten"] = float(np.median(forgot)) if forgot else None
    if runs and all("samples" in r for r in runs):
        for key in ("oracle_successes", "goal_accepted"):
            v[f"median_sample_{key}"] = median([r["samples"][key] for r in runs])
        v["median_samples"] = median([r["samples"]["n"] for r in runs])
    return v


# ------------------------------------------------------------------------------------ experiments
@dataclass(frozen=True)
class Variant:
    """One line of an experiment: a skill and initial model, Algorithm 1's settings, the paper.

    Attributes
    ----------
    name : str
    skill, kind : str
        The skill and the kind of the teacher's initial demonstrations.
    config : mapping
        :class:`~keyframe_lfd.improve.ImproveConfig` fields.
    paper : str
        What the paper reports for it (the report's last column).
    paper_points : mapping of int to float
        The paper's success rates by episode, drawn as markers on the experiment's figure.
    conditions : Conditions
        The robot's conditions.
    figure : str or None
        Which success figure the variant is drawn on (None: a table only).
    group : str
        ``""`` for the experiment's own variants; otherwise the name of the comparison it
        belongs to (``"ablation"``, ``"teacher variance"``): kept out of the recognition table.
    max_seeds : int or None
        Runs on only the first this many seeds (the ablations: 3).
    method : str
        One of :data:`keyframe_lfd.run.METHODS`; ``config`` holds its settings
        (:func:`keyframe_lfd.run.method_config`).
    settings : mapping
        The skill's backend's settings (:attr:`keyframe_lfd.run.RunSpec.settings`).
    """

    name: str
    skill: str
    kind: str
    config: Mapping[str, Any]
    paper: str = ""
    paper_points: Mapping[int, float] = field(default_factory=dict)
    conditions: Conditions = SIMULATION
    figure: str | None = None
    group: str = ""
    max_seeds: int | None = None
    method: str = "alg1"
    settings: Mapping[str, Any] = field(default_factory=dict)


#: Algorithm 1's settings of the paper's robot experiments (fig8): alpha 0.5, w 10, h 1.75.
_ROBOT_RUN = {"n_episodes": 10, "n_iterations": 5, "alpha": 0.5, "window": 10, "h": 1.75, "k": 10}


#: The settings fig7's variants vary, so that an override of them would be lost.
FIG7_VARIED = frozenset({"alpha", "window", "adaptive"})


def _fig7(over: Mapping[str, Any]) -> list[Variant]:
    base = {"n_episodes": 20, "n_iterations": 5, "h": 1.75, "k": 10, **over}
    settings = [
        ("a=0.5 w=5", {"alpha": 0.5, "window": 5}),
        ("a=0.5 w=10", {"alpha": 0.5, "window": 10}),
        ("a=1 w=5", {"alpha": 1.0, "window": 5}),
        ("a=1 w=10", {"alpha": 1.0, "window": 10}),
        ("non-adaptive", {"adaptive": False, "window": 10}),
    ]
    papers = {
        "bad": ("initial 40%, >= 80% within 10 episodes", 0.4),
        "good": ("initial 100%, stays 100%", 1.0),
    }
    return [
        Variant(
            f"{kind} {label}",
            "close-box",
            kind,
            {**base, **cfg},
            papers[kind][0],
            {0: papers[kind][1]},
            figure=kind,
        )
        for kind in ("bad", "good")
        for label, cfg in settings
    ]


def _fig8(over: Mapping[str, Any]) -> list[Variant]:
    base = {**_ROBOT_RUN, **over}
    # pour: "improved the action model ... after 3 and 4 episodes respectively"
    pour = PAPER["fig8"]["pour_episodes_to_success"]
    out = []
    for skill, kind in (("close-box", "bad-robot"), ("pour", "bad")):
        for label in ("adaptive", "non-adaptive"):
            if skill == "pour":
                paper = f"initial 0%, successful after {pour[label]} episodes"
                points = {0: 0.0, pour[label]: 0.8}
            else:
                paper, points = "initial 0%, successful (adaptive faster)", {0: 0.0}
            cfg = {**base, "adaptive": label == "adaptive"}
            out.append(
                Variant(f"{skill} {label}", skill, kind, cfg, paper, points, ROBOT, figure=skill)
            )
    # each robot condition changed in turn (adaptive sampling, 3 seeds)
    for skill, kind in (("close-box", "bad-robot"), ("pour", "bad")):
        out += _ablations(skill, kind, {**base, "adaptive": True}, ROBOT)
    return out


def _ablations(skill: str, kind: str, config: Mapping[str, Any], base: Conditions) -> list[Variant]:
    return [
        Variant(
            f"{skill} adaptive, {change}",
            skill,
            kind,
            config,
            conditions=c,
            group="ablation",
            max_seeds=3,
        )
        for change, c in base.changes().items()
    ]


#: The teacher variation levels of the variance sweep (multiples of the designed variation).
TEACHER_SCALES = (0.5, 1.0, 2.0, 3.0)


def _teacher_variance(over: Mapping[str, Any]) -> list[Variant]:
    base = {**_ROBOT_RUN, **over, "adaptive": True}
    return [
        Variant(
            f"{skill} x{scale:g}",
            skill,
            kind,
            base,
            conditions=dataclasses.replace(ROBOT, teacher_scale=scale),
            group="teacher variance",
            max_seeds=3,
        )
        for skill, kind in (("close-box", "bad-robot"), ("pour", "bad"))
        for scale in TEACHER_SCALES
    ]


def _recognition(over: Mapping[str, Any]) -> list[Variant]:
    base = {**_ROBOT_RUN, **over}
    return [
        Variant("close-box", "close-box", "bad-robot", base, conditions=ROBOT),
        Variant("pour", "pour", "bad", base, conditions=ROBOT),
    ]


@dataclass(frozen=True)
class BaselineSetting:
    """One bad model of the baselines experiment and Algorithm 1's settings for it.

    Attributes
    ----------
    label : str
        E.g. ``"fig7 close-box"``: the variants are ``"<label>, <method>"``.
    skill, kind : str
    conditions : Conditions
    alg1 : mapping
        The :class:`~keyframe_lfd.improve.ImproveConfig` fields of the paper's figure (its
        ``n_episodes`` is the budget of every method, in updates of ``n_iterations``).
    """

    label: str
    skill: str
    kind: str
    conditions: Conditions
    alg1: Mapping[str, Any]


#: The bad models of the baselines experiment: fig7's close-box model under the simulation's
#: conditions (alpha 0.5, w 10, 20 episodes), fig8's close-box and pour models under the robot's
#: (alpha 0.5, w 10, 10 episodes); n_r = 5, k = 10, h = 1.75.
BASELINE_SETTINGS = (
    BaselineSetting(
        "fig7 close-box",
        "close-box",
        "bad",
        SIMULATION,
        {"n_episodes": 20, "n_iterations": 5, "alpha": 0.5, "window": 10, "h": 1.75, "k": 10},
    ),
    BaselineSetting("fig8 close-box", "close-box", "bad-robot", ROBOT, _ROBOT_RUN),
    BaselineSetting("fig8 pour", "pour", "bad", ROBOT, _ROBOT_RUN),
)
#: The black-box methods also run with the clipped log-likelihood reward, by default.
CLIPPED_DEFAULT = ("cma-es",)
#: The Algorithm 1 variants of the baselines experiment: name -> ImproveConfig fields. Each
#: episode's model is evaluated by its mean path (optimalPath), as the black-box searches
#: evaluate their current mean: like for like (the figures evaluate samples instead).
ALG1_VARIANTS = {
    "alg1": ("alg1", {"adaptive": True, "evaluation": "mean"}),
    "alg1 failure-aware": ("failure-aware", {"adaptive": True, "evaluation": "mean"}),
}


def _baselines(over: Mapping[str, Any], clipped: Sequence[str] = CLIPPED_DEFAULT) -> list[Variant]:
    """Per setting: Algorithm 1 (adaptive, failure-aware), each black-box method with the binary
    reward, and the methods in ``clipped`` with the clipped log-likelihood too.

    ``over``: ImproveConfig overrides; for the baselines ``n_episodes``, ``n_iterations`` and
    ``n_eval`` become ``n_updates``, ``n_rollouts`` and ``n_eval``.
    """
    unknown = [m for m in clipped if m not in SEARCHES]
    if unknown:
        raise ValueError(f"clipped: expected methods among {SEARCHES}, got unknown {unknown}")
    out = []
    for st in BASELINE_SETTINGS:
        alg1 = {**st.alg1, **over}
        for name, (method, cfg) in ALG1_VARIANTS.items():
            out.append(
                Variant(
                    f"{st.label}, {name}",
                    st.skill,
                    st.kind,
                    {**alg1, **cfg},
                    conditions=st.conditions,
                    method=method,
                )
            )
        budget = {
            "n_updates": alg1["n_episodes"],
            "n_rollouts": alg1["n_iterations"],
            "n_eval": alg1.get("n_eval", ImproveConfig().n_eval),
        }
        methods = [(m, "binary") for m in SEARCHES] + [
            (m, "clipped") for m in SEARCHES if m in clipped
        ]
        for method, reward in methods:
            out.append(
                Variant(
                    f"{st.label}, {method}" + (" clipped" if reward == "clipped" else ""),
                    st.skill,
                    st.kind,
                    {"reward": reward, **budget},
                    conditions=st.conditions,
                    method=method,
                )
            )
    return out


#: The experiments: name -> variants (given ImproveConfig overrides).
EXPERIMENTS: dict[str, Any] = {
    "fig5": lambda over: [],
    "fig7": _fig7,
    "fig8": _fig8,
    "recognition": _recognition,
    "teacher-variance": _teacher_variance,
    "baselines": _baselines,
}


def _specs(name: str, variants: Sequence[Variant], seeds: Sequence[int]) -> list[RunSpec]:
    return [
        RunSpec(
            v.skill,
            v.kind,
            seed,
            method_config(v.method, **v.config),
            v.conditions,
            experiment=name,
            variant=v.name,
            settings=v.settings,
        )
        for v in variants
        for seed in list(seeds)[: v.max_seeds]
    ]


def _ok_runs(results: list[dict[str, Any]], names: set[str] | None) -> list[dict[str, Any]]:
    return [
        r
        for r in results
        if r["status"] == "ok" and (names is None or r["spec"]["variant"] in names)
    ]


def _recognition_table(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None = None
) -> dict[str, Any]:
    """Per skill: the goal model's verdicts against the oracle over every monitored execution
    of the runs (of ``variants``, if given).

    ``best_threshold_accuracy``: the accuracy had each seed's goal model had the best
    threshold for all of that seed's monitored executions
    (:func:`keyframe_lfd.metrics.best_threshold_correct`), an upper bound on any threshold rule.
    A seed's runs share one goal model: it is learned from the same goal demonstrations (the bad
    demonstrations keep the good ones' goal keyframes) with the seed as its ``random_state``.
    None unless every execution logged its log-likelihood.
    """
    table: dict[str, Any] = {}
    scored: dict[tuple[str, Any], list[dict[str, Any]]] = {}  # per (skill, seed): one goal model
    unscored: set[str] = set()  # skills with an execution that logged no log-likelihood
    for r in _ok_runs(results, variants):
        skill = r["spec"]["skill"]
        t = table.setdefault(skill, {"tp": 0, "tn": 0, "fp": 0, "fn": 0})
        items = monitored_executions(logs[r["spec"]["name"]])
        for it in items:
            key = ("t" if bool(it["g"]) == it["oracle"] else "f") + ("p" if it["g"] else "n")
            t[key] += 1
        if not all("log_likelihood" in it for it in items):
            unscored.add(skill)
        scored.setdefault((skill, r["spec"].get("seed")), []).extend(items)
    best: dict[str, int] = {}
    for (skill, _), items in scored.items():
        if skill in unscored:
            continue
        ll = [it.get("log_likelihood") for it in items]
        ll = [-math.inf if x is None else x for x in ll]  # refused: rejected by any threshold
        correct = best_threshold_correct(ll, [bool(it["oracle"]) for it in items])
        best[skill] = best.get(skill, 0) + correct
    for skill, t in table.items():
        n = t["tp"] + t["tn"] + t["fp"] + t["fn"]
        t["n"] = n
        t["accuracy"] = (t["tp"] + t["tn"]) / n if n else None
        t["precision"] = t["tp"] / (t["tp"] + t["fp"]) if t["tp"] + t["fp"] else None
        t["recall"] = t["tp"] / (t["tp"] + t["fn"]) if t["tp"] + t["fn"] else None
        t["best_threshold_accuracy"] = best[skill] / n if n and skill in best else None
    return table


def _verdicts_by_outcome(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None, outcome: OutcomeBins
) -> list[dict[str, Any]]:
    """The goal model's verdicts by how far the executions got (a skill's
    :class:`~keyframe_lfd.sim.skills.OutcomeBins`): per bin of the oracle's measurement, the
    executions, those the goal model accepted and those the oracle judged a success."""
    rows = [{"bin": label, "n": 0, "accepted": 0, "oracle": 0} for label, _, _ in outcome.bins]
    for r in _ok_runs(results, variants):
        for it in monitored_executions(logs[r["spec"]["name"]]):
            value = it.get("measured", {}).get(outcome.measure)
            k = None if value is None else outcome.row(float(value))
            if k is None:
                continue
            rows[k]["n"] += 1
            rows[k]["accepted"] += int(bool(it["g"]))
            rows[k]["oracle"] += int(bool(it["oracle"]))
    return [r for r in rows if r["n"]]


def _pose_errors(
    results: list[dict[str, Any]], logs: Logs, variants: set[str] | None = None
) -> dict[str, Any]:
    """Per skill: the perceived object frame's error against the truth over every execution
    (mean and standard deviation; mm horizontally, degrees of yaw)."""
    errs: dict[str, dict[str, list[float]]] = {}
    for r in _ok_runs(results, variants):
        e = errs.setdefault(r["spec"]["skill"], {"mm": [], "deg": []})
        for it in monitored_executions(logs[r["spec"]["name"]]):
            m = it.get("measured", {})
            if m.get("pose_error_mm") is not None:
                e["mm"].append(m["pose_error_mm"])
            if m.get("pose_error_deg") is not None:
                e["deg"].append(m["pose_error_deg"])
    return {
        skill: {
            f"{unit}_{stat}": (float(f(v)) if v else None)
            for unit, v in e.items()
            for stat, f in (("mean", np.mean), ("std", np.std), ("max", np.max))
        }
        | {"n": len(e["mm"])}
        for skill, e in errs.items()
        if e["mm"]
    }


def _seed_subset(v: dict[str, Any], seeds: Sequence[int]) -> dict[str, Any]:
    """A variant's runs restricted to some seeds, with its medians recomputed."""
    runs = [r for r in v["runs"] if r["seed"] in set(seeds)]
    return _aggregate_runs({"runs": runs, "errors": []})


def _ablation_table(
    variants: dict[str, Any], defs: Sequence[Variant], recognition: dict[str, Any]
) -> list[dict[str, Any]]:
    """Per skill: the adaptive fig8 variant with every condition, then with each switched off,
    on the seeds the ablations ran."""
    rows = []
    for d in defs:
        if d.group != "ablation" or d.name not in variants:
            continue
        v = variants[d.name]
        seeds = [r["seed"] for r in v["runs"]]
        full = f"{d.skill} adaptive"
        if not any(r["skill"] == d.skill and r["condition"] == "all" for r in rows):
            if full in variants:
                rows.append(_ablation_row(d.skill, "all", _seed_subset(variants[full], seeds)))
        condition = d.name.split(", ", 1)[1]
        rows.append(_ablation_row(d.skill, condition, v, recognition.get(d.name)))
    return rows


def _ablation_row(
    skill: str, condition: str, v: dict[str, Any], rec: dict[str, Any] | None = None
) -> dict[str, Any]:
    return {
        "skill": skill,
        "condition": condition,
        "seeds": len(v["runs"]),
        "median_initial_oracle": v["median_initial_oracle"],
        "median_final_oracle": v["median_final_oracle"],
        "median_episode_first_80_oracle": v["median_episode_first_80_oracle"],
        "seeds_reaching_80_within_10": v["seeds_reaching_80_within_10"],
        "median_episode_held_80_oracle": v.get("median_episode_held_80_oracle"),
        "seeds_holding_80": v.get("seeds_holding_80"),
        "median_sample_oracle_successes": v.get("median_sample_oracle_successes"),
        "median_sample_goal_accepted": v.get("median_sample_goal_accepted"),
        "recall": None if rec is None else rec.get("recall"),
        "precision": None if rec is None else rec.get("precision"),
    }


def _variance_table(
    variants: dict[str, Any], defs: Sequence[Variant], logs: Logs
) -> list[dict[str, Any]]:
    """Per skill and teacher variation level: initial success, sample success, outcome."""
    rows = []
    for d in defs:
        if d.group != "teacher variance" or d.name not in variants:
            continue
        v = variants[d.name]
        samples = sum(r.get("samples", {}).get("n", 0) for r in v["runs"])
        succeeded = sum(r.get("samples", {}).get("oracle_successes", 0) for r in v["runs"])
        rows.append(
            {
                "skill": d.skill,
                "scale": d.conditions.teacher_scale,
                "seeds": len(v["runs"]),
                "median_initial_oracle": v["median_initial_oracle"],
                "sample_success_rate": succeeded / samples if samples else None,
                "median_final_oracle": v["median_final_oracle"],
                "median_episode_first_80_oracle": v["median_episode_first_80_oracle"],
                "seeds_reaching_80_within_10": v["seeds_reaching_80_within_10"],
                "median_episode_held_80_oracle": v.get("median_episode_held_80_oracle"),
                "seeds_holding_80": v.get("seeds_holding_80"),
            }
        )
    return rows


def _executions_stats(firsts: Sequence[int | None]) -> dict[str, Any]:
    """Median, quartiles and range of executions-to-80% over seeds; None: beyond the budget."""
    if not firsts:
        return {"median": None, "q25": None, "q75": None, "min": None, "max": None}
    vals = np.array([math.inf if f is None else f for f in firsts], dtype=float)

    def fin(x: float) -> float | None:
        return None if math.isinf(x) else float(x)

    q25, q75 = np.percentile(vals, [25, 75], method="inverted_cdf")
    return {
        "median": fin(float(np.median(vals))),
        "q25": fin(float(q25)),
        "q75": fin(float(q75)),
        "min": fin(float(vals.min())),
        "max": fin(float(vals.max())),
    }


def _ratio(num: float | None, den: float | None, budget: int) -> dict[str, Any]:
    """``num / den`` of two medians of executions, None standing for "beyond ``budget``"."""
    if num is not None and den is not None:
        return {"ratio": num / den, "bound": None, "text": f"{num / den:.2f}"}
    if num is not None:  # den > budget
        return {"ratio": None, "bound": "<", "text": f"< {num / budget:.2f}"}
    if den is not None:  # num > budget
        return {"ratio": None, "bound": ">", "text": f"> {budget / den:.2f}"}
    return {"ratio": None, "bound": None, "text": "- (neither within the budget)"}


def _baselines_summary(
    variants: dict[str, Any], defs: Sequence[Variant], results: list[dict[str, Any]]
) -> dict[str, Any]:
    """The baselines experiment's table, ratios, per-seed curves and CMA-ES's step size.

    Executions are counted as the budget is: Algorithm 1's sampled executions, the baselines'
    rollouts (``n_r`` per episode or update), never the evaluations. "Executions to 80%" of a run
    is ``n_r`` times the first episode (update) whose oracle evaluation is >= 80%; None (in the
    medians too) means beyond the budget.
    """
    rows, curves = [], {}
    for d in defs:
        if d.name not in variants:
            continue
        label, method = d.name.split(", ", 1)
        n_r = d.config["n_rollouts" if d.method in SEARCHES else "n_iterations"]
        n_up = d.config["n_updates" if d.method in SEARCHES else "n_episodes"]
        runs = variants[d.name]["runs"]
        firsts = {r["seed"]: episodes_to_reach(r["oracle_success_rate"]) for r in runs}
        execs = [None if f is None else n_r * f for f in firsts.values()]
        helds = {r["seed"]: episode_held(r["oracle_success_rate"]) for r in runs}
        held = [None if f is None else n_r * f for f in helds.values()]
        rows.append(
            {
                "setting": label,
                "method": method,
                "variant": d.name,
                "seeds": len(runs),
                "errors": len(variants[d.name]["errors"]),
                "n_per_update": n_r,
                "budget_executions": n_r * n_up,
                "executions_first_80": dict(zip(map(str, firsts), execs, strict=True)),
                "executions_first_80_stats": _executions_stats(execs),
                "seeds_reaching_80": sum(x is not None for x in execs),
                "executions_held_80": dict(zip(map(str, helds), held, strict=True)),
                "executions_held_80_stats": _executions_stats(held),
                "executions_held_80_ci": bootstrap_median(held),
                "seeds_holding_80": sum(x is not None for x in held),
                "fraction_reaching_80": sum(x is not None for x in execs) / len(runs)
                if runs
                else None,
                "median_initial_oracle": variants[d.name]["median_initial_oracle"],
                "median_final_oracle": variants[d.name]["median_final_oracle"],
            }
        )
        curves.setdefault(label, {})[method] = {
            "executions_per_update": n_r,
            "oracle_success_rate": {str(r["seed"]): r["oracle_success_rate"] for r in runs},
        }
    ratios: dict[str, dict[str, Any]] = {}
    for label in dict.fromkeys(r["setting"] for r in rows):
        by = {r["method"]: r for r in rows if r["setting"] == label}
        if "cma-es" not in by:
            continue
        cma = by["cma-es"]
        for alg in ALG1_VARIANTS:
            if alg in by:
                for key, suffix in (("first", ""), ("held", " (held)")):
                    ratios.setdefault(label, {})[f"{alg} / cma-es{suffix}"] = _ratio(
                        by[alg][f"executions_{key}_80_stats"]["median"],
                        cma[f"executions_{key}_80_stats"]["median"],
                        cma["budget_executions"],
                    )
    comparisons = _comparisons(rows)
    step: dict[str, Any] = {}
    for r in results:
        if r["status"] != "ok" or r.get("method") != "cma-es" or "search" not in r:
            continue
        label = r["spec"]["variant"].split(", ", 1)[0]
        e = step.setdefault(label, {"sigma0": set(), "pos": [], "rot": []})
        e["sigma0"].add(r["search"]["sigma0"])
        e["pos"].append(r["search"]["position_std_mm"])
        e["rot"].append(r["search"]["rotation_std_deg"])
    cma_step = {
        label: {
            "sigma0": sorted(e["sigma0"]),
            **{
                f"{key}_std_{unit}": {
                    "min": min(x["min"] for x in e[k]),
                    "median": float(np.median([x["median"] for x in e[k]])),
                    "max": max(x["max"] for x in e[k]),
                }
                for k, key, unit in (("pos", "position", "mm"), ("rot", "rotation", "deg"))
            },
        }
        for label, e in step.items()
    }
    return {
        "baselines": rows,
        "ratios": ratios,
        "comparisons": comparisons,
        "curves": curves,
        "cma_es_step": cma_step,
    }


def _comparisons(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per setting, Algorithm 1 (each variant) against each search on the executions until the
    evaluation holds >= 80%, seed by seed (never: inf): a paired test over the seeds, and
    whether the bootstrap intervals of the two medians separate."""
    out = []
    for label in dict.fromkeys(r["setting"] for r in rows):
        by = {r["method"]: r for r in rows if r["setting"] == label}
        for alg in (a for a in ALG1_VARIANTS if a in by):
            for other in (m for m in by if m not in ALG1_VARIANTS):
                a, b = by[alg]["executions_held_80"], by[other]["executions_held_80"]
                seeds = sorted(set(a) & set(b), key=int)
                inf = math.inf
                x = [inf if a[s] is None else a[s] for s in seeds]
                y = [inf if b[s] is None else b[s] for s in seeds]
                ca, cb = by[alg]["executions_held_80_ci"], by[other]["executions_held_80_ci"]
                separate = None
                if ca is not None and cb is not None:
                    separate = ca[1] < cb[0] or cb[1] < ca[0]
                out.append(
                    {
                        "setting": label,
                        "a": alg,
                        "b": other,
                        **(paired_test(x, y) if seeds else {"n": 0, "p": None}),
                        "intervals_separate": separate,
                    }
                )
    return out


def _plot_executions(label: str, curves: Mapping[str, Any]) -> Any:
    """One setting's success curves over seeds (median, quartiles), x = executions."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from keyframe_lfd import plots

    per_method = {m: list(c["oracle_success_rate"].values()) for m, c in curves.items()}
    n_r = {c["executions_per_update"] for c in curves.values()}
    fig = plots.plot_success_across_seeds(per_method, title=f"baselines: {label}")
    ax = fig.axes[0]
    if len(n_r) == 1:  # the curves are drawn per update; label the axis in executions
        k = n_r.pop()
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{k * x:g}"))
        ax.set_xlabel(f"executions ({k} per update or episode; the evaluations not counted)")
    return fig


def _coverage_curves(
    results: list[dict[str, Any]], logs: Logs
) -> dict[str, tuple[list[float], int | None]]:
    """Per variant, the first successful seed's coverage per iteration and the iteration after
    which its user data was forgotten."""
    curves: dict[str, tuple[list[float], int | None]] = {}
    for r in sorted((r for r in results if r["status"] == "ok"), key=lambda r: r["spec"]["seed"]):
        variant = r["spec"]["variant"]
        if variant in curves:
            continue
        its = [x for x in logs[r["spec"]["name"]] if x["type"] == "iteration"]
        n_r = r["config"]["n_iterations"]
        forgotten = next((e["episode"] for e in r["episodes"] if e["forgotten"]), None)
        curves[variant] = ([x["coverage"] for x in its], forgotten * n_r if forgotten else None)
    return curves


def run_experiment(
    name: str,
    out_dir: str | os.PathLike,
    seeds: Sequence[int] = (0, 1, 2, 3, 4),
    workers: int | None = None,
    ray_address: str | None = None,
    show_progress: bool = True,
    only: str | None = None,
    conditions: Mapping[str, Any] | None = None,
    clipped: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
    metaworld: Mapping[str, Any] | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Run one of :data:`EXPERIMENTS` and write ``summary.json``, figures and ``report.md``.

    Parameters
    ----------
    name : str
        ``fig5``, ``fig7``, ``fig8``, ``recognition``, ``teacher-variance``, ``baselines`` or
        ``metaworld``.
    out_dir : path
    seeds : sequence of int
    workers, ray_address
        See :func:`run_specs`.
    only : str, optional
        Run only the variants whose name matches this regular expression (``re.search``).
    conditions : mapping, optional
        :class:`Conditions` fields changed in every variant that runs under robot conditions
        (e.g. ``{"robot": "stiff"}``); the ablations still switch one condition off each.
    clipped : sequence of str, optional
        ``baselines`` only: the black-box methods that also run with the clipped
        log-likelihood reward (default :data:`CLIPPED_DEFAULT`; ``()`` for none).
    tasks : sequence of str, optional
        ``metaworld`` only: Meta-World's names of the tasks (default :data:`METAWORLD_TASKS`).
    metaworld : mapping, optional
        ``metaworld`` only: :class:`~keyframe_lfd.adapters.metaworld.MetaWorldConfig` fields
        changed in every run (e.g. ``{"frame_rule": "contact"}``), recorded in ``summary.json``
        and the report's settings.
    **overrides
        :class:`ImproveConfig` fields applied to every run (e.g. ``n_episodes=2`` for a smoke
        test); in ``baselines``, ``n_episodes``, ``n_iterations`` and ``n_eval`` also set the
        black-box runs' updates, rollouts per update and evaluations.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"expected an experiment in {sorted(EXPERIMENTS)}, got {name!r}")
    if clipped is not None and name != "baselines":
        raise ValueError(f"clipped: only the baselines experiment has it, not {name!r}")
    if tasks is not None and name != "metaworld":
        raise ValueError(f"tasks: only the metaworld experiment has them, not {name!r}")
    if metaworld and name != "metaworld":
        raise ValueError(f"metaworld: only the metaworld experiment has its settings, not {name!r}")
    if conditions and name == "metaworld":
        raise ValueError("conditions: Meta-World's Sawyer has no robot conditions to change")
    if overrides.get("tol_per_observation") is not None and name in ("baselines", "metaworld"):
        raise ValueError(
            "tol_per_observation: an option of the Algorithm 1 experiments (fig7, fig8, "
            f"teacher-variance); the searches' runs of {name} would learn their initial models "
            "with the default"
        )
    varied = sorted(FIG7_VARIED & {k for k, v in overrides.items() if v is not None})
    if name == "fig7" and varied:
        raise ValueError(
            f"{', '.join(varied)}: fig7 varies alpha and window itself (its five settings); "
            "run improve for one setting"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary: dict[str, Any] = {"experiment": name, "seeds": list(seeds), "overrides": overrides}
    if name == "baselines":
        summary["clipped"] = list(CLIPPED_DEFAULT if clipped is None else clipped)
        variants = _select(_baselines(overrides, clipped=summary["clipped"]), only, conditions)
    elif name == "metaworld":
        summary["tasks_run"] = list(tasks or METAWORLD_TASKS)
        from keyframe_lfd.adapters.metaworld import MetaWorldConfig

        summary["metaworld"] = MetaWorldConfig.from_settings(metaworld).changed()
        variants = _select(
            _metaworld(overrides, summary["tasks_run"], summary["metaworld"]), only, conditions
        )
    else:
        variants = _select(EXPERIMENTS[name](overrides), only, conditions)
    summary["papers"] = {v.name: v.paper for v in variants if v.paper}
    figures = _Figures(out)
    if name == "fig5":
        _fig5(summary, figures)
    else:
        specs = _specs(name, variants, seeds)
        write_json(
            out / CONFIG,
            {
                "experiment": name,
                "seeds": list(seeds),
                "overrides": overrides,
                **({"metaworld": summary["metaworld"]} if "metaworld" in summary else {}),
                "runs": [s.to_dict() for s in specs],
                "environment": environment(),
            },
        )
        before = _earlier_summary(out)  # of the invocation whose done runs this one reuses
        results = run_specs(specs, out / "runs", workers, ray_address, show_progress)
        _recall_wall_times(results, before)
        logs = _read_logs(out / "runs", results)
        summary["variants"] = _aggregate(results, logs)
        summary.update(_reuse(results, before))
        summary["errors"] = [r for r in results if r["status"] != "ok"]
        # which runs lost their worker and were restarted (resumed) in another, and why
        summary["restarts"] = [
            {"run": r["spec"]["name"], **x} for r in results for x in r.get("restarts", [])
        ]
        summary["conditions"] = {
            v.name: v.conditions.describe() for v in variants if v.conditions != SIMULATION
        }
        if name == "metaworld":
            summary.update(_metaworld_summary(summary, variants, results, logs))
        else:
            _analyse(summary, variants, results, logs)
        if name == "baselines":
            summary.update(_baselines_summary(summary["variants"], variants, results))
        _draw(name, summary, variants, results, logs, figures)
    summary["figures"] = figures.names
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / SUMMARY, summary)
    write_report(out)
    return summary


class _Figures:
    """Saves an experiment's figures into its folder and keeps their names, in order."""

    def __init__(self, out: Path) -> None:
        self.out, self.names = out, []

    def save(self, fig: Any, name: str) -> None:
        fig.savefig(self.out / name, dpi=120)
        self.names.append(name)


def _fig5(summary: dict[str, Any], figures: _Figures) -> None:
    """Eq. 1 (the paper's Fig. 5): lambda against r for the paper's alpha and h."""
    from keyframe_lfd import plots

    figures.save(plots.plot_step_size(), "fig5.png")
    r = np.linspace(0, 1, 11)
    summary["values"] = {
        f"alpha={a:g},h={h:g}": step_size(r, h, a).tolist()
        for a, h in ((0.5, 1.75), (1.0, 1.75), (0.5, 1.0), (1.0, 3.0))
    }
    summary["r"] = r.tolist()


def _earlier_summary(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return {}


def _reuse(results: list[dict[str, Any]], before: Mapping[str, Any]) -> dict[str, Any]:
    """How many runs an earlier invocation had done, their own wall times and the earlier
    invocations' (each summary carries the sum of those before it)."""
    reused = [r for r in results if r.get("reused")]
    out: dict[str, Any] = {"reused_runs": len(reused), "n_runs": len(results)}
    if reused:
        recorded = [r["wall_time_s"] for r in results if r.get("wall_time_s") is not None]
        out["runs_wall_time_s"] = float(sum(recorded)) if recorded else None
        times = [before.get("earlier_wall_time_s"), before.get("wall_time_s")]
        times = [t for t in times if isinstance(t, int | float)]
        out["earlier_wall_time_s"] = float(sum(times)) if times else None
    return out


def _draw(
    name: str,
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
    figures: _Figures,
) -> None:
    """The experiment's figures: success across seeds, fig7's coverage panels, the teacher
    variance, the baselines' success by executions."""
    from keyframe_lfd import plots

    for fig_name, curves, paper in _success_figures(summary, variants):
        fig = plots.plot_success_across_seeds(curves, title=f"{name}: {fig_name}", paper=paper)
        figures.save(fig, f"{name}_{fig_name}_success.png")
    if name == "fig7":  # the paper's Fig. 7(b) and 7(c)
        coverage = _coverage_curves(results, logs)
        for kind, panel in (("bad", "b"), ("good", "c")):
            names = {v.name for v in variants if v.kind == kind}
            curves = {k: c for k, c in coverage.items() if k in names}
            title = f"Fig. 7({panel}): coverage from the {kind} model, after forgetting"
            figures.save(
                plots.plot_coverage_variants(curves, title=title), f"fig7_coverage_{kind}.png"
            )
    if summary.get("teacher_variance"):
        figures.save(
            plots.plot_teacher_variance(summary["teacher_variance"]), "teacher_variance.png"
        )
    for label, curves in summary.get("curves", {}).items():
        figures.save(_plot_executions(label, curves), f"baselines_{label.replace(' ', '_')}.png")


def _recall_wall_times(results: list[dict[str, Any]], before: Mapping[str, Any]) -> None:
    """Give a reused run that does not carry its wall time (runs made before it was kept with
    the run) the one the earlier invocation's summary recorded for it, if any."""
    recorded = {
        (name, r.get("seed")): r.get("wall_time_s")
        for name, v in (before.get("variants") or {}).items()
        for r in v.get("runs", [])
    }
    for r in results:
        if r.get("reused") and r.get("wall_time_s") is None:
            r["wall_time_s"] = recorded.get((r["spec"]["variant"], r["spec"]["seed"]))


def _select(
    variants: list[Variant], only: str | None, conditions: Mapping[str, Any] | None
) -> list[Variant]:
    if conditions:
        base = ROBOT.replace(**conditions)
        changed, ablated = [], set()
        for v in variants:
            if v.conditions == SIMULATION:
                changed.append(v)
            elif v.group == "ablation":  # the changes of the new base, once per skill
                if v.skill not in ablated:
                    ablated.add(v.skill)
                    changed += _ablations(v.skill, v.kind, v.config, base)
            elif v.group == "teacher variance":
                scale = v.conditions.teacher_scale
                changed.append(
                    dataclasses.replace(
                        v, conditions=dataclasses.replace(base, teacher_scale=scale)
                    )
                )
            else:
                changed.append(dataclasses.replace(v, conditions=base))
        variants = changed
    if only is not None:
        variants = [v for v in variants if re.search(only, v.name)]
        if not variants:
            raise ValueError(f"only: no variant of this experiment matches {only!r}")
    return variants


def _analyse(
    summary: dict[str, Any], variants: Sequence[Variant], results: list[dict[str, Any]], logs: Logs
) -> None:
    """The experiment's tables beyond the per-variant one (in ``summary``)."""
    own = {v.name for v in variants if not v.group}
    # every monitored execution of the experiment's own variants: the goal model's verdict
    # against the oracle
    summary["recognition"] = _recognition_table(results, logs, own or None)
    from keyframe_lfd.sim.skills import get_skill

    by_outcome = {}
    for skill in dict.fromkeys(v.skill for v in variants):
        outcome = get_skill(skill).outcome
        names = {v.name for v in variants if v.skill == skill and (not v.group or not own)}
        if outcome is not None and names:
            by_outcome[skill] = {
                "label": outcome.label,
                "note": outcome.note,
                "rows": _verdicts_by_outcome(results, logs, names, outcome),
            }
    summary["verdicts_by_outcome"] = by_outcome
    if any(v.conditions.perceived_frame for v in variants):
        seen = {v.name for v in variants if v.conditions.perceived_frame and not v.group}
        summary["pose_error"] = _pose_errors(results, logs, seen or None)
    if any(v.group == "ablation" for v in variants):
        rec = {
            v.name: _recognition_table(results, logs, {v.name}).get(v.skill)
            for v in variants
            if v.group == "ablation"
        }
        summary["ablation"] = _ablation_table(summary["variants"], variants, rec)
    if any(v.group == "teacher variance" for v in variants):
        summary["teacher_variance"] = _variance_table(summary["variants"], variants, logs)


def _success_figures(
    summary: dict[str, Any], variants: Sequence[Variant]
) -> list[tuple[str, dict[str, list], dict[str, dict[int, float]]]]:
    """(figure name, curves per variant, the paper's points) of each success figure."""
    figs: dict[str, tuple[dict[str, list], dict[str, dict[int, float]]]] = {}
    for v in variants:
        if v.figure is None or v.name not in summary["variants"]:
            continue
        curves, paper = figs.setdefault(v.figure, ({}, {}))
        curves[v.name] = [r["oracle_success_rate"] for r in summary["variants"][v.name]["runs"]]
        paper[v.name] = dict(v.paper_points)
    return [(k, c, p) for k, (c, p) in figs.items()]


# ------------------------------------------------------------------------------------ Meta-World
#: The Meta-World tasks ``experiment metaworld`` reports by default (docs/decisions.md,
#: "Meta-World: the tasks reported"): MT10's tasks whose good model is >= 90% and bad model
#: <= 40% on development seed 50, box-close (the paper's skill), then tasks in MT50's order
#: that meet the same two conditions, to nine. Any task with a scripted policy runs by name.
METAWORLD_TASKS = (
    "drawer-open-v3",
    "window-open-v3",
    "box-close-v3",
    "basketball-v3",
    "button-press-topdown-wall-v3",
    "dial-turn-v3",
    "door-unlock-v3",
    "faucet-open-v3",
    "faucet-close-v3",
)
#: The searches run beside Algorithm 1 on each Meta-World task, with its budget.
METAWORLD_SEARCHES = ("cma-es", "pi-bb", "power")
#: Executions that evaluate each episode's model: 5, as the paper's robot experiments (Sec. V-B).
METAWORLD_EVALUATIONS = 5


def _metaworld(
    over: Mapping[str, Any],
    tasks: Sequence[str] = METAWORLD_TASKS,
    settings: Mapping[str, Any] | None = None,
) -> list[Variant]:
    """Per task: the good model (its evaluation and one episode), the bad model under
    Algorithm 1 with fig8's settings (each episode evaluated with 5 executions, as the paper's
    robot experiments), and the searches of ``baselines`` with its budget.

    ``over``: ImproveConfig overrides; for the searches ``n_episodes``, ``n_iterations`` and
    ``n_eval`` become ``n_updates``, ``n_rollouts`` and ``n_eval``. ``settings``: the
    :class:`~keyframe_lfd.adapters.metaworld.MetaWorldConfig` fields changed in every run.
    """
    from keyframe_lfd.adapters.metaworld import SKILL_PREFIX, MetaWorldConfig, task_names

    mw = MetaWorldConfig.from_settings(settings).changed()  # checked before anything runs

    try:
        known = set(task_names())
    except ImportError as exc:
        raise ValueError(
            f"the metaworld experiment needs Meta-World (pip install 'keyframe_lfd[metaworld]', "
            f"or make check-metaworld): {exc}"
        ) from None
    unknown = [t for t in tasks if t not in known]
    if unknown or not tasks:
        raise ValueError(
            f"tasks: expected Meta-World v3 tasks with a scripted policy, got {list(tasks)}; "
            f"unknown: {unknown}; the tasks: {', '.join(sorted(known))}"
        )
    alg1 = {**_ROBOT_RUN, "n_eval": METAWORLD_EVALUATIONS, **over}
    budget = {
        "n_updates": alg1["n_episodes"],
        "n_rollouts": alg1["n_iterations"],
        "n_eval": alg1["n_eval"],
    }
    out = []
    for task in tasks:
        skill = SKILL_PREFIX + task
        good = {**alg1, "n_episodes": 1}
        out.append(Variant(f"{task}, good", skill, "good", good, settings=mw))
        out.append(Variant(f"{task}, alg1", skill, "bad", alg1, figure="alg1", settings=mw))
        out += [
            Variant(
                f"{task}, {m}",
                skill,
                "bad",
                {"reward": "binary", **budget},
                figure=m,
                method=m,
                settings=mw,
            )
            for m in METAWORLD_SEARCHES
        ]
    return out


def _metaworld_summary(
    summary: Mapping[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> dict[str, Any]:
    """The ``tasks`` table (keyed by Meta-World's names): the good model's success, the bad
    model's initial and final success under Algorithm 1 and the searches, the episodes of the
    first >= 80% and from which it held, and the goal model's recognition over every monitored
    execution of the task's runs; and how many tasks meet each of issue 27's criteria."""
    from keyframe_lfd.adapters.metaworld import SKILL_PREFIX

    agg = summary["variants"]
    recognition = _recognition_table(results, logs)
    tasks: dict[str, Any] = {}
    for task in dict.fromkeys(v.skill[len(SKILL_PREFIX) :] for v in variants):
        row: dict[str, Any] = {}
        good = agg.get(f"{task}, good", {}).get("runs", [])
        row["good_success"] = median([r["oracle_success_rate"][0] for r in good])
        row["good_success_per_seed"] = {str(r["seed"]): r["oracle_success_rate"][0] for r in good}
        for method in ("alg1", *METAWORLD_SEARCHES):
            v = agg.get(f"{task}, {method}")
            if v is None:
                continue
            runs = v["runs"]
            held = [episode_held(r["oracle_success_rate"]) for r in runs]
            row[method] = {
                "initial": v["median_initial_oracle"],
                "final": v["median_final_oracle"],
                "episode_first_80": _finite(v["median_episode_first_80_oracle"]),
                "seeds_80_within_10": v["seeds_reaching_80_within_10"],
                "episode_held": _finite(
                    float(np.median([math.inf if h is None else h for h in held]))
                )
                if runs
                else None,
                "seeds": len(runs),
                "curves": {str(r["seed"]): r["oracle_success_rate"] for r in runs},
            }
        row["recognition"] = recognition.get(SKILL_PREFIX + task)
        row["alg1_samples"] = _sampled_iterations(results, logs, f"{task}, alg1")
        row["criteria"] = _metaworld_criteria(row)
        row["why"] = _metaworld_why(row)
        tasks[task] = row
    met = {
        name: sum(1 for row in tasks.values() if row["criteria"].get(name))
        for name in (
            "good >= 90%",
            "bad initial <= 40%",
            "alg1 >= 80% within 10",
            "recognition >= 90%",
        )
    }
    return {"tasks": tasks, "criteria_met": {"n_tasks": len(tasks), **met}}


#: What :func:`_sampled_iterations` counts in each run's sampled iterations.
SAMPLE_COUNTS = ("samples", "succeeded", "accepted", "accepted_failures", "rejected_successes")


def _sampled_iterations(
    results: list[dict[str, Any]], logs: Logs, variant: str
) -> dict[str, Any] | None:
    """What Algorithm 1 had to learn from, per seed of a variant: its sampled iterations
    (lines 7-9), those the oracle judged a success, those the goal model accepted (the samples
    it learns from), the failures among them and the successes it rejected; the medians over
    seeds; and Algorithm 1's ``k`` (the accepted samples after which it forgets the user data).
    None if the variant has no run."""
    per_seed: dict[str, dict[str, int]] = {}
    ks = []
    for r in _ok_runs(results, {variant}):
        its = [
            it
            for it in monitored_executions(logs[r["spec"]["name"]])
            if it.get("type") == "iteration"
        ]
        ok = [bool(it["oracle"]) for it in its]
        g = [bool(it["g"]) for it in its]
        per_seed[str(r["seed"])] = {
            "samples": len(its),
            "succeeded": sum(ok),
            "accepted": sum(g),
            "accepted_failures": sum(a and not o for a, o in zip(g, ok, strict=True)),
            "rejected_successes": sum(o and not a for a, o in zip(g, ok, strict=True)),
        }
        ks.append((r.get("config") or {}).get("k"))
    if not per_seed:
        return None
    medians = {c: median([row[c] for row in per_seed.values()]) for c in SAMPLE_COUNTS}
    return {"per_seed": per_seed, "median": medians, "k": ks[0] if len(set(ks)) == 1 else None}


def _metaworld_why(row: Mapping[str, Any]) -> dict[str, str]:
    """Why each of a task's unmet criteria is unmet, in the runs' own measurements (criterion ->
    sentence).

    - The good model: its evaluations per seed (its demonstrations each succeeded when they
      were made, so what fails is the model at new placements).
    - The bad model's start: beside the good model's (a bias the task tolerates).
    - Algorithm 1: what it had to learn from (:func:`_sampled_iterations`): fewer successful
      samples per seed than the ``k`` accepted ones it needs to forget the user data; else a goal
      model that accepted at least as many failures as successes; else the counts, and that the
      evaluations reached 80% late.
    - Recognition: the false acceptances and the false rejections, and what the best
      threshold of each seed's goal model, chosen with the oracle, would have given: at
      90% or more the threshold rule fails, below it the model's log-likelihood.
    """
    crit = row.get("criteria") or {}
    alg1 = row.get("alg1") or {}
    why: dict[str, str] = {}
    if crit.get("good >= 90%") is False:
        per = row.get("good_success_per_seed") or {}
        seeds = ", ".join(f"seed {k} {pct(v)}" for k, v in per.items())
        why["good >= 90%"] = (
            f"the good model succeeds {pct(row.get('good_success'))} (median; {seeds}) although "
            "each of its demonstrations succeeded when it was made: the model fails at new "
            "placements"
        )
    if crit.get("bad initial <= 40%") is False:
        why["bad initial <= 40%"] = (
            f"the bad model starts at {pct(alg1.get('initial'))} (median), the good model at "
            f"{pct(row.get('good_success'))}: the task tolerates much of the bias"
        )
    samples = row.get("alg1_samples")
    if crit.get("alg1 >= 80% within 10") is False and samples:
        m, k = samples["median"], samples.get("k")
        counts = (
            f"a median {m['succeeded']:g} of {m['samples']:g} samples per seed succeeded, the "
            f"goal model accepted {m['accepted']:g}, {m['accepted_failures']:g} of them failures"
        )
        first = alg1.get("episode_first_80")
        if k is not None and m["succeeded"] < k:
            why["alg1 >= 80% within 10"] = (
                f"too few successes to learn from: {counts}; Algorithm 1 forgets the "
                f"demonstrations after k = {k} accepted samples"
            )
        elif m["accepted_failures"] >= m["accepted"] - m["accepted_failures"]:
            why["alg1 >= 80% within 10"] = (
                f"the goal model accepts as many failures as successes, which Algorithm 1 then "
                f"learns from: {counts}"
            )
        else:
            reached = "never" if first is None else f"at episode {first:g}"
            why["alg1 >= 80% within 10"] = f"{counts}; the median first >= 80% is {reached}"
    rec = row.get("recognition") or {}
    if crit.get("recognition >= 90%") is False:
        why["recognition >= 90%"] = (
            f"of {rec.get('n', 0)} monitored executions the goal model accepted "
            f"{rec.get('fp', 0)} failures and rejected {rec.get('fn', 0)} successes (precision "
            f"{pct(rec.get('precision'))}, recall {pct(rec.get('recall'))})"
        )
        best = rec.get("best_threshold_accuracy")
        if best is not None:
            why["recognition >= 90%"] += (
                f"; the best threshold for each seed's goal model, chosen with the oracle, "
                f"would give {pct(best)}: "
                + (
                    "the threshold rule is what fails, not the model's log-likelihood"
                    if best >= 0.9
                    else "the model's log-likelihood does not separate them, whatever its threshold"
                )
            )
    return why


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def _metaworld_criteria(row: Mapping[str, Any]) -> dict[str, bool | None]:
    """Issue 27's acceptance criteria, per task (None: not measured)."""
    alg1 = row.get("alg1") or {}
    rec = row.get("recognition") or {}

    def at_least(x: float | None, level: float) -> bool | None:
        return None if x is None else x >= level

    first = alg1.get("episode_first_80")
    return {
        "good >= 90%": at_least(row.get("good_success"), 0.9),
        "bad initial <= 40%": None if alg1.get("initial") is None else alg1["initial"] <= 0.4,
        "alg1 >= 80% within 10": None if not alg1 else first is not None and first <= 10,
        "recognition >= 90%": at_least(rec.get("accuracy"), 0.9),
    }


EXPERIMENTS["metaworld"] = _metaworld
