"""Where an experiment's runs run: a local pool of worker processes, or a Ray cluster.

Each run writes its own run folder (:func:`run_in_worker`), so a stopped experiment loses only
the runs in progress, and a run whose worker process dies resumes in another
(:func:`run_specs`, up to :data:`MAX_RESTARTS` times).
"""

from __future__ import annotations

import logging
import os
import signal
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from keyframe_lfd.run import RunFolder, RunSpec, run_one
from keyframe_lfd.runfolder import CRASH_AT_WRITE

__all__ = ["MAX_RESTARTS", "run_in_worker", "run_specs"]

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
    or sends None, answering each with :func:`run_in_worker`'s result.

    Its BLAS libraries run on one thread: the pool's processes are the parallelism, and
    OpenBLAS's idle threads spin on the cores the other workers need (the same numbers:
    ``benchmarks/bench_experiment.py`` compares the runs with those of one in-process worker).
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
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
