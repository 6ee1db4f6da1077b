"""ArduPilot and PX4 calibration conventions, and the device profiles describing them."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from drivers.convention import Correction
from drivers.errors import DriverError
from drivers.mavlink import ArdupilotConvention, Px4Convention, find_px4_slot


def params_of(conv, off, scale, goff) -> dict[str, float]:
    names = conv.param_names()
    return dict(zip(names, [*off, *scale, *goff], strict=True))


@pytest.mark.parametrize("conv", [ArdupilotConvention(0), ArdupilotConvention(2), Px4Convention(1)])
def test_correction_is_the_firmware_formula(conv) -> None:
    rng = np.random.default_rng(0)
    off, scale, goff = rng.normal(0, 0.2, 3), 1 + rng.normal(0, 0.02, 3), rng.normal(0, 0.01, 3)
    corr = conv.correction(params_of(conv, off, scale, goff))
    raw_a, raw_w = rng.normal(0, 9, (50, 3)), rng.normal(0, 1, (50, 3))
    a, w = corr.apply(raw_a, raw_w)
    np.testing.assert_allclose(a, scale * (raw_a - off), rtol=1e-12)  # same for both firmwares
    np.testing.assert_allclose(w, raw_w - goff, rtol=1e-12)
    back_a, back_w = corr.unapply(a, w)
    np.testing.assert_allclose(back_a, raw_a, atol=1e-12)
    np.testing.assert_allclose(back_w, raw_w, atol=1e-12)


def test_to_params_round_trip_and_zero_nudge() -> None:
    conv = ArdupilotConvention(1)
    corr = Correction(
        accel_matrix=np.diag([1.01, 0.99, 1.0]),
        accel_offset=np.array([0.0, 0.1, -0.2]),
        gyro_offset=np.array([0.01, 0.0, -0.02]),
    )
    p = conv.to_params(corr)
    assert list(p) == conv.param_names()
    assert p["INS_ACC2OFFS_X"] == pytest.approx(1e-6)  # never exactly zero
    assert p["INS_GYR2OFFS_Y"] == pytest.approx(1e-6)
    assert p["INS_ACC2SCAL_Y"] == pytest.approx(0.99)
    back = conv.correction(p)
    np.testing.assert_allclose(back.accel_matrix, corr.accel_matrix)
    np.testing.assert_allclose(back.accel_offset, corr.accel_offset, atol=2e-6)


def test_ardupilot_names_and_extra_writes() -> None:
    assert ArdupilotConvention(0).param_names()[6:] == [
        "INS_GYROFFS_X",
        "INS_GYROFFS_Y",
        "INS_GYROFFS_Z",
    ]
    c2 = ArdupilotConvention(1)
    assert c2.param_names()[0] == "INS_ACC2OFFS_X"
    assert c2.param_names()[6] == "INS_GYR2OFFS_X"
    assert c2.extra_writes({"INS_ACC2_ID": 2753284.0}) == {"INS_ACC2_ID": 2753284.0}
    assert c2.limits()["INS_ACC2OFFS_Z"] == (-3.5, 3.5)
    assert c2.limits()["INS_ACC2SCAL_Z"] == (0.8, 1.2)
    for c in (c2, Px4Convention()):
        assert (c.accel_model, c.gyro_model) == ("scale_bias", "bias")
    with pytest.raises(DriverError):
        ArdupilotConvention(3)


def test_px4_slot_by_device_id() -> None:
    ids = {"CAL_ACC0_ID": 1442060.0, "CAL_ACC1_ID": 1310988.0, "CAL_ACC2_ID": 0.0}
    assert find_px4_slot(ids, "ACC", 1310988) == 1
    with pytest.raises(DriverError, match="no CAL_ACCn_ID"):
        find_px4_slot(ids, "ACC", 42)
    conv = Px4Convention(accel_slot=1, gyro_slot=0)
    assert conv.param_names()[0] == "CAL_ACC1_XOFF"
    assert conv.param_names()[3] == "CAL_ACC1_XSCALE"
    assert conv.param_names()[6] == "CAL_GYRO0_XOFF"


def test_device_profiles_match_the_conventions(repo_root) -> None:
    ap = tomllib.loads((repo_root / "configs/devices/ardupilot.toml").read_text())
    assert ap["device"].startswith("mavlink:tcp:127.0.0.1:")
    for i in range(3):
        table, conv = ap["target"]["params"][f"imu{i}"], ArdupilotConvention(i)
        assert [*table["accel_offset"], *table["accel_scale"], *table["gyro_offset"]] == (
            conv.param_names()
        )
        assert table["accel_id"] == conv.acc_id
    assert tuple(ap["target"]["ranges"]["accel_offset"]) == ArdupilotConvention.ACC_OFFSET_RANGE
    assert tuple(ap["target"]["ranges"]["accel_scale"]) == ArdupilotConvention.ACC_SCALE_RANGE
    px = tomllib.loads((repo_root / "configs/devices/px4.toml").read_text())
    for n in range(4):
        table, conv = px["target"]["params"][f"slot{n}"], Px4Convention(n)
        assert [*table["accel_offset"], *table["accel_scale"], *table["gyro_offset"]] == (
            conv.param_names()
        )
    for doc, conv in ((ap, ArdupilotConvention()), (px, Px4Convention())):
        assert doc["target"]["accel_model"] == conv.accel_model
        assert doc["target"]["gyro_model"] == conv.gyro_model
        assert doc["target"]["reboot_required"] == conv.reboot_required
