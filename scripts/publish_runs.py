"""Copy the finished runs of the experiments in runs/results/ into docs/results/<name>/runs/.

A reproduction of the published experiments is longer than a session: each finished run as one
small file (log.jsonl.gz: its config.json and summary.json, then its log trimmed to what the
tables need: ``RunFolder.publish``; not its models or videos) is committed, and
``scripts/reproduce_results.sh`` puts them back before it runs an experiment, so the experiment
reuses them instead of running them again, and the published tables can be recomputed from the
committed logs alone (``keyframe-lfd report`` needs nothing else).

    python scripts/publish_runs.py [EXPERIMENT ...]     # default: every folder in runs/results/

Prints what it copied; a run that is not done (its summary says so) is left where it is. With
``--partial`` (an experiment a session left running, whose report is not published yet) the runs
go to ``docs/results/partial/<name>/runs/`` instead, so that a published report and its runs are
never a mix of two reproductions; ``scripts/reproduce_results.sh`` continues from them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from keyframe_lfd.runfolder import PUBLISHED_LOG, SUMMARY, RunFolder  # noqa: E402

PUBLISHED_FILES = (PUBLISHED_LOG,)


def publish(source: Path, target: Path) -> int:
    """Publish each done run below ``source`` (``<variant>/seed_NNN``) to ``target``
    (:meth:`RunFolder.publish`); the count of those whose files changed."""
    n = 0
    for summary in sorted(source.glob(f"*/seed_*/{SUMMARY}")):
        run = RunFolder(summary.parent)
        if (
            not run.is_done()
            or run.path.resolve() == (target / run.path.relative_to(source)).resolve()
        ):
            continue
        dest = target / run.path.relative_to(source)
        before = {f: (dest / f).read_bytes() for f in PUBLISHED_FILES if (dest / f).is_file()}
        run.publish(dest)
        n += before != {f: (dest / f).read_bytes() for f in PUBLISHED_FILES}
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("experiments", nargs="*", help="names under runs/results/ (default: all)")
    p.add_argument(
        "--partial",
        action="store_true",
        help="the experiment is still running: publish its finished runs to "
        "docs/results/partial/<name>/runs/, beside (not over) the published experiment's",
    )
    args = p.parse_args(argv)
    results = ROOT / "runs" / "results"
    names = args.experiments or sorted(d.name for d in results.iterdir() if d.is_dir())
    for name in names:
        source = results / name / "runs"
        if not source.is_dir():
            print(f"{name}: no runs in {source}", file=sys.stderr)
            continue
        where = Path("docs") / "results" / ("partial" if args.partial else "") / name / "runs"
        n = publish(source, ROOT / where)
        print(f"{name}: {n} finished run(s) published to {where}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
