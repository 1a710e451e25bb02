"""Collect the JSON lines the ``bench_*.py`` scripts appended into one ``results.json``.

Usage: ``python benchmarks/collect_results.py benchmarks/results.jsonl benchmarks/results.json``.
One entry per figure (the last one measured wins), each with value, target, ratio and command;
prints the table. The experiment times that ``time_experiment.py`` recorded by hand in
``benchmarks/experiments.jsonl`` are merged in (the last record of each figure).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parent / "experiments.jsonl"


def main() -> None:
    src, dst = sys.argv[1], sys.argv[2]
    figures: dict[str, dict] = {}
    for path in (src, EXPERIMENTS):
        if path == EXPERIMENTS and not EXPERIMENTS.exists():
            continue
        with open(path) as f:
            for line in f:
                if line.strip():
                    rec = json.loads(line)
                    figures[rec.pop("name")] = rec
    out = {
        "measured": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "figures": figures,
    }
    with open(dst, "w") as f:
        json.dump(out, f, indent=1)
    width = max(len(k) for k in figures) if figures else 10
    for name, r in figures.items():
        print(
            f"{name:<{width}s} {r['value']:10.4g} {r['unit']:<4s} "
            f"target {r['target']:<8.4g} ratio {r['ratio']:.2f}"
        )
    print(f"wrote {dst}")


if __name__ == "__main__":
    main()
