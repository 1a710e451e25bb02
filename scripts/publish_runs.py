"""Copy the finished runs of the experiments in runs/results/ into docs/results/<name>/runs/.

A reproduction of the published experiments is longer than a session: each finished run's small
files (config.json, summary.json, log.jsonl; not its models or videos) are committed, and
``scripts/reproduce_results.sh`` puts them back before it runs an experiment, so the experiment
reuses them instead of running them again, and the published tables can be recomputed from the
committed logs alone (``keyframe-lfd report`` needs nothing else).

    python scripts/publish_runs.py [EXPERIMENT ...]     # default: every folder in runs/results/

Prints what it copied; a run that is not done (its summary says so) is left where it is.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from keyframe_lfd.runfolder import CONFIG, LOG, SUMMARY, RunFolder  # noqa: E402

SMALL_FILES = (CONFIG, SUMMARY, LOG)


def publish(source: Path, target: Path) -> int:
    """Copy each done run below ``source`` (``<variant>/seed_NNN``) to ``target``; the count."""
    n = 0
    for summary in sorted(source.glob(f"*/seed_*/{SUMMARY}")):
        run = summary.parent
        if not RunFolder(run).is_done():
            continue
        dest = target / run.relative_to(source)
        if dest.is_dir() and all(
            (dest / f).is_file() and (dest / f).read_bytes() == (run / f).read_bytes()
            for f in SMALL_FILES
        ):
            continue
        dest.mkdir(parents=True, exist_ok=True)
        for f in SMALL_FILES:
            shutil.copy2(run / f, dest / f)
        n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("experiments", nargs="*", help="names under runs/results/ (default: all)")
    args = p.parse_args(argv)
    results = ROOT / "runs" / "results"
    names = args.experiments or sorted(d.name for d in results.iterdir() if d.is_dir())
    for name in names:
        source = results / name / "runs"
        if not source.is_dir():
            print(f"{name}: no runs in {source}", file=sys.stderr)
            continue
        n = publish(source, ROOT / "docs" / "results" / name / "runs")
        print(f"{name}: {n} finished run(s) copied to docs/results/{name}/runs/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
