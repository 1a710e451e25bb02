#!/usr/bin/env bash
# Refresh constraints.txt: the newest releases the package index has of everything `make install`
# installs, frozen. Run `make clean test` afterwards, and commit the two together only if it passes.
#
#   bash scripts/update_constraints.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q --upgrade pip
"$tmp/venv/bin/pip" install -q -e '.[test]'
{
  echo "# The versions \`make install\` (and so \`make run\`, \`make test\` and CI) installs: a release"
  echo "# that appears on the package index between two runs changes nothing until this file does."
  echo "# Written by scripts/update_constraints.sh on $(date -u +%Y-%m-%d) ($("$tmp/venv/bin/python" -V));"
  echo "# \`make install CONSTRAINTS=\` installs the newest releases instead."
  "$tmp/venv/bin/pip" freeze --exclude-editable | grep -v -i '^keyframe[-_]lfd'
} > constraints.txt
echo "constraints.txt: $(grep -vc '^#' constraints.txt) pins; now run: make clean test"
