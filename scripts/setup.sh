#!/usr/bin/env bash
# Sets up .venv on a fresh machine: the CPU build of torch first (a bare `torch` would pull a
# multi-GB CUDA build), then the package with its test and Ray extras, every dependency at the
# exact version of requirements.lock (refresh it with scripts/lock.sh). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
LOCK=requirements.lock
[ -x .venv/bin/python ] || "$PY" -m venv .venv
PIP=(.venv/bin/python -m pip install -q --disable-pip-version-check)
"${PIP[@]}" "$(grep '^pip==' "$LOCK")" >/dev/null
"${PIP[@]}" "$(grep '^torch==' "$LOCK")"   # the CPU build that lies on this disk
"${PIP[@]}" -c "$LOCK" -e '.[dev,ray]'
