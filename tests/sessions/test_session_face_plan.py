"""A face plan (cube6) by a person: turns of 90° and 180° between the faces barely
turn the device about some axes, so the motions cannot determine the gyroscope's
scale and misalignment. The session fits the largest gyro model they determine
(here the bias, the scale held at the drivers' rad/s), says so, and is written and
verified instead of failing."""

from __future__ import annotations

import numpy as np
import pytest
from session_helpers import run_to_review, wait_state

from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(240)


def test_cube6_by_a_person_fits_the_gyro_bias_and_reports_what_it_held(make_manager):
    m = make_manager()
    s = run_to_review(
        m,
        CreateSession(device="sim:?operator=human&speed=50&seed=5", plan="cube6", warmup_s=5),
        timeout=180,
    )
    snap = s.snapshot()
    review = snap["review"]
    # the sim's product (sim-imu, by the device's kind) limits the gyro scale's 1σ: a
    # fit that held the scale did not measure it, so those checks fail as "held, not
    # measured" (never a silent pass on σ 0); every other check passes
    failed = [c for c in review["checks"] if not c["pass"]]
    assert failed and all(
        c.get("held") is True
        and c["key"].startswith("gyroscope.std.scale.")
        and c["value"] is None
        and "not measured" in c["message"]
        for c in failed
    ), failed
    models = review["models"]
    # a person's turns are random (the sim's human operator twists each turn, and when
    # depends on the station's prompts): mostly only the bias is determined, now and
    # then one axis is turned enough for its scale ("partial"); never the full model
    assert models["requested"]["gyroscope"] == "full"
    assert models["gyroscope"] in ("bias", "partial"), models
    held = {h["group"]: h for h in models["held"] if h["sensor"] == "gyroscope"}
    assert "scale" in held and set(held) <= {"misalignment", "scale"}, held
    assert held["scale"]["value"] == 1.0 and "do not turn" in held["scale"]["why"]
    flags = {f["code"]: f for f in review["flags"]}
    assert flags["gyro_model_reduced"]["severity"] == "warning"
    # the residual of a gyro whose scale is held measures the sensor's scale error, not
    # the fit: shown, not failed
    res = [c for c in review["checks"] if c.get("key") == "gyroscope.residual_rms"]
    assert res and all(c["pass"] and c.get("applies") is False for c in res)
    gyr = s.result()["gyroscope"]
    truth = s.driver.device.intrinsics.gyro_bias
    assert np.max(np.abs(np.subtract(gyr["bias"], truth))) < 5e-4  # the still poses tell it
    held_scales = {n for n, mark in gyr["held"]["scale"].items() if mark["value"] == 1.0}
    assert {c["key"].rsplit(".", 1)[1] for c in failed} == held_scales
    m.write(s.id, confirm=True, force=True)  # the operator accepts the unmeasured scale
    assert wait_state(s, "done", "failed", timeout=120) == "done", s.snapshot()["error"]
    assert s.snapshot()["verify"]["ok"]
