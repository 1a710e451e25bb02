"""Where the time of self-improvement goes: one run's episodes, broken down.

For each skill: 10 demonstrations of the bad teacher (seed ``--seed``, a development seed), the
action and goal models learned from them (timed: "initial learning"), then Algorithm 1 for
``--episodes`` episodes of 5 samples, each followed by 10 evaluation executions (as fig7 runs
it). Prints the wall time per episode and its shares: physics, IK, trajectory, rendering and
perception (timed inside ``SimEnv.execute``), the rest of the executions (fault checks, the
oracle, Python), HMM scoring (``GoalModel.monitor``), relearning (``ActionModel.learn``) and
the rest (sampling, run storage). Also prints an estimate of ``experiment fig7 --seeds 5
--workers 2`` from it: fig7's variants x 5 seeds, each run 1 initial learning + an initial
evaluation (10 executions) + fig7's episodes (taken from ``keyframe_lfd.experiments``: 10
variants of 20 episodes), on 2 workers (absolute seconds of this machine, printed only, not a
figure with a target; it assumes two free cores and a per-episode cost like close the box's
measured here). Run by hand: not part of ``make bench``.

Backs docs/decisions/speed.md, "Speed: the figures short of their targets, and where their time
goes" (where a run's time goes beyond the per-execution figures; no entry quotes its numbers).

Usage::

    .venv/bin/python lab/episode_breakdown.py [--skills close-box pour] [--episodes 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

from _seeds import development_seed  # noqa: E402

import keyframe_lfd.improve as improve  # noqa: E402
from keyframe_lfd.experiments import EXPERIMENTS  # noqa: E402
from keyframe_lfd.models import ActionModel, GoalModel  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim.teacher import generate_demos  # noqa: E402

PARTS = ("physics", "ik", "trajectory", "render", "perception")


class TimedEnv:
    """Forwards to a SimEnv and adds up the timing of its executions."""

    def __init__(self, env, totals: dict) -> None:
        self.env, self.totals = env, totals

    def reset(self, rng):
        t0 = time.perf_counter()
        out = self.env.reset(rng)
        self.totals["reset"] += time.perf_counter() - t0
        return out

    def execute(self, keyframes):
        ex = self.env.execute(keyframes)
        tim = ex.info.get("timing", {})
        for k in PARTS:
            self.totals[k] += tim.get(k, 0.0)
        self.totals["execution"] += tim.get("total", 0.0)
        self.totals["executions"] += 1
        return ex

    def __getattr__(self, name):
        return getattr(self.env, name)


class TimedGoal:
    """Forwards to a GoalModel and times its monitoring."""

    def __init__(self, goal: GoalModel, totals: dict) -> None:
        self.goal, self.totals = goal, totals

    def monitor(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = self.goal.monitor(*args, **kwargs)
        self.totals["hmm scoring"] += time.perf_counter() - t0
        return out

    def __getattr__(self, name):
        return getattr(self.goal, name)


def episode_breakdown(skill: str, seed: int, episodes: int) -> dict:
    env = make_env(skill)
    demos = generate_demos(skill, "bad", 10, rng=seed, env=env)
    t0 = time.perf_counter()
    action = ActionModel.learn([d.action_keyframes for d in demos], random_state=seed)
    goal = GoalModel.learn([d.goal_keyframes for d in demos], random_state=seed)
    learn_s = time.perf_counter() - t0
    totals: dict = defaultdict(float)

    class TimedAction(ActionModel):
        @classmethod
        def learn(cls, *args, **kwargs):
            t = time.perf_counter()
            out = ActionModel.learn(*args, **kwargs)
            totals["relearning"] += time.perf_counter() - t
            return out

    starts: list[float] = []
    init_eval: list[float] = []

    def progress(kind, rec):
        if kind == "episode":
            starts.append(time.perf_counter())

    real = improve.ActionModel
    improve.ActionModel = TimedAction
    try:
        with tempfile.TemporaryDirectory() as out:
            cfg = improve.ImproveConfig(n_episodes=episodes, n_iterations=5)
            t_start = time.perf_counter()
            improve.self_improve(
                TimedGoal(goal, totals),
                action,
                [d.action_keyframes for d in demos],
                TimedEnv(env, totals),
                cfg,
                rng=seed,
                out_dir=out,
                progress=progress,
            )
    finally:
        improve.ActionModel = real
    env.close()
    total = starts[-1] - t_start
    init_eval.append(starts[0] - t_start)
    per_episode = (starts[-1] - starts[0]) / episodes
    return {
        "skill": skill,
        "learn_s": learn_s,
        "initial_evaluation_s": init_eval[0],
        "per_episode_s": per_episode,
        "total_s": total,
        "totals": dict(totals),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skills", nargs="+", default=["close-box", "pour"])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seed", type=development_seed, default=50)
    args = ap.parse_args()
    results = {}
    for skill in args.skills:
        r = episode_breakdown(skill, args.seed, args.episodes)
        results[skill] = r
        t = r["totals"]
        whole = r["total_s"]
        execution = t["execution"]
        parts = {k: t[k] for k in PARTS}
        parts["execution, rest"] = execution - sum(parts.values())
        parts["reset"] = t["reset"]
        parts["hmm scoring"] = t["hmm scoring"]
        parts["relearning"] = t["relearning"]
        parts["other"] = whole - execution - t["reset"] - t["hmm scoring"] - t["relearning"]
        print(
            f"{skill}: initial learning {r['learn_s']:.2f} s, initial evaluation "
            f"{r['initial_evaluation_s']:.1f} s, {r['per_episode_s']:.1f} s per episode "
            f"({int(t['executions'])} executions, {execution / t['executions']:.3f} s each)"
        )
        print("  share of the run: " + "  ".join(f"{k} {v / whole:.1%}" for k, v in parts.items()))
    if "close-box" in results:
        r = results["close-box"]
        variants = EXPERIMENTS["fig7"]({})
        runs = 5 * len(variants)
        seconds = sum(
            r["learn_s"] + r["initial_evaluation_s"] + v.config["n_episodes"] * r["per_episode_s"]
            for v in variants
        )
        estimate = 5 * seconds / 2
        print(
            f"estimate of fig7 --seeds 5 --workers 2: {estimate:.0f} s ({runs} runs, 2 free cores)"
        )


if __name__ == "__main__":
    main()
