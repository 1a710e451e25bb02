"""The options several sub-commands share: argument types that name what they expect, the
robot conditions, the method's settings, the skill and where the models come from (``--demos``,
the teacher's ``--kind`` of a ``--seed``), and ``--rerun``'s recorder."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any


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
_evaluation = _bounded(str, "sample, mean or both", lambda v: v in ("sample", "mean", "both"))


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
        "--evaluation",
        "evaluation",
        _evaluation,
        "how each episode's model is evaluated: sample (samples at lambda 1, the paper's), mean "
        "(its mean path, what a user deploys) or both, --n-eval executions each (a search: "
        "mean or both, its distribution's samples; an experiment's default: both)",
        True,
    ),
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
        "--prior-mean-strength",
        "prior_mean_strength",
        _positive_float,
        "map: kappa, the accepted keyframes the demonstrations' mean is worth",
        True,
    ),
    (
        "--prior-cov-strength",
        "prior_cov_strength",
        _positive_float,
        "map: nu, the accepted keyframes the demonstrations' spread is worth",
        True,
    ),
    (
        "--lambda-doubling",
        "lambda_doubling",
        _positive_int,
        "lambda doubles every this many samples rejected in a row (map: 3; others: Eq. 1 alone)",
        True,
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
_BUDGET = ("n_episodes", "n_iterations", "n_eval", "evaluation")


def _add_settings(p: argparse.ArgumentParser, shared_only: bool = False) -> None:
    from keyframe_lfd.improve import ImproveConfig

    dflt = ImproveConfig()
    for flag, name, kind, text, shared in _SETTINGS:
        if shared or not shared_only:
            default = getattr(dflt, name)
            suffix = "" if default is None or shared_only else f" (default: {default})"
            p.add_argument(flag, dest=name, type=kind, default=None, help=text + suffix)


_RERUN_HELP = (
    "also write a Rerun recording (needs the rerun extra): the overhead RGB-D frames, the "
    "robot-filtered object cloud and its box, the keyframes and the trajectory in 3-D"
)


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
