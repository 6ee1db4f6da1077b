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
exec .venv/bin/python -m pytest "$@"
