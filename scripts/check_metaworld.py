"""Run keyframe_lfd's Meta-World adapter on Meta-World itself (``make check-metaworld``).

Runs in a virtual environment with the ``metaworld`` extra (metaworld 3.1.1, which pins
mujoco 3.3.0); not part of the test suite, whose tests of the adapter use a fake. It

1. checks that the installed versions are the measured ones (metaworld 3.1.1, mujoco 3.3.0);
2. runs every Meta-World v3 task with a scripted policy by name: a reset (a new placement each
   time, the same placement for the same seed) and one execution of two keyframes above the
   object, whose observations and oracle must be well-formed;
3. makes three expert demonstrations of box-close-v3, learns the two models and evaluates the
   action model's mean path;
4. runs one episode of Algorithm 1 through the run layer (``metaworld:box-close-v3``).

Prints ``check-metaworld: OK`` at the end, or stops at the first failed check (exit status 1).
"""

from __future__ import annotations

import sys
import tempfile
import time
import warnings
from importlib.metadata import version

import numpy as np


def check(cond: bool, what: str) -> None:
    print(("  ok    " if cond else "  FAIL  ") + what)
    if not cond:
        sys.exit(1)


def main() -> int:
    warnings.filterwarnings("ignore", module="metaworld")  # its policies warn on clipped gains
    from keyframe_lfd.backends import metaworld as mw
    from keyframe_lfd.models import learn_models
    from keyframe_lfd.run import RunSpec, method_config, run_one

    print("versions")
    check(version("metaworld") == "3.1.1", f"metaworld {version('metaworld')}")
    check(version("mujoco") == "3.3.0", f"mujoco {version('mujoco')}")

    print("every task with a scripted policy, by name")
    names = mw.task_names()
    check(len(names) >= 49 and "box-close-v3" in names, f"{len(names)} tasks")
    t0 = time.perf_counter()
    for name in names:
        env = mw.make_env(name)
        a = env.reset(np.random.default_rng(0))
        b = env.reset(np.random.default_rng(1))
        again = env.reset(np.random.default_rng(0))
        above = np.c_[np.tile(a[0, :3] + [0, 0, 0.15], (2, 1)), [0.0, 0.0], [-1.0, -1.0]]
        ex = env.execute(mw.LAYOUT.to_robot_frame(above, a))
        ok = (
            np.array_equal(a, again)
            and not np.array_equal(a, b)
            and ex.observations.shape == (2, 10 * env.n_objects)
            and np.all(np.isfinite(ex.observations))
            and ex.success in (True, False)
        )
        check(ok, f"{name}: reset, execute ({ex.info['record']['steps']} steps)")
        env.close()
    print(f"  ({time.perf_counter() - t0:.0f} s)")

    print("box-close-v3: expert demonstrations, models, the mean path")
    env = mw.make_env("box-close-v3")
    demos = mw.expert_demos(env, "good", 3, np.random.default_rng(0))
    check(len(demos) == 3, "3 demonstrations, each executed successfully")
    action, goal = learn_models(demos, random_state=0, layout=mw.LAYOUT)
    check(action.layout == mw.LAYOUT, f"action model: {action.n_states} states")
    rng = np.random.default_rng(1)
    outcomes = []
    for _ in range(3):
        frames = env.reset(rng)
        ex = env.execute(mw.LAYOUT.to_robot_frame(action.mean_keyframes(), frames))
        outcomes.append((ex.success, goal.monitor(ex.observations)))
    check(True, f"mean path, (oracle, goal model) x3: {outcomes}")

    print("Algorithm 1 through the run layer")
    cfg = method_config("alg1", n_episodes=1, n_iterations=2, n_eval=2, n_restarts=2)
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_one(RunSpec("metaworld:box-close-v3", "bad", 0, cfg), tmp)
    check(len(summary["episodes"]) == 1, f"{summary['skill']}: 1 episode, done")
    print("check-metaworld: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
