"""Tests of keyframe_lfd.experiments: aggregation by hand, and pool vs Ray on a tiny run."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from keyframe_lfd.experiments import EXPERIMENTS, run_experiment
from keyframe_lfd.experiments.analysis import aggregate, read_logs, recognition_table
from keyframe_lfd.improve import step_size
from keyframe_lfd.metrics import episodes_to_reach
from keyframe_lfd.run import SIMULATION


def test_episodes_to_reach():
    assert episodes_to_reach([0.9, 0.2, 0.8, 1.0]) == 2  # episode 0 (initial) does not count
    assert episodes_to_reach([0.0, 0.5, None, 0.7]) is None
    assert episodes_to_reach([0.0, 0.5, 0.6], level=0.6) == 2


def fake_result(variant, seed, rates):
    eps = [
        {
            "episode": e,
            "oracle_success_rate": r,
            "goal_acceptance_rate": r,
            "coverage": 1.0,
            "forgotten": e >= 2,
            "accepted_samples": 0,
            "n_states": 3,
        }
        for e, r in enumerate(rates)
    ]
    return {
        "status": "ok",
        "spec": {
            "variant": variant,
            "seed": seed,
            "skill": "close-box",
            "kind": "bad",
            "name": f"{variant}/seed_{seed:03d}",
        },
        "initial": eps[0],
        "episodes": eps[1:],
    }


def test_aggregate_medians_by_hand():
    results = [
        fake_result("a", 0, [0.4, 0.6, 0.8, 1.0]),  # first 80% at episode 2
        fake_result("a", 1, [0.2, 0.9, 0.9, 0.9]),  # at 1
        fake_result("a", 2, [0.4, 0.5, 0.5, 0.5]),  # never
        {"status": "error", "spec": {"variant": "a", "seed": 3}, "error": "boom"},
    ]
    v = aggregate(results)["a"]
    assert [r["episode_first_80_oracle"] for r in v["runs"]] == [2, 1, None]
    assert v["median_episode_first_80_oracle"] == 2.0
    assert v["seeds_reaching_80_within_10"] == 2
    assert v["median_initial_oracle"] == pytest.approx(0.4)
    assert v["median_final_oracle"] == pytest.approx(0.9)
    assert v["runs"][0]["forgotten_at"] == 2
    assert v["errors"] == [{"seed": 3, "error": "boom"}]


def test_a_lucky_evaluation_is_first_but_not_held(tmp_path):
    """Evaluations 80%, 0%, 80%, 90% (after the initial 20%): first >= 80% at episode 1, held
    from episode 3; the report leads with the held figure."""
    from keyframe_lfd.report import experiment_document, to_markdown

    results = [fake_result("a", 0, [0.2, 0.8, 0.0, 0.8, 0.9])]
    for r in results:
        r["config"] = {"n_eval": 10}
    v = aggregate(results)["a"]
    (run,) = v["runs"]
    assert (run["episode_first_80_oracle"], run["episode_held_80_oracle"]) == (1, 3)
    assert (v["median_episode_first_80_oracle"], v["median_episode_held_80_oracle"]) == (1, 3)
    assert v["final_oracle_pooled"]["k"] == 9 and v["final_oracle_pooled"]["n"] == 10
    (tmp_path / "summary.json").write_text(
        json.dumps({"experiment": "fig7", "seeds": [0], "variants": {"a": v}})
    )
    table = to_markdown(experiment_document(tmp_path)).split("## Variants and the paper")[1]
    header, _, row = table.strip().splitlines()[:3]
    assert header.split(" | ")[2] == "held >= 80% from episode (median, 95% CI)"
    assert row.split(" | ")[2:5] == ["3", "1/1", "1"]
    assert "90% (60-98%), 9/10" in row  # the final evaluation with its Wilson interval


def test_aggregate_counts_samples_from_the_logs(tmp_path):
    # seed 0: 3 samples, 2 oracle successes, 1 accepted; seed 1: 2 samples, 0 and 2;
    # seed 2 never forgets
    logs = {
        0: [(True, 1), (True, 0), (False, 0)],
        1: [(False, 1), (False, 1)],
        2: [(False, 0)],
    }
    results = []
    for seed, its in logs.items():
        r = fake_result("a", seed, [0.0, 0.2, 0.4])
        if seed == 2:
            for e in r["episodes"]:
                e["forgotten"] = False
        run = tmp_path / r["spec"]["name"]
        run.mkdir(parents=True)
        recs = [{"type": "iteration", "oracle": o, "g": g} for o, g in its]
        recs.append({"type": "episode", "evaluation": [{"oracle": True, "g": 1}]})
        (run / "log.jsonl").write_text("".join(json.dumps(x) + "\n" for x in recs))
        results.append(r)
    v = aggregate(results, read_logs(tmp_path, results))["a"]
    assert [r["samples"] for r in v["runs"]] == [
        {"n": 3, "oracle_successes": 2, "goal_accepted": 1},
        {"n": 2, "oracle_successes": 0, "goal_accepted": 2},
        {"n": 1, "oracle_successes": 0, "goal_accepted": 0},
    ]
    assert v["median_samples"] == 2.0
    assert v["median_sample_oracle_successes"] == 0.0
    assert v["median_sample_goal_accepted"] == 1.0
    assert v["seeds_forgetting_user_data"] == 2
    assert v["median_episode_forgotten"] == 2.0
    assert "median_samples" not in aggregate(results)["a"]  # without logs: no counts


def test_recognition_counts_by_hand(tmp_path):
    run = tmp_path / "close-box" / "seed_000"
    run.mkdir(parents=True)
    recs = [
        {"type": "iteration", "g": 1, "oracle": True},  # tp
        {"type": "iteration", "g": 0, "oracle": True},  # fn
        {"type": "iteration", "g": 0, "oracle": False},  # tn
        {
            "type": "episode",
            "evaluation": [
                {"g": 1, "oracle": False},  # fp
                {"g": 1, "oracle": True},
            ],
        },  # tp
    ]
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    res = [{"status": "ok", "spec": {"skill": "close-box", "name": "close-box/seed_000"}}]
    t = recognition_table(res, read_logs(tmp_path, res))["close-box"]
    assert (t["tp"], t["fn"], t["tn"], t["fp"], t["n"]) == (2, 1, 1, 1, 5)
    assert t["accuracy"] == pytest.approx(3 / 5)
    assert t["precision"] == pytest.approx(2 / 3)
    assert t["recall"] == pytest.approx(2 / 3)
    assert t["best_threshold_accuracy"] is None  # no log-likelihoods logged


def test_the_best_threshold_is_per_seeds_goal_model_across_its_runs(tmp_path):
    # (log-likelihood, oracle) per run; seed 0's two runs share one goal model
    runs = {
        ("good", 0): [(5.0, True), (4.0, True)],
        ("alg1", 0): [(3.0, False), (4.5, True), (None, False)],  # None: refused, -inf
        ("alg1", 1): [(-2.0, True), (1.0, False)],  # only inverted: one wrong at best
    }
    res = []
    for (variant, seed), its in runs.items():
        name = f"{variant}/seed_{seed:03d}"
        (tmp_path / name).mkdir(parents=True)
        recs = [
            {
                "type": "iteration",
                "g": int(ll is not None and ll > 0),
                "oracle": o,
                "log_likelihood": ll,
            }
            for ll, o in its
        ]
        (tmp_path / name / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
        res.append({"status": "ok", "spec": {"skill": "s", "name": name, "seed": seed}})
    t = recognition_table(res, read_logs(tmp_path, res))["s"]
    assert t["n"] == 7
    # seed 0: a threshold in (3, 4) is right on all 5; seed 1: 1 of 2 at best
    assert t["best_threshold_accuracy"] == pytest.approx(6 / 7)
    # seed 0's good run now fails where its alg1 run succeeds: one threshold cannot do both,
    # though each run alone could be separated by a threshold of its own
    runs[("good", 0)] = [(5.0, False), (4.0, False)]  # now seed 0 needs two thresholds
    for (variant, seed), its in runs.items():
        name = f"{variant}/seed_{seed:03d}"
        recs = [{"type": "iteration", "g": 0, "oracle": o, "log_likelihood": ll} for ll, o in its]
        (tmp_path / name / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    t = recognition_table(res, read_logs(tmp_path, res))["s"]
    # seed 0 sorted: None F, 3 F, 4 F, 4.5 T, 5 F: best is 4 (reject all but 4.5, or all)
    assert t["best_threshold_accuracy"] == pytest.approx((4 + 1) / 7)


def test_fig5_values_are_eq1(tmp_path):
    summary = run_experiment("fig5", tmp_path, show_progress=False)
    r = np.array(summary["r"])
    assert_allclose(summary["values"]["alpha=0.5,h=1.75"], step_size(r, 1.75, 0.5))
    assert (tmp_path / "fig5.png").exists() and (tmp_path / "report.md").exists()


def test_unknown_experiment():
    with pytest.raises(ValueError, match="expected an experiment in"):
        run_experiment("fig9", "/tmp/never")


def _strip_times(summary):
    for v in summary["variants"].values():
        for r in v["runs"]:
            r.pop("wall_time_s", None)
    return summary["variants"]


@pytest.mark.slow
def test_ray_local_gives_the_process_pool_summary(tmp_path):
    import ray  # a test dependency: missing, this fails instead of skipping

    assert ray.__version__
    # one variant of the 10 of fig8 (the robot's conditions, not the defaults: they must reach
    # the workers), with its figure
    tiny = dict(n_episodes=1, n_iterations=2, n_eval=2, only=r"^close-box adaptive$")
    pool = run_experiment(
        "fig8", tmp_path / "pool", seeds=[0], workers=2, show_progress=False, **tiny
    )
    ray_ = run_experiment(
        "fig8", tmp_path / "ray", seeds=[0], ray_address="local", show_progress=False, **tiny
    )
    assert not pool["errors"] and not ray_["errors"]
    assert list(pool["variants"]) == ["close-box adaptive"]
    (variant,) = [v for v in EXPERIMENTS["fig8"]({}) if v.name == "close-box adaptive"]
    expected = dataclasses.asdict(variant.conditions)
    assert expected != dataclasses.asdict(SIMULATION)  # what a worker would fall back to
    for engine in ("pool", "ray"):
        (config,) = (tmp_path / engine).rglob("seed_000/config.json")
        assert json.loads(config.read_text())["conditions"] == expected
    assert _strip_times(pool) == _strip_times(ray_)
    png = (tmp_path / "pool" / "fig8_close-box_success.png").read_bytes()
    assert png[:4] == b"\x89PNG"


def test_a_second_invocation_reuses_done_runs_and_says_so(tmp_path):
    tiny = dict(n_episodes=1, n_iterations=1, n_eval=1, only=r"^close-box adaptive$")
    first = run_experiment("fig8", tmp_path, seeds=[0], workers=1, show_progress=False, **tiny)
    assert first["reused_runs"] == 0 and "reused" not in (tmp_path / "report.md").read_text()
    (run_summary,) = tmp_path.rglob("seed_000/summary.json")
    spent = json.loads(run_summary.read_text())["wall_time_s"]  # kept with the run
    again = run_experiment("fig8", tmp_path, seeds=[0], workers=1, show_progress=False, **tiny)
    assert again["reused_runs"] == 1 and again["n_runs"] == 1
    assert again["runs_wall_time_s"] == pytest.approx(spent)
    report = (tmp_path / "report.md").read_text()
    assert "1 of 1 runs were done already" in report and f"sum to {spent:.0f} s" in report
    assert again["earlier_wall_time_s"] == first["wall_time_s"]  # the first invocation's
    assert f"the earlier invocations took {first['wall_time_s']:.0f} s in all" in report
    third = run_experiment("fig8", tmp_path, seeds=[0], workers=1, show_progress=False, **tiny)
    assert third["earlier_wall_time_s"] == pytest.approx(
        first["wall_time_s"] + again["wall_time_s"]
    )
    assert _strip_times(again) == _strip_times(first)
    # the close-box verdicts by lid angle are in the report, one row per execution bin
    table = again["verdicts_by_outcome"]["close-box"]
    # every monitored execution: the initial evaluations (a sample, the mean path), one sample,
    # the episode's evaluations
    assert sum(r["n"] for r in table["rows"]) == 5 == again["recognition"]["close-box"]["n"]
    assert (
        sum(r["oracle"] for r in table["rows"])
        == again["recognition"]["close-box"]["tp"] + (again["recognition"]["close-box"]["fn"])
    )
    assert "lid angle at the end (deg)" in report


def test_reused_runs_recall_the_wall_time_the_earlier_summary_recorded():
    from keyframe_lfd.experiments.runner import _recall_wall_times

    before = {"variants": {"v": {"runs": [{"seed": 0, "wall_time_s": 12.5}, {"seed": 1}]}}}
    results = [
        {"reused": True, "spec": {"variant": "v", "seed": 0}},  # made before times were kept
        {"reused": True, "spec": {"variant": "v", "seed": 1}},  # nothing recorded
        {"reused": True, "spec": {"variant": "v", "seed": 2}, "wall_time_s": 3.0},  # its own
        {"spec": {"variant": "v", "seed": 0}, "wall_time_s": 7.0},  # ran now
    ]
    _recall_wall_times(results, before)
    assert [r.get("wall_time_s") for r in results] == [12.5, None, 3.0, 7.0]


@pytest.mark.slow
def test_improve_seed_n_is_experiment_seed_n(tmp_path):
    """``keyframe-lfd improve --seed N`` runs exactly what seed N of an experiment runs."""
    from keyframe_lfd.cli import main
    from keyframe_lfd.experiments import EXPERIMENTS, run_in_worker
    from keyframe_lfd.experiments.definition import specs
    from keyframe_lfd.improve import read_log

    tiny = {"n_episodes": 1, "n_iterations": 2, "n_eval": 2}
    (variant,) = [v for v in EXPERIMENTS["fig8"](tiny) if v.name == "close-box adaptive"]
    (spec,) = specs("fig8", [variant], [3])
    assert run_in_worker(spec, tmp_path / "experiment")["status"] == "ok"
    cfg = spec.config
    argv = ["improve", "--skill", spec.skill, "--kind", spec.kind, "--seed", "3", "--no-video"]
    argv += ["--episodes", str(cfg.n_episodes), "--iterations", str(cfg.n_iterations)]
    argv += ["--n-eval", str(cfg.n_eval), "--alpha", str(cfg.alpha), "--window", str(cfg.window)]
    argv += ["--evaluation", cfg.evaluation, "--out", str(tmp_path / "improve")]
    c = spec.conditions
    argv += ["--robot", c.robot, "--teacher-scale", str(c.teacher_scale)]
    argv += ["--self-filter"] * c.self_filter + ["--perceived-frame"] * c.perceived_frame
    assert main(argv) == 0
    experiment_log = read_log(tmp_path / "experiment" / spec.name / "log.jsonl")
    assert len(experiment_log) == 2 + 2  # iterations and episode records of episodes 0 and 1
    assert read_log(tmp_path / "improve" / "log.jsonl") == experiment_log
    # `render --seed 3` (same skill, kind, conditions) shows that run's initial model
    from keyframe_lfd.cli import build_parser
    from keyframe_lfd.cli.options import _models
    from keyframe_lfd.models import ActionModel
    from keyframe_lfd.run import ROBOT

    argv = ["render", "--skill", spec.skill, "--kind", spec.kind, "--seed", "3", "--out", "x.gif"]
    argv += ["--robot-conditions"]
    assert spec.conditions == ROBOT
    shown = _models(build_parser().parse_args(argv)).action_model
    initial = ActionModel.load(tmp_path / "improve" / "models" / "action_initial.json")
    assert shown.to_dict() == initial.to_dict()


# ------------------------------------------------------------------ robot-condition tables
def _write_log(tmp_path, name, records):
    run = tmp_path / name
    run.mkdir(parents=True, exist_ok=True)
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_verdicts_by_outcome_and_pose_errors_by_hand(tmp_path):
    from keyframe_lfd.experiments.analysis import pose_errors, verdicts_by_outcome
    from keyframe_lfd.sim.skills import get_skill

    its = [
        {"type": "iteration", "g": g, "oracle": n >= 21, "measured": m}
        for g, n, m in [
            (0, 3, {"pellets_in_bowl": 3, "pose_error_mm": 10.0}),
            (1, 16, {"pellets_in_bowl": 16, "pose_error_mm": 12.0}),
            (1, 25, {"pellets_in_bowl": 25, "pose_error_mm": 14.0}),
        ]
    ]
    its.append({"type": "episode", "evaluation": [{"g": 0, "oracle": False, "measured": {}}]})
    _write_log(tmp_path, "pour adaptive/seed_000", its)
    res = [
        {
            "status": "ok",
            "spec": {"skill": "pour", "variant": "pour adaptive", "name": "pour adaptive/seed_000"},
        }
    ]
    rows = verdicts_by_outcome(res, read_logs(tmp_path, res), None, get_skill("pour").outcome)
    assert rows == [
        {"bin": "0-4", "n": 1, "accepted": 0, "oracle": 0},
        {"bin": "15-17", "n": 1, "accepted": 1, "oracle": 0},
        {"bin": "24-26", "n": 1, "accepted": 1, "oracle": 1},
    ]
    e = pose_errors(res, read_logs(tmp_path, res))["pour"]
    assert e["n"] == 3 and e["mm_mean"] == pytest.approx(12.0) and e["mm_max"] == 14.0
    assert e["deg_mean"] is None  # a symmetric object: no yaw


def test_verdicts_by_lid_angle_bin_the_edges_half_open(tmp_path):
    from keyframe_lfd.experiments.analysis import verdicts_by_outcome
    from keyframe_lfd.sim.skills import get_skill

    angles = [-0.2, 9.99, 10.0, 12.5, 14.9, 119.0]  # -0.2: pressed a little past the stop
    its = [
        {"type": "iteration", "g": int(a < 13), "oracle": a <= 10, "measured": {"lid_angle_deg": a}}
        for a in angles
    ]
    _write_log(tmp_path, "close-box adaptive/seed_000", its)
    res = [
        {
            "status": "ok",
            "spec": {"skill": "close-box", "variant": "v", "name": "close-box adaptive/seed_000"},
        }
    ]
    rows = verdicts_by_outcome(res, read_logs(tmp_path, res), None, get_skill("close-box").outcome)
    assert [(r["bin"], r["n"], r["accepted"], r["oracle"]) for r in rows] == [
        ("0-5", 1, 1, 1),
        ("5-10", 1, 1, 1),
        ("10-12.5", 1, 1, 1),  # exactly 10 deg: the oracle's tolerance is inclusive
        ("12.5-15", 2, 1, 0),
        (">= 90", 1, 0, 0),
    ]


def test_outcome_bins_refuse_empty_or_reversed_bins():
    from keyframe_lfd.sim.skills import OutcomeBins

    with pytest.raises(ValueError, match="at least one"):
        OutcomeBins("x", "x", ())
    with pytest.raises(ValueError, match="lo < hi"):
        OutcomeBins("x", "x", (("a", 2.0, 1.0),))


def test_ablation_rows_compare_the_same_seeds():
    from keyframe_lfd.experiments import Variant
    from keyframe_lfd.experiments.fig8 import ablation_table
    from keyframe_lfd.run import ROBOT

    def runs(finals):
        return [
            {
                "seed": s,
                "oracle_success_rate": [0.0, f],
                "episode_first_80_oracle": 1 if f >= 0.8 else None,
                "forgotten_at": None,
            }
            for s, f in enumerate(finals)
        ]

    variants = {
        "close-box adaptive": {"runs": runs([1.0, 0.9, 0.8, 0.0, 0.0]), "errors": []},
        "close-box adaptive, stiff arm": {"runs": runs([0.1, 0.2, 0.3]), "errors": []},
    }
    for v in variants.values():
        from keyframe_lfd.experiments.analysis import aggregate_runs

        aggregate_runs(v)
    defs = [
        Variant(
            "close-box adaptive, stiff arm",
            "close-box",
            "bad-robot",
            {},
            group="ablation",
            conditions=ROBOT,
            max_seeds=3,
        )
    ]
    rows = ablation_table(variants, defs, {})
    assert [r["condition"] for r in rows] == ["all", "stiff arm"]
    # "all" is the full variant on the ablation's 3 seeds only: 1.0, 0.9, 0.8
    assert rows[0]["seeds"] == 3 and rows[0]["median_final_oracle"] == pytest.approx(0.9)
    assert rows[0]["seeds_reaching_80_within_10"] == 3
    assert rows[1]["median_final_oracle"] == pytest.approx(0.2)


def test_fig8_variants_run_under_robot_conditions_and_change_each():
    from keyframe_lfd.experiments import EXPERIMENTS
    from keyframe_lfd.run import ROBOT, SIMULATION

    variants = EXPERIMENTS["fig8"]({})
    main = [v for v in variants if not v.group]
    assert len(main) == 4 and all(v.conditions == ROBOT for v in main)
    ablations = [v for v in variants if v.group == "ablation"]
    changes = ROBOT.changes()
    assert len(ablations) == 2 * len(changes) and all(v.max_seeds == 10 for v in ablations)
    for v in ablations:
        c = v.conditions
        assert c == changes[v.name.split(", ", 1)[1]]
        differ = [
            f
            for f in ("robot", "self_filter", "perceived_frame", "teacher_scale")
            if getattr(c, f) != getattr(ROBOT, f)
        ]
        assert len(differ) == 1  # one condition changed at a time
    fig7 = EXPERIMENTS["fig7"]({})
    assert {v.kind for v in fig7} == {"bad", "good"} and len(fig7) == 10  # Fig. 7(a-c)
    assert all(v.conditions == SIMULATION for v in fig7)


def test_conditions_and_variant_selection():
    from keyframe_lfd.experiments import EXPERIMENTS
    from keyframe_lfd.experiments.definition import select
    from keyframe_lfd.run import Conditions

    c = Conditions.parse("robot=stiff,teacher_scale=2,self_filter=false")
    assert c == {"robot": "stiff", "teacher_scale": 2.0, "self_filter": False}
    picked = select(EXPERIMENTS["fig8"]({}), "close-box adaptive", {"robot": "stiff"})
    names = {v.name for v in picked}
    assert "close-box adaptive" in names and "close-box adaptive, compliant arm" in names
    assert all(not v.name.startswith("pour") for v in picked)
    main = next(v for v in picked if v.name == "close-box adaptive")
    assert main.conditions.robot == "stiff"
    arm = next(v for v in picked if v.name.endswith("compliant arm"))
    assert arm.conditions.robot == "compliant" and arm.conditions.self_filter
    with pytest.raises(ValueError, match="unknown"):
        select(EXPERIMENTS["fig8"]({}), None, {"arm": "soft"})
    assert [v.name for v in select(EXPERIMENTS["fig8"]({}), "^pour adaptive$", None)] == [
        "pour adaptive"
    ]
    with pytest.raises(ValueError, match="no variant"):
        select(EXPERIMENTS["fig8"]({}), "juggle", None)


# ------------------------------------------------------------------------ baselines experiment
def test_baselines_variants_share_the_bad_models_and_budgets():
    from keyframe_lfd.baselines import BaselineConfig
    from keyframe_lfd.experiments import EXPERIMENTS
    from keyframe_lfd.experiments.definition import specs
    from keyframe_lfd.improve import ImproveConfig
    from keyframe_lfd.run import ROBOT, SIMULATION, method_config

    variants = EXPERIMENTS["baselines"]({})
    names = [v.name for v in variants]
    assert len(names) == len(set(names)) == 3 * 7
    for label, cond, n_updates in (
        ("fig7 close-box", SIMULATION, 20),
        ("fig8 close-box", ROBOT, 10),
        ("fig8 pour", ROBOT, 10),
    ):
        mine = {v.name.split(", ", 1)[1]: v for v in variants if v.name.startswith(label + ",")}
        assert set(mine) == {
            "alg1",
            "alg1 failure-aware",
            "map",
            "cma-es",
            "pi-bb",
            "power",
            "cma-es clipped",
        }
        assert len({(v.skill, v.kind, v.conditions) for v in mine.values()}) == 1
        assert mine["alg1"].conditions == cond
        alg1 = mine["alg1"].config
        assert (alg1["alpha"], alg1["window"], alg1["n_episodes"]) == (0.5, 10, n_updates)
        assert alg1["evaluation"] == "both"  # like the searches: the mean and samples
        assert mine["alg1 failure-aware"].config == alg1 == mine["map"].config
        assert (mine["alg1"].method, mine["alg1 failure-aware"].method) == ("alg1", "failure-aware")
        assert method_config(mine["map"].method, **alg1).update == "map"
        for m in ("cma-es", "pi-bb", "power", "cma-es clipped"):
            cfg = method_config(mine[m].method, **mine[m].config)
            assert isinstance(cfg, BaselineConfig) and cfg.method == m.split()[0]
            assert (cfg.n_updates, cfg.n_rollouts, cfg.n_eval) == (n_updates, 5, 10)
            assert cfg.evaluation == "both"
            assert cfg.reward == ("clipped" if m.endswith("clipped") else "binary")
        # Algorithm 1 (both), CMA-ES and PoWER on every seed; PI^BB and the clipped reward on 10
        seeds = {m: len(specs("baselines", [v], range(20))) for m, v in mine.items()}
        assert seeds == {
            "alg1": 20,
            "alg1 failure-aware": 20,
            "map": 20,
            "cma-es": 20,
            "power": 20,
            "pi-bb": 10,
            "cma-es clipped": 10,
        }
    # the fig7 variant is fig7's own "bad a=0.5 w=10" run, evaluated both ways as fig7's are
    fig7 = {v.name: v for v in EXPERIMENTS["fig7"]({})}["bad a=0.5 w=10"]
    assert {**fig7.config, "adaptive": True} == variants[0].config
    assert fig7.config["evaluation"] == "both"
    # one seed, one set of demonstrations: every spec of a setting has the same skill, kind, seed
    runs = specs("baselines", variants[:7], [3])
    assert [isinstance(s.config, ImproveConfig) for s in runs] == [True] * 3 + [False] * 4
    assert [s.method for s in runs] == ["alg1", "failure-aware", "map", "cma-es", "pi-bb"] + [
        "power",
        "cma-es",
    ]
    assert {(s.skill, s.kind, s.seed, s.conditions) for s in runs} == {
        ("close-box", "bad", 3, SIMULATION)
    }
    assert runs[3].n_episodes == 20 and runs[0].n_episodes == 20
    # overrides reach the baselines as updates, rollouts and evaluations
    small = EXPERIMENTS["baselines"]({"n_episodes": 2, "n_iterations": 3, "n_eval": 1}, clipped=())
    assert len(small) == 3 * 6
    search = next(v for v in small if v.method == "power")
    cfg = method_config(search.method, **search.config)
    assert (cfg.n_updates, cfg.n_rollouts, cfg.n_eval) == (2, 3, 1)
    everything = EXPERIMENTS["baselines"]({}, clipped=("cma-es", "pi-bb", "power"))
    assert len(everything) == 3 * 9
    with pytest.raises(ValueError, match="unknown \\['reinforce'\\]"):
        EXPERIMENTS["baselines"]({}, clipped=("reinforce",))
    with pytest.raises(ValueError, match="clipped: only the baselines experiment"):
        run_experiment("fig7", "/tmp/never", clipped=("cma-es",))


def test_baselines_table_and_ratios_by_hand():
    from keyframe_lfd.experiments import EXPERIMENTS
    from keyframe_lfd.experiments.baselines import baselines_summary

    defs = [v for v in EXPERIMENTS["baselines"]({}) if v.name.startswith("fig8 pour")]
    curves = {  # oracle success by update (index 0: the start), 4 seeds
        "fig8 pour, alg1": [[0, 0.2, 0.8], [0, 0.9, 1], [0, 0.5, 0.6], [0, 0.1, 0.8]],
        "fig8 pour, alg1 failure-aware": [[0, 0.8, 1], [0, 0.9, 1], [0, 0.8, 0.6], [0, 1, 1]],
        "fig8 pour, cma-es": [[0, 0, 0], [0, 0, 0.8], [0, 0, 0], [0, 0.1, 0.3]],
    }
    variants = {}
    for name, runs in curves.items():
        v = {
            "runs": [{"seed": s, "oracle_success_rate": c} for s, c in enumerate(runs)],
            "errors": [],
        }
        v["median_initial_oracle"], v["median_final_oracle"] = 0.0, 0.8
        variants[name] = v
    results = [
        {
            "status": "ok",
            "method": "cma-es",
            "spec": {"variant": "fig8 pour, cma-es"},
            "search": {
                "sigma0": 1.0,
                "position_std_mm": {"min": 5.0, "median": 9.0 + s, "max": 50.0},
                "rotation_std_deg": {"min": 1.0, "median": 4.0, "max": 7.0},
            },
        }
        for s in range(2)
    ]
    out = baselines_summary(variants, defs, results)
    rows = {r["method"]: r for r in out["baselines"]}
    assert set(rows) == {"alg1", "alg1 failure-aware", "cma-es"}  # variants that ran
    alg1 = rows["alg1"]
    # first >= 80%: updates 2, 1, never, 2 -> 10, 5, never, 10 executions
    assert alg1["executions_first_80"] == {"0": 10, "1": 5, "2": None, "3": 10}
    stats = alg1["executions_first_80_stats"]
    assert (stats["median"], stats["min"], stats["max"]) == (10.0, 5.0, None)
    assert (stats["q25"], stats["q75"]) == (5.0, 10.0)
    assert alg1["seeds_reaching_80"] == 3 and alg1["fraction_reaching_80"] == 0.75
    assert alg1["budget_executions"] == 50
    assert rows["alg1 failure-aware"]["executions_first_80_stats"]["median"] == 5.0
    # CMA-ES: one seed of four reaches 80% (at 10): the median is beyond the budget
    assert rows["cma-es"]["executions_first_80_stats"]["median"] is None
    ratios = out["ratios"]["fig8 pour"]
    assert ratios["alg1 / cma-es"] == {"ratio": None, "bound": "<", "text": "< 0.20"}
    assert ratios["alg1 failure-aware / cma-es"]["text"] == "< 0.10"
    c = out["curves"]["fig8 pour"]["alg1"]
    assert c["executions_per_update"] == 5 and c["oracle_success_rate"]["1"] == [0, 0.9, 1]
    step = out["cma_es_step"]["fig8 pour"]
    assert step["sigma0"] == [1.0] and step["position_std_mm"] == {
        "min": 5.0,
        "median": 9.5,
        "max": 50.0,
    }


def test_baselines_comparisons_and_coverage_by_hand():
    """The paired comparison's effect size (Kerby's rank-biserial, by hand) and the coverage of
    a method that keeps a model; a search, which keeps none, has no coverage."""
    from keyframe_lfd.experiments.baselines import _comparisons, _coverage

    rows = [
        {
            "setting": "s",
            "method": "map",
            "executions_held_80": {"0": 10, "1": 20, "2": None, "3": 5},
            "executions_held_80_ci": None,
        },
        {
            "setting": "s",
            "method": "power",
            "executions_held_80": {"0": 5, "1": 10, "2": 10, "3": 15},
            "executions_held_80_ci": None,
        },
    ]
    (c,) = _comparisons(rows)
    assert (c["a"], c["b"], c["wins"], c["losses"], c["ties"]) == ("map", "power", 1, 3, 0)
    # differences +5, +10, never (beyond every finite one), -10: ranks 1, 2.5, 4 and 2.5
    assert c["effect"] == pytest.approx((2.5 - (1 + 2.5 + 4)) / 10)
    covs = [[1e-27, 1e-26, 1e-25], [1e-26, 1e-26, 1e-27], [1e-25, 1e-25, 1e-24], [1e-26, 1e-28]]
    cov = _coverage([{"initial_coverage": c[0], "coverage": c[1:]} for c in covs])
    assert cov["median_log10_coverage"] == pytest.approx({"initial": -26.0, "final": -26.0})
    assert cov["seeds_coverage_grew"] == 2
    search = _coverage([{"initial_coverage": None, "coverage": [None]} for _ in range(2)])
    assert search == {"median_log10_coverage": None, "seeds_coverage_grew": None}


def test_ratio_of_medians_with_runs_beyond_the_budget():
    from keyframe_lfd.experiments.baselines import ratio

    assert ratio(10.0, 40.0, 50)["ratio"] == 0.25
    assert ratio(None, 20.0, 50) == {"ratio": None, "bound": ">", "text": "> 2.50"}
    assert ratio(None, None, 50)["ratio"] is None


@pytest.mark.slow
def test_baselines_experiment_ray_local_gives_the_process_pool_summary(tmp_path):
    import ray  # a test dependency: missing, this fails instead of skipping

    assert ray.__version__
    tiny = dict(n_episodes=1, n_iterations=2, n_eval=2)
    only = "^fig8 pour, (alg1 failure-aware|cma-es)$"
    kw = dict(seeds=[0], show_progress=False, only=only, **tiny)
    pool = run_experiment("baselines", tmp_path / "pool", workers=2, **kw)
    ray_ = run_experiment("baselines", tmp_path / "ray", ray_address="local", **kw)
    assert not pool["errors"] and not ray_["errors"]
    assert set(pool["variants"]) == {"fig8 pour, alg1 failure-aware", "fig8 pour, cma-es"}
    assert _strip_times(pool) == _strip_times(ray_)
    for key in ("baselines", "ratios", "curves", "cma_es_step"):
        assert pool[key] == ray_[key]
    curve = pool["curves"]["fig8 pour"]["cma-es"]["oracle_success_rate"]["0"]
    assert len(curve) == 2  # the start and one update
    assert (tmp_path / "pool" / "baselines_fig8_pour.png").exists()
    report = (tmp_path / "pool" / "report.md").read_text()
    assert "Executions to fix the bad model" in report and "alg1 failure-aware / cma-es" in report


# ------------------------------------------------------------------ a worker that dies
#: One run of fig8 (robot conditions), small: killed mid-run, it must end as the uninterrupted.
KILL_TINY = dict(seeds=[0], only=r"^close-box adaptive$", n_episodes=2, n_iterations=2, n_eval=2)
KILLED_RUN = "close-box-adaptive/seed_000"
#: The run folder's writes: config and log (1), the goal and initial models (2, 3); episode 0's
#: log line, model, state, summary (4-7); iteration 1's log line and state (8, 9); iteration 2's
#: log line (10) and state (11). Killed before write 11: iteration 2 is in the log, not in the
#: state, so the resumed run must cut that line and execute the iteration again.
KILL_AT_WRITE = 11


def _compare_results():
    """scripts/compare_results.py's ``compare`` (the script the acceptance runs)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "compare_results.py"
    spec = importlib.util.spec_from_file_location("compare_results", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.compare


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    summary = run_experiment("fig8", out, workers=1, show_progress=False, **KILL_TINY)
    assert not summary["errors"] and summary["restarts"] == []
    return out


def _killed_experiment(out, monkeypatch, capsys, uninterrupted, **engine):
    from keyframe_lfd.runfolder import CRASH_AT_WRITE

    monkeypatch.setenv(CRASH_AT_WRITE, f"{KILLED_RUN}@{KILL_AT_WRITE}")
    summary = run_experiment("fig8", out, show_progress=False, **KILL_TINY, **engine)
    assert not summary["errors"]
    (restart,) = summary["restarts"]
    assert restart["run"] == KILLED_RUN and restart["attempt"] == 2
    capsys.readouterr()
    identical = _compare_results()(uninterrupted, out)
    printed = capsys.readouterr().out
    print(printed)  # shown with -s: the acceptance's "identical"
    assert identical and f"{KILLED_RUN}" in printed and "identical, value for value" in printed
    report = (out / "report.md").read_text()
    assert "| restarted runs | 1 |" in report and restart["why"] in report
    return restart


@pytest.mark.slow
def test_a_killed_pool_worker_costs_its_run_a_restart_not_the_experiment(
    tmp_path, monkeypatch, capsys, uninterrupted
):
    restart = _killed_experiment(tmp_path, monkeypatch, capsys, uninterrupted, workers=2)
    assert restart["why"] == "worker died (exit code -9, SIGKILL)"


@pytest.mark.slow
def test_a_killed_ray_worker_costs_its_run_a_restart_not_the_experiment(
    tmp_path, monkeypatch, capsys, uninterrupted
):
    import ray  # a test dependency: missing, this fails instead of skipping

    assert ray.__version__
    restart = _killed_experiment(tmp_path, monkeypatch, capsys, uninterrupted, ray_address="local")
    assert restart["why"].startswith("Ray worker failed (")


@pytest.mark.slow
def test_a_run_that_keeps_killing_its_worker_is_an_error_and_the_others_finish(
    tmp_path, monkeypatch
):
    from keyframe_lfd.experiments import run_specs
    from keyframe_lfd.experiments.definition import specs
    from keyframe_lfd.runfolder import CRASH_AT_WRITE

    tiny = {"n_episodes": 1, "n_iterations": 2, "n_eval": 1}
    names = ("close-box adaptive", "close-box non-adaptive")
    variants = [v for v in EXPERIMENTS["fig8"](tiny) if v.name in names]
    runs = specs("fig8", variants, [0])
    monkeypatch.setenv(CRASH_AT_WRITE, f"{KILLED_RUN}@{KILL_AT_WRITE}")
    results = run_specs(runs, tmp_path, workers=2, show_progress=False, max_restarts=0)
    by_name = {r["spec"]["name"]: r for r in results}
    killed, other = by_name[KILLED_RUN], by_name["close-box-non-adaptive/seed_000"]
    assert killed["status"] == "error" and other["status"] == "ok" and other["done"]
    assert killed["error"] == "worker died (exit code -9, SIGKILL); given up after 0 restarts"
    # the folder as the kill left it: iteration 2's log line written, the state not yet
    folder = tmp_path / KILLED_RUN
    log_lines = (folder / "log.jsonl").read_text().splitlines()
    state = json.loads((folder / "state.json").read_text())
    assert len(log_lines) == state["n_log_lines"] + 1 == 3
    assert json.loads(log_lines[-1])["iteration"] == 2


def test_an_experiment_refuses_a_run_folder_of_another_version_and_leaves_it(tmp_path):
    run = tmp_path / "runs" / "close-box-adaptive" / "seed_000"  # a later release's run
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"format_version": 2, "skill": "close-box"}))
    (run / "state.json").write_text(json.dumps({"format_version": 2, "episode": 3}))
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    tiny = dict(n_episodes=1, n_iterations=1, n_eval=1, only=r"^close-box adaptive$")
    summary = run_experiment("fig8", tmp_path, seeds=[0], workers=1, show_progress=False, **tiny)
    (error,) = summary["errors"]
    assert error["error"].startswith(
        f"ValueError: {run / 'config.json'}: expected a run folder of format_version 1"
    )
    assert "got format_version 2" in error["error"]
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing lost
    assert "| failed runs | 1 |" in (tmp_path / "report.md").read_text()


def test_an_experiment_reports_both_evaluations_each_from_its_own_executions(tmp_path):
    """fig8's runs are evaluated by samples and by the mean path: the summary's medians of each
    are those of its own executions in the logs, counted here; the report and the figures give
    each, saying which is which."""
    from keyframe_lfd.improve import read_log

    tiny = dict(n_episodes=1, n_iterations=1, n_eval=3, only=r"^close-box adaptive$")
    summary = run_experiment("fig8", tmp_path, seeds=[0, 1], workers=1, show_progress=False, **tiny)
    v = summary["variants"]["close-box adaptive"]
    per_seed = {"sample": [], "mean": []}
    for run in sorted((tmp_path / "runs").glob("*/seed_*")):
        initial = next(r for r in read_log(run) if r["type"] == "episode")
        for ev, key in (("sample", "evaluation"), ("mean", "mean_evaluation")):
            per_seed[ev].append(np.mean([bool(x["oracle"]) for x in initial[key]]))
        assert len(initial["evaluation"]) == len(initial["mean_evaluation"]) == 3
    for ev in ("sample", "mean"):
        assert v["evaluations"][ev]["median_initial_oracle"] == pytest.approx(
            float(np.median(per_seed[ev]))
        )
    assert v["median_initial_oracle"] == v["evaluations"]["sample"]["median_initial_oracle"]
    report = (tmp_path / "report.md").read_text()
    assert "Evaluated by samples of each episode's model at lambda = 1" in report
    assert "Evaluated by each episode's mean path (optimalPath" in report
    assert "fig8_close-box_success.png" in summary["figures"]
    assert "fig8_close-box_success_mean.png" in summary["figures"]
    # the claims that rest on this experiment's own lines, in its summary and its report
    keys = {r["key"] for r in summary["claims"]}
    assert "fig8-close-box-adaptive-within-10" in keys and "robot-sooner" not in keys
    assert "## The paper's claims" in report and "Holm's correction" in report


def test_every_table_recomputes_from_the_published_runs(tmp_path):
    """What docs/results commits (each run published: scripts/publish_runs.py) is enough: the
    experiment given again on the published runs alone reuses them and recomputes the same
    tables, and writes the same report."""
    import shutil

    from keyframe_lfd.runfolder import RunFolder

    tiny = dict(n_episodes=1, n_iterations=2, n_eval=2, only=r"^(close-box|pour) adaptive$")
    first = run_experiment(
        "fig8", tmp_path / "a", seeds=[0, 1], workers=1, show_progress=False, **tiny
    )
    for run in sorted((tmp_path / "a" / "runs").glob("*/seed_*")):
        RunFolder(run).publish(tmp_path / "b" / "runs" / run.relative_to(tmp_path / "a" / "runs"))
    assert not list((tmp_path / "b").rglob("log.jsonl"))  # only the published logs
    again = run_experiment(
        "fig8", tmp_path / "b", seeds=[0, 1], workers=1, show_progress=False, **tiny
    )
    assert again["reused_runs"] == again["n_runs"] == 4
    for key in ("variants", "recognition", "verdicts_by_outcome"):  # rates and counts: exact
        assert json.dumps(again[key], sort_keys=True) == json.dumps(first[key], sort_keys=True)
    for skill, errors in first["pose_error"].items():
        for stat, x in errors.items():  # of values to 6 digits: off by 5e-6 of the largest
            if x is None or stat == "n":
                assert again["pose_error"][skill][stat] == x
                continue
            expected = pytest.approx(x, abs=5e-6 * errors[stat.split("_")[0] + "_max"])
            assert again["pose_error"][skill][stat] == expected, (skill, stat)
    shutil.copy(tmp_path / "a" / "summary.json", tmp_path / "b" / "summary.json")
    from keyframe_lfd.report import write_report

    a = write_report(tmp_path / "a").read_text()
    b = write_report(tmp_path / "b").read_text()
    assert a == b
