"""The ``keyframe-lfd`` command.

::

    keyframe-lfd demo       --skill close-box --kind good -n 10 --out demos/clb_good.h5
    keyframe-lfd evaluate   --skill close-box --demos demos/clb_good.h5 -n 20 --seed 0 [--json]
    keyframe-lfd render     --skill close-box --demos demos/clb_good.h5 --out clb.gif
    keyframe-lfd improve    --skill close-box [--demos FILE] [--episodes 10] [--resume] ...
    keyframe-lfd plot       runs/close-box-seed0
    keyframe-lfd experiment fig7 --seeds 5 [--workers 2] [--ray local]
    keyframe-lfd experiment baselines --seeds 5 [--clipped cma-es,pi-bb,power]
    keyframe-lfd export     --to lerobot DATASET_DIR (--demos FILE.h5 | --run RUN_DIR)
    keyframe-lfd import     --from lerobot DATASET_DIR --out FILE.h5
    keyframe-lfd report     RUN_OR_EXPERIMENT_DIR

Each sub-command has its own ``--help``.

Exit status: 0 on success; 2 for bad input (an option, a missing or malformed file, a run folder
that cannot be resumed), reported as one line ``error: ...`` that names the option or the file;
1 when the machine fails (a full disk, no OpenGL) or an experiment's run fails; 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, NoReturn


def _bounded(convert: Any, what: str, ok: Any) -> Any:
    """An argparse type: ``convert(text)``, which must satisfy ``ok``; else "expected {what}"."""

    def parse(text: str) -> Any:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
        return v

    parse.__name__ = what  # what argparse calls the type in its own messages
    return parse


_positive_int = _bounded(int, "a positive integer", lambda v: v >= 1)
_non_negative_int = _bounded(int, "an integer >= 0", lambda v: v >= 0)
_non_negative_float = _bounded(float, "a finite number >= 0", lambda v: 0 <= v < math.inf)
_positive_float = _bounded(float, "a finite number > 0", lambda v: 0 < v < math.inf)
_finite_float = _bounded(float, "a finite number", math.isfinite)
_fraction = _bounded(float, "a number in [0, 1]", lambda v: 0 <= v <= 1)


def _existing_file(text: str) -> Path:
    p = Path(text)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"no such file: {text}")
    return p


def _add_conditions(p: argparse.ArgumentParser) -> None:
    """The robot-condition options, one per field of :class:`keyframe_lfd.run.Conditions`."""
    import dataclasses

    from keyframe_lfd.run import ROBOT, Conditions
    from keyframe_lfd.sim.control import ROBOTS

    g = p.add_argument_group("robot conditions (default: the paper's simulation)")
    g.add_argument(
        "--robot-conditions",
        action="store_true",
        help=f"the paper's robot, as fig8 runs it: {ROBOT.describe()} (keyframe_lfd.run.ROBOT); "
        "the options below change single conditions",
    )
    for f in dataclasses.fields(Conditions):
        flag = "--" + f.name.replace("_", "-")
        kw: dict[str, Any] = {"default": None, "help": f"{f.metadata['help']} (simulation: "}
        if isinstance(f.default, bool):
            kw.update(action=argparse.BooleanOptionalAction)
            kw["help"] += f"{'on' if f.default else 'off'})"
        else:
            kw["help"] += f"{f.default})"
            kw.update(choices=ROBOTS) if f.name == "robot" else kw.update(type=_positive_float)
        g.add_argument(flag, **kw)


def _conditions(args: argparse.Namespace) -> Any:
    """The Conditions the robot-condition options ask for."""
    import dataclasses

    from keyframe_lfd.run import ROBOT, SIMULATION, Conditions

    names = [f.name for f in dataclasses.fields(Conditions)]
    changes = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    return (ROBOT if args.robot_conditions else SIMULATION).replace(**changes)


def _check_kind(skill: str, kind: str) -> None:
    from keyframe_lfd.backends import backend_of

    kinds = backend_of(skill).kinds(skill)
    if kind not in kinds:
        raise ValueError(f"--kind for {skill} must be one of {kinds}, got {kind!r}")


def _models(args: argparse.Namespace, env: Any = None) -> Any:
    """The Setup of ``--demos`` (the user's file) or of the teacher's ``--kind`` demonstrations
    of ``--seed`` (those ``improve --seed`` learns from)."""
    from keyframe_lfd.run import prepare_skill

    if args.demos is None:
        _check_kind(args.skill, args.kind)
    cond = _conditions(args)
    return prepare_skill(
        args.skill, args.kind, 10, args.seed, env=env, demos_path=args.demos, conditions=cond
    )


# ------------------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from keyframe_lfd.dataset import save_demos
    from keyframe_lfd.run import make_skill_env, skill_layout, teacher_demos

    _check_kind(args.skill, args.kind)
    t0 = time.perf_counter()
    cond = _conditions(args)
    env = make_skill_env(args.skill, cond)  # a Meta-World task's (its expert), or ours
    try:
        demos = teacher_demos(args.skill, args.kind, args.n, args.seed, env, cond)
    finally:
        env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_demos(args.out, demos, layout=skill_layout(args.skill))
    lengths = [len(d.action_keyframes) for d in demos]
    print(
        f"wrote {len(demos)} {args.kind} demonstrations of {args.skill} to {args.out} "
        f"({min(lengths)}-{max(lengths)} keyframes each, {time.perf_counter() - t0:.1f} s)"
    )
    return 0


# ----------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args: argparse.Namespace) -> int:
    from keyframe_lfd.run import make_skill_env, seed_streams
    from keyframe_lfd.sim.evaluate import evaluate

    # a demonstration file is read (and checked) before the simulation starts
    setup = _models(args) if args.demos else None
    env = make_skill_env(args.skill, _conditions(args))  # a Meta-World task's, or ours
    setup = setup or _models(args, env)
    rng = seed_streams(args.seed).view
    ev = evaluate(env, setup.action_model, setup.goal_model, n=args.n, rng=rng)
    result = {
        "oracle_success_rate": ev.oracle_success_rate,
        "goal_acceptance_rate": ev.goal_acceptance_rate,
        "agreement": ev.agreement,
        "n": ev.n,
    }
    if args.json:
        print(json.dumps(result))
    else:
        src = args.demos or f"the teacher's {args.kind} demonstrations of seed {args.seed}"
        print(f"{args.skill}: {ev.n} executions of the action model learned from {src}")
        print(f"  oracle success rate      {100 * ev.oracle_success_rate:5.1f}%")
        print(f"  goal-model acceptance     {100 * ev.goal_acceptance_rate:5.1f}%")
        print(f"  agreement                {100 * ev.agreement:5.1f}%")
    return 0


# ------------------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    from keyframe_lfd.backends import backend_of
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.run import make_skill_env, seed_streams

    backend = backend_of(args.skill)
    if args.rerun is not None and not backend.rerun:
        print(
            f"error: --rerun: recordings of our own skills' RGB-D camera; {args.skill} has "
            "--camera",
            file=sys.stderr,
        )
        return 2
    goal = None
    camera = args.camera or backend.camera  # our skills film their side and overhead views
    setup = _models(args) if args.demos else None  # the file is read before the simulation
    env = make_skill_env(args.skill, _conditions(args), camera=camera)
    recorder = None
    try:
        if args.model is not None:
            action = _load_model(ActionModel, args.model)
            layout = backend.layout(args.skill)
            if action.layout != layout:
                raise ValueError(
                    f"--model: keyframes of {action.layout.dim} dimensions, expected a "
                    f"{args.skill} model's {layout.dim} ({', '.join(layout.names)})"
                )
        else:
            setup = setup or _models(args, env)
            action, goal = setup.action_model, setup.goal_model
        recorder = _open_recorder(args.rerun, f"render {args.skill} seed {args.seed}")
        if recorder is False:
            return 2
        rng = seed_streams(args.seed).view
        keyframes = action.mean_keyframes() if args.mean else action.sample(1.0, rng)
        run_env = env if recorder is None else _recording_env(env, recorder)
        robot = action.to_robot_frame(keyframes, run_env.reset(rng), action.layout)
        ex = backend.film(run_env, robot, args.out, args.fps)
        if recorder is not None and goal is not None:
            g, ll = goal.monitor(ex.observations, ex.hidden, return_log_likelihood=True)
            recorder.log_verdict(g, ll, None if args.mean else 1.0)
    finally:
        if recorder:
            recorder.close()
        env.close()
    print(f"wrote {args.out}: {'success' if ex.success else 'failure'} ({ex.reason})")
    if recorder is not None:
        print(f"wrote {recorder.path}")
    return 0


def _open_recorder(path: Path | None, name: str) -> Any:
    """A Rerun recorder writing ``path`` (``--rerun``), None without one, or False (after
    printing why) if rerun-sdk is not installed."""
    if path is None:
        return None
    try:
        from keyframe_lfd.recording import Recorder

        return Recorder(path, name=name)
    except ImportError as exc:
        print(f"error: --rerun: {exc}", file=sys.stderr)
        return False


def _recording_env(env: Any, recorder: Any) -> Any:
    from keyframe_lfd.recording import RecordingEnv

    return RecordingEnv(env, recorder)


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

#: The options of ``improve`` (and, where marked, ``experiment``) that set the method's
#: settings: option, field of ImproveConfig, type, help, shared with ``experiment``. A search
#: (``--method cma-es`` ...) takes the first three as its budget: updates, executions per
#: update, evaluations.
_SETTINGS = (
    ("--episodes", "n_episodes", _positive_int, "n_e, episodes (a search: updates)", True),
    (
        "--iterations",
        "n_iterations",
        _positive_int,
        "n_r, sampled executions per episode (a search: per update)",
        True,
    ),
    ("--n-eval", "n_eval", _non_negative_int, "evaluation executions after each episode", True),
    (
        "--tol-per-observation",
        "tol_per_observation",
        _positive_float,
        "Baum-Welch convergence per observation for every model the run learns (learning "
        "grows about linearly with the data)",
        True,
    ),
    ("--alpha", "alpha", _non_negative_float, "Eq. 1's maximum step", True),
    ("--h", "h", _positive_float, "Eq. 1's width", True),
    ("--window", "window", _positive_int, "w, the monitoring results r is the mean of", True),
    ("--k", "k", _positive_int, "accepted samples before the user data is forgotten", True),
    (
        "--max-redraws",
        "max_redraws",
        _non_negative_int,
        "failure-aware: redraws of a rejected sample",
        False,
    ),
    (
        "--stop-at",
        "stop_acceptance_rate",
        _fraction,
        "stop once the goal model accepts this fraction of an episode's evaluation",
        False,
    ),
)
#: The settings a search takes (its budget): options of both methods.
_BUDGET = ("n_episodes", "n_iterations", "n_eval")


def _add_settings(p: argparse.ArgumentParser, shared_only: bool = False) -> None:
    from keyframe_lfd.improve import ImproveConfig

    dflt = ImproveConfig()
    for flag, name, kind, text, shared in _SETTINGS:
        if shared or not shared_only:
            default = getattr(dflt, name)
            suffix = "" if default is None or shared_only else f" (default: {default})"
            p.add_argument(flag, dest=name, type=kind, default=None, help=text + suffix)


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
    from keyframe_lfd.run import method_config

    given = _given_config(args)
    given.pop("use_failures", None)  # the method says it
    if method in ("alg1", "failure-aware"):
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
    backend.check_conditions(skill, conditions)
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


def _load_model(cls: Any, path: Path) -> Any:
    """``cls.load(path)`` with a file that is not such a model reported as bad input."""
    from keyframe_lfd.runfolder import load_model

    return load_model(cls, path)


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


# --------------------------------------------------------------------------------------- plot
def cmd_plot(args: argparse.Namespace) -> int:
    from keyframe_lfd.plots import plot_run

    for p in plot_run(args.run):
        print(f"wrote {p}")
    return 0


# --------------------------------------------------------------------------------- experiment
def cmd_experiment(args: argparse.Namespace) -> int:
    from keyframe_lfd.experiments import run_experiment
    from keyframe_lfd.run import Conditions

    names = [name for _, name, _, _, shared in _SETTINGS if shared]
    overrides = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    out = args.out or Path("runs") / "experiments" / args.name
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    extra: dict[str, Any] = {}
    if args.clipped is not None:
        if args.name != "baselines":
            raise ValueError("--clipped is an option of the baselines experiment")
        extra["clipped"] = [] if args.clipped == "none" else args.clipped.split(",")
    if args.tasks is not None:
        if args.name != "metaworld":
            raise ValueError("--tasks is an option of the metaworld experiment")
        extra["tasks"] = [t.strip() for t in args.tasks.split(",") if t.strip()]
    if args.metaworld is not None:
        if args.name != "metaworld":
            raise ValueError("--metaworld is an option of the metaworld experiment")
        from keyframe_lfd.adapters.metaworld import MetaWorldConfig

        extra["metaworld"] = MetaWorldConfig.parse(args.metaworld)
    summary = run_experiment(
        args.name,
        out,
        seeds=seeds,
        workers=args.workers,
        ray_address=args.ray,
        only=args.only,
        conditions=None if not args.conditions else Conditions.parse(args.conditions),
        **extra,
        **overrides,
    )
    print((out / "report.md").read_text())
    n_err = len(summary.get("errors", []))
    if n_err:
        print(f"{n_err} run(s) failed; see {out}/summary.json", file=sys.stderr)
    return 1 if n_err else 0


# ------------------------------------------------------------------------- export, import, report
def _fail(exc: Exception) -> int:
    """Bad input of export / import / report: one line on stderr, exit status 2."""
    print(f"error: {_message(exc)}", file=sys.stderr)
    return 2


def cmd_export(args: argparse.Namespace) -> int:
    from keyframe_lfd.export import LeRobotExportConfig, export_lerobot

    try:
        config = LeRobotExportConfig(
            fps=args.fps,
            video_codec=args.codec,
            depth=not args.no_depth,
            evaluations=not args.no_evaluations,
        )
        out = export_lerobot(
            args.dir, demos=args.demos, run_dir=args.run, config=config, overwrite=args.overwrite
        )
    except (ValueError, OSError, ImportError) as exc:
        return _fail(exc)
    info = json.loads((out / "meta" / "info.json").read_text())
    print(
        f"wrote a LeRobotDataset {info['codebase_version']} to {out}: "
        f"{info['total_episodes']} episodes, {info['total_frames']} frames (keyframes)"
    )
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from keyframe_lfd.dataset import save_demos
    from keyframe_lfd.export import import_lerobot

    try:
        demos = import_lerobot(args.dir)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        save_demos(args.out, demos)
    except (ValueError, OSError, ImportError) as exc:
        return _fail(exc)
    print(f"wrote {len(demos)} demonstrations from {args.dir} to {args.out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from keyframe_lfd.report import write_report

    try:
        path = write_report(args.dir)
    except (ValueError, OSError) as exc:
        return _fail(exc)
    print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------------- parser
_RERUN_HELP = (
    "also write a Rerun recording (needs the rerun extra): the overhead RGB-D frames, the "
    "robot-filtered object cloud and its box, the keyframes and the trajectory in 3-D"
)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as every other error of the command: one line, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {_one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="keyframe-lfd",
        description=(
            "Learn a manipulation skill from keyframe demonstrations and improve it by itself, "
            "judged by a goal model learned from the same demonstrations (Akgun & Thomaz). "
            "Runs in a MuJoCo simulation of a Franka Panda with an overhead RGB-D camera."
        ),
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        _demo_parser,
        _evaluate_parser,
        _render_parser,
        _improve_parser,
        _plot_parser,
        _experiment_parser,
        _export_parser,
        _import_parser,
        _report_parser,
    ):
        add(sub)
    return p


_SEED_HELP = (
    "the run's seed: the teacher's demonstrations and the models are those of `improve --seed` "
    "(keyframe_lfd.run.SeedStreams)"
)


def _skill_name(text: str) -> str:
    """``--skill``: a skill of a registered backend (:mod:`keyframe_lfd.backends`)."""
    from keyframe_lfd.run import check_skill

    try:
        check_skill(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _skills() -> tuple[str, str]:
    """The skills and the kinds of their teacher's demonstrations, in words, of every backend."""
    from keyframe_lfd.backends import backends, get_backend

    found = [get_backend(name) for name in backends()]
    return ", or ".join(b.skills_help for b in found), "; ".join(b.kinds_help for b in found)


def _add_skill(p: argparse.ArgumentParser) -> None:
    """``--skill``: a skill of a registered backend."""
    p.add_argument("--skill", type=_skill_name, required=True, metavar="SKILL", help=_skills()[0])


def _add_source(p: argparse.ArgumentParser, model: bool = False) -> None:
    """Where the models come from: the user's file, the teacher's demonstrations of a seed, or
    (``model``) a saved action model."""
    _add_skill(p)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--demos", type=_existing_file, help="learn the models from these (HDF5)")
    if model:
        src.add_argument("--model", type=_existing_file, help="an action model JSON (from a run)")
    p.add_argument(
        "--kind",
        default="bad",
        help="without --demos: the scripted teacher's demonstrations of this kind, per skill: "
        + _skills()[1]
        + " (default: bad, as improve)",
    )
    p.add_argument("--seed", type=_non_negative_int, default=0, help=_SEED_HELP + " (default 0)")
    _add_conditions(p)


def _demo_parser(sub: Any) -> None:
    _, kinds = _skills()
    d = sub.add_parser(
        "demo",
        help="record scripted keyframe demonstrations to an HDF5 file",
        description="Record the scripted teacher's demonstrations of a seed: exactly those "
        "that `improve --seed N` (same skill, kind, count and conditions) learns from (a "
        "Meta-World task's: its expert's, without camera frames).",
    )
    _add_skill(d)
    d.add_argument(
        "--kind", default="bad", help=f"kind of demonstrations, per skill: {kinds} (default: bad)"
    )
    d.add_argument("-n", type=_positive_int, default=10, help="demonstrations (default: 10)")
    d.add_argument("--seed", type=_non_negative_int, default=0, help="the seed (default: 0)")
    d.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    _add_conditions(d)
    d.set_defaults(func=cmd_demo)


def _evaluate_parser(sub: Any) -> None:
    e = sub.add_parser(
        "evaluate",
        help="learn models from demonstrations and measure their success",
        description="Learn the action and goal models (from --demos, or the teacher's "
        "--kind demonstrations of --seed) and execute -n samples at new object poses (the "
        "seed's view stream): the oracle's success, the goal model's acceptance, agreement.",
    )
    _add_source(e)
    e.add_argument("-n", type=_positive_int, default=20, help="executions (default: 20)")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=cmd_evaluate)


def _render_parser(sub: Any) -> None:
    r = sub.add_parser(
        "render",
        help="write a GIF/MP4 of one execution (side + overhead view)",
        description="Execute one sample (or, --mean, the mean keyframes) of an action model "
        "and write the side view beside the overhead view (a Meta-World task: its --camera's "
        "view, at half resolution). Without --model, the model is the initial model of "
        "`improve --seed` (from --demos or the teacher's --kind).",
    )
    _add_source(r, model=True)
    r.add_argument(
        "--camera",
        default=None,
        help="a camera of the skill's backend (a Meta-World task: one of Meta-World's, default "
        "corner); our own skills film their side and overhead views",
    )
    r.add_argument(
        "--mean",
        action="store_true",
        help="execute the mean keyframes (optimalPath) instead of a sample",
    )
    r.add_argument("--fps", type=_positive_float, default=15.0)
    r.add_argument("--out", type=Path, required=True, help=".gif or .mp4")
    r.add_argument("--rerun", type=Path, metavar="FILE.rrd", help=_RERUN_HELP)
    r.set_defaults(func=cmd_render)


def _improve_parser(sub: Any) -> None:
    from keyframe_lfd.baselines import REWARDS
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
        "(Alg. 1 steering away from its failures), or a black-box search over the keyframes "
        "(cma-es, pi-bb, power) with the same budget: --episodes updates of --iterations "
        "executions, each evaluated with --n-eval executions",
    )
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


def _plot_parser(sub: Any) -> None:
    pl = sub.add_parser("plot", help="redraw the figures of a run folder")
    pl.add_argument("run", type=Path)
    pl.set_defaults(func=cmd_plot)


def _experiment_parser(sub: Any) -> None:
    from keyframe_lfd.experiments import EXPERIMENTS

    x = sub.add_parser("experiment", help="reproduce one of the paper's experiments over seeds")
    x.add_argument("name", choices=tuple(EXPERIMENTS))
    x.add_argument("--seeds", type=_positive_int, default=5, help="number of seeds (default 5)")
    x.add_argument("--seed0", type=_non_negative_int, default=0, help="first seed (default 0)")
    x.add_argument(
        "--workers", type=_positive_int, default=None, help="local processes (default: all cores)"
    )
    x.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on a Ray cluster at ADDRESS ('local' starts one here)",
    )
    x.add_argument(
        "--out", type=Path, default=None, help="output folder (default: runs/experiments/<name>)"
    )
    g = x.add_argument_group(
        "settings changed in every run (e.g. for a quick look; --alpha, --h, --window and --k "
        "in Algorithm 1's runs only, and fig7 varies alpha and window itself)"
    )
    _add_settings(g, shared_only=True)
    x.add_argument(
        "--only",
        default=None,
        metavar="REGEX",
        help="run only the variants whose name matches REGEX, e.g. '^pour adaptive$'",
    )
    x.add_argument(
        "--conditions",
        default=None,
        metavar="KEY=VALUE,...",
        help="change the robot conditions of the robot variants, e.g. robot=stiff,"
        "teacher_scale=2 (keys: the fields of keyframe_lfd.run.Conditions)",
    )
    x.add_argument(
        "--clipped",
        default=None,
        metavar="METHODS",
        help="baselines: the black-box methods that also run with the clipped log-likelihood "
        "reward, comma-separated (cma-es, pi-bb, power), or 'none' (default: cma-es)",
    )
    x.add_argument(
        "--tasks",
        default=None,
        metavar="T1,T2,...",
        help="metaworld: Meta-World's names of the tasks, comma-separated, e.g. "
        "box-close-v3,drawer-open-v3 (default: the tasks reported in README.md; needs the "
        "metaworld extra)",
    )
    x.add_argument(
        "--metaworld",
        default=None,
        metavar="FIELD=VALUE,...",
        help="metaworld: change fields of keyframe_lfd.adapters.metaworld.MetaWorldConfig in "
        "every run, e.g. frame_rule=contact,keyframes=aligned (the options of docs/decisions.md, "
        "'Meta-World: the approach in the object's frame')",
    )
    x.set_defaults(func=cmd_experiment)


def _export_parser(sub: Any) -> None:
    ex = sub.add_parser(
        "export",
        help="write demonstrations or a run's executions as a LeRobotDataset (v3.0)",
        description=(
            "Write a LeRobotDataset v3.0 folder: one episode per demonstration (or per execution "
            "of a run), one frame per keyframe. observation.state is the end-effector pose, "
            "action the next keyframe's, observation.environment_state the object pose (robot "
            "frame, [x, y, z, qw, qx, qy, qz], float64); observation.action_keyframe the pose in "
            "the object frame; observation.images.overhead the RGB video and "
            "observation.images.overhead_depth the depth (float32 TIFF images, metres); "
            "goal.log_likelihood, goal.accepted and oracle.success the verdicts; the task is the "
            "skill. A run's log has no images, so its export has the poses and verdicts only."
        ),
    )
    ex.add_argument("--to", choices=("lerobot",), required=True, help="the dataset format")
    ex.add_argument("dir", type=Path, help="the dataset folder to write (new or empty)")
    exsrc = ex.add_mutually_exclusive_group(required=True)
    exsrc.add_argument("--demos", type=_existing_file, help="an HDF5 demonstration file")
    exsrc.add_argument("--run", type=Path, help="a run folder of `keyframe-lfd improve`")
    ex.add_argument("--fps", type=_positive_int, default=1, help="keyframes per second (default 1)")
    ex.add_argument(
        "--codec",
        choices=("libsvtav1", "h264", "libx264rgb"),
        default="libsvtav1",
        help="video codec: AV1 (LeRobot's default), H.264, or lossless H.264 RGB",
    )
    ex.add_argument("--no-depth", action="store_true", help="leave the depth frames out")
    ex.add_argument(
        "--no-evaluations",
        action="store_true",
        help="for a run: export the sampled executions only, not the evaluations",
    )
    ex.add_argument("--overwrite", action="store_true", help="replace an existing dataset folder")
    ex.set_defaults(func=cmd_export)


def _import_parser(sub: Any) -> None:
    im = sub.add_parser(
        "import",
        help="turn a LeRobotDataset's keyframes into an HDF5 demonstration file",
        description=(
            "Read a LeRobotDataset v3.0 folder (an export of `keyframe-lfd export`, or any dataset "
            "whose observation.state and observation.environment_state are 7-D poses named x, y, "
            "z, qw, qx, qy, qz) and write one demonstration per episode."
        ),
    )
    im.add_argument("--from", dest="fmt", choices=("lerobot",), required=True)
    im.add_argument("dir", type=Path, help="the LeRobot dataset folder")
    im.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    im.set_defaults(func=cmd_import)


def _report_parser(sub: Any) -> None:
    rp = sub.add_parser(
        "report",
        help="write a self-contained report.html (and report.md) of a run or an experiment",
        description=(
            "Write DIR/report.html and DIR/report.md: the figures and before/after videos "
            "(inline in the HTML), the per-episode table, the recognition confusion table, the "
            "paper's values beside ours and, for a run, every iteration's sample, verdict, "
            "oracle and lambda in a table that can be filtered. Nothing in it is fetched."
        ),
    )
    rp.add_argument("dir", type=Path, help="a run folder or an experiment folder")
    rp.set_defaults(func=cmd_report)


def main(argv: list[str] | None = None) -> int:
    # the entry point, the one place that sets process-wide state: offscreen rendering (read
    # when mujoco is first imported) and a file-only matplotlib backend
    os.environ.setdefault("MUJOCO_GL", "egl")
    # SVT-AV1, the LeRobot export's video encoder, prints its configuration unless told not to
    os.environ.setdefault("SVT_LOG", "1")
    import matplotlib

    matplotlib.use("Agg")
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("\ninterrupted; a self-improvement run continues with --resume", file=sys.stderr)
        return 130
    except BAD_INPUT as exc:
        print(f"error: {_message(exc)}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as exc:  # the machine failed us (disk full, no GL, ...)
        print(f"error: {_message(exc)}", file=sys.stderr)
        return 1


#: Exceptions that mean bad input (an argument, a file, a folder): ``error: ...``, exit status
#: 2. Other ``OSError`` and ``RuntimeError`` (a full disk, no OpenGL) exit with 1; anything else
#: is a bug and shows its traceback.
BAD_INPUT = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)


def _message(exc: BaseException) -> str:
    """One line naming what went wrong (and the file, for an OSError)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return _one_line(str(exc) or type(exc).__name__)


def _one_line(text: str) -> str:
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
