#!/usr/bin/env bash
# Rerun the published experiments and copy their reports into docs/results/.
#
#   bash scripts/reproduce_results.sh [EXPERIMENT ...]     # default: all four
#   make results                                           # the same, after installing
#
# Each experiment runs into runs/results/<name>/ (done runs there are reused, so an interrupted
# reproduction continues where it stopped; delete the folder to start over) on two workers, with
# the seeds the README reports: fig7, fig8 and baselines on seeds 0-4, teacher-variance on the
# development seeds 50-52. The finished runs committed under docs/results/<name>/runs/ (their
# config, summary and log: scripts/publish_runs.py) are put back first, so a reproduction longer
# than a session continues in the next; after the experiment its figures, report and summary
# replace those in docs/results/ and its finished runs are published there. (A change of the
# simulated world makes the committed runs stale: delete docs/results/<name>/runs/ then.)
set -euo pipefail
cd "$(dirname "$0")/.."
KL=${KL:-.venv/bin/keyframe-lfd}
PY=${PY:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl}
WORKERS=${WORKERS:-2}
experiments=("$@")
[ ${#experiments[@]} -eq 0 ] && experiments=(fig7 fig8 baselines teacher-variance)
for name in "${experiments[@]}"; do
  case "$name" in
    fig7|fig8|baselines) seeds=(--seeds 5) ;;
    teacher-variance) seeds=(--seed0 50 --seeds 3) ;;
    *) echo "reproduce_results.sh: unknown experiment '$name' (expected fig7, fig8, baselines," \
            "teacher-variance)" >&2; exit 2 ;;
  esac
  out=runs/results/$name
  if [ -d "docs/results/$name/runs" ]; then  # the runs earlier sessions finished and committed
    mkdir -p "$out/runs"
    cp -rn "docs/results/$name/runs/." "$out/runs/"
  fi
  echo "== $name -> $out ($(date -u '+%H:%M:%S') UTC)"
  "$KL" experiment "$name" "${seeds[@]}" --workers "$WORKERS" --out "$out"
  mkdir -p "docs/results/$name"
  cp "$out"/*.png "$out"/report.md "$out"/report.html "$out"/summary.json "$out"/config.json \
    "docs/results/$name/"
  "$PY" scripts/publish_runs.py "$name"
done
echo "== done: review 'git diff docs/results' and update the README's results table"
