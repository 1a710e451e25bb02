"""One execution of each simulated skill against the work it cannot avoid, measured side by side.

For each skill, ``--runs`` executions of the scripted teacher's good keyframes (with its
variation, at random object poses, real perception; teacher seed ``--seed``, a development
seed). Each execution is timed whole (``SimEnv.execute``), then its unavoidable work is timed
alone, in the same process right after it:

- **physics**: ``mj_step`` on the same model for the same number of steps, from the same
  initial state with the same controls (MuJoCo's ``rollout``, a loop in C; the execution is
  repeated once with its controls recorded, which must give the same observations, and the
  replay must end in the execution's final state, bit for bit);
- **rendering**: the overhead camera's frames at each keyframe, rendered again from the states
  the execution rendered them in;
- **perception**: those frames perceived again (``SimEnv.observe``, as the execution does).

Figure ``<skill>_execution_vs_limit``: the median over executions of ``execution / (physics +
rendering + perception)``, target <= 1.15. Also printed: the physics steps per execution and per
keyframe and how many of them are settles (the lever the issue names; ending a settle at rest
changes results and is not the default: ``--settle-tolerance`` measures what it would save), and
where the rest of the execution's time goes (its own timing: IK, the controller's Python, the
trajectory, fault checks).

Usage::

    .venv/bin/python benchmarks/bench_sim.py [--runs 10] [--seed 50] [--robot]
        [--settle-tolerance 0.01] [--profile 25]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")  # as the command line sets it

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _bench import report  # noqa: E402
from mujoco import rollout  # noqa: E402

from keyframe_lfd.geometry import to_robot_frame  # noqa: E402
from keyframe_lfd.run import ROBOT, SIMULATION  # noqa: E402
from keyframe_lfd.sim import make_env  # noqa: E402
from keyframe_lfd.sim import teacher as T  # noqa: E402

TARGET = 1.15
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


def _get_state(m, d, spec) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, out, spec)
    return out


def _replay_inputs(env, start: np.ndarray, keyframes: np.ndarray, reference):
    """Run the execution again from ``start`` (an mjSTATE_INTEGRATION state), recording the
    controls of every physics step and the full state at every overhead frame."""
    m, d = env.model, env.data
    mujoco.mj_setState(m, d, start, _INTEGRATION)
    mujoco.mj_forward(m, d)
    env.reference = reference
    ctl = env._robot.controller
    ctl.ctrl_log = []
    states: list[np.ndarray] = []
    render = env.render_overhead

    def recording_render():
        states.append(_get_state(m, d, _FULL))
        return render()

    env.render_overhead = recording_render
    try:
        ex = env.execute(keyframes)
    finally:
        ctrls, ctl.ctrl_log = ctl.ctrl_log, None
        del env.render_overhead
    return ex, np.array(ctrls), states, _get_state(m, d, _FULL)


def one_execution(env, keyframes: np.ndarray, data_for_replay) -> dict:
    """Time one execution and, alone, its physics, rendering and perception."""
    m, d = env.model, env.data
    start = _get_state(m, d, _INTEGRATION)
    reference = env.reference
    t0 = time.perf_counter()
    ex = env.execute(keyframes)
    wall = time.perf_counter() - t0
    if "sim_time" not in ex.info["timing"]:
        return {}
    again, ctrls, states, final = _replay_inputs(env, start, keyframes, reference)
    if not np.array_equal(ex.observations, again.observations, equal_nan=True):
        raise RuntimeError("the execution repeated from its start state saw other observations")
    # physics alone: the same steps, from the same state, in C
    mujoco.mj_setState(m, d, start, _INTEGRATION)
    init = _get_state(m, d, _FULL)
    warm = d.qacc_warmstart.copy()
    t0 = time.perf_counter()
    out, _ = rollout.rollout(
        m, data_for_replay, init[None], ctrls[None], initial_warmstart=warm[None]
    )
    physics = time.perf_counter() - t0
    if not np.array_equal(out[0, -1], final):
        raise RuntimeError("mj_step's replay of the execution's controls ended elsewhere")
    # rendering and perception alone, from the states the frames were taken in
    render = perception = 0.0
    for s in states:
        mujoco.mj_setState(m, d, s, _FULL)
        mujoco.mj_forward(m, d)
        t0 = time.perf_counter()
        frame = env.render_overhead()
        t1 = time.perf_counter()
        try:
            env.observe(frame)
        except Exception:  # the execution's perception failed here too: its time still counts
            pass
        perception += time.perf_counter() - t1
        render += t1 - t0
    limit = physics + render + perception
    tim = ex.info["timing"]
    return {
        "wall": wall,
        "limit": limit,
        "physics": physics,
        "render": render,
        "perception": perception,
        "steps": len(ctrls),
        "keyframes": len(keyframes),
        "frames": len(states),
        "own": tim,
        "success": bool(ex.success),
    }


def time_skill(skill: str, runs: int, seed: int, conditions, profile: int = 0, **config) -> None:
    env = make_env(skill, **conditions.env(), **config)
    replay_data = mujoco.MjData(env.model)
    rng = np.random.default_rng(seed)
    good, _ = T.demo_keyframes(skill, "good", rng)
    env.execute(to_robot_frame(good, env.reset(rng)))  # warm-up: the first renders compile
    rows = []
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
    for _ in range(runs):
        good, _ = T.demo_keyframes(skill, "good", rng)
        kf = to_robot_frame(good, env.reset(rng))
        if prof is not None:
            prof.enable()
        r = one_execution(env, kf, replay_data)
        if prof is not None:
            prof.disable()
        if not r:
            print("  skipped one demonstration (refused before moving)")
            continue
        rows.append(r)
    env.close()
    ratios = [r["wall"] / r["limit"] for r in rows]
    med = lambda k: statistics.median(r[k] for r in rows)  # noqa: E731
    nsub = env._nsub
    settle_ticks = round(env.config.settle_time * env.config.control_rate)
    final_ticks = round(env.config.final_settle_time * env.config.control_rate)
    steps = med("steps")
    kfs = med("keyframes")
    settle = (settle_ticks * kfs + final_ticks) * nsub
    own = {k: statistics.median(r["own"][k] for r in rows) for k in rows[0]["own"]}
    print(
        f"{skill}: {len(rows)} executions, median wall {med('wall'):.3f} s; alone: physics "
        f"{med('physics'):.3f} s, rendering {med('render'):.3f} s, perception "
        f"{med('perception'):.3f} s ({med('frames'):.0f} frames)"
    )
    print(
        f"  physics steps: {steps:.0f} per execution, {steps / kfs:.0f} per keyframe "
        f"({kfs:.0f} keyframes), of which settles {settle:.0f} ({settle / steps:.0%}); "
        f"{1e6 * med('physics') / steps:.0f} us per mj_step"
    )
    rest = own["total"] - own["physics"] - own["ik"] - own["render"] - own["perception"]
    print(
        f"  the execution's own timing: physics with the controller {own['physics']:.3f} s "
        f"(mj_step alone {med('physics'):.3f}), IK {own['ik']:.3f}, rendering "
        f"{own['render']:.3f}, perception {own['perception']:.3f}, trajectory "
        f"{own['trajectory']:.3f}, the rest (fault checks, oracle) {rest:.3f}; oracle success "
        f"{np.mean([r['success'] for r in rows]):.0%}"
    )
    if prof is not None:
        import pstats

        print(f"{skill}: cProfile of {runs} executions and their replays")
        pstats.Stats(prof).sort_stats("tottime").print_stats(profile)
    tag = skill.replace("-", "_") + ("" if conditions == SIMULATION else "_robot")
    tag += "".join(f"_{k}{v}" for k, v in config.items())
    report(
        f"{tag}_execution_vs_limit",
        statistics.median(ratios),
        TARGET,
        "mj_step + rendering + perception of its frames, each alone",
        f"{conditions.describe()}; median of {len(rows)}; {steps:.0f} steps, "
        f"{steps / kfs:.0f} per keyframe",
        execution_s=med("wall"),
        limit_s=med("limit"),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="timed executions per skill")
    ap.add_argument("--seed", type=int, default=50)
    ap.add_argument("--skills", nargs="+", default=["close-box", "pour"])
    ap.add_argument(
        "--robot", action="store_true", help="the robot conditions (fig8) instead of fig7's"
    )
    ap.add_argument("--settle-tolerance", type=float, default=None)
    ap.add_argument("--profile", type=int, default=0, help="print the N costliest functions")
    args = ap.parse_args()
    config = {}
    if args.settle_tolerance is not None:
        config["settle_tolerance"] = args.settle_tolerance
    conditions = ROBOT if args.robot else SIMULATION
    for skill in args.skills:
        time_skill(skill, args.runs, args.seed, conditions, args.profile, **config)


if __name__ == "__main__":
    main()
