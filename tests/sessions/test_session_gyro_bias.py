"""The gyro-bias model of a session's fit: from the request, from the profile,
checked at creation, and reproduced offline by ``station calibrate --gyro-bias``."""

from __future__ import annotations

import json
import typing

import numpy as np
import pytest
from session_helpers import run_to_review

from station.api.models import CreateSessionBody
from station.calibration.engine import GYRO_BIAS_OPTIONS
from station.profiles import Profile, ProfileError, load_profile
from station.sessions import BadRequest, CreateSession, SessionManager

pytestmark = pytest.mark.timeout(120)


def test_request_model_lists_the_engine_options() -> None:
    field = CreateSessionBody.model_fields["gyro_bias"]
    options = {a for arg in typing.get_args(field.annotation) for a in typing.get_args(arg)}
    assert options == set(GYRO_BIAS_OPTIONS)


@pytest.mark.slow
def test_interpolated_from_the_request_reaches_the_fit_and_is_reproduced(
    make_manager, tmp_path
) -> None:
    m = make_manager()
    req = CreateSession(
        device="sim:?speed=50&seed=5", poses=14, warmup_s=20, gyro_bias="interpolated"
    )
    s = run_to_review(m, req)
    rec = s.result()
    assert rec["session"]["gyro_bias"] == "interpolated"
    assert rec["gyroscope"]["bias_model"] == "interpolated"
    series = rec["gyroscope"]["bias_series"]  # one bias per still pose
    assert len(series["pose"]) == rec["static_intervals"] >= 10
    from station.cli import main

    out = tmp_path / "offline.json"
    path = rec["recording"]["path"]
    assert main(["calibrate", path, "--gyro-bias", "interpolated", "--output", str(out), "-q"]) == 0
    offline = json.loads(out.read_text())
    np.testing.assert_allclose(
        offline["gyroscope"]["matrix"], rec["gyroscope"]["matrix"], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        offline["gyroscope"]["offset"], rec["gyroscope"]["offset"], atol=1e-12
    )
    m.cancel(s.id)


@pytest.mark.slow
def test_profile_gives_the_default(settings, store) -> None:
    profiles = {"drifty": Profile(name="drifty", device="sim:?speed=50&seed=6", gyro_bias="auto")}
    m = SessionManager(settings, store, profiles)
    try:
        s = run_to_review(m, CreateSession(device="drifty", poses=12, warmup_s=20))
        rec = s.result()
        assert rec["session"]["gyro_bias"] == "auto"
        assert rec["gyroscope"]["bias_model_requested"] == "auto"
        m.cancel(s.id)
    finally:
        m.close(timeout=10)


def test_unknown_model_is_refused_before_anything_starts(make_manager) -> None:
    m = make_manager()
    with pytest.raises(BadRequest, match="gyro_bias must be one of"):
        m.create(CreateSession(device="sim:", gyro_bias="quadratic"))
    assert m.list() == []


def test_profile_with_unknown_model_is_a_profile_error(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('device = "sim:"\ngyro_bias = "wobbly"\n', encoding="utf-8")
    with pytest.raises(ProfileError, match="gyro_bias must be one of"):
        load_profile(path)
    path.write_text('device = "sim:"\ngyro_bias = "interpolated"\n', encoding="utf-8")
    assert load_profile(path).gyro_bias == "interpolated"
