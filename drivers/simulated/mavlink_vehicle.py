"""A simulated MAVLink vehicle (ArduPilot or PX4 flavour) on TCP or UDP loopback.

It is the peer of every MAVLink test and of ``station simulate mavlink``:
one :class:`~drivers.simulated.device.SimulatedDevice` (raw samples in SI,
intrinsics near identity, a scripted operator posing it) plus the firmware's
behaviour on top:

* HEARTBEAT at 1 Hz; AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE (or
  REQUEST_AUTOPILOT_CAPABILITIES); COMMAND_ACK for every COMMAND_LONG.
* Several IMUs (ArduPilot 3, PX4 2 by default; ``imus``), each with its own
  intrinsics (truth), device ids and temperature. The messages each firmware
  really streams per instance (see drivers/mavlink/driver.py's docstring for the
  firmware sources): HIGHRES_IMU (float, µs) of the *primary* IMU only (id 0;
  temperature = the barometer's; PX4: minus an estimator bias
  ``px4_ekf_accel_bias``), SCALED_IMU/2/3 for instances 0/1/2 (int16 mG and
  mrad/s, ms, C cast = truncation toward zero, temperature c°C), RAW_IMU
  (ArduPilot only, instance 0, µs); rates set by MAV_CMD_SET_MESSAGE_INTERVAL.
* Streamed values are *corrected with the current parameters* by the
  firmware's formula (written out here, independent of the driver's code):
  ArduPilot ``a = S ⊙ (a_raw − INS_ACCOFFS)``, PX4 ``a = (a_raw − OFF) ⊙ SCALE``
  (PX4: the slot whose CAL_ACCn_ID is the sensor's id; none = no correction),
  gyro ``w = w_raw − offset``, then rotated by the board rotation (ArduPilot
  AHRS_ORIENTATION incl. custom CUST_ROTn_* / old AHRS_CUSTOM_*, PX4
  SENS_BOARD_ROT with SENS_BOARD_X/Y/Z_OFF; tables in drivers/board_rotation.py);
  optionally low-pass filtered (``lowpass_hz``). Before all of it, with the thermal
  compensation on (ArduPilot INS_TCALn_*, PX4 TC_A*/TC_G*), the firmware's thermal
  offsets at the IMU's temperature (drivers/simulated/vehicle_thermal.py); the
  temperature follows ``thermal`` (a ramp or self-heating, drivers/simulated/thermal.py,
  with the sensor's own thermal drift) or stays constant.
* A parameter table: PARAM_REQUEST_READ / _LIST / PARAM_SET with echo;
  ArduPilot encodes ints as C-cast floats, PX4 bytewise. **No range check** on
  PARAM_SET (neither firmware checks one); every set value is also saved.
* Reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, param1 = 1): ACK, the link drops
  (TCP closed and no new client; UDP silent) for ``reboot_s`` wall seconds, then
  the vehicle comes back with the *saved* params, its clock restarted, ArduPilot
  comparing each saved INS_ACCn_ID with the detected sensor's (a replaced sensor,
  :meth:`MavlinkVehicle.replace_sensor`, gets a new id at the next boot) and, with
  INS_GYR_CAL=1, re-learning its gyro offsets; ``reboot_hangs`` never comes back.
* Pre-arm: MAV_CMD_RUN_PREARM_CHECKS answers with STATUSTEXT "PreArm: 3D Accel
  calibration needed" (ArduPilot, AP_Arming.cpp ins_checks: a detected accel
  whose saved id did not match at boot, or offsets all exactly 0, or scale 0) /
  "Preflight Fail: Accel n uncalibrated" (PX4: no CAL_ACCn_ID holds its id), and
  SYS_STATUS (1 Hz and on request) has MAV_SYS_STATUS_PREARM_CHECK set in its
  health when nothing fails.
* Faults for tests: refuse a given param, clamp one silently, ignore PARAM_SET
  of a given param (so the driver times out), leave params out of a list
  reply, unplug after N s, hang (silent, nothing closed), :meth:`reboot`
  (clock restarts in place, gyro offsets re-learnt).

Transports, the same behaviour over each:

* TCP (default): listens on ``host:port``; one client at a time, after a client
  leaves (or is unplugged) the next may connect. The station connects with
  ``mavlink:tcp:HOST:PORT``.
* UDP, sending (``udp_out=(HOST, PORT)``): like SITL's ``--out`` or
  ``mavproxy --out``: HEARTBEAT and streams go to a station listening there
  (``mavlink:udpin:HOST:PORT``) from the start, whether anyone listens or not.
* UDP, listening (``udp=True``): bound to ``host:port``, silent until a station
  sends to it (``mavlink:udpout:HOST:PORT``), then streaming to that station.
  Both may be combined (``udp=True`` and ``udp_out``).

Over UDP every reply (PARAM_VALUE, COMMAND_ACK, AUTOPILOT_VERSION, STATUSTEXT of
a refusal) goes to the address the request came from; each message is one
datagram (as MAVProxy and mavlink-router forward them), or several are packed
into datagrams of up to ``udp_pack`` bytes (as ArduPilot's own UDP ports do).
"Unplugged" over UDP is silence: nothing sent, nothing taken in, until
:meth:`MavlinkVehicle.resume`. The device clock keeps running without a client.
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as mav
from scipy.signal import lfilter, lfilter_zi

from drivers.board_rotation import ardupilot_rotation_from_params, px4_rotation_from_params
from drivers.simulated import vehicle_thermal as VT
from drivers.simulated.device import OperatorConfig, SimulatedDevice
from drivers.simulated.physics import ImuIntrinsics, NoiseModel, SimulatedImu
from drivers.simulated.thermal import ThermalModel

REAL32, INT8, INT16, INT32 = (
    mav.MAV_PARAM_TYPE_REAL32,
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_INT32,
)
MILLI_G = 9.80665 / 1000.0  # m/s² per mG, as ArduPilot's GRAVITY_MSS
TICK_S = 0.004  # wall seconds between stream ticks
FLIGHT_SW = {"ardupilot": (4, 5, 7), "px4": (1, 15, 2)}
PX4_ACC_IDS = (1310988, 1442060, 2621450)  # device ids of the simulated IMUs
PX4_GYRO_IDS = (2490380, 2621452, 3342346)
AP_ACC_IDS = (2753028, 2753284, 2753540)  # ArduPilot INS_ACCn_ID of the simulated IMUs
AP_GYRO_IDS = (2752772, 2753028, 2753284)
REPLACED_ID_STEP = 65536  # a replaced sensor: another bus address, another id
BARO_TEMP_C = 31.5  # the barometer's temperature (HIGHRES_IMU's temperature field)
IMUS_DEFAULT = {"ardupilot": 3, "px4": 2}


@dataclass
class VehicleConfig:
    """What the simulated vehicle is and which faults it has."""

    flavour: str = "ardupilot"  # ardupilot | px4
    rate_hz: float = 200.0  # IMU sample rate = the fastest stream rate
    speed: float = 1.0  # device clock / wall clock
    seed: int = 1
    imus: int | None = None  # None: 3 (ArduPilot) or 2 (PX4)
    highres: bool = True  # sends HIGHRES_IMU (else it is "unsupported")
    fresh: bool = False  # factory params (offsets 0, scale 1) instead of an earlier calibration
    refuse: dict[str, str] = field(default_factory=dict)  # PARAM_SET name → STATUSTEXT reason
    drop_param_set: set[str] = field(default_factory=set)  # PARAM_SET ignored: no change, no echo
    clamp: dict[str, tuple[float, float]] = field(default_factory=dict)  # stored clamped, echoed
    list_drop: float = 0.0  # share of params left out of a PARAM_REQUEST_LIST reply
    unplug_after_s: float | None = None  # close each client after this many wall seconds
    # (UDP: fall silent this long after the first datagram sent, until resume())
    udp_pack: int = 0  # UDP: 0 = one message per datagram; N = pack messages up to N bytes
    px4_swap_slots: bool = False  # PX4: IMU 0 calibrated in slot 1 and IMU 1 in slot 0
    board_rotation: int = 0  # AHRS_ORIENTATION / SENS_BOARD_ROT at start
    custom_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # CUST_ROT1_* / AHRS_CUSTOM_*, deg
    board_trims: tuple[float, float, float] = (0.0, 0.0, 0.0)  # PX4 SENS_BOARD_X/Y/Z_OFF, deg
    reboot_s: float = 2.5  # wall seconds the link is down on a reboot command
    reboot_hangs: bool = False  # a reboot command takes it down for good
    px4_ekf_accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # subtracted in HIGHRES_IMU
    record_raw: bool = False  # keep every raw sample sent (tests compare against it)
    lowpass_hz: float | None = None  # ArduPilot-like low-pass of the streamed output (off)
    #: the IMUs' temperature: ``sim:`` thermal options (``{"thermal": "ramp", "thermal_from":
    #: "20", ...}``, drivers/simulated/thermal.py; each IMU its own truth); None: constant
    thermal: dict[str, str] | None = None
    sysid: int = 1
    compid: int = 1
    noise: NoiseModel | None = None
    operator: OperatorConfig | None = None


#: rotated multi-IMU boards used by the flight-controller tests and benchmark (VehicleConfig
#: keyword arguments): a Cube-like ArduPilot board on a custom rotation, a PX4 board on
#: rotation 44 with trims and its calibration slots in another order than its IMUs
ROTATED_BOARDS: dict[str, dict[str, Any]] = {
    "ardupilot": {"imus": 3, "board_rotation": 101, "custom_rpy": (10.0, -25.0, 130.0)},
    "px4": {
        "imus": 2,
        "board_rotation": 44,
        "board_trims": (1.5, -2.0, 4.0),
        "px4_swap_slots": True,
    },
}


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class MavlinkVehicle:
    """Run with :meth:`start` (returns self; :attr:`port` is then bound), stop with :meth:`stop`."""

    def __init__(
        self,
        config: VehicleConfig | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        udp: bool = False,
        udp_out: tuple[str, int] | None = None,
        **kw: Any,
    ) -> None:
        cfg = config or VehicleConfig()
        for key, value in kw.items():
            if not hasattr(cfg, key):
                raise TypeError(f"unknown vehicle option {key!r}")
            setattr(cfg, key, value)
        if cfg.flavour not in FLIGHT_SW:
            raise ValueError(f"flavour must be ardupilot or px4, not {cfg.flavour!r}")
        if cfg.imus is None:
            cfg.imus = IMUS_DEFAULT[cfg.flavour]
        if not 1 <= cfg.imus <= 3:
            raise ValueError("imus must be 1, 2 or 3")
        self.config = cfg
        self.host, self._want_port = host, port
        #: "tcp" or "udp"; over UDP the vehicle listens on host:port when ``udp`` is set,
        #: and sends to ``udp_out`` (a listening station) when given
        self.transport = "udp" if udp or udp_out is not None else "tcp"
        self.udp_listen = bool(udp)
        self.udp_out: tuple[str, int] | None = (
            (socket.gethostbyname(udp_out[0]), int(udp_out[1])) if udp_out is not None else None
        )
        self._udp: socket.socket | None = None
        self._bound_port: int | None = None  # known after start(), kept after stop()
        self._udp_client: tuple[str, int] | None = None  # the station that last sent to us
        self._silent = threading.Event()  # UDP "unplugged": nothing out, nothing in
        self.udp_peers: set[tuple[str, int]] = set()  # addresses that sent us a datagram
        self.udp_datagrams_sent = 0
        self.udp_send_errors = 0  # datagrams the OS refused (buffer full, nothing listening)
        self.rng = np.random.default_rng(cfg.seed)
        self.device = SimulatedDevice(
            seed=cfg.seed,
            rate_hz=cfg.rate_hz,
            speed=cfg.speed,
            noise=cfg.noise,
            operator=cfg.operator,
        )
        self.intrinsics: list[ImuIntrinsics] = [self.device.intrinsics]
        self._extra_imus: list[SimulatedImu] = []
        for _ in range(1, cfg.imus):
            intr = ImuIntrinsics.random(self.rng, "si")
            self.intrinsics.append(intr)
            self._extra_imus.append(
                SimulatedImu(
                    intr,
                    self.device.schedule,
                    cfg.rate_hz,
                    cfg.noise,
                    self.device.gravity,
                    seed=int(self.rng.integers(2**31)),
                )
            )
        #: per IMU: temperature profile and thermal truth of the raw sensor (cfg.thermal)
        self.thermal_models: list[ThermalModel] = []
        if cfg.thermal:
            for i in range(cfg.imus):
                model = ThermalModel.from_options(cfg.thermal, cfg.seed * 8 + i)
                assert model is not None
                self.thermal_models.append(model)
        self._px4_hold = [VT.Px4Hold() for _ in range(cfg.imus)]
        self.thermals = self.thermal_models  # the same models (thermal sessions' name)
        self.params: dict[str, list[Any]] = {}  # name → [value, type] (RAM)
        #: the sensors' device ids as detected at boot (a replaced sensor gets a new one)
        self.detected_acc: list[int] = []
        self.detected_gyro: list[int] = []
        self._replaced: set[int] = set()
        self._build_params()
        self.saved: dict[str, float] = {k: v[0] for k, v in self.params.items()}  # "EEPROM"
        #: ArduPilot: per IMU, the saved INS_ACCn_ID matched the sensor at the last boot
        self.acc_id_ok: list[bool] = [True] * cfg.imus
        self.boots = 1
        self._reboot_at: float | None = None  # wall time the link goes down (reboot command)
        self._down_until: float | None = None  # wall time it comes back (inf: never)
        self.prearm_requests = 0
        self._names = list(self.params)
        self._mav = mav.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        self.intervals: dict[int, float | None] = {}  # msg id → interval µs (None: off)
        default = 1e6 / cfg.rate_hz
        if cfg.highres:
            self.intervals[mav.MAVLINK_MSG_ID_HIGHRES_IMU] = default
        else:
            for msg_id in self._scaled_ids()[: cfg.imus]:
                self.intervals[msg_id] = default
        self._last_k: dict[int, int] = {}
        self._lp_state: dict[int, np.ndarray] = {}
        self._boot_t = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self._unplug_now = threading.Event()
        self.raw_log: list[list[tuple[np.ndarray, ...]]] = [  # usec, accel, gyro, temp
            [] for _ in range(cfg.imus)
        ]
        self.clients = 0
        self.saves = 0
        self.param_sets = 0  # PARAM_SETs acted on (applied or refused)
        self.param_set_requests = 0  # every PARAM_SET received, dropped ones included
        self.messages_sent = 0
        self.last_sent_usec: int | None = None  # time_usec of the last IMU sample sent
        self.board_rotation()  # a value not in the firmware's table: DriverError now

    # ------------------------------------------------------------ param table
    def _build_params(self) -> None:
        cfg, p, rng = self.config, self.params, self.rng
        if cfg.flavour == "ardupilot":
            self.detected_acc = [AP_ACC_IDS[i] for i in range(cfg.imus)]
            self.detected_gyro = [AP_GYRO_IDS[i] for i in range(cfg.imus)]
            for i in range(3):  # the firmware has the params of 3 IMUs, sensors or not
                n = "" if i == 0 else str(i + 1)
                if i < cfg.imus:
                    off, scale, goff = self._previous_calibration(self.intrinsics[i])
                else:
                    off, scale, goff = np.zeros(3), np.ones(3), np.zeros(3)
                for k, axis in enumerate("XYZ"):
                    p[f"INS_ACC{n}OFFS_{axis}"] = [_f32(off[k]), REAL32]
                for k, axis in enumerate("XYZ"):
                    p[f"INS_ACC{n}SCAL_{axis}"] = [_f32(scale[k]), REAL32]
                for k, axis in enumerate("XYZ"):
                    p[f"INS_GYR{n}OFFS_{axis}" if n else f"INS_GYROFFS_{axis}"] = [
                        _f32(goff[k]),
                        REAL32,
                    ]
                present = i < cfg.imus
                p[f"INS_ACC{n}_ID"] = [float(AP_ACC_IDS[i] if present else 0), INT32]
                p[f"INS_GYR{n}_ID"] = [float(AP_GYRO_IDS[i] if present else 0), INT32]
            roll, pitch, yaw = cfg.custom_rpy
            extras = {
                "AHRS_ORIENTATION": (cfg.board_rotation, INT8),
                "AHRS_CUSTOM_ROLL": (roll, REAL32),  # firmware before Nov 2021 (value 100)
                "AHRS_CUSTOM_PIT": (pitch, REAL32),
                "AHRS_CUSTOM_YAW": (yaw, REAL32),
                "CUST_ROT_ENABLE": (1 if cfg.board_rotation in (101, 102) else 0, INT8),
                "CUST_ROT1_ROLL": (roll, REAL32),
                "CUST_ROT1_PITCH": (pitch, REAL32),
                "CUST_ROT1_YAW": (yaw, REAL32),
                "CUST_ROT2_ROLL": (0.0, REAL32),
                "CUST_ROT2_PITCH": (0.0, REAL32),
                "CUST_ROT2_YAW": (0.0, REAL32),
                "INS_GYR_CAL": (1, INT8),
                "INS_ACC_BODYFIX": (2, INT8),
                "INS_USE": (1, INT8),
                "INS_GYRO_FILTER": (20, INT16),
                "INS_ACCEL_FILTER": (20, INT16),
                "SYSID_THISMAV": (cfg.sysid, INT16),
                "SR0_RAW_SENS": (10, INT16),
                "ARMING_CHECK": (1, INT32),
                "ARMING_ACCTHRESH": (0.75, REAL32),
                "LOG_BITMASK": (176126, INT32),
                "BATT_CAPACITY": (3300, INT32),
                "FRAME_CLASS": (1, INT8),
                "ATC_RAT_RLL_P": (0.135, REAL32),
                "ATC_RAT_RLL_I": (0.135, REAL32),
                "ATC_RAT_PIT_P": (0.135, REAL32),
                "ATC_RAT_YAW_P": (0.18, REAL32),
                "ATC_ACCEL_R_MAX": (110000.0, REAL32),
            }
            slot_of = list(range(cfg.imus))
        else:
            self.detected_acc = [PX4_ACC_IDS[i] for i in range(cfg.imus)]
            self.detected_gyro = [PX4_GYRO_IDS[i] for i in range(cfg.imus)]
            slot_of = list(range(cfg.imus))
            if cfg.px4_swap_slots and cfg.imus >= 2:
                slot_of[0], slot_of[1] = 1, 0
            for s in range(4):
                p[f"CAL_ACC{s}_ID"] = [0.0, INT32]
                p[f"CAL_GYRO{s}_ID"] = [0.0, INT32]
                for axis in "XYZ":
                    p[f"CAL_ACC{s}_{axis}OFF"] = [0.0, REAL32]
                    p[f"CAL_ACC{s}_{axis}SCALE"] = [1.0, REAL32]
                    p[f"CAL_GYRO{s}_{axis}OFF"] = [0.0, REAL32]
                p[f"CAL_ACC{s}_PRIO"] = [50.0, INT32]
                p[f"CAL_ACC{s}_ROT"] = [-1.0, INT32]
            for i, intr in enumerate(self.intrinsics):
                s = slot_of[i]
                off, scale, goff = self._previous_calibration(intr)
                p[f"CAL_ACC{s}_ID"][0] = float(PX4_ACC_IDS[i])
                p[f"CAL_GYRO{s}_ID"][0] = float(PX4_GYRO_IDS[i])
                for k, axis in enumerate("XYZ"):
                    p[f"CAL_ACC{s}_{axis}OFF"][0] = _f32(off[k])
                    p[f"CAL_ACC{s}_{axis}SCALE"][0] = _f32(scale[k])
                    p[f"CAL_GYRO{s}_{axis}OFF"][0] = _f32(goff[k])
            tx, ty, tz = cfg.board_trims
            extras = {
                "SENS_BOARD_ROT": (cfg.board_rotation, INT32),
                "SENS_BOARD_X_OFF": (tx, REAL32),
                "SENS_BOARD_Y_OFF": (ty, REAL32),
                "SENS_BOARD_Z_OFF": (tz, REAL32),
                "SENS_IMU_MODE": (1, INT32),
                "SENS_IMU_AUTOCAL": (1, INT32),
                "TC_A_ENABLE": (0, INT32),
                "TC_G_ENABLE": (0, INT32),
                "SYS_AUTOSTART": (4001, INT32),
                "MAV_SYS_ID": (cfg.sysid, INT32),
                "IMU_GYRO_CUTOFF": (40.0, REAL32),
                "MC_ROLLRATE_P": (0.15, REAL32),
                "COM_ARM_IMU_ACC": (0.7, REAL32),
            }
        self.slot_of = slot_of
        # thermal compensation (off; drivers/simulated/vehicle_thermal.py)
        extras.update(VT.thermal_param_table(cfg.flavour, INT8, INT32, REAL32))
        for name, (value, ptype) in extras.items():
            p[name] = [_f32(value) if ptype == REAL32 else float(value), ptype]
        # a realistic table is long: fillers so PARAM_REQUEST_LIST has work to do
        for k in range(60):
            p[f"SIM_FILL_{k:02d}"] = [_f32(float(rng.normal())), REAL32]

    def thermal_correction(self, i: int, sensor: str, temp: np.ndarray) -> np.ndarray:
        """What the firmware subtracts from IMU ``i``'s raw ``sensor`` reading (n, 3) at
        ``temp`` (n,) °C, written out from each firmware's source (independent of
        drivers/thermal_convention.py, which the station uses to make the values).

        ArduPilot AP_InertialSensor_tempcal.cpp ``correct_sensor``: with ENABLE = 1,
        T and CALTEMP constrained to [TMIN, TMAX], ``v -= p(T - 35) - p(CALTEMP - 35)``
        with ``p(x) = (c1 x + c2 x² + c3 x³) / 1e6`` (no CALTEMP term while it is -300).
        PX4 TemperatureCompensation.cpp ``calc_thermal_offsets_3D``: the slot whose
        TC_{A,G}j_ID is the sensor's id, ``X0 + X1 d + X2 d² + X3 d³``, d = constrained
        T - TREF, with TC_A_ENABLE / TC_G_ENABLE = 1.
        """
        temp = np.asarray(temp, float)
        zero = np.zeros((temp.shape[0], 3))
        if self.config.thermal is None:
            return zero
        p = {k: v[0] for k, v in self.params.items()}
        if self.config.flavour == "ardupilot":
            pre = f"INS_TCAL{i + 1}_"
            if int(p[pre + "ENABLE"]) != 1:
                return zero
            kind = "ACC" if sensor == "accelerometer" else "GYR"
            lo, hi = p[pre + "TMIN"], p[pre + "TMAX"]
            c = np.array([[p[f"{pre}{kind}{k}_{a}"] for k in (1, 2, 3)] for a in "XYZ"]) / 1e6

            def poly(tt: np.ndarray) -> np.ndarray:
                x = np.clip(tt, lo, hi)[:, None] - 35.0
                return x * c[:, 0] + x**2 * c[:, 1] + x**3 * c[:, 2]

            out = poly(temp)
            cal = p[f"INS_{kind}{i + 1}_CALTEMP"]
            if cal > -300.0:
                out = out - poly(np.array([cal]))
            return out
        s = "A" if sensor == "accelerometer" else "G"
        if int(p[f"TC_{s}_ENABLE"]) != 1:
            return zero
        dev = self.detected_acc[i] if s == "A" else self.detected_gyro[i]
        slot = next((j for j in range(3) if int(p[f"TC_{s}{j}_ID"]) == dev), None)
        if slot is None:
            return zero
        d = np.clip(temp, p[f"TC_{s}{slot}_TMIN"], p[f"TC_{s}{slot}_TMAX"])[:, None]
        d = d - p[f"TC_{s}{slot}_TREF"]
        x = np.array([[p[f"TC_{s}{slot}_X{k}_{a}"] for k in range(4)] for a in range(3)])
        return x[:, 0] + d * x[:, 1] + d**2 * x[:, 2] + d**3 * x[:, 3]

    def set_temperature(self, target_c: float, rate_c_per_min: float | None = None) -> None:
        """Drive the simulated chamber: ramp from the temperature now to ``target_c``."""
        from dataclasses import replace

        if not self.thermals:
            raise ValueError("the vehicle has no temperature model (VehicleConfig.thermal)")
        with self._lock:
            t_now = self.device.imu.index / self.config.rate_hz
            for model in self.thermals:
                prof = model.profile
                now = float(prof.true_temperature(np.array([t_now]))[0])
                model.profile = replace(
                    prof, kind="ramp", start=now, end=float(target_c),
                    rate=float(rate_c_per_min or prof.rate), soak_s=t_now,
                )  # fmt: skip

    def _previous_calibration(self, intr: ImuIntrinsics) -> tuple[np.ndarray, ...]:
        """Parameter values of an earlier, slightly imperfect calibration (or factory ones)."""
        if self.config.fresh:
            return np.zeros(3), np.ones(3), np.zeros(3)
        rng = self.rng
        # truth: a = T K (raw + b) → the firmware's best is offset ≈ −b, scale ≈ diag(K)
        off = np.clip(-intr.acc_bias + rng.normal(0, 0.03, 3), -3.4, 3.4)
        scale = np.clip(intr.acc_scale * (1 + rng.normal(0, 0.003, 3)), 0.81, 1.19)
        goff = -intr.gyro_bias + rng.normal(0, 0.002, 3)
        return off, scale, goff

    def px4_slot(self, i: int) -> int | None:
        """PX4: the slot whose CAL_ACCn_ID holds IMU ``i``'s detected id (None: none)."""
        for slot in range(4):
            if int(self.params[f"CAL_ACC{slot}_ID"][0]) == self.detected_acc[i]:
                return slot
        return None

    def _cal_names(self, i: int) -> tuple[list[str], list[str], list[str]]:
        if self.config.flavour == "ardupilot":
            n = "" if i == 0 else str(i + 1)
            gyr = [f"INS_GYR{n}OFFS_{a}" if n else f"INS_GYROFFS_{a}" for a in "XYZ"]
            return (
                [f"INS_ACC{n}OFFS_{a}" for a in "XYZ"],
                [f"INS_ACC{n}SCAL_{a}" for a in "XYZ"],
                gyr,
            )
        s = self.px4_slot(i)
        s = self.slot_of[i] if s is None else s
        return (
            [f"CAL_ACC{s}_{a}OFF" for a in "XYZ"],
            [f"CAL_ACC{s}_{a}SCALE" for a in "XYZ"],
            [f"CAL_GYRO{s}_{a}OFF" for a in "XYZ"],
        )

    def current_calibration(self, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accel offset, accel scale, gyro offset) the firmware applies to IMU ``i`` now
        (PX4: the slot holding its id; identity when none does)."""
        if self.config.flavour == "px4" and self.px4_slot(i) is None:
            return np.zeros(3), np.ones(3), np.zeros(3)
        names = self._cal_names(i)
        with self._lock:
            return tuple(np.array([self.params[k][0] for k in group]) for group in names)  # type: ignore[return-value]

    def board_rotation(self) -> np.ndarray:
        """(3, 3) the firmware's board rotation now (stored frame → vehicle frame)."""
        with self._lock:
            values = {k: float(v[0]) for k, v in self.params.items()}
        if self.config.flavour == "ardupilot":
            return ardupilot_rotation_from_params(values)
        return px4_rotation_from_params(values)

    def correct(
        self,
        i: int,
        acc: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
        ms: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The firmware's correction of raw (n, 3) samples of IMU ``i`` (before the board
        rotation: the calibration is stored in the sensor frame). With ``temp`` (n,) °C its
        thermal compensation comes first (PX4: held as the firmware holds it when the
        boot-clock ``ms`` (n,) of the streamed samples is given)."""
        if temp is not None:
            acc, gyro = self._thermal_correct(i, acc, gyro, np.asarray(temp, float), ms)
        off, scale, goff = self.current_calibration(i)
        if self.config.flavour == "ardupilot":
            return scale * (acc - off), gyro - goff  # a = S ⊙ (a_raw − INS_ACCOFFS)
        return (acc - off) * scale, gyro - goff  # a = (a_raw − CAL_ACCn_OFF) ⊙ SCALE

    def _thermal_correct(
        self, i: int, acc: np.ndarray, gyro: np.ndarray, temp: np.ndarray, ms: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        if self.config.flavour == "ardupilot":
            on = p[f"INS_TCAL{i + 1}_ENABLE"][0] == 1
        else:
            on = p["TC_A_ENABLE"][0] == 1 or p["TC_G_ENABLE"][0] == 1
        if not on:  # the common case, every tick: no copy of the table
            return acc, gyro
        with self._lock:
            params = {k: v[0] for k, v in p.items() if k.startswith(("INS_", "TC_"))}
        if self.config.flavour == "ardupilot":
            oa, og = VT.ardupilot_offsets(params, i, temp)
        else:
            held = temp if ms is None else self._px4_hold[i].temperatures(ms, temp)
            oa, og = VT.px4_offsets(params, self.detected_acc[i], self.detected_gyro[i], held)
        return acc - oa, gyro - og

    def output(
        self,
        i: int,
        acc: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
        ms: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the firmware streams for raw samples of IMU ``i``: corrected (thermally
        too, given ``temp``), then rotated into the vehicle frame (v = R @ corrected)."""
        a, g = self.correct(i, acc, gyro, temp, ms)
        r = self.board_rotation()
        if np.array_equal(r, np.eye(3)):
            return a, g
        return a @ r.T, g @ r.T

    # ------------------------------------------------------------ boot, checks
    def replace_sensor(self, i: int) -> None:
        """A new accelerometer/gyro for IMU ``i`` (another id): detected at the next boot."""
        self._replaced.add(i)

    def prearm_failures(self) -> list[str]:
        """The STATUSTEXTs the firmware's pre-arm IMU checks would send now."""
        if self.config.flavour == "px4":
            # accelerometerCheck.cpp: the sensor's calibration slot is found by its id
            return [
                f"Preflight Fail: Accel {i} uncalibrated"
                for i in range(self.config.imus)
                if self.px4_slot(i) is None
            ]
        for i in range(self.config.imus):
            off, scale, _ = self.current_calibration(i)
            # AP_InertialSensor::accel_calibrated_ok_all; ins_checks stops at the first
            if not self.acc_id_ok[i] or not np.any(off) or not np.any(scale):
                return ["PreArm: 3D Accel calibration needed"]
        for i in range(self.config.imus, 3):
            n = "" if i == 0 else str(i + 1)
            if self.params[f"INS_ACC{n}_ID"][0]:  # a saved accel that is not there
                return ["PreArm: 3D Accel calibration needed"]
        return []

    def _boot(self) -> None:
        """Come back from a reboot: saved params, restarted clock, ids compared."""
        cfg = self.config
        with self._lock:
            for name, value in self.saved.items():
                self.params[name][0] = value
            self._boot_t = self.device.imu.index / cfg.rate_hz
            self._last_k.clear()
            self._lp_state.clear()
            for hold in self._px4_hold:
                hold.reset()  # PX4 publishes its thermal offsets at the first poll after boot
            for i in sorted(self._replaced):
                self.detected_acc[i] += REPLACED_ID_STEP
                self.detected_gyro[i] += REPLACED_ID_STEP
            self._replaced.clear()
            if cfg.flavour == "ardupilot":
                for i in range(cfg.imus):
                    n = "" if i == 0 else str(i + 1)
                    # register_accel: the saved id must be the detected one, else the accel
                    # needs calibrating; the param then holds the detected id (not saved)
                    self.acc_id_ok[i] = int(self.saved[f"INS_ACC{n}_ID"]) == self.detected_acc[i]
                    self.params[f"INS_ACC{n}_ID"][0] = float(self.detected_acc[i])
                    self.params[f"INS_GYR{n}_ID"][0] = float(self.detected_gyro[i])
                if int(self.params["AHRS_ORIENTATION"][0]) == 100:
                    # AP_AHRS.cpp: ROTATION_CUSTOM_OLD → ROTATION_CUSTOM_1 (AHRS_CUSTOM_* copied)
                    for old, new in zip(
                        ("AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW"),
                        ("CUST_ROT1_ROLL", "CUST_ROT1_PITCH", "CUST_ROT1_YAW"),
                        strict=True,
                    ):
                        self.params[new][0] = self.saved[new] = self.params[old][0]
                    self.params["AHRS_ORIENTATION"][0] = self.saved["AHRS_ORIENTATION"] = 101.0
                if self.params["INS_GYR_CAL"][0] == 1:
                    for i, intr in enumerate(self.intrinsics):
                        for name, b in zip(self._cal_names(i)[2], intr.gyro_bias, strict=True):
                            self.params[name][0] = self.saved[name] = _f32(
                                -b + float(self.rng.normal(0, 0.0005))
                            )
            self.boots += 1

    # ---------------------------------------------------------------- control
    @property
    def port(self) -> int:
        """The vehicle's own port (TCP: listening; UDP: bound, and the source of its datagrams)."""
        assert self._bound_port is not None, "start() the vehicle first"
        return self._bound_port

    @property
    def url(self) -> str:
        """The station's pymavlink connection string for this vehicle."""
        if self.transport == "tcp":
            return f"tcp:{self.host}:{self.port}"
        if self.udp_out is not None:
            return f"udpin:{self.udp_out[0]}:{self.udp_out[1]}"  # the station listens there
        return f"udpout:{self.host}:{self.port}"  # the station sends to the vehicle first

    @property
    def listen_url(self) -> str | None:
        """UDP listening as well as sending: the string of a station that sends first."""
        if self.transport == "udp" and self.udp_listen:
            return f"udpout:{self.host}:{self.port}"
        return None

    def device_string(self, **options: Any) -> str:
        query = "&".join(f"{k}={v}" for k, v in options.items())
        return f"mavlink:{self.url}" + (f"?{query}" if query else "")

    def start(self) -> MavlinkVehicle:
        if self.transport == "udp":
            return self._start_udp()
        self._listen()
        self.device.reset_clock()
        self._thread = threading.Thread(target=self._run, name="sim-mavlink", daemon=True)
        self._thread.start()
        return self

    def _listen(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, self._bound_port or self._want_port))
        server.listen(1)
        self._bound_port = server.getsockname()[1]
        server.settimeout(0.1)
        self._server = server

    def _start_udp(self) -> MavlinkVehicle:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # listening: the given port (0 = any free); only sending: any free port
            sock.bind((self.host, self._want_port if self.udp_listen else 0))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._udp = sock
        self._bound_port = sock.getsockname()[1]
        self.device.reset_clock()
        self._thread = threading.Thread(target=self._run_udp, name="sim-mavlink-udp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        for sock in (self._client, self._server, self._udp):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()

    def __enter__(self) -> MavlinkVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def unplug(self) -> None:
        """Drop the current client now (it sees the connection close). UDP has no
        connection: the vehicle falls silent (sends nothing, ignores what arrives)
        until :meth:`resume`."""
        if self.transport == "udp":
            self._silent.set()
        self._unplug_now.set()

    def hang(self) -> None:
        """Fall silent without closing anything (a hung firmware, a half-open TCP
        connection): sends nothing, ignores what arrives, until :meth:`resume`."""
        self._silent.set()

    def resume(self) -> None:
        """Speak again after :meth:`hang` (or a UDP :meth:`unplug`): same address,
        streams as before."""
        self._silent.clear()

    @property
    def silent(self) -> bool:
        return self._silent.is_set()

    def reboot(self) -> None:
        """Restart the firmware in place (the link stays up): its clock starts again
        from 0, saved params are loaded, ArduPilot with INS_GYR_CAL=1 re-learns its gyro
        offsets. A reboot *command* also drops the link (see the module docstring)."""
        self._boot()

    @property
    def down(self) -> bool:
        """Rebooting: the link is down."""
        return self._down_until is not None

    def _reboot_step(self, now: float) -> bool:
        """Advance a commanded reboot; True while the vehicle is down (link dropped)."""
        if self._reboot_at is not None and now >= self._reboot_at:
            self._reboot_at = None
            self._down_until = (
                float("inf") if self.config.reboot_hangs else now + self.config.reboot_s
            )
        if self._down_until is None:
            return False
        if now < self._down_until:
            return True
        self._down_until = None
        self._boot()
        return False

    def raw_temperatures(self, i: int = 0) -> np.ndarray:
        """The temperature (°C) of each raw sample of :meth:`raw_samples` (needs ``record_raw``)."""
        with self._lock:
            log = list(self.raw_log[i])
        return np.concatenate([x[3] for x in log]) if log else np.empty(0)

    def raw_samples(self, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw samples of IMU ``i`` sent so far (needs ``record_raw``): time_usec (n,)
        int64, accel (n, 3) m/s², gyro (n, 3) rad/s."""
        with self._lock:
            log = list(self.raw_log[i])
        if not log:
            return np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3))
        return (
            np.concatenate([x[0] for x in log]),
            np.concatenate([x[1] for x in log]),
            np.concatenate([x[2] for x in log]),
        )

    # ------------------------------------------------------------------- loop
    def _run(self) -> None:
        while not self._stop.is_set():
            if self._reboot_step(time.monotonic()):
                # rebooting: the port is closed (a connection attempt is refused)
                if self._server is not None:
                    with contextlib.suppress(OSError):
                        self._server.close()
                    self._server = None
                self._tick(None)
                time.sleep(TICK_S)
                continue
            if self._server is None:
                try:
                    self._listen()  # back from a reboot: the same port again
                except OSError:
                    time.sleep(0.1)
                    continue
            try:
                client, _ = self._server.accept()  # type: ignore[union-attr]
            except TimeoutError:
                self._tick(None)  # the device clock runs on without a client
                continue
            except OSError:
                return
            self.clients += 1
            self._client = client
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._unplug_now.clear()
            try:
                self._serve(client)
            except OSError:
                pass  # the client went away
            finally:
                with contextlib.suppress(OSError):
                    client.close()
                self._client = None

    def _serve(self, client: socket.socket) -> None:
        cfg = self.config
        connected = time.monotonic()
        next_hb = connected
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        while not self._stop.is_set():
            now = time.monotonic()
            if self._unplug_now.is_set() or (
                cfg.unplug_after_s is not None and now - connected >= cfg.unplug_after_s
            ):
                return
            if self._reboot_step(now):
                return  # the reboot drops the connection
            out: list[bytes] = []
            silent = self._silent.is_set()  # hung: nothing out, what arrives is lost
            if now >= next_hb:
                next_hb = now + 1.0
                if not silent:
                    out.append(self._pack(self._heartbeat()))
                    out.append(self._pack(self._sys_status()))
            ready, _, _ = select.select([client], [], [], TICK_S)
            if ready:
                data = client.recv(65536)
                if not data:
                    return
                for msg in [] if silent else self._rx.parse_buffer(data) or []:
                    out.extend(self._handle(msg))
            out.extend(self._tick(None if silent else client))
            if out:
                client.sendall(b"".join(out))

    # -------------------------------------------------------------------- UDP
    def _run_udp(self) -> None:
        cfg, sock = self.config, self._udp
        assert sock is not None
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        next_hb = time.monotonic()
        first_sent: float | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            if (
                cfg.unplug_after_s is not None
                and first_sent is not None
                and now - first_sent >= cfg.unplug_after_s
                and not self._unplug_now.is_set()
            ):
                self.unplug()  # once; resume() lets it speak again
            silent = self._silent.is_set() or self._reboot_step(now)
            dests = self._udp_destinations()
            if now >= next_hb:
                next_hb = now + 1.0
                if dests and not silent:
                    self._udp_send(
                        [self._pack(self._heartbeat()), self._pack(self._sys_status())], dests
                    )
            try:
                ready, _, _ = select.select([sock], [], [], TICK_S)
            except (OSError, ValueError):
                return
            if ready:
                for data, addr in self._udp_drain(sock):
                    if silent:
                        continue  # unplugged: what arrives is lost
                    if addr not in self.udp_peers:
                        self.udp_peers.add(addr)
                        self.clients += 1
                    if self.udp_listen:
                        self._udp_client = addr  # streams follow the station that spoke last
                    replies: list[bytes] = []
                    for msg in self._rx.parse_buffer(data) or []:
                        replies.extend(self._handle(msg))
                    if replies:
                        self._udp_send(replies, [addr])  # to the sender, not to everyone
                dests = self._udp_destinations()
            stream = self._tick(bool(dests) and not silent)
            if stream:
                self._udp_send(stream, dests)
                if first_sent is None:
                    first_sent = now

    def _udp_destinations(self) -> list[tuple[str, int]]:
        dests = [self.udp_out] if self.udp_out is not None else []
        if self._udp_client is not None and self._udp_client not in dests:
            dests.append(self._udp_client)
        return dests

    @staticmethod
    def _udp_drain(sock: socket.socket) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while True:
            try:
                out.append(sock.recvfrom(65535))
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # ICMP for an earlier datagram to a station not listening (yet)
            except OSError:
                return out

    def _udp_send(self, frames: list[bytes], dests: list[tuple[str, int]]) -> None:
        sock, limit = self._udp, self.config.udp_pack
        if sock is None:
            return
        if limit > 0:
            datagrams, cur, size = [], [], 0
            for f in frames:
                if cur and size + len(f) > limit:
                    datagrams.append(b"".join(cur))
                    cur, size = [], 0
                cur.append(f)
                size += len(f)
            if cur:
                datagrams.append(b"".join(cur))
        else:
            datagrams = frames
        for addr in dests:
            for d in datagrams:
                try:
                    sock.sendto(d, addr)
                    self.udp_datagrams_sent += 1
                except OSError:
                    self.udp_send_errors += 1  # lost, as a datagram may be

    def _pack(self, msg: Any) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.messages_sent += 1
        return data

    def _sys_status(self) -> Any:
        """SYS_STATUS with the pre-arm verdict in its health bits (ArduPilot GCS_Common.cpp
        / PX4 SYS_STATUS stream: MAV_SYS_STATUS_PREARM_CHECK set when the checks pass)."""
        imu = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        present = imu | mav.MAV_SYS_STATUS_PREARM_CHECK
        checks = self.config.flavour == "px4" or bool(self.params["ARMING_CHECK"][0])
        enabled = present if checks else imu  # GCS.cpp: enabled when arming checks are
        health = imu | (0 if self.prearm_failures() else mav.MAV_SYS_STATUS_PREARM_CHECK)
        return mav.MAVLink_sys_status_message(
            present, enabled, health, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0
        )

    def _heartbeat(self) -> Any:
        autopilot = (
            mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            if self.config.flavour == "ardupilot"
            else mav.MAV_AUTOPILOT_PX4
        )
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mav.MAV_STATE_STANDBY, 3
        )

    # ----------------------------------------------------------------- stream
    def _scaled_ids(self) -> list[int]:
        return [
            mav.MAVLINK_MSG_ID_SCALED_IMU,
            mav.MAVLINK_MSG_ID_SCALED_IMU2,
            mav.MAVLINK_MSG_ID_SCALED_IMU3,
        ]

    def _supported(self, msg_id: int) -> bool:
        if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
            return self.config.highres
        if msg_id in self._scaled_ids():
            return self._scaled_ids().index(msg_id) < self.config.imus
        return msg_id == mav.MAVLINK_MSG_ID_RAW_IMU and self.config.flavour == "ardupilot"

    def _tick(self, client: Any) -> list[bytes]:
        """Sample what is due; with a client (truthy), the IMU messages to send."""
        s0 = self.device.due_samples()
        n = len(s0["t"])
        if n == 0:
            return []
        samples = [s0] + [imu.sample(n) for imu in self._extra_imus]
        for i, model in enumerate(self.thermal_models):
            s = samples[i]  # the sensor's reading drifts with its temperature (cfg.thermal)
            s["accel"], s["gyro"], s["temp"] = model.apply(
                s0["t"], s["accel"], s["gyro"], -self.intrinsics[i].acc_bias
            )
        with self._lock:
            t_dev = s0["t"] - self._boot_t
            usec = np.rint(t_dev * 1e6).astype(np.int64)
            if self.config.record_raw:
                for i, s in enumerate(samples):
                    self.raw_log[i].append((usec, s["accel"], s["gyro"], s["temp"]))
        ms = np.floor(t_dev * 1e3 + 1e-6).astype(np.int64) & 0xFFFFFFFF
        px4_tc = self.config.flavour == "px4" and (
            self.params["TC_A_ENABLE"][0] == 1 or self.params["TC_G_ENABLE"][0] == 1
        )
        if not client and not px4_tc:
            return []
        # the firmware corrects every sample, streamed or not (PX4's hold runs regardless)
        streamed = [
            self.output(i, s["accel"], s["gyro"], s["temp"], ms) for i, s in enumerate(samples)
        ]
        if not client:
            return []
        out: list[bytes] = []
        if self.config.lowpass_hz:
            streamed = [self._lowpass(i, a, g) for i, (a, g) in enumerate(streamed)]
        temps = [s["temp"] for s in samples]
        for msg_id, interval in list(self.intervals.items()):
            if interval is None:
                continue
            sel = self._due(msg_id, t_dev, interval)
            if sel.size == 0:
                continue
            self.last_sent_usec = int(usec[sel[-1]])
            if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
                # the primary IMU only (GCS_Common.cpp send_highres_imu / PX4 HIGHRES_IMU.hpp)
                acc, gyr = streamed[0]
                if self.config.flavour == "px4":
                    acc = acc - np.asarray(self.config.px4_ekf_accel_bias, float)
                out.extend(self._highres(0, usec[sel], acc[sel], gyr[sel]))
            elif msg_id in self._scaled_ids():
                i = self._scaled_ids().index(msg_id)
                acc, gyr = streamed[i]
                out.extend(self._scaled(msg_id, ms[sel], acc[sel], gyr[sel], temps[i][sel]))
            elif msg_id == mav.MAVLINK_MSG_ID_RAW_IMU:
                acc, gyr = streamed[0]
                out.extend(self._raw(usec[sel], acc[sel], gyr[sel], temps[0][sel]))
        return out

    def _lowpass(self, i: int, acc: np.ndarray, gyr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First-order low-pass at ``lowpass_hz`` (state kept across ticks), like the
        firmware's filtering of what it streams."""
        x = np.hstack([acc, gyr])
        rc = 1.0 / (2 * np.pi * float(self.config.lowpass_hz))
        alpha = (1.0 / self.config.rate_hz) / (rc + 1.0 / self.config.rate_hz)
        b, a = [alpha], [1.0, alpha - 1.0]
        state = self._lp_state.get(i)
        if state is None:
            state = lfilter_zi(b, a)[:, None] * x[:1]
        y, self._lp_state[i] = lfilter(b, a, x, axis=0, zi=state)
        return y[:, :3], y[:, 3:]

    def _due(self, msg_id: int, t: np.ndarray, interval_us: float) -> np.ndarray:
        """Indices of the samples to send at ``interval_us`` (decimation of the sample stream)."""
        k = np.floor(t * 1e6 / interval_us + 1e-6).astype(np.int64)
        last = self._last_k.get(msg_id, -1)
        prev = np.concatenate([[last], k[:-1]])
        sel = np.flatnonzero(k != prev)
        self._last_k[msg_id] = int(k[-1])
        return sel

    def _highres(self, i, usec, acc, gyr) -> list[bytes]:
        rows = np.column_stack([acc, gyr]).tolist()
        # temperature: the barometer's, as both firmwares fill it (fields_updated bit 12)
        return [
            self._pack(
                mav.MAVLink_highres_imu_message(
                    int(u), *row, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, BARO_TEMP_C, 0x1E3F, i
                )
            )
            for u, row in zip(usec.tolist(), rows, strict=True)
        ]

    @staticmethod
    def _int16(values: np.ndarray, lsb: float) -> np.ndarray:
        # the firmware's (int16_t) cast: truncation toward zero
        return np.clip(np.trunc(values / lsb), -32768, 32767).astype(np.int64)

    def _scaled(self, msg_id, ms, acc, gyr, temp) -> list[bytes]:
        cls = {
            mav.MAVLINK_MSG_ID_SCALED_IMU: mav.MAVLink_scaled_imu_message,
            mav.MAVLINK_MSG_ID_SCALED_IMU2: mav.MAVLink_scaled_imu2_message,
            mav.MAVLINK_MSG_ID_SCALED_IMU3: mav.MAVLink_scaled_imu3_message,
        }[msg_id]
        a, g = self._int16(acc, MILLI_G).tolist(), self._int16(gyr, 1e-3).tolist()
        cdeg = np.maximum(np.rint(temp * 100), 1).astype(np.int64).tolist()
        return [
            self._pack(cls(int(t), *ai, *gi, 0, 0, 0, tc))
            for t, ai, gi, tc in zip(ms.tolist(), a, g, cdeg, strict=True)
        ]

    def _raw(self, usec, acc, gyr, temp) -> list[bytes]:
        a, g = self._int16(acc, MILLI_G).tolist(), self._int16(gyr, 1e-3).tolist()
        cdeg = np.maximum(np.rint(temp * 100), 1).astype(np.int64).tolist()
        return [
            self._pack(mav.MAVLink_raw_imu_message(int(u), *ai, *gi, 0, 0, 0, 0, tc))
            for u, ai, gi, tc in zip(usec.tolist(), a, g, cdeg, strict=True)
        ]

    # --------------------------------------------------------------- requests
    def _handle(self, msg: Any) -> list[bytes]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index >= 0 and not name:
                if msg.param_index < len(self._names):
                    return [self._param_value(self._names[msg.param_index])]
                return []
            return [self._param_value(name)] if name in self.params else []
        if kind == "PARAM_REQUEST_LIST":
            keep = self.rng.random(len(self._names)) >= self.config.list_drop
            return [self._param_value(n) for n, k in zip(self._names, keep, strict=True) if k]
        if kind == "PARAM_SET":
            return self._param_set(msg)
        if kind == "COMMAND_LONG":
            return self._command(msg)
        return []

    def _wire_value(self, value: float, ptype: int) -> float:
        if ptype != REAL32 and self.config.flavour == "px4":
            # PX4: the int32's bytes in the float field
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)  # ArduPilot: (float)int_value

    def _param_value(self, name: str) -> bytes:
        with self._lock:
            value, ptype = self.params[name]
        return self._pack(
            mav.MAVLink_param_value_message(
                name.encode(),
                self._wire_value(value, ptype),
                ptype,
                len(self._names),
                self._names.index(name),
            )
        )

    def _param_set(self, msg: Any) -> list[bytes]:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        self.param_set_requests += 1
        if name not in self.params or name in self.config.drop_param_set:
            return []  # unknown params get no answer; dropped ones vanish
        self.param_sets += 1
        _value, ptype = self.params[name]
        if ptype == REAL32:
            new = _f32(float(msg.param_value))
        elif self.config.flavour == "px4":
            buf = bytes(msg.get_msgbuf())
            head = 10 if buf[0] == 0xFD else 6
            new = float(struct.unpack("<i", buf[head : head + 4].ljust(4, b"\0"))[0])
        else:
            new = float(round(msg.param_value))
        reason = self.config.refuse.get(name)  # no range check: neither firmware has one
        if reason:
            text = reason[:50].encode()
            return [
                self._pack(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, text)),
                self._param_value(name),  # the old value, unchanged
            ]
        if name in self.config.clamp:  # a firmware that silently limits the value
            lo, hi = self.config.clamp[name]
            new = _f32(min(max(new, lo), hi))
        with self._lock:
            self.params[name][0] = new
            self.saved[name] = new  # both firmwares store a parameter when it is set
        if name.startswith("TC_"):
            for hold in self._px4_hold:
                hold.reset()  # TemperatureCompensation.cpp: parameters_update → reset_temperature
        return [self._param_value(name)]

    def _command(self, msg: Any) -> list[bytes]:
        cmd = int(msg.command)
        result, out = mav.MAV_RESULT_ACCEPTED, []
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(msg.param1), float(msg.param2)
            if not self._supported(msg_id):
                result = mav.MAV_RESULT_UNSUPPORTED
            else:
                if interval < 0:
                    self.intervals[msg_id] = None
                else:
                    fastest = 1e6 / self.config.rate_hz
                    self.intervals[msg_id] = max(interval or fastest, fastest)
                self._last_k.pop(msg_id, None)
        elif cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or int(msg.param1) == (
                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            ):
                out.append(self._pack(self._autopilot_version()))
            elif int(msg.param1) == mav.MAVLINK_MSG_ID_SYS_STATUS:
                out.append(self._pack(self._sys_status()))
            else:
                result = mav.MAV_RESULT_UNSUPPORTED
        elif cmd == mav.MAV_CMD_PREFLIGHT_STORAGE:
            self.saves += 1
        elif cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(msg.param1) == 1:
                self._reboot_at = time.monotonic() + 0.05  # after the ACK has gone out
            else:
                result = mav.MAV_RESULT_UNSUPPORTED
        elif cmd == mav.MAV_CMD_RUN_PREARM_CHECKS:
            self.prearm_requests += 1
            for text in self.prearm_failures():
                out.append(
                    self._pack(
                        mav.MAVLink_statustext_message(
                            mav.MAV_SEVERITY_CRITICAL, text.encode()[:50]
                        )
                    )
                )
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        out.append(self._pack(mav.MAVLink_command_ack_message(cmd, result)))
        return out

    def _autopilot_version(self) -> Any:
        major, minor, patch = FLIGHT_SW[self.config.flavour]
        version = (major << 24) | (minor << 16) | (patch << 8) | 255
        uid_rng = np.random.default_rng(self.config.seed + 1000)
        uid2 = [int(b) for b in uid_rng.integers(0, 256, 12)] + [0] * 6
        uid = int.from_bytes(bytes(uid2[:8]), "little")
        caps = mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        caps |= (
            mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            if self.config.flavour == "ardupilot"
            else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        )
        return mav.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0x0009, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741, uid, uid2
        )

    def truth(self) -> list[dict[str, Any]]:
        """Intrinsics of each IMU (DESIGN section 2 convention, raw in SI)."""
        return [intr.to_json() for intr in self.intrinsics]
