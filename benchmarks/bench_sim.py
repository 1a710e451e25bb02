"""Time one execution of each simulated skill, and (with ``--rates``) measure the success rates of
models learned from the scripted teacher's demonstrations.

Timing: for each skill, ``--runs`` executions of the teacher's keyframes (with its variation, at
random object poses, real perception; teacher seed 50, a development seed). Prints the median
and maximum wall time per execution, the median CPU time, the simulated time, the real-time
factor (simulated / wall seconds), and the share of physics, IK, trajectory, rendering and
perception in the wall time. Figures (``_bench.report``): ``close_box_execution_s`` (median wall
seconds, target 0.3) and ``pour_execution_s`` (target 0.5). ``--settle-tolerance`` times the
simulation with early-ending settles (:attr:`keyframe_lfd.sim.env.SimConfig.settle_tolerance`).

Rates: for each skill and kind, 10 demonstrations, action and goal models learned from them, then
``--n`` executions of samples of the action model at random object poses; prints the oracle's
success rate, the goal model's success rate and their agreement.

Usage::

    .venv/bin/python benchmarks/bench_sim.py [--runs 20] [--rates] [--n 20] [--seed 50]
        [--profile 25]   # also cProfile the timed executions: the 25 costliest functions
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _bench import report  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.sim import SKILLS, get_skill, make_env  # noqa: E402
from keyframe_lfd.sim import teacher as T  # noqa: E402

TARGETS_S = {"close-box": 0.3, "pour": 0.5}


def time_skill(skill: str, runs: int, seed: int, profile: int = 0, **config) -> None:
    t0 = time.perf_counter()
    env = make_env(skill, **config)
    build = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    # one warm-up execution (first renders compile shaders)
    env.reset(rng)
    env.execute(to_robot_frame(get_skill(skill).script("good", 0.0), env.object_pose))
    rows = []
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
    for _ in range(runs):
        good, _ = T.demo_keyframes(skill, "good", rng)
        obj = env.reset(rng)
        t, c = time.perf_counter(), time.process_time()
        if prof is not None:
            prof.enable()
        ex = env.execute(to_robot_frame(good, obj))
        if prof is not None:
            prof.disable()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        tim = ex.info["timing"]
        if "sim_time" not in tim:  # refused before moving (e.g. unreachable): nothing to time
            print(f"  skipped one demonstration: {ex.reason}")
            continue
        rows.append(
            (
                wall,
                tim["sim_time"],
                tim["physics"],
                tim["ik"],
                tim["render"],
                tim["perception"],
                tim["trajectory"],
                bool(ex.success),
                cpu,
            )
        )
    env.close()
    if prof is not None:
        import pstats

        print(f"{skill}: cProfile of {runs} executions (times include the profiler's overhead)")
        pstats.Stats(prof).sort_stats("tottime").print_stats(profile)
    a = np.array(rows, dtype=float)
    wall, sim, cpu = a[:, 0], a[:, 1], a[:, 8]
    share = a[:, 2:7].sum(axis=0) / wall.sum()
    target = TARGETS_S[skill]
    print(
        f"{skill:9s}  wall/execution median {np.median(wall):.3f} s  max {wall.max():.3f} s  "
        f"CPU median {np.median(cpu):.3f} s  simulated {np.median(sim):.2f} s  "
        f"real-time factor {np.median(sim / wall):.1f}x"
    )
    print(
        f"{'':9s}  share of wall time: physics {share[0]:.0%}  ik {share[1]:.0%}  "
        f"trajectory {share[4]:.0%}  rendering {share[2]:.0%}  perception {share[3]:.0%}  "
        f"other {1 - share.sum():.0%}  | oracle success {a[:, 7].mean():.0%} of {len(a)}  "
        f"| env build {build:.2f} s"
    )
    suffix = "" if not config else "_" + "_".join(f"{k}{v}" for k, v in config.items())
    report(
        f"{skill.replace('-', '_')}_execution_s{suffix}",
        float(np.median(wall)),
        target,
        "s",
        f"median wall of {len(a)}; CPU median {np.median(cpu):.3f} s",
    )


def rates(n: int, seed: int) -> None:
    from keyframe_lfd.models import learn_models
    from keyframe_lfd.sim.evaluate import evaluate

    print(
        f"\nsuccess rates of models learned from 10 demonstrations, {n} executions each "
        f"(demo seed {seed}, evaluation seed {seed + 1000})"
    )
    print(f"{'skill':9s} {'kind':9s} {'oracle':>7s} {'goal':>6s} {'agree':>6s}  seconds")
    for skill, spec in SKILLS.items():
        kinds = tuple(spec.kinds)
        env = make_env(skill)
        for kind in kinds:
            t = time.perf_counter()
            demos = T.generate_demos(skill, kind, 10, rng=seed, env=env)
            action, goal = learn_models(demos, random_state=0)
            ev = evaluate(env, action, goal, n=n, rng=seed + 1000)
            print(
                f"{skill:9s} {kind:9s} {ev.oracle_success_rate:7.0%} "
                f"{ev.goal_acceptance_rate:6.0%} {ev.agreement:6.0%}  "
                f"{time.perf_counter() - t:.0f}"
            )
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description="time the MuJoCo simulation of the two skills")
    ap.add_argument("--runs", type=int, default=20, help="timed executions per skill")
    ap.add_argument("--rates", action="store_true", help="also measure learned-model rates")
    ap.add_argument("--n", type=int, default=20, help="executions per kind for --rates")
    ap.add_argument("--seed", type=int, default=50)
    ap.add_argument("--settle-tolerance", type=float, default=None)
    ap.add_argument("--profile", type=int, default=0, help="print the N costliest functions")
    args = ap.parse_args()
    config = {}
    if args.settle_tolerance is not None:
        config["settle_tolerance"] = args.settle_tolerance
    print(
        f"simulation benchmark: {args.runs} executions per skill, real perception, "
        "320x240 overhead RGB-D at each keyframe"
    )
    for skill in ("close-box", "pour"):
        time_skill(skill, args.runs, args.seed, args.profile, **config)
    if args.rates:
        rates(args.n, args.seed)


if __name__ == "__main__":
    main()
