"""Rename an experiment folder's run folders from display names to slugs (issue 44).

Run folders were named by their variant's display name (``runs/pour adaptive, true object
frame/seed_000``); they are now named by its slug (``runs/pour-adaptive-true-object-frame/
seed_000``, :func:`keyframe_lfd.slug.slug`). This script renames ``EXPERIMENT_DIR/runs/*`` and
rewrites every run name stored beside them (``config.json``'s ``runs[].name``, ``summary.json``'s
``errors[].spec.name`` and ``restarts[].run``, and any path through a run folder in their
strings). The display names in the tables (``summary.json``'s ``variants``, ``papers``, ...) and
in each run's own ``config.json`` stay as they are.

    python scripts/rename_run_folders.py docs/results/fig8 [--dry-run]

Idempotent: a folder already named by its slug is left alone, and a second run changes nothing.
Plain renames (``git add -A`` then shows them as renames).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from keyframe_lfd.io import write_json  # noqa: E402
from keyframe_lfd.runfolder import CONFIG, SUMMARY  # noqa: E402
from keyframe_lfd.slug import slug  # noqa: E402

#: The experiment's files that store run names (``<variant>/seed_NNN``) or paths through them.
STORES = (CONFIG, SUMMARY)


def renames(experiment: Path) -> dict[str, str]:
    """Old run-folder name -> its slug, for each folder of ``experiment/runs`` not yet a slug.

    Raises
    ------
    ValueError
        Two folders with one slug, or a slug's folder already there beside the old one.
    """
    runs = experiment / "runs"
    names = sorted(p.name for p in runs.iterdir() if p.is_dir()) if runs.is_dir() else []
    out: dict[str, str] = {}
    for name in names:
        new = slug(name)
        if new == name:
            continue
        clash = [o for o, n in out.items() if n == new]
        if clash or (runs / new).exists():
            other = clash[0] if clash else new
            raise ValueError(f"{runs}: {name!r} and {other!r} would both be named {new!r}")
        out[name] = new
    return out


def rewrite(x: Any, old_to_new: dict[str, str]) -> Any:
    """``x`` with every stored run name (``<old>/seed_NNN``) and path through ``runs/<old>/``
    renamed."""
    if isinstance(x, dict):
        return {k: rewrite(v, old_to_new) for k, v in x.items()}
    if isinstance(x, list):
        return [rewrite(v, old_to_new) for v in x]
    if isinstance(x, str):
        m = re.fullmatch(r"(.*)/(seed_\d+)", x, flags=re.DOTALL)
        if m and m.group(1) in old_to_new:
            return f"{old_to_new[m.group(1)]}/{m.group(2)}"
        for old, new in old_to_new.items():
            x = x.replace(f"runs/{old}/", f"runs/{new}/")
    return x


def stored_names(experiment: Path) -> set[str]:
    """The variant part of every run name the experiment's ``config.json`` stores."""
    path = experiment / CONFIG
    if not path.is_file():
        return set()
    runs = json.loads(path.read_text()).get("runs", [])
    return {r["name"].rsplit("/", 1)[0] for r in runs if isinstance(r.get("name"), str)}


def rename(experiment: Path, dry_run: bool = False) -> list[str]:
    """Rename ``experiment``'s run folders and rewrite its stored run names; what it did (or,
    with ``dry_run``, would do), one line each."""
    old_to_new = renames(experiment)
    # names stored for runs whose folder is gone or was renamed by an earlier invocation
    old_to_new |= {n: slug(n) for n in stored_names(experiment) if slug(n) != n}
    done = []
    for old, new in old_to_new.items():
        if (experiment / "runs" / old).is_dir():
            done.append(f"runs/{old} -> runs/{new}")
            if not dry_run:
                (experiment / "runs" / old).rename(experiment / "runs" / new)
    for name in STORES:
        path = experiment / name
        if not path.is_file():
            continue
        stored = json.loads(path.read_text())
        renamed = rewrite(stored, old_to_new)
        if renamed != stored:
            done.append(f"{name}: run names rewritten")
            if not dry_run:
                write_json(path, renamed)  # atomically, as the library writes it
    return done


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("experiment", type=Path, help="an experiment folder (with runs/)")
    p.add_argument("--dry-run", action="store_true", help="print what would change, change none")
    args = p.parse_args(argv)
    try:
        done = rename(args.experiment, args.dry_run)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for line in done:
        print(("would rename " if args.dry_run else "") + line)
    print(f"{args.experiment}: {len(done)} change(s){' (dry run)' if args.dry_run else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
