"""Thermal session figures (issue 13): a whole session on the embedded sim (two IMUs, a
12 °C chamber ramp at 2 °C/min, device clock 50× wall) through the session engine: wall
time to the review, each IMU's fitted offset polynomial against the sim's truth (orders
1..3 in σ, and the largest error of the fitted offset *change* over the covered range),
then write, verify at two temperatures and the verify margins.

    .venv/bin/python benchmarks/bench_thermal_session.py [--seed N]

Prints one line per IMU and sensor, then a JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.registry import open_driver
from drivers.simulated.physics import GRAVITY
from drivers.simulated.thermal import polynomial_about
from station.sessions import CreateSession, SessionManager
from station.settings import Settings
from station.storage import Store

PLAN = """
name = "bench-chamber"
poses = 1
hold_s = 3.0
min_separation_deg = 0.0
warmup_s = 10.0
min_coverage = 0.0
min_intervals = 3

[thermal]
mode = "chamber"
t_start_c = 20.0
t_end_c = 32.0
ramp_c_per_min = 2.0
soak_min = 0.3
min_span_c = 10.0
bin_c = 1.0
bin_min_s = 5.0
pose_tolerance_c = 1.0
max_duration_min = 30.0
bin_s = 2.0
"""
DEVICE = (
    "sim:?thermal=ramp&thermal_from=20&thermal_to=32&thermal_rate=2&thermal_soak=20"
    "&speed=50&rate=50&scripted=0&imus=2&seed={seed}"
)


def truth_poly(drv, k: int, sensor: str, ref: float) -> np.ndarray:
    """The sim's truth about ``ref`` as a one-pose fit sees it (accel scale over temperature
    on the gravity it reads adds to the linear term)."""
    tr = drv.thermals[k].truth
    if sensor == "gyroscope":
        return polynomial_about(tr.gyro_coef, ref)
    intr = drv.device.intrinsics if k == 0 else drv.extra_imus[k - 1].intrinsics
    raw, _ = intr.raw_from_true(GRAVITY * drv.device.gravity_dir()[None, :], np.zeros((1, 3)))
    coef = tr.accel_coef.copy()
    coef[:, 1] += tr.accel_scale_tc * (raw[0] + intr.acc_bias)
    return polynomial_about(coef, ref)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    (tmp / "plans").mkdir()
    (tmp / "plans" / "bench-chamber.toml").write_text(PLAN, encoding="utf-8")
    settings = Settings(data_dir=tmp / "data", station_id="bench")
    store = Store(settings.resolved_database_url)
    drivers = []

    def factory(text: str):
        drivers.append(open_driver(text))
        return drivers[-1]

    m = SessionManager(settings, store, {}, plans_dir=tmp / "plans", driver_factory=factory)
    t0 = time.monotonic()
    s = m.create(CreateSession(device=DEVICE.format(seed=args.seed), plan="bench-chamber"))
    assert s.wait_for({"review"}, 300), s.snapshot()["error"]
    to_review = time.monotonic() - t0
    result = s.result()
    drv = drivers[0]
    out = {"seed": args.seed, "wall_to_review_s": round(to_review, 2), "imus": []}
    for imu in result["imus"]:
        k = imu["sensor"]["instance"]
        th = imu["thermal"]
        t_lo, t_hi = th["temperature"]["min"], th["temperature"]["max"]
        grid = np.linspace(t_lo, t_hi, 50)
        for sensor in ("accelerometer", "gyroscope"):
            part = th[sensor]
            ref = part["reference_c"]
            coef, std = np.asarray(part["coefficients"]), np.asarray(part["std"])
            truth = truth_poly(drv, k, sensor, ref)
            z = np.abs(coef[:, 1:] - truth[:, 1:]) / std[:, 1:]
            x = grid[:, None] - ref
            change = lambda c, x=x: x * c[:, 1] + x**2 * c[:, 2] + x**3 * c[:, 3]  # noqa: E731
            err = float(np.max(np.abs(change(coef) - change(truth))))
            span = float(np.max(np.ptp(change(truth), axis=0)))
            unit = "m/s²" if sensor == "accelerometer" else "rad/s"
            print(
                f"IMU {k + 1} {sensor:13s} max z (orders 1-3) {z.max():5.2f}  "
                f"offset-change error {err:.2e} {unit} (truth varies {span:.2e})"
            )
            out["imus"].append(
                {"imu": k, "sensor": sensor, "z_max": round(float(z.max()), 3),
                 "change_error": err, "truth_change": span}
            )  # fmt: skip
    m.write(s.id, confirm=True, force=True)
    asked = None
    deadline = time.monotonic() + 300
    while s.state not in ("done", "failed") and time.monotonic() < deadline:
        p = s.snapshot()["prompt"] or {}
        if p.get("verify") and p.get("temperature_c") not in (None, asked):
            asked = p["temperature_c"]
            drv.set_temperature(float(asked), 5.0)
        time.sleep(0.05)
    snap = s.snapshot()
    v = snap["verify"] or {}
    out["state"] = snap["state"]
    out["wall_total_s"] = round(time.monotonic() - t0, 2)
    out["verify_temps"] = v.get("temps")
    for i in v.get("imus", []):
        for sensor, r in (i.get("sensors") or {}).items():
            ratio = max(abs(d) / lim for d, lim in zip(r["difference"], r["limit"], strict=True))
            print(f"verify IMU {i['instance'] + 1} {sensor:13s} |difference| / limit {ratio:.2f}")
    print(json.dumps(out))
    m.close(timeout=10)
    store.close()


if __name__ == "__main__":
    main()
