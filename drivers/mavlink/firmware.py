"""Firmware conventions of the MAVLink driver (drivers/mavlink/driver.py): the IMUs
of an ArduPilot or PX4 vehicle and their calibration parameters, the board rotation,
the thermal compensation it applies, and its settings that override a calibration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from drivers import board_rotation as BR
from drivers.base import ImuInfo
from drivers.convention import CalibrationConvention, Correction
from drivers.errors import DriverError, UnknownParameter
from drivers.mavlink import thermal as TH
from drivers.mavlink.convention import ArdupilotConvention, Px4Convention, find_px4_slot

ROTATION_PARAMS = frozenset(
    {"AHRS_ORIENTATION", "AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW", "SENS_BOARD_ROT"}
    | set(BR.PX4_TRIMS)
)
#: which written parameters each overriding setting replaces (for the read-back after a reboot)
_OVERRIDE_AFFECTS = {
    "INS_GYR_CAL": r"^INS_GYR\d?OFFS_[XYZ]$",
    "SENS_IMU_AUTOCAL": r"^CAL_(ACC|GYRO)\d_[XYZ]OFF$",
}


class FirmwareMixin:
    """ArduPilot / PX4 conventions: IMUs, calibration and rotation params, overrides."""

    def _setup_imus(self) -> None:
        """Find the vehicle's IMUs (or the selected ones), their conventions, the board
        rotation and the corrections the vehicle applies now."""
        imus, convs = self._ardupilot_imus() if self.profile == "ardupilot" else self._px4_imus()
        if self.imu_select is None and self.msg_pref in ("highres", "raw"):
            # HIGHRES_IMU carries the primary IMU only, RAW_IMU instance 0 (drivers/mavlink/driver.py docstring)
            imus = imus[:1]
        if self.imu_select is not None:
            known = {i.instance for i in imus}
            absent = [n for n in self.imu_select if n not in known]
            if absent:
                raise DriverError(
                    f"imu={','.join(map(str, self.imu_select))}: the vehicle has no IMU "
                    f"{', '.join(map(str, absent))} (it has {', '.join(map(str, sorted(known))) or 'none'})",
                    hint="use imu= with the instances the vehicle has, or leave it out for all",
                )
            imus = [i for i in imus if i.instance in self.imu_select]
        self._imus = imus
        self.imu = imus[0].instance if imus else 0
        self._convs = {i.instance: convs[i.instance] for i in imus}
        self._load_correction()
        self._candidates = {i.instance: self._candidate_types(i.instance) for i in imus}
        for info in imus:
            info.source = " or ".join(self._candidates[info.instance]) + (
                f"; {info.source}" if info.source else ""
            )
            if info.instance in self._thermal:
                info.source += "; thermal compensation un-applied"

    def _ardupilot_imus(self) -> tuple[list[ImuInfo], dict[int, CalibrationConvention]]:
        names = []
        for i in range(3):
            n = "" if i == 0 else str(i + 1)
            names += [f"INS_ACC{n}_ID", f"INS_GYR{n}_ID"]
        ids = self._read_many(names)
        imus, convs = [], {}
        for i in range(3):
            n = "" if i == 0 else str(i + 1)
            acc, gyr = ids[f"INS_ACC{n}_ID"], ids[f"INS_GYR{n}_ID"]
            if i > 0 and not acc and not gyr:
                continue  # no such sensor (its id is 0, or the firmware has no such instance)
            imus.append(
                ImuInfo(
                    i,
                    int(acc) if acc else None,
                    int(gyr) if gyr else None,
                    name=f"IMU{i}",
                )
            )
            convs[i] = ArdupilotConvention(i)
        return imus, convs

    def _px4_imus(self) -> tuple[list[ImuInfo], dict[int, CalibrationConvention]]:
        names = [f"CAL_{k}{n}_ID" for k in ("ACC", "GYRO") for n in range(Px4Convention.SLOTS)]
        ids = {k: v for k, v in self._read_many(names).items() if v is not None}
        acc_slots = [n for n in range(Px4Convention.SLOTS) if ids.get(f"CAL_ACC{n}_ID")]
        gyr_slots = [n for n in range(Px4Convention.SLOTS) if ids.get(f"CAL_GYRO{n}_ID")]

        def by_instance(given: list[int] | None) -> dict[int, int]:
            if given is None:
                return {}
            sel = self.imu_select
            if sel is not None and len(sel) == len(given):
                return dict(zip(sel, given, strict=True))  # accel_id= of the selected IMUs
            return dict(enumerate(given[:3]))

        acc_given, gyr_given = by_instance(self.accel_ids), by_instance(self.gyro_ids)
        calibrated = list(range(max(1, min(len(acc_slots), 3))))
        instances = sorted(acc_given) if acc_given else calibrated
        taken: dict[str, set[int]] = {"ACC": set(), "GYRO": set()}
        imus, convs = [], {}
        for k, i in enumerate(instances):
            note = ""
            if acc_given:
                acc_id: int | None = acc_given[i]
                acc_slot = self._px4_slot(ids, "ACC", int(acc_id), i, taken["ACC"])  # type: ignore[arg-type]
            else:
                acc_slot = acc_slots[k] if k < len(acc_slots) else k
                acc_id = int(ids.get(f"CAL_ACC{acc_slot}_ID", 0)) or None
                note = "PX4 slot assumed (no accel_id= given)"
            if i in gyr_given:
                gyr_id: int | None = gyr_given[i]
                gyr_slot = self._px4_slot(ids, "GYRO", int(gyr_id), i, taken["GYRO"])  # type: ignore[arg-type]
            elif not acc_given and k < len(gyr_slots):
                gyr_slot = gyr_slots[k]
                gyr_id = int(ids.get(f"CAL_GYRO{gyr_slot}_ID", 0)) or None
            else:
                gyr_slot = acc_slot
                gyr_id = int(ids.get(f"CAL_GYRO{gyr_slot}_ID", 0)) or None
            taken["ACC"].add(acc_slot)
            taken["GYRO"].add(gyr_slot)
            conv = Px4Convention(acc_slot, gyr_slot, accel_id=acc_id, gyro_id=gyr_id)
            slot_text = f"CAL_ACC{acc_slot} / CAL_GYRO{gyr_slot}"
            imus.append(ImuInfo(i, acc_id, gyr_id, name=f"IMU{i} ({slot_text})", source=note))
            convs[i] = conv
        return imus, convs

    @staticmethod
    def _px4_slot(
        ids: dict[str, float], kind: str, device_id: int, preferred: int, taken: set[int]
    ) -> int:
        """The slot holding ``device_id``; else the one PX4 would give it
        (src/lib/sensor_calibration/Utilities.cpp FindAvailableCalibrationIndex: the
        preferred index — the instance — if its ID is 0, else the first slot whose ID
        is 0), skipping slots given to another IMU of this connection."""
        try:
            return find_px4_slot(ids, kind, device_id)
        except DriverError:
            free = [
                n
                for n in range(Px4Convention.SLOTS)
                if not ids.get(f"CAL_{kind}{n}_ID") and n not in taken
            ]
            if not free:
                raise
            return preferred if preferred in free else free[0]

    def _rotation_names(self, values: dict[str, float | None] | None = None) -> list[str]:
        if self.profile == "ardupilot":
            names = ["AHRS_ORIENTATION"]
            value = (values or {}).get("AHRS_ORIENTATION")
            custom = BR.ardupilot_custom_params(int(value)) if value is not None else None
            return names + list(custom or ())
        return ["SENS_BOARD_ROT", *BR.PX4_TRIMS]

    def _load_correction(self) -> None:
        """Read every streamed IMU's calibration params and the board rotation, and
        build the corrections the vehicle applies to what it streams."""
        names: list[str] = []
        for conv in self._convs.values():
            names += conv.read_names()  # type: ignore[attr-defined]
        names += self._rotation_names()
        names += self._thermal_flag_names()
        values = self._read_many(names)
        extra = [n for n in self._rotation_names(values) if n not in values]
        if extra:
            values.update(self._read_many(extra))
        rot_values = {n: values.get(n) for n in self._rotation_names(values)}
        for conv in self._convs.values():
            need = conv.param_names()
            missing = [n for n in need if values.get(n) is None]
            if missing:
                raise UnknownParameter(
                    missing[0],
                    f"the vehicle has no parameter {missing[0]} (needed for the calibration of "
                    f"its IMU)",
                    hint="check the imu= and accel_id= options and the firmware",
                )
        primary = rot_values.get(self._rotation_names()[0])
        if primary is None:
            raise UnknownParameter(
                self._rotation_names()[0],
                f"the vehicle did not give its board rotation ({self._rotation_names()[0]})",
            )
        clean = {k: float(v) for k, v in rot_values.items() if v is not None}
        rotation = (
            BR.ardupilot_rotation_from_params(clean)
            if self.profile == "ardupilot"
            else BR.px4_rotation_from_params(clean)
        )
        identity = bool(np.array_equal(rotation, np.eye(3)))
        self._rotation = None if identity else rotation
        self._rotation_inv = None if identity else np.linalg.inv(rotation)
        self._rotation_params = clean
        corrections = {}
        for instance, conv in self._convs.items():
            params = {n: float(values[n]) for n in conv.param_names()}  # type: ignore[arg-type]
            corrections[instance] = self._applied_correction(conv, params, values)
            if isinstance(conv, ArdupilotConvention):
                acc_id = values.get(conv.acc_id)
                conv.acc_id_value = None if acc_id is None else float(acc_id)
        self._corrections = corrections
        self._load_thermal(values)

    def _thermal_flag_names(self) -> list[str]:
        if self.profile == "ardupilot":
            return [TH.ardupilot_enable_name(i) for i in self._convs]
        return ["TC_A_ENABLE", "TC_G_ENABLE"]

    def _load_thermal(self, flags: dict[str, float | None], cached: bool = False) -> None:
        """The thermal compensation each streamed IMU gets now (drivers/mavlink/thermal.py):
        its coefficients are read only where it is on. ``cached``: take the values the
        driver already holds (after a write) and read only the others."""

        def read(names: list[str]) -> dict[str, float | None]:
            if not cached:
                return self._read_many(names)
            with self._param_lock:
                have = {n: self._params[n].value for n in names if n in self._params}
            rest = [n for n in names if n not in have]
            return {**have, **(self._read_many(rest) if rest else {})}

        found: dict[int, TH.ThermalUncorrection | None] = {}
        if self.profile == "ardupilot":
            on = [i for i in self._convs if int(flags.get(TH.ardupilot_enable_name(i)) or 0) == 1]
            values = read([n for i in on for n in TH.ardupilot_read_names(i)])
            found = {i: TH.ardupilot_uncorrection(i, values) for i in on}
        elif any(int(flags.get(n) or 0) == 1 for n in ("TC_A_ENABLE", "TC_G_ENABLE")):
            values = {**flags, **read(TH.px4_id_names())}
            for i, conv in self._convs.items():
                acc_id, gyr_id = getattr(conv, "accel_id", None), getattr(conv, "gyro_id", None)
                names = []
                for kind, dev in (("A", acc_id), ("G", gyr_id)):
                    slot = TH.px4_slot_of(values, kind, dev)
                    if slot is not None:
                        names += TH.px4_slot_names(kind, slot)
                values.update(read(names))
                found[i] = TH.px4_uncorrection(acc_id, gyr_id, values)
        # a new object per load: PX4's held temperature restarts, as the firmware's does
        # after a parameter change (TemperatureCompensation.cpp reset_temperature)
        self._thermal = {i: u for i, u in found.items() if u is not None and u.active}

    @staticmethod
    def _is_thermal_param(name: str) -> bool:
        return name.startswith(("INS_TCAL", "TC_A", "TC_G")) or name.endswith("_CALTEMP")

    @staticmethod
    def _applied_correction(
        conv: CalibrationConvention, params: dict[str, float], values: dict[str, float | None]
    ) -> Correction:
        """What the firmware applies: PX4 applies no calibration (identity) to a sensor
        whose id no CAL_ACCn_ID holds (Accelerometer.cpp Reset)."""
        if (
            isinstance(conv, Px4Convention)
            and conv.accel_id is not None
            and int(values.get(conv.acc_id) or 0) != int(conv.accel_id)
        ):
            return Correction()
        return conv.correction(params)

    def _refresh_correction_from_cache(self) -> None:
        with self._param_lock:
            cache = {k: p.value for k, p in self._params.items()}
        for instance, conv in self._convs.items():
            values = {k: cache[k] for k in conv.param_names() if k in cache}
            if len(values) == len(conv.param_names()):
                self._corrections[instance] = self._applied_correction(
                    conv,
                    values,
                    cache,  # type: ignore[arg-type]
                )

    def convention(self, imu: int | None = None) -> CalibrationConvention | None:
        """The calibration parameters of IMU ``imu`` (default: the first streamed);
        None for an IMU this connection does not stream."""
        return self._convs.get(self.imu if imu is None else imu)

    def thermal_firmware(self, imu: int | None = None) -> str | None:
        """ArduPilot INS_TCALn_* / PX4 TC_A*/TC_G* (drivers/thermal_convention.py) for a
        streamed IMU. The samples stay as the vehicle corrects them thermally: the driver
        un-applies the offsets and scales it knows, not an enabled thermal correction."""
        if self.profile not in ("ardupilot", "px4") or self.convention(imu) is None:
            return None
        return self.profile

    @property
    def correction(self) -> Correction | None:
        """The correction the vehicle applies now to the first IMU (from its params)."""
        return self._corrections.get(self.imu)

    def correction_of(self, imu: int) -> Correction | None:
        """The correction the vehicle applies now to IMU ``imu``."""
        return self._corrections.get(imu)

    def board_rotation(self) -> np.ndarray | None:
        """R, stored frame → vehicle frame, as the vehicle applies it (None: identity)."""
        return None if self._rotation is None else self._rotation.copy()

    #: settings that override written calibration values: (param, effect when on, keep)
    _OVERRIDES: ClassVar[dict[str, list[tuple[str, Callable[[float], bool], str, float]]]] = {
        "ardupilot": [
            (
                "INS_GYR_CAL",
                lambda v: int(v) == 1,
                "ArduPilot re-learns the gyro offsets at every boot and replaces the written "
                "INS_GYR*OFFS_* (AP_InertialSensor.cpp init_gyro, 'Startup only')",
                0.0,
            ),
        ],
        "px4": [
            (
                "SENS_IMU_AUTOCAL",
                lambda v: int(v) != 0,
                "PX4 saves the estimator's learned IMU biases into CAL_ACCn_*OFF / "
                "CAL_GYROn_*OFF while disarmed, over the written values "
                "(src/modules/sensors/sensors.cpp, vehicle_imu)",
                0.0,
            ),
            (
                "TC_A_ENABLE",
                lambda v: int(v) != 0,
                "accelerometer thermal compensation on: PX4's six-point calibration writes "
                "its offsets to TC_A*_X0 and CAL_ACCn offsets are applied on top of TC_A* "
                "(src/modules/sensors/temperature_compensation)",
                0.0,
            ),
            (
                "TC_G_ENABLE",
                lambda v: int(v) != 0,
                "gyro thermal compensation on: gyro offsets go to TC_G*_X0 and "
                "CAL_GYROn offsets are applied on top of TC_G*",
                0.0,
            ),
        ],
    }

    def firmware_overrides(self) -> list[dict[str, Any]]:
        """Settings of this vehicle that will override or bypass the written
        calibration: ``[{"param", "value", "effect", "keep"}]`` (``keep``: the value
        that keeps the written parameters). Parameters the vehicle lacks are skipped."""
        table = self._OVERRIDES.get(self.profile or "", [])
        values = self._read_many([name for name, *_ in table])
        out = []
        for name, active, effect, keep in table:
            value = values.get(name)
            if value is not None and active(value):
                out.append(
                    {
                        "param": name,
                        "value": value,
                        "effect": effect,
                        "keep": keep,
                        # the written parameters it replaces (a regular expression)
                        "affects": _OVERRIDE_AFFECTS.get(name),
                    }
                )
        return out
