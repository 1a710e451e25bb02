"""Collect the JSON lines the ``bench_*.py`` scripts appended into one ``results.json``.

Usage: ``python benchmarks/collect_results.py benchmarks/results.jsonl benchmarks/results.json``.
One entry per figure (the last one measured wins), each with value, target, ratio and command;
prints the table. The experiment times that ``time_experiment.py`` recorded by hand in
``benchmarks/experiments.jsonl`` are merged in (the last record of each figure).

The file also says what it was measured on (``environment``: CPU, Python, package versions, from
:func:`keyframe_lfd.provenance.environment`), and each figure keeps, as ``previous``, the value
the file held before with when and on what CPU it was measured, so a figure that moved because
the machine changed tells so (the table prints the factor). A figure that was not measured again
(the same record, as those of ``experiments.jsonl``) keeps the ``previous`` it had.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

from keyframe_lfd.provenance import environment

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
    env = environment()
    old = json.loads(Path(dst).read_text()) if Path(dst).is_file() else {}
    old_cpu = (old.get("environment") or {}).get("cpu", "not recorded")
    for name, r in figures.items():
        before = dict((old.get("figures") or {}).get(name) or {})
        earlier = before.pop("previous", None)
        if before == r:  # not measured again (experiments.jsonl): its own previous, if any
            if earlier is not None:
                r["previous"] = earlier
        elif "value" in before:
            r["previous"] = {
                "value": before["value"],
                "measured": old.get("measured"),
                "cpu": old_cpu,
            }
    out = {
        "measured": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "environment": env,
        "figures": figures,
    }
    with open(dst, "w") as f:
        json.dump(out, f, indent=1)
    width = max(len(k) for k in figures) if figures else 10
    for name, r in figures.items():
        prev = r.get("previous")
        change = ""
        if prev and prev["value"]:
            change = f"  x{r['value'] / prev['value']:.2f} of the last"
        print(
            f"{name:<{width}s} {r['value']:10.4g} {r['unit']:<4s} "
            f"target {r['target']:<8.4g} ratio {r['ratio']:.2f}{change}"
        )
    if old and old_cpu != env["cpu"]:
        print(f"the machine changed: last measured on {old_cpu!r}, now on {env['cpu']!r}")
    print(f"wrote {dst}")


if __name__ == "__main__":
    main()
