"""Tests of scripts/rename_run_folders.py on a made-up experiment folder."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "rename_run_folders.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("rename_run_folders", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _experiment(root: Path) -> Path:
    names = ["pour adaptive, true object frame", "bad a=0.5 w=10", "pour-adaptive"]
    for name in names:
        run = root / "runs" / name / "seed_000"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({"variant": name, "done": True}))
    config = {"runs": [{"variant": n, "name": f"{n}/seed_000"} for n in names]}
    (root / "config.json").write_text(json.dumps(config, indent=1))
    summary = {
        "variants": {n: {"runs": [{"seed": 0}]} for n in names},
        "errors": [
            {
                "spec": {"variant": names[1], "name": f"{names[1]}/seed_000"},
                "error": f"ValueError: {root}/runs/{names[1]}/seed_000/config.json: broken",
            }
        ],
        "restarts": [{"run": f"{names[0]}/seed_000", "attempt": 2}],
    }
    (root / "summary.json").write_text(json.dumps(summary, indent=1))
    return root


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_dry_run_changes_nothing(tmp_path, script, capsys):
    root = _experiment(tmp_path)
    before = _tree(root)
    assert script.main([str(root), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "would rename runs/bad a=0.5 w=10 -> runs/bad-a0.5-w10" in out
    assert _tree(root) == before


def test_renames_the_folders_and_every_stored_run_name_once(tmp_path, script, capsys):
    root = _experiment(tmp_path)
    assert script.main([str(root)]) == 0
    runs = sorted(p.name for p in (root / "runs").iterdir())
    assert runs == ["bad-a0.5-w10", "pour-adaptive", "pour-adaptive-true-object-frame"]
    config = json.loads((root / "config.json").read_text())
    assert [r["name"] for r in config["runs"]] == [
        "pour-adaptive-true-object-frame/seed_000",
        "bad-a0.5-w10/seed_000",
        "pour-adaptive/seed_000",
    ]
    assert config["runs"][1]["variant"] == "bad a=0.5 w=10"  # the display name stays
    summary = json.loads((root / "summary.json").read_text())
    assert list(summary["variants"]) == [
        "pour adaptive, true object frame",
        "bad a=0.5 w=10",
        "pour-adaptive",
    ]
    assert summary["errors"][0]["spec"]["name"] == "bad-a0.5-w10/seed_000"
    assert "/runs/bad-a0.5-w10/seed_000/config.json" in summary["errors"][0]["error"]
    assert summary["restarts"][0]["run"] == "pour-adaptive-true-object-frame/seed_000"
    # the run's own files are moved, not changed
    assert (
        json.loads((root / "runs" / "bad-a0.5-w10" / "seed_000" / "summary.json").read_text())[
            "variant"
        ]
        == "bad a=0.5 w=10"
    )
    after = _tree(root)
    capsys.readouterr()
    assert script.main([str(root)]) == 0  # idempotent
    assert _tree(root) == after and "0 change(s)" in capsys.readouterr().out


def test_two_folders_with_one_slug_are_refused_and_nothing_moves(tmp_path, script, capsys):
    for name in ("bad a=0.5", "bad a0.5"):
        (tmp_path / "runs" / name / "seed_000").mkdir(parents=True)
    assert script.main([str(tmp_path)]) == 1
    assert "would both be named 'bad-a0.5'" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["bad a0.5", "bad a=0.5"]


def test_compare_results_matches_display_named_runs_with_slug_named_ones(tmp_path, script):
    """The acceptance's comparison across the renaming: before (display names) vs after."""
    spec = importlib.util.spec_from_file_location(
        "compare_results", SCRIPT.parent / "compare_results.py"
    )
    compare = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare)
    before, after = tmp_path / "before", tmp_path / "after"
    for root in (before, after):
        run = root / "runs" / "bad a=0.5 w=10" / "seed_000"
        run.mkdir(parents=True)
        (run / "log.jsonl").write_text(json.dumps({"type": "iteration", "oracle": True}) + "\n")
        curves = {"oracle_success_rate": [0.5, 1.0], "seed": 0}
        summary = {"variants": {"bad a=0.5 w=10": {"runs": [curves]}}}
        (root / "summary.json").write_text(json.dumps(summary))
    assert script.main([str(after)]) == 0
    assert (after / "runs" / "bad-a0.5-w10").is_dir()
    assert compare.compare(before, after)
