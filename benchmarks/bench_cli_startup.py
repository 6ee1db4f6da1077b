"""Whole-process start-up time of ``station --help`` and every ``COMMAND --help``.

Each command runs as a fresh process (the console script of this venv), 5 times;
the median wall time is printed per command, then a final JSON line. The issue's
target: ``station --help`` ≤ 0.2 s.

    .venv/bin/python benchmarks/bench_cli_startup.py [--runs 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = (
    [],
    ["calibrate"],
    ["record"],
    ["params"],
    ["serve"],
    ["devices"],
    ["simulate"],
    ["simulate", "recording"],
    ["simulate", "mavlink"],
    ["simulate", "can"],
    ["simulate", "serial"],
)


def _station() -> list[str]:
    script = Path(sys.executable).with_name("station")
    return [str(script)] if script.exists() else [sys.executable, "-m", "station"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    base = _station()
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    result: dict[str, float] = {}
    for cmd in COMMANDS:
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            proc = subprocess.run([*base, *cmd, "--help"], capture_output=True, env=env)
            times.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise SystemExit(f"station {' '.join(cmd)} --help exited {proc.returncode}")
        name = " ".join(["station", *cmd, "--help"])
        result[name] = statistics.median(times)
        print(f"{name:<40} median {result[name]:.3f} s over {args.runs} runs")
    print(json.dumps({"benchmark": "cli_startup", "runs": args.runs, "median_s": result}))


if __name__ == "__main__":
    main()
