"""Collect the JSON lines the ``bench_*.py`` scripts appended into one ``results.json``.

Usage: ``python benchmarks/collect_results.py benchmarks/results.jsonl benchmarks/results.json``.
One entry per figure (the last one measured wins): the figure (a ratio measured side by side in
one process, or a log-log slope), its target, whether it meets it, what it is measured against,
the absolute seconds of both sides (reported, never a target) and the command; prints the table.

The file also says what it was measured on (``environment``: CPU, cores, Python, package
versions, from :func:`keyframe_lfd.provenance.environment`, and the load average when the
figures were collected: the ratios hold while the machine's speed moves, the absolute seconds do
not), and each figure keeps, as ``previous``, the value the file held before with when and on
what CPU it was measured.

The whole experiments' wall times that ``lab/time_experiment.py`` records by hand
(``lab/experiments.jsonl``) are absolute seconds of one machine: kept there, not here.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from keyframe_lfd.provenance import environment


def main() -> None:
    src, dst = sys.argv[1], sys.argv[2]
    figures: dict[str, dict] = {}
    with open(src) as f:
        for line in f:
            if line.strip():
                rec = json.loads(line)
                figures[rec.pop("name")] = rec
    env = environment()
    env["load_average"] = list(os.getloadavg())
    old = json.loads(Path(dst).read_text()) if Path(dst).is_file() else {}
    old_cpu = (old.get("environment") or {}).get("cpu", "not recorded")
    for name, r in figures.items():
        before = (old.get("figures") or {}).get(name) or {}
        if "value" in before and before.get("unit") == r["unit"]:
            r["previous"] = {
                "value": before["value"],
                "measured": old.get("measured"),
                "cpu": old_cpu,
            }
    out = {
        "measured": time.strftime("%Y-%m-%d %H:%M:%S"),
        "environment": env,
        "figures": figures,
    }
    with open(dst, "w") as f:
        json.dump(out, f, indent=1)
    width = max(len(k) for k in figures) if figures else 10
    for name, r in figures.items():
        prev = r.get("previous")
        change = f"  (was {prev['value']:.3g})" if prev else ""
        verdict = "ok" if r["ok"] else "MISSED"
        shown = f"{r['value']:8.3f}" if r["unit"] == "" else f"{r['value']:8.3g}"  # a slope
        print(
            f"{name:<{width}s} {shown}{r['unit']:<1s}  target <= {r['target']:<5g} "
            f"{verdict:6s}{change}"
        )
    if old and old_cpu != env["cpu"]:
        print(f"the machine changed: last measured on {old_cpu!r}, now on {env['cpu']!r}")
    print(f"wrote {dst}")


if __name__ == "__main__":
    main()
