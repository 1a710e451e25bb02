"""``baselines``: how many executions each method needs to fix the same bad model: Algorithm 1
(adaptive, and failure-aware) against CMA-ES, PI^BB and PoWER rewarded by the goal model only,
on fig7's bad close-box model (20 updates) and fig8's two (10), with the same demonstrations,
models and seeds (:data:`BASELINE_SETTINGS`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from keyframe_lfd.baselines import METHODS as SEARCHES
from keyframe_lfd.experiments.analysis import Figures, Logs
from keyframe_lfd.experiments.definition import (
    ABLATION_SEEDS,
    ROBOT_RUN,
    Experiment,
    Variant,
    refuse_alg1_only,
)
from keyframe_lfd.improve import ImproveConfig
from keyframe_lfd.metrics import (
    bootstrap_median,
    episode_held,
    episodes_to_reach,
    paired_test,
    rank_biserial,
)
from keyframe_lfd.run import ROBOT, SIMULATION, Conditions

__all__ = ["ALG1_VARIANTS", "BASELINE_SETTINGS", "CLIPPED_DEFAULT", "EXPERIMENT", "BaselineSetting"]


@dataclass(frozen=True)
class BaselineSetting:
    """One bad model of the baselines experiment and Algorithm 1's settings for it.

    Attributes
    ----------
    label : str
        E.g. ``"fig7 close-box"``: the variants are ``"<label>, <method>"``.
    skill, kind : str
    conditions : Conditions
    alg1 : mapping
        The :class:`~keyframe_lfd.improve.ImproveConfig` fields of the paper's figure (its
        ``n_episodes`` is the budget of every method, in updates of ``n_iterations``).
    """

    label: str
    skill: str
    kind: str
    conditions: Conditions
    alg1: Mapping[str, Any]


#: The bad models of the baselines experiment: fig7's close-box model under the simulation's
#: conditions (alpha 0.5, w 10, 20 episodes), fig8's close-box and pour models under the robot's
#: (alpha 0.5, w 10, 10 episodes); n_r = 5, k = 10, h = 1.75.
BASELINE_SETTINGS = (
    BaselineSetting(
        "fig7 close-box",
        "close-box",
        "bad",
        SIMULATION,
        {**ROBOT_RUN, "n_episodes": 20},
    ),
    BaselineSetting("fig8 close-box", "close-box", "bad-robot", ROBOT, ROBOT_RUN),
    BaselineSetting("fig8 pour", "pour", "bad", ROBOT, ROBOT_RUN),
)


#: The searches every seed runs (binary reward); PI^BB and the clipped reward run on the first
#: :data:`~keyframe_lfd.experiments.definition.ABLATION_SEEDS` seeds only.
MAIN_SEARCHES = (("cma-es", "binary"), ("power", "binary"))

#: The black-box methods also run with the clipped log-likelihood reward, by default.
CLIPPED_DEFAULT = ("cma-es",)


#: The Algorithm 1 variants of the baselines experiment: name -> ImproveConfig fields. Every
#: method is evaluated both ways (``evaluation="both"``); the comparisons use the mean path
#: (optimalPath), the model's and the search's alike, like for like.
ALG1_VARIANTS = {
    "alg1": ("alg1", {"adaptive": True, "evaluation": "both"}),
    "alg1 failure-aware": ("failure-aware", {"adaptive": True, "evaluation": "both"}),
    "map": ("map", {"adaptive": True, "evaluation": "both"}),
}


def variants(over: Mapping[str, Any], clipped: Sequence[str] = CLIPPED_DEFAULT) -> list[Variant]:
    """Per setting: Algorithm 1 (adaptive, failure-aware), each black-box method with the binary
    reward, and the methods in ``clipped`` with the clipped log-likelihood too.

    ``over``: ImproveConfig overrides; for the baselines ``n_episodes``, ``n_iterations`` and
    ``n_eval`` become ``n_updates``, ``n_rollouts`` and ``n_eval``.
    """
    unknown = [m for m in clipped if m not in SEARCHES]
    if unknown:
        raise ValueError(f"clipped: expected methods among {SEARCHES}, got unknown {unknown}")
    out = []
    for st in BASELINE_SETTINGS:
        alg1 = {**st.alg1, **over}
        for name, (method, cfg) in ALG1_VARIANTS.items():
            out.append(
                Variant(
                    f"{st.label}, {name}",
                    st.skill,
                    st.kind,
                    {**alg1, **cfg},
                    conditions=st.conditions,
                    method=method,
                )
            )
        budget = {
            "n_updates": alg1["n_episodes"],
            "n_rollouts": alg1["n_iterations"],
            "n_eval": alg1.get("n_eval", ImproveConfig().n_eval),
            "evaluation": "both" if alg1.get("evaluation") == "both" else "mean",
        }
        methods = [(m, "binary") for m in SEARCHES] + [
            (m, "clipped") for m in SEARCHES if m in clipped
        ]
        for method, reward in methods:
            out.append(
                Variant(
                    f"{st.label}, {method}" + (" clipped" if reward == "clipped" else ""),
                    st.skill,
                    st.kind,
                    {"reward": reward, **budget},
                    conditions=st.conditions,
                    method=method,
                    max_seeds=None if (method, reward) in MAIN_SEARCHES else ABLATION_SEEDS,
                )
            )
    return out


def deployed(run: Mapping[str, Any]) -> dict[str, Any]:
    """A run's record (of :func:`~keyframe_lfd.experiments.analysis.aggregate`) with the mean
    path's evaluation as its success curve: Algorithm 1's of ``"both"``, a search's own (a run
    evaluated by its mean path alone already has it as its curve)."""
    mean = run.get("evaluations", {}).get("mean")
    return {**run, **mean} if mean else dict(run)


def _executions_stats(firsts: Sequence[int | None]) -> dict[str, Any]:
    """Median, quartiles and range of executions-to-80% over seeds; None: beyond the budget."""
    if not firsts:
        return {"median": None, "q25": None, "q75": None, "min": None, "max": None}
    vals = np.array([math.inf if f is None else f for f in firsts], dtype=float)

    def fin(x: float) -> float | None:
        return None if math.isinf(x) else float(x)

    q25, q75 = np.percentile(vals, [25, 75], method="inverted_cdf")
    return {
        "median": fin(float(np.median(vals))),
        "q25": fin(float(q25)),
        "q75": fin(float(q75)),
        "min": fin(float(vals.min())),
        "max": fin(float(vals.max())),
    }


def ratio(num: float | None, den: float | None, budget: int) -> dict[str, Any]:
    """``num / den`` of two medians of executions, None standing for "beyond ``budget``"."""
    if num is not None and den is not None:
        return {"ratio": num / den, "bound": None, "text": f"{num / den:.2f}"}
    if num is not None:  # den > budget
        return {"ratio": None, "bound": "<", "text": f"< {num / budget:.2f}"}
    if den is not None:  # num > budget
        return {"ratio": None, "bound": ">", "text": f"> {budget / den:.2f}"}
    return {"ratio": None, "bound": None, "text": "- (neither within the budget)"}


def baselines_summary(
    variants: dict[str, Any], defs: Sequence[Variant], results: list[dict[str, Any]]
) -> dict[str, Any]:
    """The baselines experiment's table, ratios, per-seed curves and CMA-ES's step size.

    Executions are counted as the budget is: Algorithm 1's sampled executions, the baselines'
    rollouts (``n_r`` per episode or update), never the evaluations. "Executions to 80%" of a run
    is ``n_r`` times the first episode (update) whose oracle evaluation of the mean path
    (:func:`deployed`) is >= 80%; None (in the medians too) means beyond the budget.
    """
    rows, curves = [], {}
    for d in defs:
        if d.name not in variants:
            continue
        label, method = d.name.split(", ", 1)
        n_r = d.config["n_rollouts" if d.method in SEARCHES else "n_iterations"]
        n_up = d.config["n_updates" if d.method in SEARCHES else "n_episodes"]
        runs = [deployed(r) for r in variants[d.name]["runs"]]
        medians = variants[d.name].get("evaluations", {}).get("mean", variants[d.name])
        firsts = {r["seed"]: episodes_to_reach(r["oracle_success_rate"]) for r in runs}
        execs = [None if f is None else n_r * f for f in firsts.values()]
        helds = {r["seed"]: episode_held(r["oracle_success_rate"]) for r in runs}
        held = [None if f is None else n_r * f for f in helds.values()]
        rows.append(
            {
                "setting": label,
                "method": method,
                "variant": d.name,
                "seeds": len(runs),
                "errors": len(variants[d.name]["errors"]),
                "n_per_update": n_r,
                "budget_executions": n_r * n_up,
                "executions_first_80": dict(zip(map(str, firsts), execs, strict=True)),
                "executions_first_80_stats": _executions_stats(execs),
                "seeds_reaching_80": sum(x is not None for x in execs),
                "executions_held_80": dict(zip(map(str, helds), held, strict=True)),
                "executions_held_80_stats": _executions_stats(held),
                "executions_held_80_ci": bootstrap_median(held),
                "seeds_holding_80": sum(x is not None for x in held),
                "fraction_reaching_80": sum(x is not None for x in execs) / len(runs)
                if runs
                else None,
                "median_initial_oracle": medians["median_initial_oracle"],
                "median_final_oracle": medians["median_final_oracle"],
                **_coverage(runs),
            }
        )
        curves.setdefault(label, {})[method] = {
            "executions_per_update": n_r,
            "oracle_success_rate": {str(r["seed"]): r["oracle_success_rate"] for r in runs},
        }
    ratios: dict[str, dict[str, Any]] = {}
    for label in dict.fromkeys(r["setting"] for r in rows):
        by = {r["method"]: r for r in rows if r["setting"] == label}
        if "cma-es" not in by:
            continue
        cma = by["cma-es"]
        for alg in ALG1_VARIANTS:
            if alg in by:
                for key, suffix in (("first", ""), ("held", " (held)")):
                    ratios.setdefault(label, {})[f"{alg} / cma-es{suffix}"] = ratio(
                        by[alg][f"executions_{key}_80_stats"]["median"],
                        cma[f"executions_{key}_80_stats"]["median"],
                        cma["budget_executions"],
                    )
    comparisons = _comparisons(rows)
    step: dict[str, Any] = {}
    for r in results:
        if r["status"] != "ok" or r.get("method") != "cma-es" or "search" not in r:
            continue
        label = r["spec"]["variant"].split(", ", 1)[0]
        e = step.setdefault(label, {"sigma0": set(), "pos": [], "rot": []})
        e["sigma0"].add(r["search"]["sigma0"])
        e["pos"].append(r["search"]["position_std_mm"])
        e["rot"].append(r["search"]["rotation_std_deg"])
    cma_step = {
        label: {
            "sigma0": sorted(e["sigma0"]),
            **{
                f"{key}_std_{unit}": {
                    "min": min(x["min"] for x in e[k]),
                    "median": float(np.median([x["median"] for x in e[k]])),
                    "max": max(x["max"] for x in e[k]),
                }
                for k, key, unit in (("pos", "position", "mm"), ("rot", "rotation", "deg"))
            },
        }
        for label, e in step.items()
    }
    return {
        "baselines": rows,
        "ratios": ratios,
        "comparisons": comparisons,
        "curves": curves,
        "cma_es_step": cma_step,
    }


def _coverage(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The median log10 coverage (Eq. 2) of the runs' initial and final action models, and on
    how many seeds the final one is higher: of a method that keeps a model (Algorithm 1's
    family); None for a search, which keeps none."""
    covs = [[r.get("initial_coverage"), *(r.get("coverage") or [])] for r in runs]
    if not covs or any(any(x is None or x <= 0 for x in c) for c in covs):
        return {"median_log10_coverage": None, "seeds_coverage_grew": None}
    first, last = np.log10([c[0] for c in covs]), np.log10([c[-1] for c in covs])
    return {
        "median_log10_coverage": {
            "initial": float(np.median(first)),
            "final": float(np.median(last)),
        },
        "seeds_coverage_grew": int((last > first).sum()),
    }


def _comparisons(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per setting, Algorithm 1 (each variant, and the MAP method) against each search on the
    executions until the evaluation holds >= 80%, seed by seed (never: inf): a paired test over
    the seeds, its effect size (:func:`~keyframe_lfd.metrics.rank_biserial`, > 0: the first
    needs fewer), and whether the bootstrap intervals of the two medians separate."""
    out = []
    for label in dict.fromkeys(r["setting"] for r in rows):
        by = {r["method"]: r for r in rows if r["setting"] == label}
        for alg in (a for a in ALG1_VARIANTS if a in by):
            for other in (m for m in by if m not in ALG1_VARIANTS):
                a, b = by[alg]["executions_held_80"], by[other]["executions_held_80"]
                seeds = sorted(set(a) & set(b), key=int)
                inf = math.inf
                x = [inf if a[s] is None else a[s] for s in seeds]
                y = [inf if b[s] is None else b[s] for s in seeds]
                ca, cb = by[alg]["executions_held_80_ci"], by[other]["executions_held_80_ci"]
                separate = None
                if ca is not None and cb is not None:
                    separate = ca[1] < cb[0] or cb[1] < ca[0]
                out.append(
                    {
                        "setting": label,
                        "a": alg,
                        "b": other,
                        **(paired_test(x, y) if seeds else {"n": 0, "p": None}),
                        "effect": rank_biserial(x, y) if seeds else None,
                        "intervals_separate": separate,
                    }
                )
    return out


def plot_executions(label: str, curves: Mapping[str, Any]) -> Any:
    """One setting's success curves over seeds (median, quartiles), x = executions."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from keyframe_lfd import plots

    per_method = {m: list(c["oracle_success_rate"].values()) for m, c in curves.items()}
    n_r = {c["executions_per_update"] for c in curves.values()}
    fig = plots.plot_success_across_seeds(per_method, title=f"baselines: {label}")
    ax = fig.axes[0]
    if len(n_r) == 1:  # the curves are drawn per update; label the axis in executions
        k = n_r.pop()
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{k * x:g}"))
        ax.set_xlabel(f"executions ({k} per update or episode; the evaluations not counted)")
    return fig


def setup(
    summary: dict[str, Any], overrides: Mapping[str, Any], options: Mapping[str, Any]
) -> list[Variant]:
    """The variants, with the clipped methods recorded in ``summary``."""
    clipped = options.get("clipped")
    summary["clipped"] = list(CLIPPED_DEFAULT if clipped is None else clipped)
    return variants(overrides, clipped=summary["clipped"])


def check(overrides: Mapping[str, Any], conditions: Mapping[str, Any] | None) -> None:
    """Refuses the options of Algorithm 1's experiments only."""
    refuse_alg1_only("baselines", overrides)


def summarise(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
) -> None:
    """The baselines' table, ratios, comparisons, curves and CMA-ES's step (in ``summary``)."""
    summary.update(baselines_summary(summary["variants"], variants, results))


def draw(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
    figures: Figures,
) -> None:
    """Per setting, the success curves by executions."""
    for label, curves in summary.get("curves", {}).items():
        figures.save(plot_executions(label, curves), f"baselines_{label.replace(' ', '_')}.png")


EXPERIMENT = Experiment(
    variants,
    setup=setup,
    options=frozenset({"clipped"}),
    check=check,
    summarise=summarise,
    draw=draw,
)
