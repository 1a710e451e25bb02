"""Compare two experiment folders run by different code: are the results the same, value for value?

A behaviour-preserving change (a refactoring) must give the same runs from the same seeds. This
script compares, for every run (variant x seed) present in both folders:

* the curves of ``summary.json``: oracle and goal-model success rates per episode, coverage, the
  episode at which the user data was forgotten;
* the whole ``log.jsonl`` of the run: every iteration and episode record (sample, object pose,
  log-likelihood, verdict, oracle, lambda, coverage, the evaluations), key by key.

It prints one line per run and a verdict, and exits 1 if anything differs (for continuous
values it also prints the largest difference, to tell rounding from a different run). Keys the
renovation renamed (:data:`RENAMED`) are compared under their new names, and runs by their
folders' slug names (issue 44), so that a folder of display-named runs compares with one of
slug-named runs.

Usage::

    keyframe-lfd experiment fig7 --seeds 1 --out runs/before/fig7   # with the old code
    keyframe-lfd experiment fig7 --seeds 1 --out runs/after/fig7    # with the new code
    python scripts/compare_results.py runs/before/fig7 runs/after/fig7
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

CURVES = ("oracle_success_rate", "goal_acceptance_rate", "coverage", "forgotten_at")
#: Keys of the records renamed by the renovation (issue 12): old name -> new name.
RENAMED = {
    "mean_step_size": "mean_lambda",
    "goal_success_rate": "goal_acceptance_rate",
    "sampling_success_rate": "sample_acceptance_rate",
    "successful_samples": "accepted_samples",
}


def _renamed(x: Any) -> Any:
    if isinstance(x, dict):
        return {RENAMED.get(k, k): _renamed(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_renamed(v) for v in x]
    return x


def slug(name: str) -> str:
    """A variant's run-folder name (issue 44; :func:`keyframe_lfd.slug.slug`, copied so that
    this script runs beside any version of the library)."""
    return re.sub(r"[^a-z0-9.]+", "-", name.lower().replace("=", "")).strip("-.")


def _runs(folder: Path) -> dict[str, dict[str, Any]]:
    """The runs of ``folder``'s summary by their slug name (``<slug>/seed_NNN``), whether its run
    folders are named by slugs or, as before issue 44, by display names."""
    summary = _renamed(json.loads((folder / "summary.json").read_text()))
    out = {}
    for name, variant in summary["variants"].items():
        on_disk = name if (folder / "runs" / name).is_dir() else slug(name)
        for run in variant["runs"]:
            out[f"{slug(name)}/seed_{run['seed']:03d}"] = {
                **run,
                "_log": folder / "runs" / on_disk / f"seed_{run['seed']:03d}" / "log.jsonl",
            }
    return out


def _diff(a: Any, b: Any, path: str, out: list[tuple[str, float]]) -> None:
    """Append (path, size of the difference) for every leaf that differs."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            _diff(a.get(k), b.get(k), f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _diff(x, y, f"{path}[{i}]", out)
    elif isinstance(a, float) and isinstance(b, float) and math.isfinite(a + b):
        if a != b:
            out.append((path, abs(a - b)))
    elif a != b:
        out.append((path, math.inf))


def _log(path: Path) -> list[dict[str, Any]]:
    return [_renamed(json.loads(line)) for line in path.read_text().splitlines() if line.strip()]


def compare(before: Path, after: Path) -> bool:
    """Print the comparison of two experiment folders; True if they are identical."""
    a, b = _runs(before), _runs(after)
    same = True
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {'after' if name in b else 'before'}")
            same = False
            continue
        curve_diffs: list[tuple[str, float]] = []
        for key in CURVES:
            _diff(a[name].get(key), b[name].get(key), key, curve_diffs)
        log_diffs: list[tuple[str, float]] = []
        la, lb = _log(a[name]["_log"]), _log(b[name]["_log"])
        if len(la) != len(lb):
            log_diffs.append((f"log length {len(la)} != {len(lb)}", math.inf))
        for i, (x, y) in enumerate(zip(la, lb, strict=False)):
            _diff(x, y, f"log[{i}]", log_diffs)
        ok = not curve_diffs and not log_diffs
        same &= ok
        n_its = sum(1 for r in la if r["type"] == "iteration")
        status = "identical" if ok else "DIFFERENT"
        print(
            f"{name:34s} {status}: curves {len(a[name]['oracle_success_rate'])} episodes, "
            f"log {len(la)} records ({n_its} iterations)"
        )
        for path, size in (curve_diffs + log_diffs)[:5]:
            print(f"    {path}: differs by {size:.3g}")
    print(f"\n{before} vs {after}: {'identical, value for value' if same else 'DIFFERENT'}")
    return same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path, help="experiment folder of the old code")
    ap.add_argument("after", type=Path, help="experiment folder of the new code")
    args = ap.parse_args()
    sys.exit(0 if compare(args.before, args.after) else 1)


if __name__ == "__main__":
    main()
