"""The goal threshold each Meta-World task would need, measured on development seeds only
(backs docs/decisions/metaworld.md, "Meta-World: the goal threshold each task would need").

Reads a development folder of ``experiment metaworld`` (every run keeps its goal model in
``models/goal.json`` and logs each monitored execution's log-likelihood and oracle), for
example::

    .venv-metaworld/bin/keyframe-lfd experiment metaworld --seed0 50 --seeds 3 --only alg1 \\
        --out dev_alg1
    .venv-metaworld/bin/python lab/metaworld_threshold_dev.py dev_alg1

Per task and seed (one goal model): the recognition of its threshold, of the best threshold
chosen with the oracle, and that threshold as a contrast (``(median(loo) - tau) / (median(loo)
- median(null))``, the default rule's 0.3), beside the held-out demonstrations' spread (1.4826
MAD). ``--refit V;V;...`` also learns goal models with other settings (``GoalModel.learn``
keywords as Python dicts, e.g. ``{"contrast": 0.1}``) and scores the same executions, executed
again from their logged placements and samples (deterministic: the logged log-likelihood is
checked). A dict's ``"features"`` key learns and scores on some of the goal keyframe's
features only (:func:`keyframe_lfd.backends.metaworld.goal_features`), per object any of ``g``
(position minus the goal's), ``s`` (minus its start) and ``q`` (quaternion), e.g.
``{"features": "gs"}``.

``--contrasts 0.1,0.5`` also scores the same goal models with other contrasts of the default
rule (the threshold only: ``median(loo) - c * (median(loo) - median(null))``, no refit). Several
folders pool their runs.

``--otsu`` also scores a threshold that needs no oracle: Otsu's split of the run's own monitored
scores, each as a distance ``sqrt(median(loo) - log-likelihood)`` clipped to the null's (a
success and a failure should fall on either side of the widest gap). It is offline, with every
score of the run known, so it bounds what such a rule could do online.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from _seeds import check_development

from keyframe_lfd.runfolder import RunFolder


def _best(ll: np.ndarray, oracle: np.ndarray) -> tuple[float, float, float]:
    """The best accuracy and the interval of thresholds that give it."""
    u = np.unique(ll[np.isfinite(ll)])
    if u.size == 0:
        return float(np.mean(~oracle)), -np.inf, np.inf
    taus = np.r_[u[0] - 1.0, (u[:-1] + u[1:]) / 2, u[-1] + 1.0]
    acc = np.array([np.mean((ll > t) == oracle) for t in taus])
    best = taus[acc >= acc.max() - 1e-12]
    return float(acc.max()), float(best.min()), float(best.max())


def otsu_threshold(ll: np.ndarray, loo: float, null: float) -> float | None:
    """Otsu's split of scores ``ll`` (n,) as distances from the held-out median ``loo``, clipped
    at the null's; as a log-likelihood threshold, or None for fewer than 4 finite scores."""
    gap = max(loo - null, 0.0)
    x = np.sort(np.sqrt(np.clip(loo - ll[np.isfinite(ll)], 0.0, gap)))
    if x.size < 4:
        return None
    i = np.arange(1, x.size)  # the split before x[i]
    c = np.cumsum(x)
    mean_a, mean_b = c[:-1] / i, (c[-1] - c[:-1]) / (x.size - i)
    k = int(np.argmax(i * (x.size - i) * (mean_a - mean_b) ** 2))
    return float(loo - ((x[k] + x[k + 1]) / 2) ** 2)


#: The groups of a goal keyframe's 10 features per object (goal_features).
_GROUPS = {"g": (0, 1, 2), "s": (3, 4, 5), "q": (6, 7, 8, 9)}


def _columns(n_features: int, groups: str) -> list[int]:
    """The columns of ``groups`` (e.g. ``"gs"``) in a goal keyframe of ``n_features``."""
    if n_features % 10 or not groups or set(groups) - set(_GROUPS):
        raise ValueError(f"features: expected some of {''.join(_GROUPS)}, got {groups!r}")
    return [10 * o + c for o in range(n_features // 10) for g in groups for c in _GROUPS[g]]


def _executions_again(task: str, items: list[dict], config: Any) -> list[np.ndarray]:
    from keyframe_lfd.backends.metaworld import LAYOUT, make_env
    from keyframe_lfd.models import ActionModel

    env = make_env(task, config)
    try:
        out = []
        for it in items:
            env.place(it["measured"]["placement_seed"])
            X = ActionModel.to_robot_frame(
                np.array(it["sample"]), np.array(it["object_pose"]), LAYOUT
            )
            out.append(np.asarray(env.execute(X).observations, dtype=float))
        return out
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "folders", type=Path, nargs="+", help="experiment metaworld folders of dev seeds"
    )
    p.add_argument("--refit", default=None, help="';'-separated GoalModel.learn keyword dicts")
    p.add_argument("--otsu", action="store_true", help="also score Otsu's split of each run")
    p.add_argument("--contrasts", default="", help="other contrasts to score, comma-separated")
    a = p.parse_args(argv)
    from keyframe_lfd.backends.metaworld import TOPOLOGY, MetaWorldConfig
    from keyframe_lfd.models import GoalModel

    variants = [ast.literal_eval(v) for v in a.refit.split(";")] if a.refit else []
    totals: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    contrasts = [float(c) for c in a.contrasts.split(",") if c.strip()]
    runs = []
    for folder in a.folders:
        found = sorted(folder.glob("runs/*/seed_*"))
        if not found:
            p.error(f"{folder}: expected runs/<variant>/seed_<n>/, found none")
        runs += found
    for run in runs:
        spec = json.loads((run / "config.json").read_text())
        seed, task = int(spec["seed"]), spec["skill"].removeprefix("metaworld:")
        try:
            check_development([seed])
        except ValueError as exc:
            p.error(f"{run}: {exc}")
        goal = GoalModel.load(run / "models" / "goal.json")
        items = RunFolder(run).monitored()
        ll = np.array(
            [-np.inf if it["log_likelihood"] is None else it["log_likelihood"] for it in items],
            dtype=float,
        )
        oracle = np.array([bool(it["oracle"]) for it in items])
        cal = goal.calibration
        loo, null = np.median(cal.loo_log_likelihoods), np.median(cal.null_log_likelihoods)
        mad = 1.4826 * np.median(np.abs(cal.loo_log_likelihoods - loo))
        acc = float(np.mean((ll > goal.threshold) == oracle))
        best, lo, hi = _best(ll, oracle)
        gap = loo - null
        print(
            f"{task:28s} seed {seed} n {len(ll):3d} successes {oracle.mean():4.0%} "
            f"recognition {acc:4.0%} best {best:4.0%} at contrast "
            f"[{(loo - hi) / gap:.2f}, {(loo - lo) / gap:.2f}]; loo {loo:7.1f} MAD {mad:5.1f} "
            f"null {null:7.1f}",
            flush=True,
        )
        correct = {  # of this run's len(ll) verdicts, per threshold or goal model
            "default": int(round(acc * len(ll))),
            "best threshold": int(round(best * len(ll))),
        }
        for c in contrasts:
            correct[f"contrast {c}"] = int(np.sum((ll > loo - c * gap) == oracle))
        if a.otsu:
            tau = otsu_threshold(ll, loo, null)
            tau = goal.threshold if tau is None else tau
            correct["otsu"] = int(np.sum((ll > tau) == oracle))
        if variants:
            idx = [i for i, it in enumerate(items) if it["log_likelihood"] is not None]
            config = MetaWorldConfig.from_settings(spec["metaworld"]["config"])
            Q = _executions_again(task, [items[i] for i in idx], config)
            again = np.array([goal.log_likelihood(q) for q in Q])
            np.testing.assert_allclose(again, ll[idx], rtol=1e-9)
            demos = _goal_demos(task, seed, config)
            for v in variants:
                kw = dict(v)
                cols = _columns(demos[0].shape[1], kw.pop("features", "gsq"))
                gm = GoalModel.learn(
                    [d[:, cols] for d in demos], random_state=seed, topology=TOPOLOGY, **kw
                )
                g = np.zeros(len(items), dtype=bool)  # a refused execution: rejected by any
                g[idx] = [gm.monitor(q[:, cols]) for q in Q]
                correct[str(v)] = int(np.sum(g == oracle))
        for name, n in correct.items():
            totals[(task, name)][0] += n
            totals[(task, name)][1] += len(ll)
    print()
    names = list(dict.fromkeys(k[1] for k in totals))
    tasks = list(dict.fromkeys(k[0] for k in totals))
    for name in names:
        accs = [totals[(t, name)][0] / totals[(t, name)][1] for t in tasks]
        print(
            f"{name:60s} tasks >= 90%: {sum(x >= 0.9 for x in accs)}/{len(tasks)}; "
            + ", ".join(f"{t} {x:.0%}" for t, x in zip(tasks, accs, strict=True))
        )
    return 0


def _goal_demos(task: str, seed: int, config: Any) -> list[np.ndarray]:
    from keyframe_lfd.backends.metaworld import make_env
    from keyframe_lfd.run import prepare_skill

    env = make_env(task, config)
    try:
        return prepare_skill("metaworld:" + task, "bad", 10, seed, env=env).goal_demos
    finally:
        env.close()


if __name__ == "__main__":
    sys.exit(main())
