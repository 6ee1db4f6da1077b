#!/usr/bin/env bash
# Create .venv (if missing) and install the station with its development tools,
# at the exact versions of requirements.lock (hash-checked), so that every
# station, developer machine and CI run executes the same numpy/scipy/... .
# Update the lock: see README "Dependencies".
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check "pip==26.3.1"
.venv/bin/python -m pip install --quiet --disable-pip-version-check --require-hashes -r requirements.lock
# the station itself, editable, without resolving anything again (all pinned above)
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
