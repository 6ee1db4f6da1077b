"""Board rotation tables of ArduPilot and PX4 against independently derived matrices.

Independent derivations: scipy's Rotation from the Euler angles each firmware's
source lists for the entry (ArduPilot: the enum name and test_rotations.cpp's
test_euler; PX4: rot_lookup[] in rotation.h), intrinsic Z-Y-X (yaw, pitch, roll);
and the vectors ArduPilot's own unit tests expect (test_math.cpp TEST_ROTATION on
(1, 1, 1)).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers import board_rotation as BR
from drivers.errors import DriverError


def scipy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


@pytest.mark.parametrize("value", sorted(BR.ARDUPILOT_ROTATIONS))
def test_every_ardupilot_rotation(value: int) -> None:
    name, roll, pitch, yaw = BR.ARDUPILOT_ROTATIONS[value]
    r = BR.ardupilot_rotation(value)
    # 38 is six-digit constants in vector3.cpp (≈ from_euler(90, 68.8, 293.3), 1e-6 in
    # the firmware's own test); every other entry is exact
    tol = 2e-6 if value == 38 else 1e-12
    np.testing.assert_allclose(r, scipy_matrix(roll, pitch, yaw), atol=tol)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=tol)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=3 * tol)
    # the name says the angles: ROLL_90_YAW_45 has roll 90 and yaw 45 ...
    for axis, angle in (("ROLL", roll), ("PITCH", pitch), ("YAW", yaw)):
        if angle and value != 38:
            assert f"{axis}_{int(angle)}" in name


@pytest.mark.parametrize("value", sorted(BR.PX4_ROTATIONS))
def test_every_px4_rotation(value: int) -> None:
    _name, roll, pitch, yaw = BR.PX4_ROTATIONS[value]
    r = BR.px4_rotation(value)
    np.testing.assert_allclose(r, scipy_matrix(roll, pitch, yaw), atol=1e-12)


def test_tables_have_every_entry_of_the_firmware_enums() -> None:
    # rotations.h: ROTATION_NONE .. ROTATION_ROLL_315 = 43, then CUSTOM_OLD/1/2
    assert sorted(BR.ARDUPILOT_ROTATIONS) == list(range(44))
    # rotation.h: ROTATION_NONE .. ROTATION_ROLL_270_YAW_315 = 47
    assert sorted(BR.PX4_ROTATIONS) == list(range(48))
    assert BR.PX4_ROTATIONS[44][1:] == (0, 9, 180)  # PITCH_9_YAW_180
    assert BR.PX4_ROTATIONS[38][1:] == (90, 68, 293)  # rot_lookup's integers


@pytest.mark.parametrize(
    ("value", "expected"),
    [  # libraries/AP_Math/tests/test_math.cpp: TEST_ROTATION(r, x, y, z) of (1, 1, 1)
        (0, (1, 1, 1)),
        (2, (-1, 1, 1)),
        (8, (1, -1, -1)),
        (24, (1, 1, -1)),
        (38, (-0.40663092252764576, -1.5839677018260314, -0.5706992311334198)),
        (39, (0, 1, np.sqrt(2))),
        (40, (0, -1, np.sqrt(2))),
        (41, (1.1144154950464695, 1, 0.8706768082361745)),
        (42, (1, 0, np.sqrt(2))),
        (43, (1, np.sqrt(2), 0)),
    ],
)
def test_ardupilot_own_test_vectors(value: int, expected: tuple[float, ...]) -> None:
    np.testing.assert_allclose(BR.ardupilot_rotation(value) @ [1, 1, 1], expected, atol=2e-6)


def test_ardupilot_custom_rotations() -> None:
    rpy = (12.0, -33.5, 250.0)
    for value, names in (
        (100, ("AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW")),
        (101, ("CUST_ROT1_ROLL", "CUST_ROT1_PITCH", "CUST_ROT1_YAW")),
        (102, ("CUST_ROT2_ROLL", "CUST_ROT2_PITCH", "CUST_ROT2_YAW")),
    ):
        assert BR.ardupilot_custom_params(value) == names
        params = {"AHRS_ORIENTATION": float(value), **dict(zip(names, rpy, strict=True))}
        r = BR.ardupilot_rotation_from_params(params)
        np.testing.assert_allclose(r, scipy_matrix(*rpy), atol=1e-12)
    with pytest.raises(DriverError, match="custom rotation"):
        BR.ardupilot_rotation(101)


def test_px4_trims_are_applied_after_the_board_rotation() -> None:
    # Accelerometer.cpp set_rotation: Dcmf(level adjustment) * get_rot_matrix(rot)
    trims = (1.5, -2.0, 3.25)
    r = BR.px4_rotation_from_params(
        {"SENS_BOARD_ROT": 6.0, "SENS_BOARD_X_OFF": 1.5, "SENS_BOARD_Y_OFF": -2.0,
         "SENS_BOARD_Z_OFF": 3.25}
    )  # fmt: skip
    expected = scipy_matrix(*trims) @ scipy_matrix(0, 0, 270)
    np.testing.assert_allclose(r, expected, atol=1e-12)
    other_order = scipy_matrix(0, 0, 270) @ scipy_matrix(*trims)
    assert np.abs(r - other_order).max() > 1e-3  # the order matters, and is PX4's


def test_round_trip_stored_vehicle_stored() -> None:
    rng = np.random.default_rng(3)
    v = rng.normal(size=(100, 3))
    for r in [BR.ardupilot_rotation(k) for k in BR.ARDUPILOT_ROTATIONS] + [
        BR.px4_rotation(k, (0.7, -0.4, 2.0)) for k in BR.PX4_ROTATIONS
    ]:
        vehicle = v @ r.T  # what the firmware streams
        back = vehicle @ np.linalg.inv(r).T  # what the driver un-applies
        np.testing.assert_allclose(back, v, atol=1e-12)


def test_unknown_values_are_typed_errors() -> None:
    with pytest.raises(DriverError, match="not a rotation ArduPilot knows"):
        BR.ardupilot_rotation(44)
    with pytest.raises(DriverError, match="not a rotation PX4 knows"):
        BR.px4_rotation(48)
    assert BR.rotation_name("ardupilot", 41) == "PITCH_7"
    assert BR.rotation_name("px4", 41) == "ROLL_270_YAW_180"
    assert BR.rotation_name("ardupilot", 101) == "CUSTOM_1"
