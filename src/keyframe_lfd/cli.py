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
    """The robot-condition options of the commands that build a simulated robot."""
    g = p.add_argument_group("robot conditions (default: the paper's simulation)")
    g.add_argument(
        "--robot-conditions",
        action="store_true",
        help="the paper's robot, as fig8 runs it: self-filter and perceived object frame "
        "(keyframe_lfd.experiments.ROBOT); the options below change single conditions",
    )
    g.add_argument(
        "--robot", choices=("stiff", "compliant"), default=None, help="the arm (default: stiff)"
    )
    g.add_argument(
        "--self-filter",
        action="store_true",
        default=None,
        help="the camera knows the robot's pixels; hidden features are integrated out",
    )
    g.add_argument(
        "--perceived-frame",
        action="store_true",
        default=None,
        help="the object frame comes from perception at reset, not from the simulator",
    )
    g.add_argument(
        "--teacher-scale",
        type=_positive_float,
        default=None,
        help="multiply the scripted teacher's variation (default 1)",
    )


def _conditions(args: argparse.Namespace) -> Any:
    """The Conditions the robot-condition options ask for."""
    import dataclasses

    from keyframe_lfd.experiments import ROBOT, SIMULATION

    changes = {
        k: getattr(args, k)
        for k in ("robot", "self_filter", "perceived_frame", "teacher_scale")
        if getattr(args, k) is not None
    }
    return dataclasses.replace(ROBOT if args.robot_conditions else SIMULATION, **changes)


# ------------------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from keyframe_lfd.dataset import save_demos
    from keyframe_lfd.sim.skills import get_skill
    from keyframe_lfd.sim.teacher import generate_demos

    kinds = tuple(get_skill(args.skill).kinds)
    if args.kind not in kinds:
        print(f"error: --kind for {args.skill} must be one of {kinds}", file=sys.stderr)
        return 2
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.teacher import TeacherConfig

    t0 = time.perf_counter()
    cond = _conditions(args)
    env = make_env(args.skill, **cond.env())
    teacher = TeacherConfig(scale=cond.teacher_scale)
    demos = generate_demos(args.skill, args.kind, args.n, rng=args.seed, env=env, config=teacher)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_demos(args.out, demos)
    lengths = [len(d.action_keyframes) for d in demos]
    print(
        f"wrote {len(demos)} {args.kind} demonstrations of {args.skill} to {args.out} "
        f"({min(lengths)}-{max(lengths)} keyframes each, {time.perf_counter() - t0:.1f} s)"
    )
    return 0


# ----------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args: argparse.Namespace) -> int:
    from keyframe_lfd.experiments import prepare_skill
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim.evaluate import evaluate

    # the demonstration file is read (and checked) before the simulation starts
    setup = prepare_skill(args.skill, demos_path=args.demos, seed=args.seed)
    _check_demo_skill(args.demos, setup.demos, args.skill)
    env = make_env(args.skill, **_conditions(args).env())
    ev = evaluate(env, setup.action_model, setup.goal_model, n=args.n, rng=args.seed)
    result = {
        "oracle_success_rate": ev.oracle_success_rate,
        "goal_acceptance_rate": ev.goal_acceptance_rate,
        "agreement": ev.agreement,
        "n": ev.n,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.skill}: {ev.n} executions of the action model learned from {args.demos}")
        print(f"  oracle success rate      {100 * ev.oracle_success_rate:5.1f}%")
        print(f"  goal-model acceptance     {100 * ev.goal_acceptance_rate:5.1f}%")
        print(f"  agreement                {100 * ev.agreement:5.1f}%")
    return 0


# ------------------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    from keyframe_lfd.experiments import prepare_skill
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.sim import make_env

    goal = None
    if args.model is not None:
        action = _load_model(ActionModel, args.model)
    else:  # the demonstration file is read (and checked) before the simulation starts
        setup = prepare_skill(args.skill, demos_path=args.demos, seed=args.seed)
        _check_demo_skill(args.demos, setup.demos, args.skill)
        action, goal = setup.action_model, setup.goal_model
    env = make_env(args.skill, **_conditions(args).env())
    recorder = _open_recorder(args.rerun, f"render {args.skill} seed {args.seed}")
    if recorder is False:
        return 2
    rng = np.random.default_rng(args.seed)
    keyframes = action.mean_keyframes() if args.mean else action.sample(1.0, rng)
    run_env = env if recorder is None else _recording_env(env, recorder)
    try:
        pose = run_env.reset(rng)
        keyframes_robot = action.to_robot_frame(keyframes, pose)
        ex = _write_video(run_env, keyframes_robot, args.out, fps=args.fps)
        if recorder is not None and goal is not None:
            g, ll = goal.monitor(ex.observations, ex.hidden, return_log_likelihood=True)
            recorder.log_verdict(g, ll, None if args.mean else 1.0)
    finally:
        if recorder is not None:
            recorder.close()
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


def _write_video(env: Any, keyframes_robot: Any, path: Path, fps: float = 10.0) -> Any:
    """Execute keyframes and save the side + overhead (segment drawn) video; the Execution."""
    from keyframe_lfd.sim.video import render_execution, save_video

    frames, ex = render_execution(env, keyframes_robot, fps=fps)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_video(frames, path, fps=fps)
    return ex


# ------------------------------------------------------------------------------------ improve
def _episode_line(rec: dict[str, Any]) -> str:
    def pct(x: float | None) -> str:
        return "    -" if x is None else f"{100 * x:4.0f}%"

    lam = rec.get("mean_lambda")
    return (
        f"{rec['episode']:>7d} {pct(rec['goal_acceptance_rate'])} "
        f"{pct(rec['oracle_success_rate'])} "
        f"{pct(rec.get('sample_acceptance_rate'))} {'    -' if lam is None else f'{lam:5.2f}'} "
        f"{rec['coverage']:10.3e} {rec['accepted_samples']:>7d} {rec['n_states']:>6d} "
        f"{'yes' if rec['forgotten'] else 'no':>9s}"
    )


HEADER = (
    "episode  goal oracle  samp lambda   coverage samples states forgotten\n"
    "            (evaluation)    (episode's samples)"
)


#: ``improve`` options that set a field of ImproveConfig: option dest -> field.
_CONFIG_OPTIONS = {
    "episodes": "n_episodes",
    "iterations": "n_iterations",
    "alpha": "alpha",
    "h": "h",
    "window": "window",
    "k": "k",
    "n_eval": "n_eval",
    "stop_at": "stop_acceptance_rate",
    "max_redraws": "max_redraws",
    "tol_per_observation": "tol_per_observation",
}


def _given_config(args: argparse.Namespace) -> dict[str, Any]:
    """The ImproveConfig fields the user set on the command line (options left out are None)."""
    given = {
        f: getattr(args, a) for a, f in _CONFIG_OPTIONS.items() if getattr(args, a) is not None
    }
    if args.non_adaptive:
        given["adaptive"] = False
    if args.use_failures:
        given["use_failures"] = True
    return given


def cmd_improve(args: argparse.Namespace) -> int:
    import dataclasses

    from tqdm import tqdm

    from keyframe_lfd.experiments import Conditions, prepare_skill, seed_streams
    from keyframe_lfd.improve import ImproveConfig, RunStore, self_improve
    from keyframe_lfd.io import read_json
    from keyframe_lfd.models import ActionModel, GoalModel
    from keyframe_lfd.plots import plot_run
    from keyframe_lfd.report import write_report
    from keyframe_lfd.sim import make_env

    skill, kind = args.skill or "close-box", args.kind or "bad"
    out = args.out or Path("runs") / f"{skill}-{kind}-seed{args.seed}"
    has_run = (out / "state.json").exists()
    if args.resume and not has_run:
        raise ValueError(f"--resume: no run to resume in {out} (no state.json)")
    if has_run and not args.resume:
        summary = out / "summary.json"
        if summary.exists() and read_json(summary).get("done"):
            raise ValueError(f"{out} holds a finished run; choose another --out")
        raise ValueError(f"{out} holds an unfinished run; add --resume to continue it")
    given = _given_config(args)
    if args.resume:
        saved = _saved_run(out)
        for name, value in (("skill", args.skill), ("kind", args.kind)):
            if value is not None and value != saved[name]:
                raise ValueError(f"--{name} {value}: the run in {out} is {saved[name]!r}")
        skill, kind, seed = saved["skill"], saved["kind"], saved["seed"]
        conditions = Conditions(**saved.get("conditions", {}))
        config = ImproveConfig(**saved["improve"])
        resume_config = dataclasses.replace(config, **given) if given else None
        goal = _load_model(GoalModel, out / "models" / "goal.json")
        action = _load_model(ActionModel, out / "models" / "action_initial.json")
        # the saved state and log are checked (and the log cut back) before the simulation
        # starts; self_improve does it again, which changes nothing
        RunStore(out).resume(resume_config)
        user_demos = None  # restored from the saved state
        env = make_env(skill, **conditions.env())
        print(f"resuming the run in {out}")
    else:
        config = ImproveConfig(**given)
        conditions = _conditions(args)
        src = args.demos or f"{args.n_demos} {kind} demonstrations of the scripted teacher"
        # a demonstration file is read (and checked) before the simulation starts
        env = None if args.demos else make_env(skill, **conditions.env())
        print(f"learning the action and goal models from {src} ...")
        setup = prepare_skill(
            skill,
            kind,
            args.n_demos,
            args.seed,
            env=env,
            demos_path=args.demos,
            threshold=args.threshold,
            teacher_scale=conditions.teacher_scale,
            tol_per_observation=config.tol_per_observation,
        )
        _check_demo_skill(args.demos, setup.demos, skill)
        env = env or make_env(skill, **conditions.env())
        goal, action, user_demos = setup.goal_model, setup.action_model, setup.action_demos
        seed, resume_config = args.seed, None
        print(
            f"action model: {action.n_states} states; goal model: {goal.hmm.n_states} states, "
            f"threshold tau_s = {goal.threshold:.1f}"
        )
    recorder = _open_recorder(args.rerun, f"improve {out.name}")
    if recorder is False:
        return 2
    total = config.n_episodes * config.n_iterations
    bar = tqdm(
        total=total,
        desc="iterations",
        unit="it",
        leave=False,
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
    )
    print(HEADER)

    def progress(kind: str, rec: dict[str, Any]) -> None:
        if kind == "iteration":
            bar.n = (rec["episode"] - 1) * config.n_iterations + rec["iteration"]
            bar.set_postfix(lam=f"{rec['lambda']:.2f}", g=rec["g"])
            bar.refresh()
        else:
            bar.write(_episode_line(rec))
        if recorder is not None:
            recorder.progress(kind, rec)

    resuming = bool(args.resume)
    try:
        result = self_improve(
            goal,
            action,
            user_demos,
            env if recorder is None else _recording_env(env, recorder),
            resume_config if resuming else config,
            rng=seed_streams(seed)[1],  # the same run as seed `seed` of an experiment
            out_dir=out,
            resume=resuming,
            progress=progress,
            metadata={
                "skill": skill,
                "kind": kind,
                "seed": seed,
                "demos": str(args.demos) if args.demos else f"teacher:{kind}",
                "conditions": dataclasses.asdict(conditions),
            },
        )
    finally:
        if recorder is not None:  # an interrupted run keeps what it recorded
            recorder.close()
    bar.close()
    written = plot_run(out)
    if not args.no_video:
        written += _before_after_video(env, out, result.action_model, seed)
    written.append(write_report(out))
    first = result.episodes[0]
    last = result.episodes[-1]
    reached = next(
        (
            e.episode
            for e in result.episodes[1:]
            if (
                e.oracle_success_rate
                if e.oracle_success_rate is not None
                else e.goal_acceptance_rate
            )
            >= 0.8
        ),
        None,
    )
    print(
        f"\n{skill}: oracle success {_pct(first.oracle_success_rate)} -> "
        f"{_pct(last.oracle_success_rate)} (goal model {_pct(first.goal_acceptance_rate)} -> "
        f"{_pct(last.goal_acceptance_rate)}); first >= 80% at episode "
        f"{reached if reached is not None else 'never'}"
    )
    print(
        f"results in {out}/: summary.json, log.jsonl, models/, "
        + ", ".join(p.name for p in written)
    )
    if recorder is not None:
        print(f"Rerun recording: {recorder.path}")
    return 0


def _saved_run(out: Path) -> dict[str, Any]:
    """The ``config.json`` of the run in ``out``, checked for what ``--resume`` reads."""
    from keyframe_lfd.io import read_json

    path = out / "config.json"
    if not path.is_file():
        raise ValueError(f"--resume: {out} has a state.json but no config.json")
    saved = read_json(path)
    if not isinstance(saved, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(saved).__name__}")
    for name, want in (("skill", str), ("kind", str), ("seed", int), ("improve", dict)):
        if not isinstance(saved.get(name), want):
            got = "none" if name not in saved else repr(saved[name])
            raise ValueError(f"{path}: expected {name} of type {want.__name__}, got {got}")
    return saved


def _load_model(cls: Any, path: Path) -> Any:
    """``cls.load(path)`` with a file that is not such a model reported as bad input."""
    try:
        return cls.load(path)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(path) in str(exc):
            raise  # read_json's: it names the file
        what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{path}: expected a saved {cls.__name__}, got {what}") from None


def _check_demo_skill(path: Path | None, demos: list[Any], skill: str) -> None:
    """A demonstration file must hold demonstrations of the skill it is used for."""
    if path is None:
        return
    if not demos:
        raise ValueError(f"{path}: expected demonstrations, got none")
    other = sorted({d.skill for d in demos} - {skill})
    if other:
        raise ValueError(f"{path}: expected demonstrations of {skill}, got {', '.join(other)}")


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _before_after_video(env: Any, out: Path, final: Any, seed: int) -> list[Path]:
    """Execute the initial and the final model's mean keyframes at one object pose; save GIFs."""
    import numpy as np

    from keyframe_lfd.models import ActionModel

    written = []
    initial = ActionModel.load(out / "models" / "action_initial.json")
    for name, model in (("before", initial), ("after", final)):
        rng = np.random.default_rng(seed + 10_000)  # the same object pose for both
        pose = env.reset(rng)
        path = out / f"{name}.gif"
        _write_video(env, model.to_robot_frame(model.mean_keyframes(), pose), path)
        written.append(path)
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

    overrides = {}
    for name in ("n_episodes", "n_iterations", "n_eval", "tol_per_observation"):
        v = getattr(args, name)
        if v is not None:
            overrides[name] = v
    out = args.out or Path("runs") / "experiments" / args.name
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    extra: dict[str, Any] = {}
    if args.clipped is not None:
        if args.name != "baselines":
            raise ValueError("--clipped is an option of the baselines experiment")
        extra["clipped"] = [] if args.clipped == "none" else args.clipped.split(",")
    summary = run_experiment(
        args.name,
        out,
        seeds=seeds,
        workers=args.workers,
        ray_address=args.ray,
        only=args.only,
        conditions=_parse_conditions(args.conditions),
        **extra,
        **overrides,
    )
    print((out / "report.md").read_text())
    n_err = len(summary.get("errors", []))
    if n_err:
        print(f"{n_err} run(s) failed; see {out}/summary.json", file=sys.stderr)
    return 1 if n_err else 0


def _parse_conditions(text: str | None) -> dict[str, Any] | None:
    """``"robot=stiff,teacher_scale=2"`` -> ``{"robot": "stiff", "teacher_scale": 2.0}``."""
    if not text:
        return None
    out: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--conditions: expected KEY=VALUE items, got {item!r}")
        key = key.strip()
        if key == "teacher_scale":
            out[key] = float(value)
        elif key in ("self_filter", "perceived_frame"):
            if value not in ("true", "false"):
                raise ValueError(f"--conditions: {key} must be true or false, got {value!r}")
            out[key] = value == "true"
        else:
            out[key] = value
    return out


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
    from keyframe_lfd.experiments import EXPERIMENTS
    from keyframe_lfd.improve import ImproveConfig
    from keyframe_lfd.sim.skills import SKILLS

    skills = tuple(SKILLS)
    kinds = "; ".join(f"{name}: {', '.join(s.kinds)}" for name, s in SKILLS.items())
    dflt = ImproveConfig()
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

    d = sub.add_parser("demo", help="record scripted keyframe demonstrations to an HDF5 file")
    d.add_argument("--skill", choices=skills, required=True)
    d.add_argument(
        "--kind",
        default="good",
        help="kind of demonstrations, per skill: " + kinds + " (default: good)",
    )
    d.add_argument("-n", type=_positive_int, default=10, help="demonstrations (default: 10)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    d.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    _add_conditions(d)
    d.set_defaults(func=cmd_demo)

    e = sub.add_parser(
        "evaluate", help="learn models from a demonstration file and measure their success"
    )
    e.add_argument("--skill", choices=skills, required=True)
    e.add_argument("--demos", type=_existing_file, required=True, help="HDF5 demonstrations")
    e.add_argument("-n", type=_positive_int, default=20, help="executions (default: 20)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--json", action="store_true", help="print one JSON object")
    _add_conditions(e)
    e.set_defaults(func=cmd_evaluate)

    r = sub.add_parser("render", help="write a GIF/MP4 of one execution (side + overhead view)")
    r.add_argument("--skill", choices=skills, required=True)
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--demos", type=_existing_file, help="learn the action model from these")
    src.add_argument("--model", type=_existing_file, help="an action model JSON (from a run)")
    r.add_argument(
        "--mean",
        action="store_true",
        help="execute the mean keyframes (optimalPath) instead of a sample",
    )
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--fps", type=_positive_float, default=15.0)
    r.add_argument("--out", type=Path, required=True, help=".gif or .mp4")
    r.add_argument("--rerun", type=Path, metavar="FILE.rrd", help=_RERUN_HELP)
    _add_conditions(r)
    r.set_defaults(func=cmd_render)

    i = sub.add_parser(
        "improve",
        help="self-improvement (Algorithm 1) in simulation",
        description=(
            "Run Algorithm 1: sample from the action model with the adaptive step size (Eq. 1), "
            "execute, let the goal model judge, keep what it accepts, relearn after every episode. "
            "Without --demos the scripted teacher demonstrates (bad kind). Prints one line per "
            "episode; writes the log, models, plots and a before/after video to --out."
        ),
    )
    i.add_argument("--skill", choices=skills, default=None, help="the skill (default: close-box)")
    i.add_argument("--demos", type=_existing_file, help="your own demonstrations (HDF5)")
    i.add_argument(
        "--kind",
        default=None,
        help="teacher demonstrations when no --demos: " + kinds + " (default: bad)",
    )
    i.add_argument("--n-demos", type=_positive_int, default=10)
    i.add_argument("--episodes", type=_positive_int, help=f"n_e (default: {dflt.n_episodes})")
    i.add_argument("--iterations", type=_positive_int, help=f"n_r (default: {dflt.n_iterations})")
    i.add_argument(
        "--non-adaptive", action="store_true", default=None, help="sample with lambda = 1"
    )
    i.add_argument(
        "--alpha", type=_non_negative_float, help=f"Eq. 1 maximum step (default {dflt.alpha})"
    )
    i.add_argument("--h", type=_positive_float, help=f"Eq. 1 width (default {dflt.h})")
    i.add_argument("--window", type=_positive_int, help=f"w (default: {dflt.window})")
    i.add_argument(
        "--k",
        type=_positive_int,
        help=f"accepted samples before the user data is forgotten (default: {dflt.k})",
    )
    i.add_argument(
        "--n-eval",
        type=_non_negative_int,
        help=f"evaluation executions after each episode (default: {dflt.n_eval})",
    )
    i.add_argument(
        "--tol-per-observation",
        type=_positive_float,
        metavar="NATS",
        help="Baum-Welch convergence per observation, for many or long demonstrations (e.g. "
        "1e-4: learning then grows about linearly with the data); default: an absolute "
        "tolerance",
    )
    i.add_argument(
        "--use-failures",
        action="store_true",
        default=None,
        help="steer sampling away from the failed samples (the paper's future work; see "
        "keyframe_lfd.improve, 'Learning from failures'); default: the paper's Algorithm 1",
    )
    i.add_argument(
        "--max-redraws",
        type=_non_negative_int,
        help=f"with --use-failures: redraws of a rejected sample (default: {dflt.max_redraws})",
    )
    i.add_argument(
        "--stop-at",
        type=_fraction,
        help="stop once the goal model accepts this fraction of an episode's evaluation",
    )
    i.add_argument(
        "--threshold",
        type=_finite_float,
        default=None,
        help="explicit goal threshold tau_s (default: calibrated from the demos)",
    )
    _add_conditions(i)
    i.add_argument("--seed", type=int, default=0)
    i.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: runs/<skill>-<kind>-seed<seed>)",
    )
    i.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out (its skill, kind, seed and settings; "
        "a setting given here must match)",
    )
    i.add_argument("--no-video", action="store_true", help="skip the before/after GIFs")
    i.add_argument(
        "--rerun",
        type=Path,
        metavar="FILE.rrd",
        help=_RERUN_HELP + "; each iteration's verdict and lambda on a timeline (a resumed run "
        "records what it runs from there)",
    )
    i.set_defaults(func=cmd_improve)

    pl = sub.add_parser("plot", help="redraw the figures of a run folder")
    pl.add_argument("run", type=Path)
    pl.set_defaults(func=cmd_plot)

    x = sub.add_parser("experiment", help="reproduce one of the paper's experiments over seeds")
    x.add_argument("name", choices=tuple(EXPERIMENTS))
    x.add_argument("--seeds", type=_positive_int, default=5, help="number of seeds (default 5)")
    x.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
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
    x.add_argument(
        "--episodes",
        dest="n_episodes",
        type=_positive_int,
        default=None,
        help="override n_e (e.g. for a quick look)",
    )
    x.add_argument("--iterations", dest="n_iterations", type=_positive_int, default=None)
    x.add_argument("--n-eval", dest="n_eval", type=_non_negative_int, default=None)
    x.add_argument(
        "--tol-per-observation",
        dest="tol_per_observation",
        type=_positive_float,
        default=None,
        metavar="NATS",
        help="Baum-Welch convergence per observation for every model the runs learn (e.g. "
        "1e-4); default: the absolute tolerance the published results use",
    )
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
        "teacher_scale=2 (keys: robot, self_filter, perceived_frame, teacher_scale)",
    )
    x.add_argument(
        "--clipped",
        default=None,
        metavar="METHODS",
        help="baselines: the black-box methods that also run with the clipped log-likelihood "
        "reward, comma-separated (cma-es, pi-bb, power), or 'none' (default: cma-es)",
    )
    x.set_defaults(func=cmd_experiment)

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

    rp = sub.add_parser(
        "report",
        help="write a self-contained report.html of a run or an experiment folder",
        description=(
            "Write DIR/report.html: one file with the figures and before/after videos inline, "
            "the per-episode table, the recognition confusion table, the paper's values beside "
            "ours and, for a run, every iteration's sample, verdict, oracle and lambda in a "
            "table that can be filtered. Nothing in it is fetched."
        ),
    )
    rp.add_argument("dir", type=Path, help="a run folder or an experiment folder")
    rp.set_defaults(func=cmd_report)
    return p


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
