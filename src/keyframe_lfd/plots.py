"""Matplotlib figures of self-improvement runs and of the paper's experiments.

Every function takes the records a run wrote (``summary.json`` episodes, ``log.jsonl``
iterations) rather than live objects, so a figure can be redrawn from a saved run folder with
:func:`plot_run`. Functions draw on a given ``ax`` (or a new figure) and return the figure.
New figures are ``matplotlib.figure.Figure`` objects, not pyplot's: no backend is chosen and no
window is opened, so the module works on a headless robot computer and sets nothing global.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from keyframe_lfd.improve import step_size
from keyframe_lfd.runfolder import RunFolder

__all__ = [
    "plot_coverage",
    "plot_coverage_variants",
    "plot_run",
    "plot_step_size",
    "plot_success",
    "plot_success_across_seeds",
    "plot_teacher_variance",
]


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 4.0)) -> tuple[Figure, Axes]:
    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        return fig, fig.subplots()
    return ax.figure, ax  # type: ignore[return-value]


def plot_success(
    episodes: Sequence[Mapping[str, Any]],
    ax: Axes | None = None,
    title: str = "Self-improvement",
    target: float | None = 0.8,
) -> Figure:
    """Success rate of each episode's model, by the oracle and by the goal model.

    Parameters
    ----------
    episodes : list of dict
        Episode records with ``episode``, ``oracle_success_rate``, ``goal_acceptance_rate`` and
        ``forgotten`` (episode 0 = the initial model, if present).
    target : float, optional
        Drawn as a horizontal line (the paper's 80% "successful" level).
    """
    fig, ax = _axes(ax)
    ep = np.array([e["episode"] for e in episodes])
    for key, label, style in (
        ("oracle_success_rate", "oracle (ground truth)", "o-"),
        ("goal_acceptance_rate", "goal model (accepted)", "s--"),
    ):
        vals = np.array([np.nan if e.get(key) is None else e[key] for e in episodes], dtype=float)
        if np.isfinite(vals).any():
            ax.plot(ep, 100 * vals, style, label=label)
    forgotten = [e["episode"] for e in episodes if e.get("forgotten")]
    if forgotten:
        ax.axvline(forgotten[0] - 0.5, color="gray", ls=":", label="user data forgotten")
    if target is not None:
        ax.axhline(100 * target, color="green", lw=0.8, alpha=0.6, label=f"{100 * target:.0f}%")
    ax.set_xlabel("episode (0 = initial model)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize="small")
    ax.grid(alpha=0.3)
    return fig


def _coverage_axes(ax: Axes, title: str, values: Sequence[float]) -> None:
    """A readable log axis for coverages: at least two decades around the data (a run whose
    coverage barely changes is otherwise drawn on a sliver of an axis with no tick), ticks at
    every decade, the decades in between labelled when there are few."""
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size:
        lo, hi = np.log10(v.min()), np.log10(v.max())
        pad = max(0.25 * (hi - lo), (2.0 - (hi - lo)) / 2, 0.1)
        ax.set_ylim(10 ** (lo - pad), 10 ** (hi + pad))
        ax.yaxis.set_major_locator(LogLocator(base=10, numticks=15))
        few = hi - lo + 2 * pad < 3  # few decades: 2x and 5x ticks, labelled
        subs = (2.0, 5.0) if few else np.arange(2, 10)
        ax.yaxis.set_minor_locator(LogLocator(base=10, subs=subs, numticks=15))
        if few:
            ax.yaxis.set_minor_formatter(
                LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(3, 3))
            )
    ax.set_xlabel("iteration")
    ax.set_ylabel("coverage (sum of det Sigma)")
    ax.set_title(title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, which="both")


def plot_coverage(
    iterations: Sequence[Mapping[str, Any]],
    episodes: Sequence[Mapping[str, Any]],
    ax: Axes | None = None,
    title: str = "Coverage of the action model",
) -> Figure:
    """Coverage (sum of covariance determinants) of the model each iteration sampled from.

    A dashed vertical line marks where the user data was forgotten (the paper's Fig. 7(b, c));
    the y axis is logarithmic since determinants of 7x7 covariances span many decades.
    """
    fig, ax = _axes(ax)
    cov = np.array([it["coverage"] for it in iterations], dtype=float)
    x = np.arange(1, len(cov) + 1)
    ax.semilogy(x, cov, ".-", label="coverage")
    forgotten = [e["episode"] for e in episodes if e.get("forgotten") and e["episode"] > 0]
    if forgotten and iterations:
        per_episode = sum(1 for it in iterations if it["episode"] == iterations[0]["episode"])
        ax.axvline(
            forgotten[0] * per_episode + 0.5, color="k", ls="--", label="user data forgotten"
        )
    _coverage_axes(ax, title, cov)
    return fig


def plot_coverage_variants(
    runs: Mapping[str, tuple[Sequence[float], int | None]],
    ax: Axes | None = None,
    title: str = "Coverage after the user data is forgotten",
) -> Figure:
    """Coverage per iteration of several variants (the paper's Fig. 7(b, c)).

    Parameters
    ----------
    runs : dict variant -> (coverage per iteration, iteration after which the user data was
        forgotten or None)
        Each curve is drawn from the forgetting on (the user data skews coverage before it,
        as the paper notes), with a dashed vertical line at that iteration.
    """
    fig, ax = _axes(ax, figsize=(7.0, 4.5))
    shown: list[float] = []
    for i, (name, (cov, forgotten)) in enumerate(runs.items()):
        cov = np.asarray(cov, dtype=float)
        start = forgotten or 0
        x = np.arange(1, len(cov) + 1)
        ax.semilogy(x[start:], cov[start:], ".-", color=f"C{i}", ms=3, label=name)
        shown += list(cov[start:])
        if forgotten:
            ax.axvline(forgotten + 0.5, color=f"C{i}", ls="--", lw=0.8)
    _coverage_axes(ax, title, shown)
    return fig


def plot_step_size(
    params: Sequence[tuple[float, float]] = ((0.5, 1.75), (1.0, 1.75), (0.5, 1.0), (1.0, 3.0)),
    ax: Axes | None = None,
) -> Figure:
    """Eq. 1, the step size lambda against the success ratio r (the paper's Fig. 5).

    Parameters
    ----------
    params : list of (alpha, h)
    """
    fig, ax = _axes(ax)
    r = np.linspace(0.0, 1.0, 401)
    for alpha, h in params:
        ax.plot(r, step_size(r, h, alpha), label=f"alpha={alpha:g}, h={h:g}")
    ax.set_xlabel("success ratio r of the last w samples")
    ax.set_ylabel("step size lambda")
    ax.set_title("Eq. 1: adaptive step size")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return fig


def plot_success_across_seeds(
    curves: Mapping[str, Sequence[Sequence[float | None]]],
    ax: Axes | None = None,
    title: str = "Success rate across seeds",
    paper: Mapping[str, Mapping[int, float]] | None = None,
    target: float | None = 0.8,
) -> Figure:
    """Median and inter-quartile band of per-episode success over seeds, one line per variant,
    over each seed's own curve (faint), so that a single seed's fall is seen.

    Parameters
    ----------
    curves : dict variant -> list over seeds of list over episodes (episode 0 first)
    paper : dict variant -> {episode: success rate}, optional
        The paper's values, drawn as markers.
    """
    fig, ax = _axes(ax, figsize=(7.0, 4.5))
    for i, (name, runs) in enumerate(curves.items()):
        runs = [r for r in runs if r]
        if not runs:
            continue
        n = max(len(r) for r in runs)
        a = np.full((len(runs), n), np.nan)
        for j, r in enumerate(runs):
            a[j, : len(r)] = [np.nan if v is None else v for v in r]
        ep = np.arange(n)
        med = np.nanmedian(a, axis=0)
        lo, hi = np.nanpercentile(a, 25, axis=0), np.nanpercentile(a, 75, axis=0)
        color = f"C{i}"
        for row in a:
            ax.plot(ep, 100 * row, "-", color=color, lw=0.7, alpha=0.3)
        ax.plot(ep, 100 * med, "o-", color=color, ms=3, label=f"{name} (median of {len(runs)})")
        ax.fill_between(ep, 100 * lo, 100 * hi, color=color, alpha=0.15)
        if paper and name in paper:
            pe = sorted(paper[name])
            ax.plot(pe, [100 * paper[name][k] for k in pe], "x", color=color, ms=9, mew=2)
    if paper:
        ax.plot([], [], "kx", ms=9, mew=2, label="paper")
    if target is not None:
        ax.axhline(100 * target, color="green", lw=0.8, alpha=0.6)
    ax.set_xlabel("episode (0 = initial model)")
    ax.set_ylabel("oracle success rate (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(title)
    ax.legend(fontsize="small", loc="lower right")
    ax.grid(alpha=0.3)
    return fig


def plot_teacher_variance(rows: Sequence[Mapping[str, Any]]) -> Figure:
    """The teacher-variance sweep: per skill, success against the teacher's variation.

    Parameters
    ----------
    rows : list of dict
        ``skill``, ``scale`` (multiple of the designed variation), ``median_initial_oracle``,
        ``sample_success_rate`` and ``median_final_oracle`` (rates in [0, 1]).
    """
    skills = sorted({r["skill"] for r in rows})
    fig = Figure(figsize=(4.5 * len(skills), 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(skills), sharey=True))
    for ax, skill in zip(axes, skills, strict=True):
        mine = sorted((r for r in rows if r["skill"] == skill), key=lambda r: r["scale"])
        x = [r["scale"] for r in mine]
        for key, label, style in (
            ("median_initial_oracle", "initial model (median)", "o--"),
            ("sample_success_rate", "samples during the run", "s:"),
            ("median_final_oracle", "after 10 episodes (median)", "^-"),
        ):
            y = [np.nan if r[key] is None else 100 * r[key] for r in mine]
            ax.plot(x, y, style, label=label)
        ax.axhline(80, color="green", lw=0.8, alpha=0.6)
        ax.set_xscale("log", base=2)
        ax.set_xticks(x, [f"x{v:g}" for v in x])
        ax.set_xlabel("teacher variation (multiple of the designed one)")
        ax.set_title(skill)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("oracle success rate (%)")
    axes[-1].legend(fontsize="small", loc="upper left")
    return fig


def plot_run(run_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None) -> list[Path]:
    """Draw a saved run's success and coverage figures as PNG files.

    Parameters
    ----------
    run_dir : path
        A folder written by :func:`keyframe_lfd.improve.self_improve`.
    out_dir : path, optional
        Where to write (default: ``run_dir``).

    Returns
    -------
    list of Path
        The files written: ``success.png`` and ``coverage.png``.
    """
    run = RunFolder(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path
    episodes = run.episodes()
    iterations = run.iterations()
    skill = run.summary().get("skill", "")
    written = []
    fig = plot_success(episodes, title=f"Self-improvement {skill}".strip())
    written.append(out / "success.png")
    fig.savefig(written[-1], dpi=120)
    if iterations and all("coverage" in it for it in iterations):  # a search has no model
        fig = plot_coverage(iterations, episodes)
        written.append(out / "coverage.png")
        fig.savefig(written[-1], dpi=120)
    return written
