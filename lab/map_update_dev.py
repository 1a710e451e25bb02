"""The MAP update against Algorithm 1 and the searches (issue 41), development seeds only.

Reads the ``summary.json`` of ``experiment baselines`` runs on development seeds (one folder per
setting of the MAP prior, e.g. made with ``--prior-mean-strength``) and prints, per bad model and
method, the executions until the mean path's evaluation holds >= 80% on each seed (``-``: never
within the budget), their median, and the median final mean-path success; then, per folder, the
MAP variant's wins, ties and losses against each search (and a later folder's MAP against the
first's), seed by seed, with Wilcoxon's paired p and the rank-biserial effect (> 0: fewer), as the
baselines report computes them (:func:`keyframe_lfd.metrics.paired_test`).

    keyframe-lfd experiment baselines --seed0 50 --seeds 6 --workers 1 \\
        --only '^fig8 (close-box|pour), (map|alg1|cma-es|power)$' --out /tmp/dev41/base
    keyframe-lfd experiment baselines --seed0 50 --seeds 6 --workers 1 --prior-mean-strength 0.25 \\
        --only '^fig8 (close-box|pour), map$' --out /tmp/dev41/k025
    python lab/map_update_dev.py /tmp/dev41/base /tmp/dev41/k025
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from _seeds import check_development

from keyframe_lfd.metrics import paired_test, rank_biserial


def held(row: dict) -> dict[str, float]:
    return {s: math.inf if v is None else v for s, v in row["executions_held_80"].items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="experiment baselines output folders")
    args = p.parse_args()
    rows: dict[tuple[str, str], dict] = {}
    for folder in args.folders:
        summary = json.loads((folder / "summary.json").read_text())
        check_development(summary["seeds"])
        for row in summary["baselines"]:
            method = (
                row["method"] if folder == args.folders[0] else f"{row['method']} @{folder.name}"
            )
            rows[(row["setting"], method)] = row
    for setting in dict.fromkeys(s for s, _ in rows):
        print(f"\n{setting}: executions until >= 80% holds, per seed; median; final (median)")
        mine = {m: r for (s, m), r in rows.items() if s == setting}
        for method, row in mine.items():
            h = held(row)
            per = " ".join(f"{'-' if math.isinf(v) else int(v):>3}" for v in h.values())
            med = float(np.median(list(h.values())))
            print(f"  {method:<22s} {per}   median {med:>5}   final {row['median_final_oracle']}")
        for method in (m for m in mine if m.startswith("map")):
            a = held(mine[method])
            others = ["cma-es", "power", "alg1"] + (["map"] if method != "map" else [])
            for other in others:
                if other not in mine:
                    continue
                b = held(mine[other])
                seeds = sorted(set(a) & set(b), key=int)
                x, y = [a[s] for s in seeds], [b[s] for s in seeds]
                t = paired_test(x, y)
                p = "-" if t["p"] is None else f"{t['p']:.2g}"
                print(
                    f"  {method} vs {other}: {t['wins']} fewer, {t['losses']} more, "
                    f"{t['ties']} tied, p {p}, effect {rank_biserial(x, y):+.2f}"
                )


if __name__ == "__main__":
    main()
