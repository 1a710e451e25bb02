"""``fig7``: close the box from the CLB-sim bad model (bias 0.027 m) with alpha in {0.5, 1},
w in {5, 10}, h = 1.75, and non-adaptive; and from the good model; k = 10, n_e = 20, n_r = 5.
Beside the success figures, the paper's Fig. 7(b) and 7(c): coverage after forgetting."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from keyframe_lfd.experiments.analysis import Figures, Logs
from keyframe_lfd.experiments.definition import Experiment, Variant

__all__ = ["EXPERIMENT", "FIG7_VARIED"]


#: The settings fig7's variants vary, so that an override of them would be lost.
FIG7_VARIED = frozenset({"alpha", "window", "adaptive"})


def variants(over: Mapping[str, Any]) -> list[Variant]:
    base = {"n_episodes": 20, "n_iterations": 5, "h": 1.75, "k": 10, "evaluation": "both", **over}
    settings = [
        ("a=0.5 w=5", {"alpha": 0.5, "window": 5}),
        ("a=0.5 w=10", {"alpha": 0.5, "window": 10}),
        ("a=1 w=5", {"alpha": 1.0, "window": 5}),
        ("a=1 w=10", {"alpha": 1.0, "window": 10}),
        ("non-adaptive", {"adaptive": False, "window": 10}),
    ]
    papers = {
        "bad": ("initial 40%, >= 80% within 10 episodes", 0.4),
        "good": ("initial 100%, stays 100%", 1.0),
    }
    return [
        Variant(
            f"{kind} {label}",
            "close-box",
            kind,
            {**base, **cfg},
            papers[kind][0],
            {0: papers[kind][1]},
            figure=kind,
        )
        for kind in ("bad", "good")
        for label, cfg in settings
    ]


def coverage_curves(
    results: list[dict[str, Any]], logs: Logs
) -> dict[str, tuple[list[float], int | None]]:
    """Per variant, the first successful seed's coverage per iteration and the iteration after
    which its user data was forgotten."""
    curves: dict[str, tuple[list[float], int | None]] = {}
    for r in sorted((r for r in results if r["status"] == "ok"), key=lambda r: r["spec"]["seed"]):
        variant = r["spec"]["variant"]
        if variant in curves:
            continue
        its = [x for x in logs[r["spec"]["name"]] if x["type"] == "iteration"]
        n_r = r["config"]["n_iterations"]
        forgotten = next((e["episode"] for e in r["episodes"] if e["forgotten"]), None)
        curves[variant] = ([x["coverage"] for x in its], forgotten * n_r if forgotten else None)
    return curves


def check(overrides: Mapping[str, Any], conditions: Mapping[str, Any] | None) -> None:
    """Refuses an override of the settings fig7 varies itself."""
    varied = sorted(FIG7_VARIED & {k for k, v in overrides.items() if v is not None})
    if varied:
        raise ValueError(
            f"{', '.join(varied)}: fig7 varies alpha and window itself (its five settings); "
            "run improve for one setting"
        )


def draw(
    summary: dict[str, Any],
    variants: Sequence[Variant],
    results: list[dict[str, Any]],
    logs: Logs,
    figures: Figures,
) -> None:
    """The paper's Fig. 7(b) and 7(c): coverage per iteration, after forgetting."""
    from keyframe_lfd import plots

    coverage = coverage_curves(results, logs)
    for kind, panel in (("bad", "b"), ("good", "c")):
        names = {v.name for v in variants if v.kind == kind}
        curves = {k: c for k, c in coverage.items() if k in names}
        title = f"Fig. 7({panel}): coverage from the {kind} model, after forgetting"
        figures.save(plots.plot_coverage_variants(curves, title=title), f"fig7_coverage_{kind}.png")


EXPERIMENT = Experiment(variants, check=check, draw=draw)
