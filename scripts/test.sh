#!/usr/bin/env bash
# Set up everything the tests need, then run the whole suite (unit, protocol,
# end-to-end, PostgreSQL, browser). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# Browser tests drive Debian's Chromium (Playwright's own download does not work offline).
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "chromium is not installed and this is not root: run 'sudo apt-get install chromium'" >&2
  fi
fi
# one BLAS thread per process: the suite runs servers, peers and fits side by side on
# small machines, where threaded BLAS only adds contention (results are the same)
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
exec .venv/bin/python -m pytest "$@"
