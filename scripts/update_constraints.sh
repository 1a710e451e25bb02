#!/usr/bin/env bash
# Refresh constraints.txt: the newest releases the package index has of everything `make install`
# installs, frozen. Run `make clean test` afterwards, and commit the two together only if it passes.
# With --lerobot, refresh constraints-lerobot.txt instead: what `make check-lerobot` installs
# (LeRobot, torch: several GB; Python >= 3.12, LEROBOT_PYTHON). Then run `make check-lerobot`.
#
#   bash scripts/update_constraints.sh [--lerobot]
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if [ "${1:-}" = "--lerobot" ]; then
  LEROBOT_PYTHON=${LEROBOT_PYTHON:-python3.12}
  "$LEROBOT_PYTHON" -m venv "$tmp/venv"
  "$tmp/venv/bin/pip" install -q --upgrade pip
  "$tmp/venv/bin/pip" install -q -e '.[lerobot]'
  {
    echo "# The versions \`make check-lerobot\` installs in .venv-lerobot (Python $("$tmp/venv/bin/python" -V | cut -d' ' -f2)): LeRobot, torch and what"
    echo "# they pull, frozen. Written by scripts/update_constraints.sh --lerobot on $(date -u +%Y-%m-%d)."
    "$tmp/venv/bin/pip" freeze --exclude-editable | grep -v -i '^keyframe[-_]lfd'
  } > constraints-lerobot.txt
  echo "constraints-lerobot.txt: $(grep -vc '^#' constraints-lerobot.txt) pins; now run: make check-lerobot"
  exit 0
fi
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --upgrade pip
"$tmp/venv/bin/pip" install -q -e '.[test,mutate]'
{
  echo "# The versions \`make install\` (and so \`make run\`, \`make test\` and CI) installs: a release"
  echo "# that appears on the package index between two runs changes nothing until this file does."
  echo "# Written by scripts/update_constraints.sh on $(date -u +%Y-%m-%d) ($("$tmp/venv/bin/python" -V));"
  echo "# \`make install CONSTRAINTS=\` installs the newest releases instead."
  "$tmp/venv/bin/pip" freeze --exclude-editable | grep -v -i '^keyframe[-_]lfd'
} > constraints.txt
echo "constraints.txt: $(grep -vc '^#' constraints.txt) pins; now run: make clean test"
