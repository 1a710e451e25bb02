"""The goal threshold's contrast, re-judged offline on finished runs (issue 43), no simulation.

Every run folder keeps its goal model's calibration (``models/goal.json``: the held-out
demonstrations' and the "nothing happened" sequences' log-likelihoods) and every monitored
execution's log-likelihood and oracle verdict (``log.jsonl``). So the verdicts another
``contrast`` would have given, ``tau = median(loo) - contrast * (median(loo) - median(null))``, can
be counted for the same executions: precision, recall and accuracy against the oracle per value,
and the acceptance by outcome (pour: pellets in the bowl). (A run that had used another threshold
would have accepted other samples and gone elsewhere: this measures the verdicts, not the runs.)

Only development seeds (50 and up): the folders given must hold development runs.

    python lab/goal_contrast_offline_dev.py /tmp/devstart/fig8/runs/pour-adaptive/seed_* \\
        /tmp/devgood/pour_* --contrast 0.1,0.2,0.3,0.5
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from keyframe_lfd.runfolder import RunFolder, monitored_executions


def threshold(calibration: dict, contrast: float) -> float:
    loo = float(np.median(calibration["loo_log_likelihoods"]))
    null = float(np.median(calibration["null_log_likelihoods"]))
    return loo - contrast * (loo - null)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--contrast", default="0.1,0.15,0.2,0.3,0.5")
    ap.add_argument("--bins", default="0,15,18,21,24,27,31", help="pellets in the bowl")
    args = ap.parse_args()
    values = [float(c) for c in args.contrast.split(",")]
    edges = [int(b) for b in args.bins.split(",")]
    items = []
    for path in args.runs:
        run = RunFolder(path)
        seed = run.config().get("seed", run.config().get("metadata", {}).get("seed"))
        if seed is not None and int(seed) < 50:
            raise SystemExit(
                f"{path}: seed {seed} is a reported experiment's, not a development one"
            )
        cal = json.loads((path / "models" / "goal.json").read_text())["calibration"]
        for it in monitored_executions(run.log()):
            ll = it.get("log_likelihood")
            items.append((cal, -np.inf if ll is None else ll, bool(it["oracle"]),
                          it.get("measured", {}).get("pellets_in_bowl")))  # fmt: skip
    y = np.array([o for _, _, o, _ in items])
    print(f"{len(items)} executions of {len(args.runs)} runs, {y.sum()} successes by the oracle")
    for c in values:
        g = np.array([ll > threshold(cal, c) for cal, ll, _, _ in items])
        tp, fp = int((g & y).sum()), int((g & ~y).sum())
        fn = int((~g & y).sum())
        prec = tp / (tp + fp) if tp + fp else float("nan")
        rec = tp / (tp + fn) if tp + fn else float("nan")
        by = []
        pellets = np.array([-1 if p is None else p for _, _, _, p in items])
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (pellets >= lo) & (pellets < hi)
            by.append(f"{lo}-{hi - 1}: {g[m].sum()}/{m.sum()}")
        print(
            f"contrast {c:.2f}: accuracy {(g == y).mean():.3f}, precision {prec:.3f}, recall "
            f"{rec:.3f} (tp {tp}, fp {fp}, fn {fn}); accepted by pellets: " + ", ".join(by)
        )


if __name__ == "__main__":
    main()
