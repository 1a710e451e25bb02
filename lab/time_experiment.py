"""Time one ``keyframe-lfd experiment`` command and keep its wall time, with the machine.

An experiment takes minutes to hours, too long for ``make bench``; this script is run by hand
when a change may move an experiment's time. It runs the command (in a subprocess, as a user
would), prints its wall time and appends a record to ``lab/experiments.jsonl`` (kept in
the repository) with the machine it ran on (:func:`keyframe_lfd.provenance.environment`) and the
load average. These are absolute seconds of one machine: reported, never a target (the targets
are ratios: ``benchmarks/bench_experiment.py``). Backs docs/decisions/speed.md, "Speed: the
figures short of their targets, and where their time goes" (the experiments' wall times).

Usage::

    .venv/bin/python lab/time_experiment.py --name fig7_bad_variants_s \\
        -- fig7 --seeds 5 --workers 2 --only '^bad' --out runs/bench/fig7_bad

Everything after ``--`` is passed to ``keyframe-lfd experiment``. Done runs in ``--out`` are
reused by the experiment, so give a fresh folder to time the whole experiment.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RECORDS = HERE / "experiments.jsonl"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--name", required=True, help="figure name, e.g. fig7_bad_variants_s")
    ap.add_argument("--note", default="", help="what the figure measures")
    ap.add_argument("experiment", nargs=argparse.REMAINDER, help="-- then the experiment's args")
    args = ap.parse_args()
    exp = args.experiment[1:] if args.experiment[:1] == ["--"] else args.experiment
    if not exp:
        ap.error("expected the experiment's arguments after --, e.g. -- fig7 --seeds 5")
    out = exp[exp.index("--out") + 1] if "--out" in exp else None
    if out is not None and Path(out).exists() and any(Path(out).iterdir()):
        ap.error(f"--out {out} is not empty: its done runs would be reused; give a fresh folder")
    cli = Path(sys.executable).with_name("keyframe-lfd")
    cmd = [str(cli), "experiment", *exp]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    print("running:", " ".join(shlex.quote(c) for c in cmd), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    wall = time.perf_counter() - t0
    from keyframe_lfd.provenance import environment

    rec = {
        "name": args.name,
        "seconds": wall,
        "command": "keyframe-lfd experiment " + " ".join(shlex.quote(a) for a in exp),
        "note": args.note,
        "measured": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_average": list(os.getloadavg()),
        "environment": environment(),
    }
    with open(RECORDS, "a") as f:
        f.write(json.dumps(rec) + "\n")
    print(f"{args.name}: {wall:.0f} s (absolute, this machine; appended to {RECORDS.name})")


if __name__ == "__main__":
    main()
