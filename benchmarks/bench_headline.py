"""The headline: one fig7 run and one fig8 close-box run, today's code against a reference commit.

The speed work (issue 40) is judged on whole runs as a user starts them, side by side on one
machine: ``keyframe-lfd experiment fig7 --only '^bad a=0.5 w=10$'`` (20 episodes of 5, the
stiff arm) and ``keyframe-lfd experiment fig8 --only '^close-box adaptive$'`` (10 episodes of 5,
the robot conditions: the compliant arm, the self-filter, the perceived frame), one seed, one
worker, each in a fresh process, with this checkout's ``src`` and with the reference commit's (a
detached ``git worktree`` of it under ``.bench-ref/``, put first on ``PYTHONPATH``). Today's
runs are given ``--evaluation sample`` (:data:`SAME_WORK`): the reference evaluated each episode
by samples alone, and an experiment now also evaluates the mean path, which doubles the
evaluation executions; the figure compares the same work.

Figures (``_bench.report``), each the median over ``--repeats`` alternating pairs:

``headline_fig7_vs_reference`` and ``headline_fig8_close_box_vs_reference``
    today's wall time / the reference's, target <= 0.5 (issue 40: at least twice as fast).

Beside each figure it says whether the two runs computed the same numbers
(``scripts/compare_results.py``): a speed-up that changes numbers must join a rerun, and nothing
is published from a mix of the two.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_headline.py [--reference cfb94f4]
        [--repeats 1] [--keep DIR] [--only fig7|fig8]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _bench import report

ROOT = Path(__file__).resolve().parents[1]
#: The commit the speed work is measured against (main when issue 40 was filed).
REFERENCE = "cfb94f4"
#: The two runs: (figure name, the experiment's arguments).
RUNS = {
    "fig7": ("headline_fig7_vs_reference", ["fig7", "--only", "^bad a=0.5 w=10$"]),
    "fig8": ("headline_fig8_close_box_vs_reference", ["fig8", "--only", "^close-box adaptive$"]),
}
TARGET = 0.5
#: What today's code adds to the runs so that both sides do the same work: the reference
#: evaluates each episode by samples alone, today's experiments by samples and by the mean path
#: (issue 43), twice the evaluation executions.
SAME_WORK = ["--evaluation", "sample"]


def worktree(commit: str) -> Path:
    """A detached worktree of ``commit`` under ``.bench-ref/`` (made once, then reused)."""
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{commit}^{{commit}}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    path = ROOT / ".bench-ref" / sha[:12]
    if not (path / "src" / "keyframe_lfd").is_dir():
        path.parent.mkdir(exist_ok=True)
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), sha],
            check=True,
            capture_output=True,
        )
    return path


def timed_run(src: Path, args: list[str], out: Path) -> tuple[float, float]:
    """Wall and CPU seconds (user + system) of one experiment run in a fresh interpreter with
    ``src`` first on the path. The CPU time is the less disturbed by other jobs on the machine."""
    env = {**os.environ, "PYTHONPATH": str(src), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "keyframe_lfd.cli", "experiment", *args]
    cmd += ["--seeds", "1", "--workers", "1", "--out", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return seconds, cpu


def same_numbers(a: Path, b: Path) -> bool:
    """Whether the two experiment folders' runs are identical, value for value."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "compare_results.py"), str(a), str(b)],
        capture_output=True,
        text=True,
    )
    return done.returncode == 0


def measure(which: str, reference: Path, repeats: int, keep: Path) -> bool:
    """Time one run with both codes, alternately, and report the figure."""
    name, args = RUNS[which]
    ours, theirs, ratios, cpu_ratios = [], [], [], []
    for i in range(repeats):
        order = ("today", "reference") if i % 2 == 0 else ("reference", "today")
        times, cpu = {}, {}
        for side in order:
            src = ROOT / "src" if side == "today" else reference / "src"
            extra = SAME_WORK if side == "today" else []
            times[side], cpu[side] = timed_run(src, args + extra, keep / which / side / str(i))
        ours.append(times["today"])
        theirs.append(times["reference"])
        ratios.append(times["today"] / times["reference"])
        cpu_ratios.append(cpu["today"] / cpu["reference"])
        print(
            f"{which} pair {i + 1}: today {ours[-1]:.1f} s, reference {theirs[-1]:.1f} s "
            f"(CPU {cpu['today']:.1f} s / {cpu['reference']:.1f} s)"
        )
    same = same_numbers(keep / which / "reference" / "0", keep / which / "today" / "0")
    return report(
        name,
        statistics.median(ratios),
        TARGET,
        f"the same run with the code at {reference.name}",
        note=("the same numbers" if same else "DIFFERENT numbers: a rerun must publish them")
        + f"; CPU time {statistics.median(cpu_ratios):.3f}x"
        + f"; {repeats} pair(s), load {os.getloadavg()[0]:.1f}",
        today_s=statistics.median(ours),
        reference_s=statistics.median(theirs),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=REFERENCE, help=f"a commit (default {REFERENCE})")
    ap.add_argument("--repeats", type=int, default=1, help="alternating pairs (default 1)")
    ap.add_argument("--keep", type=Path, help="keep the experiment folders here")
    ap.add_argument("--only", choices=sorted(RUNS), help="one of the two runs")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats: expected at least 1, got {args.repeats}")
    reference = worktree(args.reference)
    with tempfile.TemporaryDirectory(prefix="bench-headline-") as tmp:
        keep = args.keep or Path(tmp)
        for which in [args.only] if args.only else list(RUNS):
            measure(which, reference, args.repeats, keep)


if __name__ == "__main__":
    main()
