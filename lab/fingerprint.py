"""What the hot paths compute, written down to the last bit, to check a speed-up changed nothing.

A behaviour-preserving change must give the same numbers: run this script with the code before
the change and with the code after it, then compare the two files::

    PYTHONPATH=/path/to/old/src python lab/fingerprint.py --out /tmp/before.pkl
    PYTHONPATH=src python lab/fingerprint.py --out /tmp/after.pkl
    python lab/fingerprint.py --compare /tmp/before.pkl /tmp/after.pkl

What it records (development seeds only):

``executions``
    ``--runs`` executions of the teacher's good and bad keyframes of each skill, under the
    simulation's conditions and the robot's (compliant arm, self-filter, perceived frame): the
    whole :class:`~keyframe_lfd.environment.Execution` (observations, hidden entries, trajectory,
    verdict, reason, the oracle's measurements, the end-effector poses) and the final
    simulator state (``mjSTATE_FULLPHYSICS``), plus what ``reset`` returned.
``percepts``
    Every field of the :class:`~keyframe_lfd.perception.Percept` of each frame those
    executions rendered (with and without the robot's mask).
``models``
    ``GoalModel.learn`` and ``ActionModel.learn`` on the scaling benchmark's synthetic data
    (every parameter, the BIC scores, the calibration, the log-likelihood and verdict of
    ``monitor`` on held-out sequences), with the default and with the absolute tolerance.

``--compare`` prints, per section, how many values differ (NaN equals NaN, -0.0 equals 0.0 as
numbers; bit-level differences of floats are reported as differences) and exits 1 if any does.

Backs docs/decisions/speed.md, "Speed: the figures short of their targets, and where their time
goes" (the speed-ups that are in are behaviour-preserving, bit for bit);
``scripts/compare_results.py`` does the same for whole experiment folders.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _seeds import development_seed  # noqa: E402

#: The benchmarks' folder: ``bench_scaling``'s synthetic data are the models section's.
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _execution(ex, env) -> dict:
    import mujoco

    state = np.empty(mujoco.mj_stateSize(env.model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(env.model, env.data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    info = ex.info
    return {
        "observations": np.array(ex.observations),
        "hidden": None if ex.hidden is None else np.array(ex.hidden),
        "trajectory": np.array(ex.trajectory),
        "success": ex.success,
        "reason": ex.reason,
        "oracle": info.get("oracle"),
        "record": info.get("record"),
        "ee_poses": info.get("ee_poses"),
        "keyframe_times": info.get("keyframe_times"),
        "observation_valid": info.get("observation_valid"),
        "sim_time": info.get("timing", {}).get("sim_time"),
        "state": state,
    }


def _percept(p) -> dict:
    fields = ("points", "colors", "normals", "mask", "box_center", "box_yaw", "box_size")
    fields += ("box_axes", "plane_normal", "plane_offset", "features", "visible_fraction")
    return {f: getattr(p, f) for f in fields + ("hidden",)}


def executions(runs: int, seed: int) -> tuple[dict, dict]:
    from keyframe_lfd.geometry import to_robot_frame
    from keyframe_lfd.perception import perceive
    from keyframe_lfd.run import ROBOT, SIMULATION
    from keyframe_lfd.sim import make_env
    from keyframe_lfd.sim import teacher as T

    out, percepts = {}, {}
    for cname, cond in (("simulation", SIMULATION), ("robot", ROBOT)):
        for skill in ("close-box", "pour"):
            env = make_env(skill, **cond.env())
            rng = np.random.default_rng(seed)
            for i in range(runs):
                good, bad = T.demo_keyframes(skill, "bad", rng)
                for kind, kf in (("good", good), ("bad", bad)):
                    obj = env.reset(rng)
                    ex = env.execute(to_robot_frame(kf, obj), record_frames=True)
                    key = f"{cname}/{skill}/{i}/{kind}"
                    out[key] = {"reset": obj, **_execution(ex, env)}
                    for k, f in enumerate(ex.info.get("frames", [])):
                        for masked in (False, True):
                            if masked and f.robot_mask is None:
                                continue
                            try:
                                p = perceive(
                                    f.rgb,
                                    f.depth,
                                    f.K,
                                    f.T_cam,
                                    env.target_rgb,
                                    exclude_mask=f.robot_mask if masked else None,
                                )
                                percepts[f"{key}/{k}/{masked}"] = _percept(p)
                            except ValueError as exc:
                                percepts[f"{key}/{k}/{masked}"] = str(exc)
            env.close()
    return out, percepts


def models() -> dict:
    sys.path.insert(0, str(BENCHMARKS))
    from bench_scaling import action_demos, goal_demos

    from keyframe_lfd.models import ActionModel, GoalModel

    def hmm(h) -> dict:
        keys = ("startprob_", "endprob_", "transmat_", "means_", "covars_", "log_likelihood_")
        return {k: getattr(h, k) for k in keys + ("n_iter_", "bic_scores_")}

    out = {}
    for tpo in ("default", None):
        kw = {} if tpo == "default" else {"tol_per_observation": None}
        for n in (10, 40):
            demos = goal_demos(n)
            g = GoalModel.learn(demos, random_state=0, **kw)
            held = goal_demos(6, seed=7)
            scores = [g.monitor(q, return_log_likelihood=True) for q in held]
            hidden = np.zeros_like(held[0], dtype=bool)
            hidden[1, 30:50] = True
            scores.append(g.monitor(held[0], hidden, return_log_likelihood=True))
            cal = g.calibration
            out[f"goal/{tpo}/{n}"] = {
                **hmm(g.hmm),
                "mean": g.mean,
                "scale": g.scale,
                "threshold": g.threshold,
                "loo": cal.loo_log_likelihoods,
                "null": cal.null_log_likelihoods,
                "monitor": scores,
            }
        for m in (4, 16):
            a = ActionModel.learn(action_demos(m), random_state=0, **kw)
            out[f"action/{tpo}/{m}"] = {
                **hmm(a.hmm),
                "path": a.path(),
                "sample": a.sample(1.5, np.random.default_rng(3)),
            }
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.dtype.kind == "f":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return a == b


def compare(before: Path, after: Path) -> bool:
    a = pickle.loads(before.read_bytes())
    b = pickle.loads(after.read_bytes())
    ok = True
    for section in sorted(set(a) | set(b)):
        if section not in a or section not in b:
            print(f"{section}: recorded in one file only, not compared")
            continue
        xa, xb = a.get(section, {}), b.get(section, {})
        keys = sorted(set(xa) | set(xb))
        bad = [k for k in keys if k not in xa or k not in xb or not _same(xa[k], xb[k])]
        print(f"{section}: {len(keys) - len(bad)} of {len(keys)} identical")
        for k in bad[:10]:
            fields = (
                [f for f in xa[k] if not _same(xa[k][f], xb[k].get(f))]
                if isinstance(xa.get(k), dict) and isinstance(xb.get(k), dict)
                else ["(missing)"]
            )
            print(f"  differs: {k}: {fields}")
        ok &= not bad
    print("identical" if ok else "DIFFERENT")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--runs", type=int, default=2, help="teacher draws per skill and conditions")
    ap.add_argument("--seed", type=development_seed, default=53)
    ap.add_argument("--sections", default="executions,models")
    args = ap.parse_args()
    if args.compare:
        sys.exit(0 if compare(*args.compare) else 1)
    if args.out is None:
        ap.error("expected --out FILE or --compare BEFORE AFTER")
    import keyframe_lfd

    print(f"fingerprint of {keyframe_lfd.__file__}")
    rec: dict = {}
    sections = args.sections.split(",")
    if "executions" in sections:
        rec["executions"], rec["percepts"] = executions(args.runs, args.seed)
    if "models" in sections:
        rec["models"] = models()
    args.out.write_bytes(pickle.dumps(rec))
    print(f"wrote {args.out}: " + ", ".join(f"{k} {len(v)}" for k, v in rec.items()))


if __name__ == "__main__":
    main()
