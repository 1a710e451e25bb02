#!/usr/bin/env bash
# Rerun the published experiments and copy their reports into docs/results/.
#
#   bash scripts/reproduce_results.sh [EXPERIMENT ...]     # default: all four
#   make results                                           # the same, after installing
#
# Each experiment runs into runs/results/<name>/ (done runs there are reused, so an interrupted
# reproduction continues where it stopped; delete the folder to start over) on two workers, with
# the seeds the README reports: fig7, fig8 and baselines on seeds 0-4, teacher-variance on the
# development seeds 50-52. Then its figures, report and summary replace those in docs/results/.
# Measured on this project's 2-core machine: fig7 30 min, fig8 22 min, baselines 53 min,
# teacher-variance 57 min.
set -euo pipefail
cd "$(dirname "$0")/.."
KL=${KL:-.venv/bin/keyframe-lfd}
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
  echo "== $name -> $out ($(date -u '+%H:%M:%S') UTC)"
  "$KL" experiment "$name" "${seeds[@]}" --workers "$WORKERS" --out "$out"
  mkdir -p "docs/results/$name"
  cp "$out"/*.png "$out"/report.md "$out"/report.html "$out"/summary.json "$out"/config.json \
    "docs/results/$name/"
done
echo "== done: review 'git diff docs/results' and update the README's results table"
