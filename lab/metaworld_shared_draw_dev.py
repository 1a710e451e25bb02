"""Why Algorithm 1 finds so few successes from Meta-World's bad models: the paper's ``sample``
draws each keyframe independently, while the bad demonstrations' bias moves all of a
demonstration's keyframes together. Measured on development seeds only.

Per task and development seed, the bad model of ``experiment metaworld`` (the run layer's
``prepare_skill``, 10 demonstrations) is executed ``--samples`` times at each step size of
``--lambdas`` two ways, on the same placements:

* ``paper``: :meth:`~keyframe_lfd.models.ActionModel.sample`, ``N(mu_i, lambda Sigma_i)`` per
  keyframe, independently;
* ``shared``: one standard normal draw ``z`` (D,) for the whole path,
  ``mu_i + sqrt(lambda) sigma_i * z``: every keyframe as far off its mean, in its own spread, in
  the same direction, as a demonstration's bias moves them.

It prints the oracle's successes (Meta-World's ``info["success"]``) and the goal model's
acceptances of each. Not a method: a diagnosis of where the successes are. Runs in the
Meta-World venv (backs docs/decisions/metaworld.md, "Meta-World: Algorithm 1 with fig8's
settings")::

    .venv-metaworld/bin/python lab/metaworld_shared_draw_dev.py --seeds 50,51 \\
        --tasks dial-turn-v3,basketball-v3
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np
from _seeds import development_seeds


def shared_sample(action, scale: float, rng: np.random.Generator) -> np.ndarray:
    """The ``shared`` draw: one ``z`` for every keyframe of the most likely path, (m, D)."""
    path = action.path()
    mean = action.hmm.means_[path]
    std = np.sqrt(np.einsum("nii->ni", action.hmm.covars_)[path])
    z = rng.standard_normal(mean.shape[1])
    return action.layout.project(mean + np.sqrt(scale) * std * z)


def main(argv: list[str] | None = None) -> int:
    warnings.filterwarnings("ignore", module="metaworld")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--seeds", type=development_seeds, default="50", help="development seeds: 50,51 or 50-52"
    )
    p.add_argument("--tasks", default="box-close-v3,basketball-v3,dial-turn-v3,door-unlock-v3")
    p.add_argument("--samples", type=int, default=20, help="executions per way and lambda")
    p.add_argument("--lambdas", default="1,1.5", help="step sizes (comma-separated)")
    a = p.parse_args(argv)
    from keyframe_lfd.environment import execute_keyframes
    from keyframe_lfd.run import make_skill_env, prepare_skill

    seeds = a.seeds
    lambdas = [float(x) for x in a.lambdas.split(",")]
    totals: dict[tuple[str, str, float], list[int]] = {}
    for task in a.tasks.split(","):
        skill = "metaworld:" + task
        env = make_skill_env(skill)
        try:
            for seed in seeds:
                setup = prepare_skill(skill, "bad", 10, seed, env=env)
                for lam in lambdas:
                    for way in ("paper", "shared"):
                        rng = np.random.default_rng([seed, 2])  # the same placements each way
                        draw = np.random.default_rng([seed, 3, int(lam * 100)])
                        ok = acc = 0
                        for _ in range(a.samples):
                            x = (
                                setup.action_model.sample(lam, draw)
                                if way == "paper"
                                else shared_sample(setup.action_model, lam, draw)
                            )
                            out = execute_keyframes(x, setup.goal_model, env, rng)
                            ok += bool(out.oracle)
                            acc += bool(out.g)
                        t = totals.setdefault((task, way, lam), [0, 0, 0])
                        t[0] += ok
                        t[1] += acc
                        t[2] += a.samples
                        print(
                            f"{task:28s} seed {seed} lambda {lam:3.1f} {way:6s} "
                            f"successes {ok:2d}/{a.samples} accepted {acc:2d}",
                            flush=True,
                        )
        finally:
            env.close()
    print()
    for (task, way, lam), (ok, acc, n) in totals.items():
        print(f"{task:28s} lambda {lam:3.1f} {way:6s} successes {ok}/{n} accepted {acc}/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
