"""How ArduPilot and PX4 store an IMU calibration (DESIGN section 5).

Both hold a per-axis accelerometer scale and offset and a gyro offset, nothing
else (no misalignment, no gyro scale), in SI units:

* ArduPilot: ``a = S ⊙ (a_raw − INS_ACCOFFS)``, ``w = w_raw − INS_GYROFFS``
  (then ``R_board``: :mod:`drivers.board_rotation`; the driver un-applies it).
* PX4: ``a = (a_raw − CAL_ACCn_[XYZ]OFF) ⊙ CAL_ACCn_[XYZ]SCALE``,
  ``w = w_raw − CAL_GYROn_[XYZ]OFF`` (then the board rotation, likewise).

The parameters are stored in the sensor (board) frame, before the rotation.
:meth:`OffsetScaleConvention.limits` are the firmware's documented ranges
(:mod:`drivers.mavlink.param_meta`).

In the station's convention (``body = M @ (raw − o)``) that is ``M = diag(S)``,
``o = offset`` for the accelerometer and ``M = I``, ``o = offset`` for the gyro.
"""

from __future__ import annotations

import numpy as np

from drivers.convention import CalibrationConvention, Correction
from drivers.errors import DriverError
from drivers.mavlink.param_meta import ParamRange, ranges

AXES = ("X", "Y", "Z")
#: ArduPilot refuses to arm with an offset of exactly zero ("not calibrated"):
#: such offsets are written as this instead (m/s² or rad/s, far below noise).
ZERO_NUDGE = 1e-6


def _nudge(value: float) -> float:
    return ZERO_NUDGE if value == 0.0 else float(value)


class OffsetScaleConvention(CalibrationConvention):
    """Per-axis accelerometer scale and offset, gyro offset: what both autopilots store.

    Subclasses set the parameter names (``acc_offs``, ``acc_scal``, ``gyr_offs``,
    ``acc_id``, ``gyr_id``) and :meth:`_offset_value` (ArduPilot nudges zeros).
    """

    accel_model = "scale_bias"
    gyro_model = "bias"
    reboot_required = False

    ACC_OFFSET_RANGE = (-3.5, 3.5)  # m/s²
    ACC_SCALE_RANGE = (0.8, 1.2)
    GYRO_OFFSET_RANGE = (-0.5, 0.5)  # rad/s, station sanity limit

    acc_offs: list[str]
    acc_scal: list[str]
    gyr_offs: list[str]

    def param_names(self) -> list[str]:
        return [*self.acc_offs, *self.acc_scal, *self.gyr_offs]

    def _offset_value(self, value: float) -> float:
        return float(value)

    def correction(self, params: dict[str, float]) -> Correction:
        scale = np.array([params[k] for k in self.acc_scal], dtype=float)
        return Correction(
            accel_matrix=np.diag(scale),
            accel_offset=np.array([params[k] for k in self.acc_offs], dtype=float),
            gyro_matrix=np.eye(3),
            gyro_offset=np.array([params[k] for k in self.gyr_offs], dtype=float),
        )

    def to_params(self, correction: Correction) -> dict[str, float]:
        scale = np.diag(np.asarray(correction.accel_matrix, dtype=float))
        out: dict[str, float] = {}
        for k, v in zip(self.acc_offs, correction.accel_offset, strict=True):
            out[k] = self._offset_value(v)
        for k, v in zip(self.acc_scal, scale, strict=True):
            out[k] = float(v)
        for k, v in zip(self.gyr_offs, correction.gyro_offset, strict=True):
            out[k] = self._offset_value(v)
        return out

    def limits(self) -> dict[str, tuple[float, float]]:
        """Range per calibration parameter: the firmware's documented one where it has
        one, else the station's sanity limit (:mod:`drivers.mavlink.param_meta`)."""
        return {name: (r.lo, r.hi) for name, r in self.ranges().items()}

    def ranges(self) -> dict[str, ParamRange]:
        """:class:`ParamRange` (with its source) per calibration parameter."""
        return ranges(self.param_names())


class ArdupilotConvention(OffsetScaleConvention):
    """ArduPilot's INS_* parameters of IMU ``instance`` (0, 1 or 2)."""

    name = "ardupilot"
    ACC_OFFSET_RANGE = (-3.5, 3.5)  # m/s², ArduPilot's own limit
    #: the offsets apply at once, but the pre-arm verdict on a new INS_ACCn_ID (the
    #: accelerometer "calibrated" mark) comes only after a reboot
    #: (AP_InertialSensor::register_accel compares the saved id at boot)
    reboot_required = True

    def __init__(self, instance: int = 0) -> None:
        if instance not in (0, 1, 2):
            raise DriverError(
                f"ArduPilot holds calibration for IMU 0, 1 or 2, not {instance}",
                hint="use imu=0, imu=1 or imu=2 in the device string",
            )
        self.instance = instance
        n = "" if instance == 0 else str(instance + 1)
        self.acc_offs = [f"INS_ACC{n}OFFS_{a}" for a in AXES]
        self.acc_scal = [f"INS_ACC{n}SCAL_{a}" for a in AXES]
        self.gyr_offs = [f"INS_GYR{n}OFFS_{a}" if n else f"INS_GYROFFS_{a}" for a in AXES]
        self.acc_id = f"INS_ACC{n}_ID"
        self.gyr_id = f"INS_GYR{n}_ID"
        #: INS_ACC_ID as read from the vehicle (the driver fills it in at open)
        self.acc_id_value: float | None = None

    def read_names(self) -> list[str]:
        """Everything the driver reads at open: calibration, ids, board orientation."""
        return [*self.param_names(), self.acc_id]

    def _offset_value(self, value: float) -> float:
        return _nudge(float(value))

    def extra_writes(self, current: dict[str, float]) -> dict[str, float]:
        """Re-save INS_ACC_ID (INS_ACC2_ID, …): the prearm check wants it saved
        with the calibration, which marks the accelerometer as calibrated.

        The value comes from ``current`` if it holds it, else from what the
        driver read at open (:attr:`acc_id_value`)."""
        value = current.get(self.acc_id, self.acc_id_value)
        return {} if value is None else {self.acc_id: float(value)}


class Px4Convention(OffsetScaleConvention):
    """PX4's CAL_ACCn_* / CAL_GYROn_* parameters of slots ``accel_slot`` / ``gyro_slot``.

    The slot is the one whose ``CAL_ACCn_ID`` (``CAL_GYROn_ID``) equals the
    sensor's device id; see :func:`find_px4_slot`.
    """

    name = "px4"
    SLOTS = 4  # ACC_OFFSET_RANGE is a station sanity limit here: PX4 checks none
    #: PX4 takes a new offset/scale at run time only if it differs from the one in use
    #: by more than 0.01 (src/lib/sensor_calibration/Accelerometer.cpp set_offset /
    #: set_scale: longerThan(0.01f)); smaller corrections apply from the next boot
    reboot_required = True

    def __init__(
        self,
        accel_slot: int = 0,
        gyro_slot: int | None = None,
        *,
        accel_id: int | None = None,
        gyro_id: int | None = None,
    ) -> None:
        gyro_slot = accel_slot if gyro_slot is None else gyro_slot
        for slot in (accel_slot, gyro_slot):
            if not 0 <= slot < self.SLOTS:
                raise DriverError(f"PX4 has calibration slots 0..{self.SLOTS - 1}, not {slot}")
        self.accel_slot, self.gyro_slot = accel_slot, gyro_slot
        self.acc_offs = [f"CAL_ACC{accel_slot}_{a}OFF" for a in AXES]
        self.acc_scal = [f"CAL_ACC{accel_slot}_{a}SCALE" for a in AXES]
        self.gyr_offs = [f"CAL_GYRO{gyro_slot}_{a}OFF" for a in AXES]
        self.acc_id = f"CAL_ACC{accel_slot}_ID"
        self.gyr_id = f"CAL_GYRO{gyro_slot}_ID"
        #: the sensors' device ids, when known (written with the calibration so a
        #: sensor without a slot yet gets this one)
        self.accel_id, self.gyro_id = accel_id, gyro_id

    def extra_writes(self, current: dict[str, float]) -> dict[str, float]:
        """CAL_ACCn_ID / CAL_GYROn_ID = the sensors' device ids when known: PX4 applies a
        slot's values to the sensor whose id it holds (Utilities.cpp
        FindCurrentCalibrationIndex), so a new slot needs its id."""
        out: dict[str, float] = {}
        if self.accel_id:
            out[self.acc_id] = float(self.accel_id)
        if self.gyro_id:
            out[self.gyr_id] = float(self.gyro_id)
        return out

    def read_names(self) -> list[str]:
        return [*self.param_names(), self.acc_id, self.gyr_id]


def find_px4_slot(params: dict[str, float], kind: str, device_id: int) -> int:
    """The slot n whose ``CAL_{kind}n_ID`` equals ``device_id`` (kind ``ACC`` or ``GYRO``).

    Raises DriverError when no slot holds that id (the sensor was never calibrated).
    """
    for n in range(Px4Convention.SLOTS):
        value = params.get(f"CAL_{kind}{n}_ID")
        if value is not None and int(value) == int(device_id):
            return n
    raise DriverError(
        f"no CAL_{kind}n_ID holds device id {device_id}",
        hint="check the accel_id/gyro_id option, or calibrate the sensor once in QGroundControl "
        "so PX4 assigns it a slot",
    )
