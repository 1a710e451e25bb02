#!/usr/bin/env bash
# Rerun the published experiments and copy their reports into docs/results/.
#
#   bash scripts/reproduce_results.sh [EXPERIMENT ...]     # default: the four of our own skills
#   make results                                           # the same, after installing
#   bash scripts/reproduce_results.sh metaworld            # after make check-metaworld
#
# Each experiment runs into runs/results/<name>/ (done runs there are reused, so an interrupted
# reproduction continues where it stopped; delete the folder to start over) on two workers, with
# the seeds the Results page reports (docs/site/results/index.md): fig7, fig8 and baselines on
# seeds 0-19 (their ablations, PI^BB and the clipped reward on 0-9), metaworld on 0-4,
# teacher-variance on the development seeds 50-52. metaworld runs in Meta-World's own venv (.venv-metaworld). The finished runs committed under docs/results/<name>/runs/ (their
# config, summary and log in one file each: scripts/publish_runs.py) are put back first, so a reproduction longer
# than a session continues in the next (a session that stops mid-experiment publishes its
# finished runs with `scripts/publish_runs.py --partial <name>`; they are restored first);
# after the experiment its figures, report and summary replace those in docs/results/ and its
# runs replace the published ones. A change of the simulated world or of the protocol makes the
# committed runs stale: start with FRESH=1 then.
set -euo pipefail
cd "$(dirname "$0")/.."
KL=${KL:-.venv/bin/keyframe-lfd}
PY=${PY:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl}
WORKERS=${WORKERS:-2}
experiments=("$@")
[ ${#experiments[@]} -eq 0 ] && experiments=(fig7 fig8 baselines teacher-variance)
for name in "${experiments[@]}"; do
  kl=$KL
  case "$name" in
    fig7|fig8|baselines) seeds=(--seeds 20) ;;
    teacher-variance) seeds=(--seed0 50 --seeds 3) ;;
    metaworld) seeds=(--seeds 5); kl=${KL_METAWORLD:-.venv-metaworld/bin/keyframe-lfd} ;;
    *) echo "reproduce_results.sh: unknown experiment '$name' (expected fig7, fig8, baselines," \
            "teacher-variance, metaworld)" >&2; exit 2 ;;
  esac
  out=runs/results/$name
  # the runs earlier sessions finished and committed: those of a reproduction still in progress
  # (publish_runs.py --partial) if there are any, else the published experiment's
  restore="docs/results/$name/runs"
  [ -d "docs/results/partial/$name/runs" ] && restore="docs/results/partial/$name/runs"
  if [ "${FRESH:-0}" = 1 ]; then  # a new reproduction (the world or the protocol changed)
    restore=""
  fi
  if [ -n "$restore" ] && [ -d "$restore" ]; then
    mkdir -p "$out/runs"
    cp -rn "$restore/." "$out/runs/"
  fi
  echo "== $name -> $out ($(date -u '+%H:%M:%S') UTC)"
  "$kl" experiment "$name" "${seeds[@]}" --workers "$WORKERS" --out "$out"
  mkdir -p "docs/results/$name"
  shopt -s nullglob
  figures=("$out"/*.png)
  shopt -u nullglob
  rm -f "docs/results/$name"/*.png  # the figures of the reproduction it replaces
  cp "${figures[@]}" "$out"/report.md "$out"/report.html "$out"/summary.json "$out"/config.json \
    "docs/results/$name/"
  rm -rf "docs/results/$name/runs" "docs/results/partial/$name"  # its runs: this reproduction's
  "$PY" scripts/publish_runs.py "$name"
done
echo "== done: review 'git diff docs/results', then update docs/site/results/index.md and the README's headline table"
