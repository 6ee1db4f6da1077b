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

Modules, one job each, combined here as mixins: ``vehicle_params`` (the parameter
table, PARAM_*), ``vehicle_firmware`` (the ArduPilot / PX4 personalities: correction,
boot, pre-arm checks, commands), ``vehicle_stream`` (IMU message emission),
``vehicle_link`` (TCP / UDP), ``vehicle_faults`` (unplug, hang, reboot in place).
"""

from __future__ import annotations

import socket
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as mav

from drivers.simulated import vehicle_thermal as VT
from drivers.simulated.device import OperatorConfig, SimulatedDevice
from drivers.simulated.physics import ImuIntrinsics, NoiseModel, SimulatedImu
from drivers.simulated.thermal import ThermalModel
from drivers.simulated.vehicle_faults import VehicleFaultsMixin
from drivers.simulated.vehicle_firmware import FLIGHT_SW, REPLACED_ID_STEP, VehicleFirmwareMixin
from drivers.simulated.vehicle_link import TICK_S, VehicleLinkMixin
from drivers.simulated.vehicle_params import (
    AP_ACC_IDS,
    AP_GYRO_IDS,
    INT8,
    INT16,
    INT32,
    PX4_ACC_IDS,
    PX4_GYRO_IDS,
    REAL32,
    VehicleParamsMixin,
)
from drivers.simulated.vehicle_stream import BARO_TEMP_C, MILLI_G, VehicleStreamMixin

# the constants below moved to the modules of one job each; kept importable from here
__all__ = [
    "AP_ACC_IDS",
    "AP_GYRO_IDS",
    "BARO_TEMP_C",
    "FLIGHT_SW",
    "INT8",
    "INT16",
    "INT32",
    "MILLI_G",
    "PX4_ACC_IDS",
    "PX4_GYRO_IDS",
    "REAL32",
    "REPLACED_ID_STEP",
    "ROTATED_BOARDS",
    "TICK_S",
    "MavlinkVehicle",
    "VehicleConfig",
]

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


class MavlinkVehicle(
    VehicleParamsMixin,
    VehicleFirmwareMixin,
    VehicleStreamMixin,
    VehicleLinkMixin,
    VehicleFaultsMixin,
):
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

    def truth(self) -> list[dict[str, Any]]:
        """Intrinsics of each IMU (DESIGN section 2 convention, raw in SI)."""
        return [intr.to_json() for intr in self.intrinsics]
