"""``improve``: a self-improvement run (Algorithm 1, or a search) of the options or resumed,
its progress line per episode, its outcome, and the before/after videos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from keyframe_lfd.cli.options import (
    _BUDGET,
    _RERUN_HELP,
    _SEED_HELP,
    _SETTINGS,
    _add_conditions,
    _add_settings,
    _check_kind,
    _conditions,
    _existing_file,
    _finite_float,
    _non_negative_int,
    _open_recorder,
    _positive_int,
    _recording_env,
    _skill_name,
    _skills,
)


# ------------------------------------------------------------------------------------ improve
def _episode_line(rec: dict[str, Any]) -> str:
    from keyframe_lfd.report import num, pct

    rates = (rec["goal_acceptance_rate"], rec["oracle_success_rate"])
    return (
        f"{rec['episode']:>7d} {pct(rates[0]):>5} {pct(rates[1]):>5} "
        f"{pct(rec.get('sample_acceptance_rate')):>5} {num(rec.get('mean_lambda'), '.2f'):>5} "
        f"{num(rec.get('coverage'), '.3e'):>10} {rec['accepted_samples']:>7d} "
        f"{rec['n_states']:>6d} {'yes' if rec['forgotten'] else 'no':>9s}"
    )


HEADER = (
    "episode  goal oracle  samp lambda   coverage samples states forgotten\n"
    "            (evaluation)    (episode's samples)"
)


def _given_config(args: argparse.Namespace) -> dict[str, Any]:
    """The method settings the user set on the command line (options left out are None)."""
    given = {name: getattr(args, name) for _, name, *_ in _SETTINGS}
    given = {k: v for k, v in given.items() if v is not None}
    if args.non_adaptive:
        given["adaptive"] = False
    if args.use_failures:
        given["use_failures"] = True
    return given


def _method(args: argparse.Namespace) -> str:
    method = args.method or ("failure-aware" if args.use_failures else "alg1")
    if args.use_failures and method != "failure-aware":
        raise ValueError(f"--use-failures is --method failure-aware, not --method {method}")
    return method


def _method_config(method: str, args: argparse.Namespace) -> Any:
    """The settings of ``method`` that the options ask for."""
    from keyframe_lfd.run import ALG1_METHODS, method_config

    given = _given_config(args)
    given.pop("use_failures", None)  # the method says it
    if method in ALG1_METHODS:
        if args.reward is not None:
            raise ValueError(f"--reward is an option of the searches, not of --method {method}")
        return method_config(method, **given)
    alg1_only = [name for name in given if name not in _BUDGET]
    if alg1_only:
        flags = {name: flag for flag, name, *_ in _SETTINGS} | {"adaptive": "--non-adaptive"}
        raise ValueError(
            f"{', '.join(flags[n] for n in alg1_only)}: options of Algorithm 1, not of "
            f"--method {method}"
        )
    if args.reward is not None:
        given["reward"] = args.reward
    return method_config(method, **given)


def _improve_spec(args: argparse.Namespace) -> tuple[Any, Path]:
    """The run ``improve`` is asked for and its folder: a new one from the options, or the one
    saved in ``--out`` with ``--resume`` (a setting given must be the saved one)."""
    import dataclasses

    from keyframe_lfd.backends import backend_of
    from keyframe_lfd.run import RunFolder, RunSpec, run_one
    from keyframe_lfd.runfolder import CONFIG

    method = _method(args)
    skill, kind = args.skill or "close-box", args.kind or "bad"
    backend = backend_of(skill)
    settings = None if args.settings is None else backend.parse_settings(args.settings)
    tag = "" if method == "alg1" else f"-{method}"
    name = skill.replace(":", "-")  # a folder name without ':' (macOS, Windows)
    out = args.out or Path("runs") / f"{name}-{kind}-seed{args.seed}{tag}"
    folder = RunFolder(out)
    if args.resume:
        if not folder.has_state():
            raise ValueError(f"--resume: no run to resume in {out} (no state.json)")
        spec = RunSpec.from_config(folder.config(), str(folder.file(CONFIG)))
        for name, value in (("skill", args.skill), ("kind", args.kind), ("method", args.method)):
            if value is not None and value != getattr(spec, name):
                raise ValueError(f"--{name} {value}: the run in {out} is {getattr(spec, name)!r}")
        if settings is not None and backend.settings(skill, settings) != backend.settings(
            skill, spec.settings
        ):
            raise ValueError(
                f"--settings {args.settings}: the run in {out} has "
                f"{dict(spec.settings) or 'the default settings'}"
            )
        given = _given_config(args)
        given.pop("use_failures", None)
        if given:  # run_one says which differ from the saved ones
            spec = dataclasses.replace(spec, config=_with_settings(spec.config, given))
        print(f"resuming the run in {out}")
        return spec, out
    if args.demos is None:
        _check_kind(skill, kind)
    conditions = _conditions(args)
    spec = RunSpec(
        skill,
        kind,
        args.seed,
        _method_config(method, args),
        conditions,
        n_demos=args.n_demos,
        demos=None if args.demos is None else str(args.demos),
        threshold=args.threshold,
        settings=settings or {},
    )
    if folder.has_state():  # refused before anything is learned
        run_one(spec, out, resume=False)
    src = args.demos or f"{args.n_demos} {kind} demonstrations of the scripted teacher"
    print(f"learning the action and goal models from {src} ...")
    return spec, out


def cmd_improve(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from keyframe_lfd.plots import plot_run
    from keyframe_lfd.report import write_report
    from keyframe_lfd.run import run_one

    spec, out = _improve_spec(args)
    recorder = _open_recorder(args.rerun, f"improve {out.name}")
    if recorder is False:
        return 2
    n_r = spec.n_per_episode
    bar = tqdm(
        total=spec.n_episodes * n_r,
        desc="executions",
        unit="ex",
        leave=False,
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
    )

    def progress(kind: str, rec: dict[str, Any]) -> None:
        if kind == "prepared":
            print(
                f"action model: {rec['action_states']} states; goal model: "
                f"{rec['goal_states']} states, threshold tau_s = {rec['threshold']:.1f}"
            )
            print(HEADER)
        elif kind == "iteration":
            bar.n = (rec["episode"] - 1) * n_r + rec["iteration"]
            if "lambda" in rec:
                bar.set_postfix(lam=f"{rec['lambda']:.2f}", g=rec["g"])
            bar.refresh()
        else:
            bar.write(_episode_line(rec))
        if recorder is not None and kind != "prepared":
            recorder.progress(kind, rec)

    if args.resume:
        print(HEADER)
    wrap = None if recorder is None else (lambda env: _recording_env(env, recorder))
    try:
        summary = run_one(spec, out, resume=bool(args.resume), progress=progress, wrap_env=wrap)
    finally:
        if recorder is not None:  # an interrupted run keeps what it recorded
            recorder.close()
    bar.close()
    written = plot_run(out)
    if not args.no_video:
        written += _before_after_video(spec, out)
    written.append(write_report(out))
    _print_outcome(spec, summary)
    print(
        f"results in {out}/: summary.json, log.jsonl, models/, "
        + ", ".join(p.name for p in written)
    )
    if recorder is not None:
        print(f"Rerun recording: {recorder.path}")
    return 0


def _print_outcome(spec: Any, summary: dict[str, Any]) -> None:
    from keyframe_lfd.metrics import curve, episode_held, episodes_to_reach
    from keyframe_lfd.report import pct

    oracle, goal = curve(summary, "oracle_success_rate"), curve(summary, "goal_acceptance_rate")
    judged = oracle if None not in oracle else goal  # the oracle where the environment has one
    reached, held = episodes_to_reach(judged), episode_held(judged)
    print(
        f"\n{spec.skill}: oracle success {pct(oracle[0])} -> {pct(oracle[-1])} (goal model "
        f"{pct(goal[0])} -> {pct(goal[-1])}); first >= 80% at episode "
        f"{reached if reached is not None else 'never'}, held from episode "
        f"{held if held is not None else 'never'}"
    )


def _with_settings(config: Any, given: dict[str, Any]) -> Any:
    """``config`` with the settings of the command line (a search's budget by its names)."""
    import dataclasses

    from keyframe_lfd.improve import ImproveConfig

    if not isinstance(config, ImproveConfig):
        names = {"n_episodes": "n_updates", "n_iterations": "n_rollouts"}
        given = {names.get(k, k): v for k, v in given.items()}
    return dataclasses.replace(config, **given)


def _before_after_video(spec: Any, out: Path) -> list[Path]:
    """Execute the initial and the final model (or search mean) at one object pose (or
    placement), drawn from the seed's view stream; film before.gif and after.gif as the skill's
    backend films (:meth:`keyframe_lfd.backends.Backend.film`)."""
    from keyframe_lfd.run import final_keyframes, seed_streams

    backend = spec.backend
    env = spec.make_env(camera=backend.camera)
    layout = backend.layout(spec.skill)
    written = []
    try:
        for name, which in (("before", "initial"), ("after", "final")):
            pose = env.reset(seed_streams(spec.seed).view)  # the same object pose for both
            path = out / f"{name}.gif"
            backend.film(env, layout.to_robot_frame(final_keyframes(out, which), pose), path, None)
            written.append(path)
    finally:
        env.close()
    return written


# ------------------------------------------------------------------------------------- parser
def _improve_parser(sub: Any) -> None:
    from keyframe_lfd.run import METHODS

    skills, kinds = _skills()
    i = sub.add_parser(
        "improve",
        help="self-improvement (Algorithm 1, or a search) in simulation",
        description=(
            "Run Algorithm 1: sample from the action model with the adaptive step size (Eq. 1), "
            "execute, let the goal model judge, keep what it accepts, relearn after every episode "
            "(or, --method, Algorithm 1 learning from its failures, or a black-box search "
            "rewarded by the goal model alone). Without --demos the scripted teacher demonstrates "
            "(bad kind). Prints one line per episode; writes the log, models, plots and a "
            "before/after video to --out."
        ),
    )
    i.add_argument(
        "--skill",
        type=_skill_name,
        default=None,
        metavar="SKILL",
        help=f"the skill: {skills} (default: close-box; a Meta-World task in Meta-World's own "
        "venv, which make check-metaworld installs in .venv-metaworld, e.g. "
        "metaworld:box-close-v3)",
    )
    i.add_argument("--demos", type=_existing_file, help="your own demonstrations (HDF5)")
    i.add_argument(
        "--kind",
        default=None,
        help="teacher demonstrations when no --demos: " + kinds + " (default: bad)",
    )
    i.add_argument("--n-demos", type=_positive_int, default=10)
    i.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help="what improves the model: alg1 (the paper's Algorithm 1, default), failure-aware "
        "(Alg. 1 steering away from its failures), map (Alg. 1 learning the posterior of the "
        "demonstrations' model, keyframe_lfd.map_update), or a black-box search over the keyframes "
        "(cma-es, pi-bb, power) with the same budget: --episodes updates of --iterations "
        "executions, each evaluated with --n-eval executions",
    )
    _add_method_settings(i)
    i.add_argument(
        "--threshold",
        type=_finite_float,
        default=None,
        help="explicit goal threshold tau_s (default: calibrated from the demos)",
    )
    _add_conditions(i)
    i.add_argument("--seed", type=_non_negative_int, default=0, help=_SEED_HELP)
    i.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: runs/<skill>-<kind>-seed<seed>[-<method>])",
    )
    i.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out (its skill, kind, seed, method and settings; "
        "a setting given here must match)",
    )
    i.add_argument(
        "--settings",
        "--metaworld",
        dest="settings",
        default=None,
        metavar="FIELD=VALUE,...",
        help="the skill's backend's settings changed, e.g. for a Meta-World task fields of "
        "keyframe_lfd.backends.metaworld.MetaWorldConfig: frame_rule=contact,keyframes=aligned "
        "(our simulation's skills have none: their robot conditions are the options above)",
    )
    i.add_argument(
        "--no-video",
        action="store_true",
        help="skip the before/after GIFs",
    )
    i.add_argument(
        "--rerun",
        type=Path,
        metavar="FILE.rrd",
        help=_RERUN_HELP + "; each iteration's verdict and lambda on a timeline (a resumed run "
        "records what it runs from there)",
    )
    i.set_defaults(func=cmd_improve)


def _add_method_settings(i: argparse.ArgumentParser) -> None:
    """``improve``'s group of the method's settings."""
    from keyframe_lfd.baselines import REWARDS

    g = i.add_argument_group("the method's settings (defaults: the paper's robot experiments)")
    _add_settings(g)
    g.add_argument("--non-adaptive", action="store_true", default=None, help="sample at lambda 1")
    g.add_argument(
        "--use-failures",
        action="store_true",
        default=None,
        help="the same as --method failure-aware (keyframe_lfd.improve, 'Learning from failures')",
    )
    g.add_argument(
        "--reward",
        choices=REWARDS,
        default=None,
        help="a search's reward: the goal model's verdict (binary, default) or its "
        "log-likelihood clipped at tau_s",
    )
