"""The ``stored_values`` policy of a session (station.stored_projection): from the request,
from the profile, checked at creation; the written values and the review's stored-model
residuals are those of the policy's values."""

from __future__ import annotations

import typing

import numpy as np
import pytest
from session_fakes import FakeDriver, ScaleBiasConvention, fake_device
from session_helpers import run_to_review

from drivers.simulated.physics import ImuIntrinsics
from station.api.models import CreateSessionBody
from station.profiles import Profile, ProfileError, load_profile
from station.sessions import BadRequest, CreateSession, SessionManager
from station.stored_projection import STORED_VALUES_OPTIONS

pytestmark = pytest.mark.timeout(120)


def _misaligned(seed: int = 4) -> ImuIntrinsics:
    """A sensor with ~1 % misalignment (what the fake flight controller cannot hold)."""
    rng = np.random.default_rng(seed)
    return ImuIntrinsics(
        acc_misalignment=rng.normal(0, 0.01, 3),
        acc_scale=1 + rng.normal(0, 0.02, 3),
        acc_bias=rng.normal(0, 0.2, 3),
        gyro_bias=rng.normal(0, 0.01, 3),
    )


def test_request_model_lists_the_policies() -> None:
    field = CreateSessionBody.model_fields["stored_values"]
    options = {a for arg in typing.get_args(field.annotation) for a in typing.get_args(arg)}
    assert options == set(STORED_VALUES_OPTIONS)


def test_unknown_policy_is_refused_before_anything_starts(make_manager) -> None:
    m = make_manager()
    with pytest.raises(BadRequest, match="stored_values must be one of"):
        m.create(CreateSession(device="sim:", stored_values="best"))
    assert m.list() == []


def test_profile_with_unknown_policy_is_a_profile_error(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('device = "sim:"\nstored_values = "average"\n', encoding="utf-8")
    with pytest.raises(ProfileError, match="stored_values must be one of"):
        load_profile(path)
    path.write_text('device = "sim:"\nstored_values = "refit"\n', encoding="utf-8")
    assert load_profile(path).stored_values == "refit"
    path.write_text('device = "sim:"\n', encoding="utf-8")
    assert load_profile(path).stored_values is None  # the session's default: projection


@pytest.mark.slow
def test_profile_policy_applies_unless_the_request_names_one(settings, store) -> None:
    intr = _misaligned()
    profiles = {"fc": Profile(name="fc", device="sim:?fake=fc", stored_values="refit")}
    results = {}
    for asked in (None, "projection"):
        drv = FakeDriver(fake_device(seed=4, intrinsics=intr), convention=ScaleBiasConvention())
        m = SessionManager(settings, store, profiles, driver_factory=lambda d, drv=drv: drv)
        try:
            s = run_to_review(m, CreateSession(device="fc", poses=14, warmup_s=10,
                                               stored_values=asked))  # fmt: skip
            rec = s.result()
            results[asked] = rec
            how = rec["target"]["stored_values"]
            method = "refit" if asked is None else "projection"
            assert how["policy"] == method
            assert (how["accelerometer"], how["gyroscope"]) == (method, method)
            stored = rec["target"]["stored_model"]["accelerometer"]
            # the params to write and the review's residuals are those of these values
            assert [rec["params"][f"ACC_OFF_{a}"] for a in "XYZ"] == stored["offset"]
            assert (
                s.snapshot()["review"]["stored_model"]["accel_residual_rms"]
                == (stored["residual_rms"])
            )
            m.cancel(s.id)
        finally:
            m.close(timeout=10)
    proj, refit = results["projection"], results[None]
    # the projection writes the full fit's offsets; the refit moves them (misalignment)
    assert (
        proj["target"]["stored_model"]["accelerometer"]["offset"] == proj["accelerometer"]["offset"]
    )

    def err(rec: dict) -> float:
        off = np.asarray(rec["target"]["stored_model"]["accelerometer"]["offset"])
        return float(np.abs(off + intr.acc_bias).max())

    assert err(proj) < 0.003
    assert err(refit) > err(proj)
