#!/usr/bin/env bash
# Set up, then run the station on its embedded default: the service on
# http://127.0.0.1:8000 with the simulated device (sim:) and SQLite in ./data.
# Extra arguments go to `station serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export STATION_DATA_DIR=${STATION_DATA_DIR:-$PWD/data}
# few malloc arenas from the first allocation on (station serve also caps them): see station/memory.py
export MALLOC_ARENA_MAX=${MALLOC_ARENA_MAX:-2}
mkdir -p "$STATION_DATA_DIR"
# A first look at the engine: a simulated recording with known truth, fitted offline.
.venv/bin/station simulate recording --seed 1 --output "$STATION_DATA_DIR/example.csv" --truth "$STATION_DATA_DIR/example-truth.json" >/dev/null
.venv/bin/station calibrate "$STATION_DATA_DIR/example.csv" --output "$STATION_DATA_DIR/example-calibration.json"
echo
echo "Starting the station: open the address printed below (default http://127.0.0.1:8000/) and pick the simulated device (sim)."
exec .venv/bin/station serve "$@"
