#!/usr/bin/env bash
# Refreshes requirements.lock: resolves the package's dependencies (with the dev and ray extras)
# afresh in a throw-away virtualenv and records the exact versions. Run it by hand after
# changing a dependency in pyproject.toml, then rerun the tests and commit both files.
# The libraries that decide the numbers (torch, numpy, casadi, osqp, gymnasium, scipy) move
# only through this script, never silently under a user.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$PY" -m venv "$TMP/venv"
"$TMP/venv/bin/python" -m pip install -q --upgrade pip
"$TMP/venv/bin/python" -m pip install -q torch==2.13.0   # the CPU build (see setup.sh)
"$TMP/venv/bin/python" -m pip install -q '.[dev,ray]'
{
  echo "# The whole dependency set, exact: scripts/setup.sh installs with it as pip constraints."
  echo "# Made by scripts/lock.sh on $(date -u +%F) with $("$TMP/venv/bin/python" --version)."
  echo "pip==$("$TMP/venv/bin/python" -m pip --version | cut -d' ' -f2)"
  # torch's local label (+cpu) is dropped: ==2.13.0 matches the CPU build that setup.sh installs.
  "$TMP/venv/bin/python" -m pip freeze --exclude asrl | sed -E 's/^(torch==[^+]+)\+.*/\1/'
} > requirements.lock
echo "wrote requirements.lock ($(grep -c '==' requirements.lock) pins)"
