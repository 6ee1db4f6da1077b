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
    assert review["pass"], [c for c in review["checks"] if not c["pass"]]
    models = review["models"]
    assert models["requested"]["gyroscope"] == "full" and models["gyroscope"] == "bias"
    held = {h["group"]: h for h in models["held"] if h["sensor"] == "gyroscope"}
    assert set(held) == {"misalignment", "scale"}
    assert held["scale"]["value"] == 1.0 and "do not turn" in held["scale"]["why"]
    flags = {f["code"]: f for f in review["flags"]}
    assert flags["gyro_model_reduced"]["severity"] == "warning"
    # the residual of a gyro whose scale is held measures the sensor's scale error, not
    # the fit: shown, not failed
    res = [c for c in review["checks"] if c.get("key") == "gyroscope.residual_rms"]
    assert res and all(c["pass"] and c.get("applies") is False for c in res)
    gyr = s.result()["gyroscope"]
    assert gyr["scale"] == [1.0, 1.0, 1.0] and gyr["misalignment"] == [0.0] * 6
    truth = s.driver.device.intrinsics.gyro_bias
    assert np.max(np.abs(np.subtract(gyr["bias"], truth))) < 5e-4  # the still poses tell it
    m.write(s.id, confirm=True)
    assert wait_state(s, "done", "failed", timeout=120) == "done", s.snapshot()["error"]
    assert s.snapshot()["verify"]["ok"]
