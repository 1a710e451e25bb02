"""Meta-World's backend on a small fake with Meta-World's interface, and its tasks through the
run layer, the experiment and the command line.

Meta-World itself is not installed for `make test` (it pins its own MuJoCo: `make
check-metaworld` runs the backend on the real tasks). The fake has what the backend uses of a
Meta-World v3 environment -- ``seed``, ``reset``, ``step`` with a 4-D action (mocap displacement
times ``action_scale``, gripper effort), ``data.mocap_pos``, ``dt``, ``max_path_length``,
``curr_path_length``, the 39-D observation, ``info["success"]`` -- and a scripted expert: a
hand that lags its mocap, a gripper that closes over a few steps, a puck that is carried when
grasped and must be brought to a goal. The tests of each module of
:mod:`keyframe_lfd.backends.metaworld` are in ``test_metaworld_<module>.py``; they and
``test_run.py`` take the fake from here (:func:`fake_env`, :func:`use_fake_metaworld`).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from keyframe_lfd.backends import metaworld as mw
from keyframe_lfd.backends.metaworld import env as env_module
from keyframe_lfd.backends.metaworld.env import MetaWorldEnv
from keyframe_lfd.backends.metaworld.settings import MetaWorldConfig

HAND_START = np.array([0.0, 0.6, 0.2])
SAG = np.array([0.0, 0.0, -0.005])  # the hand hangs 5 mm below its mocap at rest
GRASP_Z = 0.03  # the hand is 3 cm above the puck's centre when it holds it


class _Data:
    def __init__(self) -> None:
        self.mocap_pos = np.zeros((1, 3))


class FakeMetaWorld:
    """A pick-and-place task with Meta-World's interface (see the module docstring)."""

    action_scale = 1.0 / 100
    dt = 0.0125
    max_path_length = 500

    def __init__(self) -> None:
        self.data = _Data()
        self.seeded_rand_vec = False
        self._freeze_rand_vec = True
        self.np_random = np.random.default_rng(0)
        self.curr_path_length = 0
        self.seeds: list[int] = []

    def seed(self, seed: int) -> list[int]:
        self.np_random = np.random.default_rng(seed)
        self.seeds.append(seed)
        return [seed]

    def reset(self, seed=None, options=None):
        assert self.seeded_rand_vec and not self._freeze_rand_vec  # a new placement per reset
        self.curr_path_length = 0
        self.obj = np.r_[self.np_random.uniform([-0.1, 0.5], [0.1, 0.6]), 0.02]
        self.obj[2] += 0.05  # dropped into place: it lands in the first steps
        self.goal = np.r_[self.np_random.uniform([-0.1, 0.75], [0.1, 0.85]), 0.1]
        self.data.mocap_pos[0] = HAND_START
        self.hand = HAND_START + SAG
        self.opening = 1.0
        self.held = False
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        obs = np.zeros(39)
        obs[:3], obs[3] = self.hand, self.opening
        obs[4:7], obs[7:11] = self.obj, [1.0, 0.0, 0.0, 0.0]
        obs[36:39] = self.goal
        return obs

    def step(self, action):
        assert len(action) == 4
        if self.curr_path_length >= self.max_path_length:
            raise ValueError("You must reset the env manually once truncate==True")
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        self.data.mocap_pos[0] = self.data.mocap_pos[0] + a[:3] * self.action_scale
        self.hand = self.hand + 0.5 * (self.data.mocap_pos[0] + SAG - self.hand)
        target_opening = 1.0 - 0.7 * (a[3] + 1.0) / 2.0
        self.opening += 0.25 * (target_opening - self.opening)
        near = np.linalg.norm(self.hand - (self.obj + [0, 0, GRASP_Z])) < 0.015
        self.held = self.opening < 0.5 and (self.held or near)
        if self.held:
            self.obj = self.hand - [0, 0, GRASP_Z]
        else:
            self.obj[2] = max(0.02, self.obj[2] - 0.01)
        self.curr_path_length += 1
        success = float(np.linalg.norm(self.obj - self.goal) < 0.03)
        truncated = self.curr_path_length == self.max_path_length
        return self._obs(), 0.0, False, truncated, {"success": success}

    def render(self) -> np.ndarray:
        """A 16 x 16 frame whose brightness is the hand's height (a camera of the fake)."""
        return np.full((16, 16, 3), int(np.clip(self.hand[2], 0, 1) * 255), dtype=np.uint8)


class FakeExpert:
    """Above the puck, down to it, close, lift, to the goal: Meta-World's policy style (a
    proportional move towards the current waypoint, the gripper a function of the state)."""

    def get_action(self, obs):
        hand, opening, puck, goal = obs[:3], obs[3], obs[4:7], obs[36:39]
        grasp = puck + [0, 0, GRASP_Z]
        if np.linalg.norm(hand[:2] - puck[:2]) > 0.01 and hand[2] > grasp[2] + 0.02:
            to, grip = np.r_[puck[:2], 0.15], -1.0
        elif puck[2] < 0.04 and opening > 0.45:
            to = grasp
            grip = 1.0 if np.linalg.norm(hand - grasp) < 0.01 else -1.0
        else:
            to, grip = goal + [0, 0, GRASP_Z], 1.0
        return np.r_[np.clip(25.0 * (to - hand), -1, 1), grip]


def fake_env(config: MetaWorldConfig | None = None) -> MetaWorldEnv:
    """The fake task as a :class:`MetaWorldEnv`, with its expert."""
    return MetaWorldEnv("fake-pick-place", FakeMetaWorld(), FakeExpert(), config)


# ------------------------------------------------------------------ the run layer, the experiment
@pytest.fixture()
def fake_metaworld(monkeypatch):
    """Meta-World's tasks as the fake: ``metaworld:fake-pick-place`` resolves to it."""
    use_fake_metaworld(monkeypatch)


def use_fake_metaworld(monkeypatch) -> None:
    """Meta-World's tasks as the fake (:func:`fake_metaworld`), for other test files: in the
    package and its ``env`` module, wherever a caller looks them up."""
    for module in (mw, env_module):
        monkeypatch.setattr(module, "task_names", lambda: ["fake-pick-place"])
        monkeypatch.setattr(
            module,
            "make_env",
            lambda task, config=None, camera=None: MetaWorldEnv(
                task, FakeMetaWorld(), FakeExpert(), config
            ),
        )


def test_a_metaworld_skill_runs_through_the_run_layer(fake_metaworld, tmp_path):
    from keyframe_lfd.run import RunFolder, RunSpec, method_config, run_one, seed_streams

    cfg = method_config("alg1", n_episodes=1, n_iterations=2, n_eval=2, n_restarts=2)
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, cfg)
    summary = run_one(spec, tmp_path / "run")
    assert summary["skill"] == "metaworld:fake-pick-place" and len(summary["episodes"]) == 1
    folder = RunFolder(tmp_path / "run")
    # the folder says how the environment made the bad demonstrations and executed
    recorded = folder.config()["metaworld"]
    assert recorded["config"] == MetaWorldConfig().to_settings()
    assert recorded["config"]["bias_rule"] == "all" and "version" in recorded
    from keyframe_lfd.models import ActionModel

    action = folder.load_model(ActionModel, "action_initial")
    assert action.layout == mw.LAYOUT
    # the teacher's stream of the seed drew the demonstrations' placements
    demos = mw.expert_demos(mw.make_env("fake-pick-place"), "bad", 10, seed_streams(3).teacher)
    again = ActionModel.learn(
        [d.action_keyframes for d in demos], random_state=3, layout=mw.LAYOUT, topology=mw.TOPOLOGY
    )
    assert_allclose(again.mean_keyframes(), action.mean_keyframes())
    with pytest.raises(ValueError, match="got 'no-such-task'; the tasks: fake-pick-place"):
        RunSpec("metaworld:no-such-task", "bad", 3, cfg)
    with pytest.raises(ValueError, match="Sawyer has none"):
        from keyframe_lfd.run import ROBOT, make_skill_env

        make_skill_env("metaworld:fake-pick-place", ROBOT)


def test_a_runs_metaworld_settings_reach_its_demonstrations_and_its_folder(
    fake_metaworld, tmp_path
):
    from keyframe_lfd.experiments import run_experiment
    from keyframe_lfd.experiments.metaworld import variants as metaworld_variants
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.run import RunFolder, RunSpec, method_config, run_one, seed_streams

    cfg = method_config("alg1", n_episodes=1, n_iterations=2, n_eval=2, n_restarts=2)
    settings = {"bias_rule": "nearest", "bias": 0.05}
    spec = RunSpec("metaworld:fake-pick-place", "bad", 3, cfg, settings=settings)
    run_one(spec, tmp_path / "run")
    folder = RunFolder(tmp_path / "run")
    recorded = folder.config()["metaworld"]["config"]
    assert recorded == MetaWorldConfig.from_settings(settings).to_settings()
    # the initial model is the one learned from the demonstrations under these settings
    env = mw.make_env("fake-pick-place", MetaWorldConfig.from_settings(settings))
    demos = mw.expert_demos(env, "bad", 10, seed_streams(3).teacher)
    again = ActionModel.learn(
        [d.action_keyframes for d in demos], random_state=3, layout=mw.LAYOUT, topology=mw.TOPOLOGY
    )
    action = folder.load_model(ActionModel, "action_initial")
    assert_allclose(again.mean_keyframes(), action.mean_keyframes())
    default = mw.expert_demos(mw.make_env("fake-pick-place"), "bad", 10, seed_streams(3).teacher)
    assert not np.allclose(default[0].action_keyframes, demos[0].action_keyframes)
    # the folder gives the settings back, and a run of other settings is not reused from it
    assert RunSpec.from_config(folder.config()).settings == settings
    with pytest.raises(ValueError, match="a run with the metaworld:fake-pick-place settings"):
        run_one(RunSpec("metaworld:fake-pick-place", "bad", 3, cfg), tmp_path / "run")
    assert run_one(spec, tmp_path / "run")["reused"]
    with pytest.raises(ValueError, match="the simulation's skills take none"):
        RunSpec("close-box", "bad", 3, cfg, settings={"bias": 0.05})
    with pytest.raises(ValueError, match="unknown \\['biass'\\]"):
        RunSpec("metaworld:fake-pick-place", "bad", 3, cfg, settings={"biass": 0.05})
    # the experiment gives every run the settings, and only the metaworld experiment has them
    for v in metaworld_variants({}, ["fake-pick-place"], {"frame_rule": "contact", "bias": 0.03}):
        assert v.settings == {"frame_rule": "contact"}  # 0.03 is the default
    with pytest.raises(ValueError, match="only the metaworld experiment"):
        run_experiment("fig7", tmp_path / "y", metaworld={"bias": 0.05}, show_progress=False)


@pytest.mark.slow
def test_the_metaworld_experiment_tables_each_task(fake_metaworld, tmp_path):
    from keyframe_lfd.experiments import run_experiment
    from keyframe_lfd.metrics import episode_held

    summary = run_experiment(
        "metaworld",
        tmp_path,
        seeds=[0, 1],
        workers=1,
        show_progress=False,
        tasks=["fake-pick-place"],
        n_episodes=2,
        n_iterations=2,
        n_eval=2,
        n_restarts=1,
    )
    assert not summary["errors"], summary["errors"]
    row = summary["tasks"]["fake-pick-place"]
    v = summary["variants"]
    # the table is read off the variants' runs, medians over the seeds
    good = [r["oracle_success_rate"][0] for r in v["fake-pick-place, good"]["runs"]]
    assert row["good_success"] == np.median(good)
    alg1 = v["fake-pick-place, alg1"]["runs"]
    assert row["alg1"]["initial"] == np.median([r["oracle_success_rate"][0] for r in alg1])
    assert row["alg1"]["final"] == np.median([r["oracle_success_rate"][-1] for r in alg1])
    held = [episode_held(r["oracle_success_rate"]) for r in alg1]
    expected_held = np.median([np.inf if h is None else h for h in held])
    assert row["alg1"]["episode_held"] == (None if np.isinf(expected_held) else expected_held)
    for m in ("map", "cma-es", "pi-bb", "power"):
        assert row[m]["seeds"] == 2 and len(row[m]["curves"]["0"]) == 3
    rec = row["recognition"]
    assert rec["n"] == rec["tp"] + rec["tn"] + rec["fp"] + rec["fn"] > 0
    assert set(row["criteria"]) == {
        "good >= 90%",
        "bad initial <= 40%",
        "alg1 >= 80% within 10",
        "map >= 80% within 10",
        "recognition >= 90%",
    }
    # what Algorithm 1 had to learn from, counted again from the runs' own log files
    import json

    for seed, counts in row["alg1_samples"]["per_seed"].items():
        log = tmp_path / "runs" / "fake-pick-place-alg1" / f"seed_{int(seed):03d}" / "log.jsonl"
        its = [json.loads(x) for x in log.read_text().splitlines()]
        its = [x for x in its if x["type"] == "iteration"]
        assert counts["samples"] == len(its) == 2 * 2  # episodes x iterations
        assert counts["succeeded"] == sum(x["oracle"] for x in its)
        assert counts["accepted"] == sum(bool(x["g"]) for x in its)
        assert counts["accepted_failures"] == sum(bool(x["g"]) and not x["oracle"] for x in its)
    run = tmp_path / "runs" / "fake-pick-place-alg1" / "seed_000" / "summary.json"
    assert row["alg1_samples"]["k"] == json.loads(run.read_text())["config"]["k"] == 10
    # a reason for every unmet criterion, and only for those
    assert set(row["why"]) == {c for c, ok in row["criteria"].items() if ok is False}
    report = (tmp_path / "report.md").read_text()
    assert "## Meta-World tasks" in report and "fake-pick-place" in report
    for reason in row["why"].values():
        assert reason in report
    assert (tmp_path / "report.html").is_file()
    with pytest.raises(ValueError, match="unknown: \\['box-close-v3'\\]"):
        run_experiment("metaworld", tmp_path / "x", tasks=["box-close-v3"], show_progress=False)
    with pytest.raises(ValueError, match="only the metaworld experiment"):
        run_experiment("fig7", tmp_path / "y", tasks=["fake-pick-place"], show_progress=False)


def test_the_metaworld_experiment_evaluates_each_episode_with_5_executions(fake_metaworld):
    """As the paper's robot experiments (Sec. V-B); the searches get the same evaluation, and an
    override reaches both."""
    from keyframe_lfd.experiments import METAWORLD_EVALUATIONS
    from keyframe_lfd.experiments.metaworld import variants as metaworld_variants

    assert METAWORLD_EVALUATIONS == 5
    for over, n in (({}, 5), ({"n_eval": 3}, 3)):
        for v in metaworld_variants(over, tasks=["fake-pick-place"]):
            assert v.config["n_eval"] == n, v.name
    # Algorithm 1's own settings reach its runs (the good and the bad model's), not the searches'
    for v in metaworld_variants({"k": 5, "alpha": 1.0}, tasks=["fake-pick-place"]):
        assert (v.config.get("k"), v.config.get("alpha")) == (
            (5, 1.0) if v.method in ("alg1", "map") else (None, None)
        ), v.name


def test_each_unmet_criterion_says_why_in_its_own_numbers():
    from keyframe_lfd.experiments.metaworld import why as metaworld_why

    def row(**kw):
        base = {
            "good_success": 1.0,
            "good_success_per_seed": {"0": 1.0, "1": 1.0},
            "alg1": {"initial": 0.2, "episode_first_80": 3.0},
            "alg1_samples": {
                "median": {
                    "samples": 50,
                    "succeeded": 30,
                    "accepted": 28,
                    "accepted_failures": 2,
                    "rejected_successes": 4,
                },
                "k": 10,
            },
            "recognition": {"n": 100, "fp": 3, "fn": 4, "precision": 0.9, "recall": 0.88},
            "criteria": {
                "good >= 90%": True,
                "bad initial <= 40%": True,
                "alg1 >= 80% within 10": True,
                "map >= 80% within 10": True,
                "recognition >= 90%": True,
            },
            "map": {
                "initial": 0.2,
                "final": 0.6,
                "episode_first_80": None,
                "seeds": 5,
                "seeds_80_within_10": 2,
            },
        }
        for k, v in kw.items():
            base[k] = v
        return base

    assert metaworld_why(row()) == {}
    crit = dict.fromkeys(row()["criteria"], False)
    why = metaworld_why(
        row(
            criteria=crit,
            good_success=0.4,
            good_success_per_seed={"0": 0.6, "1": 0.2},
            alg1={"initial": 0.8, "episode_first_80": None},
        )
    )
    assert set(why) == set(crit)
    assert "seed 0 60%, seed 1 20%" in why["good >= 90%"]
    assert "starts at 80%" in why["bad initial <= 40%"]
    assert why["map >= 80% within 10"] == (
        "the MAP method's median first >= 80% is never (final 60%, 2 of 5 seeds within 10)"
    )
    assert "accepted 3 failures and rejected 4 successes" in why["recognition >= 90%"]
    # 30 successes per seed are enough to forget (k = 10) and few failures were accepted:
    # the counts, and when it reached 80%
    assert why["alg1 >= 80% within 10"].endswith("the median first >= 80% is never")
    few = row(criteria=crit)
    few["alg1_samples"]["median"].update(succeeded=4, accepted=3, accepted_failures=1)
    assert metaworld_why(few)["alg1 >= 80% within 10"].startswith("too few successes")
    lax = row(criteria=crit)
    lax["alg1_samples"]["median"].update(accepted=30, accepted_failures=15)
    assert metaworld_why(lax)["alg1 >= 80% within 10"].startswith("the goal model accepts")
    # the best threshold, chosen with the oracle, tells a wrong threshold from a poor model
    for best, says in ((0.95, "the threshold rule is what fails"), (0.8, "does not separate")):
        rec = {**row()["recognition"], "best_threshold_accuracy": best}
        sentence = metaworld_why(row(criteria=crit, recognition=rec))["recognition >= 90%"]
        assert f"would give {best:.0%}" in sentence and says in sentence
    assert "best threshold" not in why["recognition >= 90%"]  # not measured: not said


# ------------------------------------------------------------------ improve on a Meta-World task
def test_improve_runs_a_metaworld_task_by_name(fake_metaworld, tmp_path, capsys):
    from keyframe_lfd.cli import main
    from keyframe_lfd.run import RunFolder

    out = tmp_path / "run"
    argv = ["improve", "--skill", "metaworld:fake-pick-place", "--episodes", "1"]
    argv += ["--iterations", "2", "--n-eval", "2", "--seed", "3", "--out", str(out)]
    assert main([*argv, "--metaworld", "bias=0.05"]) == 0
    said = capsys.readouterr().out
    assert "metaworld:fake-pick-place: oracle success" in said
    config = RunFolder(out).config()
    assert (
        config["skill"] == "metaworld:fake-pick-place"
        and config["metaworld"]["config"]["bias"] == 0.05
    )
    assert sorted(p.name for p in out.glob("*.gif")) == ["after.gif", "before.gif"]
    report = (out / "report.md").read_text()
    assert '| Meta-World settings changed | {"bias": 0.05} |' in report
    # a resumed run keeps its settings; other ones are refused, not mixed into the run
    assert main([*argv, "--resume", "--metaworld", "bias=0.02"]) == 2
    assert "the run in" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0


def test_evaluate_scores_a_metaworld_tasks_model_by_name(fake_metaworld, capsys):
    from keyframe_lfd.cli import main

    argv = ["evaluate", "--skill", "metaworld:fake-pick-place", "--kind", "good", "-n", "3"]
    assert main([*argv, "--seed", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n"] == 3 and 0.0 <= result["oracle_success_rate"] <= 1.0
    assert main([*argv, "--robot-conditions"]) == 2
    assert "Sawyer has none" in capsys.readouterr().err


def test_render_films_a_metaworld_tasks_model_by_name(fake_metaworld, tmp_path, capsys):
    from PIL import Image, ImageSequence

    from keyframe_lfd.cli import main
    from keyframe_lfd.models import ActionModel

    base = ["render", "--skill", "metaworld:fake-pick-place", "--kind", "good", "--seed", "3"]
    out = tmp_path / "mean.gif"
    assert main([*base, "--mean", "--fps", "20", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert said.startswith(f"wrote {out}: ") and ("success" in said or "failure" in said)
    with Image.open(out) as gif:
        # half the fake camera's 16 x 16; a frame every 4 steps of 12.5 ms plays at 20 fps
        # (Pillow merges repeated frames into one of their summed duration)
        durations = [f.info["duration"] for f in ImageSequence.Iterator(gif)]
        assert gif.size == (8, 8) and len(durations) > 10
        assert min(durations) == pytest.approx(50, abs=1)
    # a model of another layout (our 7-D poses) is refused by name, before anything is written
    poses = [np.tile([0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], (3, 1)) for _ in range(4)]
    for d in poses:
        d[:, 0] += np.random.default_rng(len(d)).normal(0, 0.01, 3)
    model = tmp_path / "pose.json"
    ActionModel.learn(poses, random_state=0, n_restarts=1).save(model)
    assert main([*base, "--model", str(model), "--out", str(tmp_path / "x.gif")]) == 2
    assert "expected a metaworld:fake-pick-place model's 5" in capsys.readouterr().err
    assert main([*base, "--rerun", str(tmp_path / "r.rrd"), "--out", str(tmp_path / "x.gif")]) == 2
    assert "metaworld:fake-pick-place has --camera" in capsys.readouterr().err
    argv = ["render", "--skill", "pour", "--camera", "corner", "--out", str(tmp_path / "x.gif")]
    assert main(argv) == 2
    assert "camera: Meta-World's cameras; pour films" in capsys.readouterr().err
    assert not (tmp_path / "x.gif").exists()


def test_demo_writes_the_expert_demonstrations_improve_learns_from(
    fake_metaworld, tmp_path, capsys
):
    from keyframe_lfd.cli import main
    from keyframe_lfd.dataset import load
    from keyframe_lfd.run import teacher_demos

    path = tmp_path / "demos.h5"
    argv = ["demo", "--skill", "metaworld:fake-pick-place", "--kind", "bad", "-n", "3"]
    assert main([*argv, "--seed", "3", "--out", str(path)]) == 0
    assert capsys.readouterr().out.startswith("wrote 3 bad demonstrations of metaworld:fake")
    written = load(path)
    assert written.layout == mw.LAYOUT and written.skill == "metaworld:fake-pick-place"
    theirs = teacher_demos("metaworld:fake-pick-place", "bad", 3, 3)
    for a, b in zip(written.demos, theirs, strict=True):
        assert_array_equal(a.action_keyframes, b.action_keyframes)
        assert_array_equal(a.goal_keyframes, b.goal_keyframes)
        assert_array_equal(a.object_pose, b.object_pose)
    # the file is what evaluate, improve and render learn from; another skill refuses it
    argv = ["evaluate", "--skill", "metaworld:fake-pick-place", "--demos", str(path), "-n", "2"]
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n"] == 2
    assert main(["evaluate", "--skill", "close-box", "--demos", str(path)]) == 2
    assert "expected demonstrations of close-box" in capsys.readouterr().err


def test_improve_refuses_what_a_metaworld_task_does_not_have(fake_metaworld, tmp_path, capsys):
    from keyframe_lfd.cli import main

    base = ["improve", "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit):
        main([*base, "--skill", "metaworld:no-such-task"])
    assert "got 'no-such-task'; the tasks: fake-pick-place" in capsys.readouterr().err
    for extra, says in (
        (
            ["--skill", "metaworld:fake-pick-place", "--kind", "ugly"],
            "must be one of ('good', 'bad')",
        ),
        (["--skill", "metaworld:fake-pick-place", "--robot-conditions"], "Sawyer has none"),
        (["--skill", "close-box", "--metaworld", "bias=0.05"], "the simulation's skills take none"),
        (["--skill", "metaworld:fake-pick-place", "--metaworld", "bias"], "expected KEY=VALUE"),
    ):
        assert main(base + extra) == 2, extra
        assert says in capsys.readouterr().err, extra
    assert not (tmp_path / "x").exists()
