"""Tests of the keyframe-lfd command: help, input errors, resume, and a short run in simulation.

Every error of bad input is one line on stderr, ``error: ...``, and exit status 2. The improve
runs here (but the last) execute in the cheap fake environment of ``test_improve.py``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from keyframe_lfd import dataset as ds
from keyframe_lfd import run
from keyframe_lfd.cli import build_parser, main
from keyframe_lfd.cli.improve import _episode_line
from keyframe_lfd.models import ActionModel, GoalModel
from keyframe_lfd.run import Setup
from test_dataset import make_demo
from test_improve import Crash, PushEnv, WriteFaults, demo


def one_error_line(capsys) -> str:
    """The one line the command printed on stderr (and nothing else), without ``error: ``."""
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0][len("error: ") :]


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("demo", "evaluate", "render", "improve", "plot", "experiment"):
        assert cmd in out


@pytest.mark.parametrize("cmd", ["demo", "evaluate", "render", "improve", "plot", "experiment"])
def test_each_command_has_help(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main([cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: keyframe-lfd " + cmd in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["improve", "--alpha", "-1"], "argument --alpha: expected a finite number >= 0, got -1"),
        (["improve", "--alpha", "inf"], "argument --alpha: expected a finite number >= 0, got inf"),
        (["improve", "--h", "0"], "argument --h: expected a finite number > 0, got 0"),
        (["improve", "--episodes", "0"], "argument --episodes: expected a positive integer, got 0"),
        (
            ["improve", "--episodes", "x"],
            "argument --episodes: expected a positive integer, got 'x'",
        ),
        (["improve", "--n-eval", "-1"], "argument --n-eval: expected an integer >= 0, got -1"),
        (["improve", "--stop-at", "2"], "argument --stop-at: expected a number in [0, 1], got 2"),
        (["experiment", "fig7", "--n-eval", "-1"], "argument --n-eval: expected an integer >= 0"),
        (
            ["evaluate", "--skill", "pour", "--demos", "/a.h5"],
            "argument --demos: no such file: /a.h5",
        ),
        (["demo", "--skill", "juggle", "--out", "x.h5"], "argument --skill: expected skill in"),
        (["improve", "--no-such-option"], "unrecognized arguments: --no-such-option"),
    ],
)
def test_bad_arguments_are_explained_in_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    line = one_error_line(capsys)
    assert line.startswith(message), line
    # the parser that knows the option points to its help (unknown options: the top level's)
    prog = "keyframe-lfd" if "unrecognized" in message else f"keyframe-lfd {argv[0]}"
    assert line.endswith(f"(see {prog} --help)")


def test_unfinished_run_needs_resume(tmp_path, capsys):
    (tmp_path / "state.json").write_text("{}")
    assert main(["improve", "--out", str(tmp_path)]) == 2
    assert (
        one_error_line(capsys) == f"{tmp_path} holds an unfinished run; add --resume to continue it"
    )


def test_resume_needs_a_run(tmp_path, capsys):
    assert main(["improve", "--out", str(tmp_path), "--resume"]) == 2
    assert one_error_line(capsys) == f"--resume: no run to resume in {tmp_path} (no state.json)"
    assert list(tmp_path.iterdir()) == []  # nothing was started


# ----------------------------------------------------------------------- bad demonstration files
def bad_file(tmp_path: Path, how: str) -> Path:
    path = tmp_path / f"{how}.h5"
    if how == "not-hdf5":
        path.write_text("demonstrations, honestly\n")
        return path
    ds.save(path, [make_demo(np.random.default_rng(0))])
    with h5py.File(path, "r+") as f:
        if how == "no-skill":
            del f.attrs["skill"]
        elif how == "wrong-shape":
            del f["demos/000000/action_keyframes"]
            f["demos/000000/action_keyframes"] = np.zeros((4, 6))
        elif how == "nan-keyframes":
            f["demos/000000/action_keyframes"][1, 2] = np.nan
    return path


@pytest.mark.parametrize(
    "how, message",
    [
        ("not-hdf5", "{path}: expected a keyframe_lfd HDF5 dataset, got "),
        ("no-skill", "{path}: expected the attribute 'skill' of /, got none"),
        (
            "wrong-shape",
            "{path}: demo 0 (/demos/000000) action_keyframes: expected shape (n, 7), got (4, 6)",
        ),
        (
            "nan-keyframes",
            "{path}: demo 0 (/demos/000000) action_keyframes: expected finite values, got NaN",
        ),
    ],
)
@pytest.mark.parametrize("command", ["evaluate", "improve", "render"])
def test_a_bad_demonstration_file_is_one_line_naming_it(command, how, message, tmp_path, capsys):
    path = bad_file(tmp_path, how)
    argv = [command, "--skill", "close-box", "--demos", str(path)]
    argv += {
        "evaluate": [],
        "improve": ["--out", str(tmp_path / "run")],
        "render": ["--out", "x.gif"],
    }[command]
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert line.startswith(message.format(path=path)), line
    assert not (tmp_path / "run").exists()


def test_demonstrations_of_another_skill_are_refused(tmp_path, capsys):
    rng = np.random.default_rng(0)
    path = ds.save(tmp_path / "clb.h5", [make_demo(rng) for _ in range(3)])
    assert main(["evaluate", "--skill", "pour", "--demos", str(path)]) == 2
    assert one_error_line(capsys) == f"{path}: expected demonstrations of pour, got close-box"


# ------------------------------------------------------- improve and --resume, in a fake world
IMPROVE = ["improve", "--episodes", "2", "--iterations", "3", "--n-eval", "2", "--window", "4"]
IMPROVE += ["--k", "2", "--seed", "3", "--no-video"]


def fake_setup(*args, **kwargs) -> Setup:
    """What prepare_skill gives for the fake world of test_improve (its push skill)."""
    rng = np.random.default_rng(0)
    good = []
    for _ in range(10):
        q = 0.1 * rng.standard_normal((2, 3))
        q[-1] += 1.0
        good.append(q)
    goal = GoalModel.learn(good, random_state=0, n_restarts=3)
    demos = [demo(rng, push_x=0.02) for _ in range(10)]
    action = ActionModel.learn(demos, random_state=0, n_restarts=2)
    return Setup("close-box", "bad", demos, good, action, goal)


def use_fake_world(monkeypatch) -> None:
    """The command with the fake environment and teacher; no plots or report."""
    import keyframe_lfd.plots
    import keyframe_lfd.report
    import keyframe_lfd.sim

    monkeypatch.setattr(keyframe_lfd.sim, "make_env", lambda skill, **kw: PushEnv())
    monkeypatch.setattr(run, "prepare_skill", fake_setup)
    monkeypatch.setattr(keyframe_lfd.plots, "plot_run", lambda out: [])
    monkeypatch.setattr(keyframe_lfd.report, "write_report", lambda out: Path(out) / "report.html")


@pytest.fixture()
def fake_world(monkeypatch):
    use_fake_world(monkeypatch)


def files(folder: Path) -> dict[str, bytes]:
    """Every file's bytes; the summary without its wall time (the one value that may differ)."""
    out = {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    if "summary.json" in out:
        summary = json.loads(out["summary.json"])
        summary.pop("wall_time_s", None)
        out["summary.json"] = json.dumps(summary).encode()
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted run of the command, and the same run killed at its 20th write."""
    root = tmp_path_factory.mktemp("runs")
    with pytest.MonkeyPatch.context() as m:
        use_fake_world(m)
        assert main([*IMPROVE, "--out", str(root / "reference")]) == 0
        WriteFaults(m, crash_at=20, mode="torn")
        with pytest.raises(Crash):
            main([*IMPROVE, "--out", str(root / "crashed")])
    return root


@pytest.fixture()
def crashed(runs, tmp_path):
    """A private copy of the crashed run's folder."""
    return Path(shutil.copytree(runs / "crashed", tmp_path / "crashed"))


def test_resume_ends_the_crashed_run_as_the_uninterrupted_one(fake_world, runs, crashed, capsys):
    assert not json.loads((crashed / "summary.json").read_text())["done"]
    assert main(["improve", "--out", str(crashed), "--resume", "--no-video"]) == 0
    assert f"resuming the run in {crashed}" in capsys.readouterr().out
    assert files(crashed) == files(runs / "reference")
    # the finished run is not started again
    assert main([*IMPROVE, "--out", str(crashed)]) == 2
    assert one_error_line(capsys) == f"{crashed} holds a finished run; choose another --out"


def corrupt(folder: Path, how: str) -> None:
    if how == "state-not-json":
        (folder / "state.json").write_text('{"config": {"n_episodes": 2,')
    elif how == "state-not-a-state":
        (folder / "state.json").write_text('{"config": {}}')
    elif how == "log-not-json":
        lines = (folder / "log.jsonl").read_text().splitlines(keepends=True)
        lines[2] = lines[2][:40] + "\n"
        (folder / "log.jsonl").write_text("".join(lines))
    elif how == "log-short":
        lines = (folder / "log.jsonl").read_text().splitlines(keepends=True)
        (folder / "log.jsonl").write_text("".join(lines[:3]))
    elif how == "config-not-a-run":
        (folder / "config.json").write_text('{"improve": {}}')
    elif how == "goal-not-a-model":
        (folder / "models" / "goal.json").write_text('{"hmm": {}}')
    elif how in ("config-another-version", "state-another-version"):  # a later release's run
        path = folder / f"{how.split('-')[0]}.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "format_version": 2}))


@pytest.mark.parametrize(
    "how, message",
    [
        (
            "state-not-json",
            "{run}/state.json: expected JSON, got invalid JSON at column 29 (Expecting "
            "property name enclosed in double quotes)",
        ),
        ("state-not-a-state", "{run}/state.json: expected the state of a run, got field 'rng'"),
        (
            "log-not-json",
            "{run}/log.jsonl: line 3: expected one JSON record, got invalid JSON at column 41",
        ),
        ("log-short", "{run}/log.jsonl: expected at least {n} complete lines, got 3"),
        ("config-not-a-run", "{run}/config.json: expected skill of type str, got none"),
        ("goal-not-a-model", "{run}/models/goal.json: expected a saved GoalModel, got"),
        (
            "config-another-version",
            "{run}/config.json: expected a run folder of format_version 1 (what this "
            "keyframe_lfd reads and writes), got format_version 2",
        ),
        (
            "state-another-version",
            "{run}/state.json: expected a run folder of format_version 1",
        ),
    ],
)
def test_resume_of_a_corrupt_run_folder_is_one_line_naming_the_file(
    fake_world, crashed, how, message, capsys
):
    n_lines = json.loads((crashed / "state.json").read_text())["n_log_lines"]
    corrupt(crashed, how)
    before = files(crashed)
    assert main(["improve", "--out", str(crashed), "--resume"]) == 2
    line = one_error_line(capsys)
    assert line.startswith(message.format(run=crashed, n=n_lines)), line
    assert files(crashed) == before  # a refused resume changes nothing


def test_a_run_folder_from_before_the_format_version_resumes_as_version_1(
    fake_world, runs, crashed, capsys
):
    for name in ("config.json", "state.json"):  # what every folder written before it holds
        d = json.loads((crashed / name).read_text())
        assert d.pop("format_version") == 1
        (crashed / name).write_text(json.dumps(d))
    assert main(["improve", "--out", str(crashed), "--resume", "--no-video"]) == 0
    got, reference = files(crashed), files(runs / "reference")
    for name in ("log.jsonl", "summary.json", "models/action_final.json"):
        assert got[name] == reference[name], name


def test_resume_with_other_settings_is_refused(fake_world, crashed, capsys):
    before = files(crashed)
    assert main(["improve", "--out", str(crashed), "--resume", "--episodes", "5"]) == 2
    assert one_error_line(capsys) == (
        f"resume: the run in {crashed} was started with n_episodes=2 (not 5)"
    )
    assert main(["improve", "--out", str(crashed), "--resume", "--skill", "pour"]) == 2
    assert one_error_line(capsys) == f"--skill pour: the run in {crashed} is 'close-box'"
    assert files(crashed) == before


def test_defaults_are_the_papers_robot_parameters():
    from keyframe_lfd.cli.improve import _given_config
    from keyframe_lfd.improve import ImproveConfig

    args = build_parser().parse_args(["improve"])
    config = ImproveConfig(**_given_config(args))  # what a fresh run is started with
    assert (config.alpha, config.h, config.window, config.k) == (0.5, 1.75, 10, 10)
    assert (config.n_episodes, config.n_iterations, config.adaptive) == (10, 5, True)
    given = _given_config(build_parser().parse_args(["improve", "--alpha", "1", "--non-adaptive"]))
    assert given == {"alpha": 1.0, "adaptive": False}
    assert not config.use_failures  # the paper's Algorithm 1 unless asked
    argv = ["improve", "--use-failures", "--max-redraws", "3"]
    assert _given_config(build_parser().parse_args(argv)) == {
        "use_failures": True,
        "max_redraws": 3,
    }


@pytest.mark.slow
def test_short_improve_run_in_simulation(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "improve",
        "--skill",
        "close-box",
        "--episodes",
        "2",
        "--iterations",
        "2",
        "--n-eval",
        "2",
        "--out",
        str(out),
        "--seed",
        "3",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["n_episodes"] == 2 and summary["skill"] == "close-box"
    assert (summary["seed"], summary["kind"], summary["done"]) == (3, "bad", True)
    assert [e["episode"] for e in summary["episodes"]] == [1, 2]
    # each episode's rates are those of its two evaluations in the log, and printed as such
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    episodes = [r for r in log if r["type"] == "episode"]
    assert [r["episode"] for r in episodes] == [0, 1, 2]
    assert summary["initial"]["episode"] == 0
    for rec, e in zip(episodes, [summary["initial"], *summary["episodes"]], strict=True):
        assert {k: v for k, v in rec.items() if k not in ("type", "evaluation")} == e
        assert e["oracle_success_rate"] == np.mean([a["oracle"] for a in rec["evaluation"]])
        assert e["goal_acceptance_rate"] == np.mean([a["g"] for a in rec["evaluation"]])
        assert _episode_line(e) in printed
    iterations = [r for r in log if r["type"] == "iteration"]
    assert [(r["episode"], r["iteration"]) for r in iterations] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    last = summary["episodes"][-1]["oracle_success_rate"]
    first = summary["initial"]["oracle_success_rate"]
    assert f"oracle success {100 * first:.0f}% -> {100 * last:.0f}%" in printed
    for name, magic in (("success.png", b"\x89PNG"), ("coverage.png", b"\x89PNG")):
        assert (out / name).read_bytes()[:4] == magic, name
    for name in ("before.gif", "after.gif"):
        assert (out / name).read_bytes()[:6] == b"GIF89a", name
    assert "<html" in (out / "report.html").read_text()[:500].lower()
    assert GoalModel.load(out / "models" / "goal.json").threshold == pytest.approx(
        float(printed.split("threshold tau_s = ")[1].split()[0]), abs=0.05
    )
    final = ActionModel.load(out / "models" / "action_final.json")
    assert final.n_states == summary["episodes"][-1]["n_states"]
    # a finished run is not silently overwritten
    capsys.readouterr()
    assert main(argv) == 2
    assert one_error_line(capsys) == f"{out} holds a finished run; choose another --out"


def test_clipped_is_an_option_of_the_baselines_experiment(tmp_path, capsys):
    argv = ["experiment", "fig7", "--clipped", "cma-es", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert one_error_line(capsys).startswith("--clipped is an option of the baselines experiment")
    args = build_parser().parse_args(["experiment", "baselines", "--clipped", "pi-bb,power"])
    assert args.name == "baselines" and args.clipped == "pi-bb,power"


def test_metaworld_settings_are_an_option_of_the_metaworld_experiment(tmp_path, capsys):
    argv = ["experiment", "fig7", "--metaworld", "frame_rule=contact", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert one_error_line(capsys).startswith("--metaworld is an option of the metaworld")
    argv = ["experiment", "metaworld", "--metaworld", "frame_rule=near", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "frame_rule: expected one of" in one_error_line(capsys)
    assert not any(tmp_path.iterdir())  # refused before anything is written


def test_experiment_takes_algorithm_1s_settings_but_fig7_its_own(tmp_path, capsys):
    """--alpha, --h, --window and --k change every run of an experiment; fig7 varies alpha and
    window itself, so there they are refused rather than lost, as --tol-per-observation is where
    searches run beside Algorithm 1 (baselines, metaworld)."""
    args = build_parser().parse_args(["experiment", "metaworld", "--k", "5", "--alpha", "1"])
    assert (args.k, args.alpha, args.window, args.h) == (5, 1.0, None, None)
    for flag in ("--alpha", "--window"):
        argv = ["experiment", "fig7", flag, "1", "--out", str(tmp_path / "x")]
        assert main(argv) == 2
        assert one_error_line(capsys).startswith(f"{flag[2:]}: fig7 varies alpha and window")
    assert not (tmp_path / "x").exists()
    # the searches beside Algorithm 1 learn their initial models with the default convergence
    for name in ("baselines", "metaworld"):
        argv = ["experiment", name, "--tol-per-observation", "1e-3", "--out", str(tmp_path / "x")]
        assert main(argv) == 2
        assert one_error_line(capsys).startswith(
            "tol_per_observation: an option of the Algorithm 1 experiments"
        )
    assert not (tmp_path / "x").exists()


def test_experiment_evaluation_is_an_override_the_searches_refuse_for_samples(tmp_path, capsys):
    """--evaluation changes every run (the headline benchmark compares the samples alone with
    code from before the mean path was evaluated); a search has no samples-only evaluation."""
    args = build_parser().parse_args(["experiment", "fig7", "--evaluation", "sample"])
    assert args.evaluation == "sample"
    for name in ("baselines", "metaworld"):
        argv = ["experiment", name, "--evaluation", "sample", "--out", str(tmp_path / "x")]
        assert main(argv) == 2
        assert one_error_line(capsys).startswith("evaluation: the searches' runs of")
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------------------------ --method
@pytest.mark.parametrize(
    "argv, message",
    [
        (["--method", "power", "--alpha", "1"], "--alpha: options of Algorithm 1, not of"),
        (["--method", "cma-es", "--non-adaptive"], "--non-adaptive: options of Algorithm 1"),
        (["--method", "alg1", "--reward", "clipped"], "--reward is an option of the searches"),
        (["--method", "power", "--use-failures"], "--use-failures is --method failure-aware"),
    ],
)
def test_method_options_that_do_not_fit_are_refused(argv, message, tmp_path, capsys):
    assert main(["improve", *argv, "--out", str(tmp_path / "run")]) == 2
    assert one_error_line(capsys).startswith(message)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("method", ["failure-aware", "pi-bb"])
def test_improve_runs_and_resumes_any_method(method, fake_world, tmp_path, monkeypatch, capsys):
    budget = ["--episodes", "2", "--iterations", "3", "--n-eval", "2", "--seed", "3", "--no-video"]
    base = ["improve", *budget] if method == "pi-bb" else IMPROVE  # a search: the budget only
    argv = [*base, "--method", method, "--out", str(tmp_path / "reference")]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "reference" / "summary.json").read_text())
    assert summary["method"] == method and summary["done"]
    with monkeypatch.context() as m:
        WriteFaults(m, crash_at=12, mode="torn")
        with pytest.raises(Crash):
            main([*argv[:-1], str(tmp_path / "crashed")])
    assert main(["improve", "--out", str(tmp_path / "crashed"), "--resume", "--no-video"]) == 0
    assert files(tmp_path / "crashed") == files(tmp_path / "reference")
    argv = ["improve", "--out", str(tmp_path / "crashed"), "--resume", "--method", "alg1"]
    assert main(argv) == 2
    assert (
        one_error_line(capsys) == f"--method alg1: the run in {tmp_path / 'crashed'} is '{method}'"
    )


@pytest.mark.slow
def test_improve_method_power_is_the_baselines_power_run(tmp_path):
    """``improve --method power --kind bad-robot --robot-conditions --seed N`` is the PoWER run
    of ``experiment baselines`` for seed N (here with a small budget)."""
    from keyframe_lfd.improve import read_log

    budget = ["--episodes", "1", "--iterations", "2", "--n-eval", "1"]
    argv = ["experiment", "baselines", "--seeds", "1", "--seed0", "2", "--workers", "1"]
    argv += ["--only", "^fig8 close-box, power$", "--out", str(tmp_path / "x"), *budget]
    assert main(argv) == 0
    argv = ["improve", "--method", "power", "--skill", "close-box", "--kind", "bad-robot"]
    argv += ["--robot-conditions", "--seed", "2", "--no-video", "--out", str(tmp_path / "i")]
    assert main([*argv, *budget, "--evaluation", "both"]) == 0  # as the experiment's are
    (experiment_run,) = (tmp_path / "x" / "runs").glob("*/seed_002")
    assert read_log(tmp_path / "i") == read_log(experiment_run)
    assert len(read_log(tmp_path / "i")) == 2 + 2  # two rollouts, the start and one update


@pytest.mark.slow
def test_demo_seed_n_writes_the_demonstrations_improve_seed_n_learns_from(tmp_path):
    from keyframe_lfd.run import teacher_demos

    written = {}
    for seed in (5, 6):
        path = tmp_path / f"demos{seed}.h5"
        argv = ["demo", "--skill", "close-box", "--kind", "bad", "-n", "3", "--seed", str(seed)]
        assert main([*argv, "--out", str(path)]) == 0
        written[seed] = [d.action_keyframes for d in ds.load_demos(path)]
        theirs = [d.action_keyframes for d in teacher_demos("close-box", "bad", 3, seed)]
        assert len(written[seed]) == 3
        for a, b in zip(written[seed], theirs, strict=True):
            np.testing.assert_array_equal(a, b)
    assert not np.array_equal(written[5][0], written[6][0])  # another seed, other demonstrations
