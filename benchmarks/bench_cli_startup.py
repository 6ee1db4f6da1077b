"""Whole-process start-up time of ``station --help`` and every ``COMMAND --help``,
and of ``station calibrate`` on the Xsens pair.

Each command runs as a fresh process (the console script of this venv), 5 times;
the median wall time is printed per command, then a final JSON line. The issue's
targets: ``station --help`` ≤ 0.2 s; ``station calibrate`` on the Xsens pair
(../shared/data/xsens, read, fit, summary, record written) ≤ 0.75 s, imu_tk's whole
process on these machines. For that one the process CPU time (user + system, of
the child) is given too, best and median: on a shared, loaded machine the wall
time includes waiting for a core, the CPU time does not.

    .venv/bin/python benchmarks/bench_cli_startup.py [--runs 5] [--only-calibrate]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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


XSENS = Path(__file__).resolve().parents[2] / "shared" / "data" / "xsens"


def calibrate_xsens(base: list[str], env: dict, runs: int) -> dict[str, float] | None:
    """Wall and CPU time (s) of whole ``station calibrate`` processes on the Xsens pair."""
    if not XSENS.exists():
        return None
    out = Path(tempfile.mkdtemp()) / "xsens.json"
    cmd = [
        *base, "calibrate", str(XSENS / "xsens_acc.mat"), str(XSENS / "xsens_gyro.mat"),
        "--gravity", "9.81744", "-o", str(out), "--quiet",
    ]  # fmt: skip
    walls, cpus = [], []
    for _ in range(runs + 1):  # the first run compiles bytecode if needed: not counted
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        walls.append(time.perf_counter() - t0)
        cpus.append(usage.ru_utime + usage.ru_stime)
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            raise SystemExit(f"station calibrate (xsens) exited {proc.returncode}")
    walls, cpus = walls[1:], cpus[1:]
    res = {
        "wall_median_s": statistics.median(walls),
        "wall_best_s": min(walls),
        "cpu_median_s": statistics.median(cpus),
        "cpu_best_s": min(cpus),
    }
    print(
        f"{'station calibrate (xsens pair)':<40} wall median {res['wall_median_s']:.3f} s, "
        f"best {res['wall_best_s']:.3f} s; CPU median {res['cpu_median_s']:.3f} s, "
        f"best {res['cpu_best_s']:.3f} s over {runs} runs"
    )
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument(
        "--only-calibrate", action="store_true", help="only station calibrate on the Xsens pair"
    )
    args = parser.parse_args()
    base = _station()
    # bytecode written once (the first, uncounted calibrate run): what an installed tool does
    env = dict(os.environ)
    cal = calibrate_xsens(base, env, args.runs)
    if args.only_calibrate:
        print(json.dumps({"benchmark": "cli_startup", "runs": args.runs, "calibrate_xsens": cal}))
        return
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
    print(
        json.dumps(
            {
                "benchmark": "cli_startup",
                "runs": args.runs,
                "median_s": result,
                "calibrate_xsens": cal,
            }
        )
    )


if __name__ == "__main__":
    main()
