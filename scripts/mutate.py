"""Mutation testing of the modules the published results rest on (``make mutate``).

Each module is mutated by mutmut (pinned in the ``mutate`` extra) and tested only against the
test files that mirror it, in a work folder of its own under ``.mutmut/<module>/`` (kept, so that
a second run re-tests only what changed). A module's score is the share of its non-equivalent
mutants that a test kills; the equivalent ones (no behaviour can tell them apart) are listed with
their reason in ``docs/mutation/equivalent/<module>.toml``. The scores, the survivors and the
equivalents are written to ``docs/mutation/README.md``.

    python scripts/mutate.py --constants     # every module and the constants, then the report
    python scripts/mutate.py layout metrics  # some modules (the report keeps the others' rows)
    python scripts/mutate.py --report-only   # the report from the work folders as they are
    python scripts/mutate.py --list          # the modules, their sources and tests

mutmut mutates function and method bodies, not module-level assignments: a skill's physical
constants (numbers bound at module level) are each run at 5 and 1/5 times their value, one at a
time, against the same tests, and reported beside the score.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutmut"
DOCS = ROOT / "docs" / "mutation"
EQUIVALENT = DOCS / "equivalent"  # one TOML file per module
REPORT = DOCS / "README.md"
SCORES = DOCS / "scores.json"
TARGET_SCORE = 0.90


@dataclass(frozen=True)
class Target:
    """One module under mutation: its source (under ``src/keyframe_lfd``), the tests that
    mirror it, and optionally the functions that count (mutmut names, ``fnmatch`` patterns on
    ``Class.method`` / ``function``; all when empty)."""

    source: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()
    why: str = ""
    constants: bool = False


#: the modules whose numbers the published results rest on (issue: "Tests that catch")
TARGETS: dict[str, Target] = {
    "hmm": Target("hmm.py", ("tests/test_hmm.py",)),
    "hmm_kernels": Target(
        "_hmm_kernels.py", ("tests/test_hmm.py",), why="Baum-Welch's batched kernels (issue 40)"
    ),
    "claims": Target(
        "experiments/claims.py", ("tests/test_claims.py",), why="the claims' verdicts (issue 43)"
    ),
    "paths": Target("paths.py", ("tests/test_paths.py",)),
    "trajectory": Target("trajectory.py", ("tests/test_trajectory.py",)),
    "models": Target("models.py", ("tests/test_models.py",)),
    "improve": Target("improve.py", ("tests/test_improve.py",)),
    "map_update": Target(
        "map_update.py", ("tests/test_map_update.py",), why="the MAP method's update (issue 41)"
    ),
    "metrics": Target("metrics.py", ("tests/test_metrics.py",)),
    "run": Target("run.py", ("tests/test_run.py",)),
    "runfolder": Target("runfolder.py", ("tests/test_runfolder.py",)),
    "layout": Target("layout.py", ("tests/test_layout.py",)),
    "dataset": Target("dataset.py", ("tests/test_dataset.py",)),
    "close_box": Target(
        "sim/skills/close_box.py",
        ("tests/test_close_box.py",),
        why="the box's oracle and its physical constants",
        constants=True,
    ),
    "pour": Target(
        "sim/skills/pour.py",
        ("tests/test_pour.py",),
        why="the pour's oracle and its physical constants",
        constants=True,
    ),
    "baselines": Target(
        "baselines/loop.py",
        ("tests/test_baselines_loop.py",),
        functions=(
            "goal_reward",
            "rollout_rewards",
            "run_baseline",
            "_new_run",
            "_update",
            "_rollouts",
            "BaselineState.*",
            "resume_state",
            "_evaluate",
            "_summary_extra",
            "_spread",
            "BaselineConfig.*",
        ),
        why="the search's reward and bookkeeping",
    ),
}

# mutmut's exit codes (mutmut.stats.status_by_exit_code) of a mutant that lived: every test
# passed, or no test covers the line; None is not run yet, any other code (a failing test, a
# timeout, a crash) a kill
SURVIVED = {0, 5, 33}


def _pyproject(target: Target) -> str:
    text = (ROOT / "pyproject.toml").read_text()
    section = {
        "source_paths": ["src/keyframe_lfd"],
        "only_mutate": [f"src/keyframe_lfd/{target.source}"],
        "pytest_add_cli_args_test_selection": list(target.tests),
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-p", "no:xdist"],
        "also_copy": ["tests/"],
        "use_git_change_detection": False,
    }
    lines = ["", "[tool.mutmut]"] + [f"{k} = {json.dumps(v)}" for k, v in section.items()]
    return text + "\n".join(lines) + "\n"


def _workdir(name: str, target: Target, fresh: bool) -> Path:
    work = WORK / name
    if fresh and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    for folder in ("src", "tests"):
        link = work / folder
        if not link.exists():
            link.symlink_to(ROOT / folder)
    (work / "pyproject.toml").write_text(_pyproject(target))
    # mutmut copies a source file once; a changed one must be copied (and mutated) again
    mutated = work / "mutants" / "src" / "keyframe_lfd"
    if mutated.exists():
        for path in sorted((ROOT / "src" / "keyframe_lfd").rglob("*.py")):
            copy = mutated / path.relative_to(ROOT / "src" / "keyframe_lfd")
            if copy.exists() and copy.stat().st_mtime < path.stat().st_mtime:
                copy.unlink()
                meta = copy.with_name(copy.name + ".meta")
                if meta.exists():
                    meta.unlink()
    return work


def _mutmut(work: Path, *args: str) -> subprocess.CompletedProcess:
    """mutmut in ``work``. A run's own output (a progress line per mutant) goes to its log,
    and its last tally is printed every 15 s."""
    # mutmut forks each mutant from a process that has rendered already; Mesa's llvmpipe
    # threads do not survive a fork, so a test that renders in the child would hang until the
    # timeout and count as a kill. Without render threads it renders in the child.
    env = {"LP_NUM_THREADS": "0", **os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "mutmut", *args]
    log_path = work / "mutmut.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT)
        while True:
            try:
                proc.wait(timeout=15)
                break
            except subprocess.TimeoutExpired:
                tally = re.findall(
                    r"(\d+/\d+)\s+🎉 (\d+).*?🙁 (\d+)",
                    log_path.read_text("utf-8", "replace")[-400:],
                )
                if tally:
                    done, killed, survived = tally[-1]
                    print(
                        f"   {done} mutants tested: {killed} killed, {survived} survived",
                        flush=True,
                    )
    return subprocess.CompletedProcess(cmd, proc.returncode)


def _function_of(key: str) -> str:
    """``keyframe_lfd.m.xǁCǁf__mutmut_3`` -> ``C.f``; ``keyframe_lfd.m.x_f__mutmut_3`` -> ``f``."""
    name = key.rsplit(".", 1)[-1].rsplit("__mutmut_", 1)[0]
    if name.startswith("xǁ"):
        return ".".join(name[2:].split("ǁ"))
    return name[2:] if name.startswith("x_") else name


def _counts(target: Target, key: str) -> bool:
    if not target.functions:
        return True
    return any(fnmatch.fnmatchcase(_function_of(key), p) for p in target.functions)


def _results(name: str, target: Target) -> dict[str, int | None]:
    meta = WORK / name / "mutants" / "src" / "keyframe_lfd" / (target.source + ".meta")
    if not meta.exists():
        return {}
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    return {k: v for k, v in codes.items() if _counts(target, k)}


_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
out = {}
for key in json.loads(sys.stdin.read()):
    lines = get_diff_for_mutant(key).splitlines()
    minus = [ln[1:].strip() for ln in lines if ln.startswith("-") and not ln.startswith("---")]
    plus = [ln[1:].strip() for ln in lines if ln.startswith("+") and not ln.startswith("+++")]
    out[key] = [" / ".join(minus), " / ".join(plus)]
print(json.dumps(out))
"""


def _diffs(name: str, keys: list[str]) -> dict[str, tuple[str, str]]:
    """The original and the mutated lines of each mutant (mutmut's own diff, in one process)."""
    if not keys:
        return {}
    proc = subprocess.run(
        [sys.executable, "-c", _DIFFS],
        cwd=WORK / name,
        input=json.dumps(keys),
        text=True,
        capture_output=True,
        check=True,
    )
    return {k: tuple(v) for k, v in json.loads(proc.stdout.splitlines()[-1]).items()}


def _equivalents(module: str) -> list[dict[str, str]]:
    """The module's equivalent mutants: ``[[equivalent]]`` tables of ``function``, ``from``,
    ``to`` (the changed line before and after, stripped) and ``why``."""
    path = EQUIVALENT / f"{module}.toml"
    if not path.exists():
        return []
    return tomllib.loads(path.read_text()).get("equivalent", [])


def _is_equivalent(eqs: list[dict[str, str]], function: str, diff: tuple[str, str]):
    for e in eqs:
        if e["function"] == function and (e["from"], e["to"]) == diff:
            return e
    return None


#: each physical constant is run at these multiples of its value (the issue's 5x friction)
CONSTANT_FACTORS = (5.0, 0.2)


def _physical_constants(target: Target) -> list[tuple[str, int, int]]:
    """The module's numeric module-level constants (an UPPER_CASE name bound to a number, or to
    a tuple of numbers, colours ``*_RGB`` aside) and their lines: what mutmut does not mutate."""
    import ast
    import importlib

    path = ROOT / "src" / "keyframe_lfd" / target.source
    module = importlib.import_module(_module(target))
    out = []
    for node in ast.parse(path.read_text()).body:
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1):
            continue
        name = getattr(node.targets[0], "id", "")
        if not re.fullmatch(r"[A-Z][A-Z0-9_]*", name) or name.endswith("_RGB"):
            continue
        value = getattr(module, name, None)
        items = value if isinstance(value, tuple) else (value,)
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in items)
        if numeric and any(v != 0 for v in items):  # scaling a zero changes nothing
            out.append((name, node.lineno, node.end_lineno))
    return out


def run_constants(name: str, target: Target) -> list[dict]:
    """Each physical constant scaled by each of :data:`CONSTANT_FACTORS`, one at a time, in a
    copy of the package; killed when the mirrored tests fail."""
    copy = WORK / name / "constants"
    if copy.exists():
        shutil.rmtree(copy)
    shutil.copytree(ROOT / "src", copy / "src")
    results = []
    source = ROOT / "src" / "keyframe_lfd" / target.source
    lines = source.read_text().splitlines(keepends=True)
    for const, first, last in _physical_constants(target):
        for factor in CONSTANT_FACTORS:
            expr = "".join(lines[first - 1 : last]).split("=", 1)[1].strip()
            # an integer (a count) stays an integer: rounded, at least 1
            each = f"max(1, round({factor!r} * v)) if isinstance(v, int) else {factor!r} * v"
            scaled = (
                f"{const} = tuple(({each}) for v in {expr})\n"
                if expr.startswith("(")
                else f"{const} = (lambda v: {each})({expr})\n"
            )
            mutated = lines[: first - 1] + [scaled] + lines[last:]
            (copy / "src" / "keyframe_lfd" / target.source).write_text("".join(mutated))
            env = {**os.environ, "PYTHONPATH": str(copy / "src"), "MUJOCO_GL": "egl"}
            cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"]
            cmd += ["-p", "no:randomly", "-p", "no:xdist", *target.tests]
            proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
            killed = proc.returncode != 0
            results.append({"constant": const, "factor": factor, "killed": killed})
            print(f"   {const} x {factor:g}: {'killed' if killed else 'survived'}", flush=True)
    shutil.rmtree(copy)
    return results


def _survivors(name: str, target: Target) -> list[str]:
    """mutmut's names of the mutants that survived the last run and are not listed as
    equivalent (:func:`score`'s survivors)."""
    return [f"{_module(target)}.{x['mutant']}" for x in score(name, target)["survived"]]


def score(name: str, target: Target) -> dict:
    """The module's tally: mutants, killed, equivalent (with reasons) and the survivors."""
    codes = _results(name, target)
    eqs = _equivalents(name)
    survivors, equivalent, unchecked = [], [], 0
    killed = 0
    diffs = _diffs(name, sorted(k for k, c in codes.items() if c in SURVIVED))
    for key, code in sorted(codes.items()):
        if code is None:
            unchecked += 1
        elif code in SURVIVED:
            fn, diff = _function_of(key), diffs[key]
            e = _is_equivalent(eqs, fn, diff)
            item = {
                "mutant": key.rsplit(".", 1)[-1],
                "function": fn,
                "from": diff[0],
                "to": diff[1],
            }
            if e is not None:
                equivalent.append({**item, "why": e["why"]})
            else:
                survivors.append({**item, "no_tests": code != 0})
        else:
            killed += 1
    counted = len(codes) - len(equivalent) - unchecked
    return {
        "module": name,
        "source": f"src/keyframe_lfd/{target.source}",
        "tests": list(target.tests),
        "functions": list(target.functions),
        "mutants": len(codes),
        "killed": killed,
        "equivalent": equivalent,
        "survived": survivors,
        "not_checked": unchecked,
        "score": killed / counted if counted else None,
        "constants": _read_json(WORK / name / "constants.json", []),
    }


def _read_json(path: Path, default):
    return json.loads(path.read_text()) if path.exists() else default


def _write_text(path: Path, text: str) -> None:
    """``text`` to ``path`` atomically (:func:`keyframe_lfd.io.atomic_path`)."""
    from keyframe_lfd.io import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _cell(text: str) -> str:
    return "`" + text.replace("`", "'").replace("|", "\\|")[:110] + "`" if text else "(removed)"


def write_report(scores: dict[str, dict]) -> None:
    DOCS.mkdir(parents=True, exist_ok=True)
    _write_text(SCORES, json.dumps(scores, indent=1, ensure_ascii=False) + "\n")
    lines = [
        "# Mutation scores",
        "",
        "Written by `make mutate` (`python scripts/mutate.py`): mutmut plants one small bug at a",
        "time in a module and runs the tests that mirror it. A module's score is the share of its",
        "non-equivalent mutants that a test kills (a failure, a timeout or a crash); the target is",
        f"{TARGET_SCORE:.0%}. Equivalent mutants change no behaviour any test could see; each is",
        "listed below with its reason (`docs/mutation/equivalent/<module>.toml`). mutmut mutates",
        "function bodies only; a skill's physical constants (module-level numbers) are run by the",
        "script itself at 5 and 1/5 times their value, one at a time, against the same tests.",
        "",
        "| module | tests | mutants | killed | equivalent | survived | score | constants x5, /5 |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in TARGETS:
        s = scores.get(name)
        if s is None:
            lines.append(f"| {name} | | not run | | | | | |")
            continue
        sc = "-" if s["score"] is None else f"{s['score']:.1%}"
        consts = s.get("constants") or []
        cs = f"{sum(c['killed'] for c in consts)} of {len(consts)} killed" if consts else ""
        tests = ", ".join(Path(t).name for t in s["tests"])
        lines.append(
            f"| {name} | {tests} | {s['mutants']} | {s['killed']} | {len(s['equivalent'])} "
            f"| {len(s['survived'])} | {sc} | {cs} |"
        )
    for name in TARGETS:
        s = scores.get(name)
        lived = [c for c in (s or {}).get("constants", []) if not c["killed"]]
        if not s or not (s["survived"] or s["equivalent"] or lived):
            continue
        lines += ["", f"## {name}", ""]
        if lived:
            lines += [
                "Physical constants whose change no test noticed: "
                + ", ".join(f"`{c['constant']}` x {c['factor']:g}" for c in lived)
                + ".",
                "",
            ]
        if s["functions"]:
            lines += [f"Functions counted: {', '.join(s['functions'])}.", ""]
        if s["survived"]:
            lines += ["Surviving:", "", "| function | from | to |", "|---|---|---|"]
            lines += [
                f"| {x['function']} | {_cell(x['from'])} | {_cell(x['to'])} |"
                for x in s["survived"]
            ]
            lines.append("")
        if s["equivalent"]:
            lines += ["Equivalent:", "", "| function | from | to | why |", "|---|---|---|---|"]
            lines += [
                f"| {x['function']} | {_cell(x['from'])} | {_cell(x['to'])} | {x['why']} |"
                for x in s["equivalent"]
            ]
    _write_text(REPORT, "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "modules", nargs="*", help=f"modules to mutate (default: all of {list(TARGETS)})"
    )
    p.add_argument("--list", action="store_true", help="print the modules and their tests")
    p.add_argument("--report-only", action="store_true", help="no mutmut run: the report only")
    p.add_argument("--fresh", action="store_true", help="forget earlier results of these modules")
    p.add_argument(
        "--constants",
        action="store_true",
        help="also run the skills' physical constants at 5x and 1/5 (make mutate does)",
    )
    p.add_argument("--max-children", type=int, default=os.cpu_count() or 1, help="parallel mutants")
    args = p.parse_args(argv)
    unknown = [m for m in args.modules if m not in TARGETS]
    if unknown:
        p.error(f"unknown module(s) {unknown}: expected some of {list(TARGETS)}")
    if args.list:
        for name, t in TARGETS.items():
            fns = f" [{', '.join(t.functions)}]" if t.functions else ""
            print(f"{name:12s} src/keyframe_lfd/{t.source}{fns} <- {', '.join(t.tests)}")
        return 0
    modules = args.modules or list(TARGETS)
    fresh: dict[str, dict] = {}
    for name in modules:
        target = TARGETS[name]
        if not args.report_only:
            work = _workdir(name, target, args.fresh)
            t0 = time.perf_counter()
            print(
                f"== {name}: mutmut over {target.source} <- {', '.join(target.tests)}", flush=True
            )
            before = _survivors(name, target)
            _mutmut(work, "run", "--max-children", str(args.max_children), *_globs(target))
            if before:  # mutmut keeps a result; the survivors meet today's tests again
                print(f"   {len(before)} earlier survivors again", flush=True)
                _mutmut(work, "run", "--max-children", str(args.max_children), *before)
            if target.constants and args.constants:
                print("   physical constants", flush=True)
                out = json.dumps(run_constants(name, target), indent=1)
                _write_text(work / "constants.json", out + "\n")
            print(f"   {time.perf_counter() - t0:.0f} s", flush=True)
        if (WORK / name).exists():
            fresh[name] = score(name, target)
    # another invocation may have written other modules meanwhile: merge, do not overwrite
    scores = _read_json(SCORES, {})
    scores.update(fresh)
    write_report(scores)
    bad = []
    for name in modules:
        s = scores.get(name)
        if s is None or s["score"] is None:
            print(f"{name:12s} no results")
            continue
        flag = "" if s["score"] >= TARGET_SCORE else "   < target"
        print(
            f"{name:12s} {s['score']:6.1%}  {s['killed']} killed of {s['mutants']}, "
            f"{len(s['equivalent'])} equivalent, {len(s['survived'])} survived{flag}"
        )
        if s["score"] < TARGET_SCORE:
            bad.append(name)
    print(f"report: {REPORT.relative_to(ROOT)}")
    return 1 if bad else 0


def _module(target: Target) -> str:
    """The dotted name of the module, ``keyframe_lfd.sim.skills.pour``."""
    return "keyframe_lfd." + re.sub(r"\.py$", "", target.source).replace("/", ".")


def _globs(target: Target) -> list[str]:
    """mutmut's names of the mutants of ``target.functions`` (all of the module when empty)."""
    module = _module(target)
    out = []
    for pattern in target.functions:
        cls, _, fn = pattern.rpartition(".")
        out.append(f"{module}.xǁ{cls}ǁ{fn}__mutmut_*" if cls else f"{module}.x_{fn}__mutmut_*")
    return out


if __name__ == "__main__":
    sys.exit(main())
