"""MAVLink driver: ArduPilot and PX4 flight controllers (DESIGN section 5).

Device string: ``mavlink:CONNECTION?options`` where CONNECTION is pymavlink's
(``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550`` — the station listens and the
vehicle, SITL ``--out`` or ``mavproxy --out`` sends to it —, ``udpout:HOST:PORT``
— the station sends first to a vehicle listening there —, ``/dev/ttyACM0``).
Options:

=================  ==========================================================
``profile``        ``ardupilot`` | ``px4`` (default: from HEARTBEAT.autopilot)
``imu``            IMU instances to stream, e.g. ``0`` or ``0,2`` (default: every
                   IMU the vehicle has, from its INS_ACCn_ID / CAL_ACCn_ID params)
``rate``           stream rate in Hz when ``start()`` gets none (default 200)
``baud``           serial baud rate (default 115200)
``msg``            ``auto`` | ``highres`` | ``scaled`` | ``raw`` (default auto:
                   HIGHRES_IMU where the vehicle sends it, else SCALED_IMU*)
``trunc``          1/0: compensate the C-cast truncation of int16 messages (1)
``timeout``        s to wait for HEARTBEAT / first IMU message (5)
``link_timeout``   s of silence (not even a HEARTBEAT) after which the link is
                   lost: DeviceDisconnected (default: ``timeout``, at least 3)
``param_timeout``  s to wait for each parameter answer (1.0); ``retries`` tries (3)
``reconnect``      reconnect attempts after the link drops (0: fail instead);
                   over UDP, which has no connection to reopen: wait up to
                   ``reconnect`` × ``link_timeout`` more for the vehicle to speak
``accel_id``       PX4: the accelerometers' device ids, one per instance in
                   instance order (``1310988,1442060``), to find their CAL_ACCn
                   slots whatever the order (default: see below)
``gyro_id``        PX4: likewise for CAL_GYROn (default: the accel's slot)
=================  ==========================================================

Several IMUs (DESIGN section 9): each batch carries ``.imu``, the firmware's
instance. Which message carries which instance (from the firmwares' source):

* ArduPilot (libraries/GCS_MAVLink/GCS_Common.cpp): ``send_highres_imu``
  sends HIGHRES_IMU of the *primary* IMU only (``id`` =
  ``get_first_usable_accel()``, ``temperature`` = the barometer's);
  ``send_raw_imu`` sends RAW_IMU of instance 0 (``id`` 0, temperature of IMU 0
  in c°C); ``send_scaled_imu(instance)`` sends SCALED_IMU / SCALED_IMU2 /
  SCALED_IMU3 for instances 0 / 1 / 2 (temperature c°C). Instance 0:
  HIGHRES_IMU (id 0) if streamed, else SCALED_IMU, else RAW_IMU; instances 1, 2:
  SCALED_IMU2, SCALED_IMU3.
* PX4 (src/modules/mavlink/streams/): HIGHRES_IMU.hpp sends only the vehicle_imu
  whose accel is the selected (primary) one, *minus the estimator's learned
  bias*, ``id`` unset, temperature the barometer's — unfit for calibrating, so
  used only on ``msg=highres``; SCALED_IMU.hpp / SCALED_IMU2.hpp /
  SCALED_IMU3.hpp send vehicle_imu instance 0 / 1 / 2 (mG, mrad/s by an int16
  cast, temperature c°C from vehicle_imu_status). PX4 streams each instance in
  SCALED_IMU{,2,3}.
* Temperatures: RAW_IMU/SCALED_IMU* temperature (c°C; 0 = not sent, MAVLink 2
  extension) goes into ``SampleBatch.temp`` (NaN where 0); HIGHRES_IMU's is
  the barometer's on both firmwares and is not used.
* Thermal compensation (ArduPilot INS_TCALn_ENABLE=1, PX4 TC_A_ENABLE/TC_G_ENABLE=1):
  the streamed samples are thermally corrected; the driver adds the thermal offset
  back at the streamed temperature (drivers/mavlink/thermal.py, which cites the
  firmware), so ``SampleBatch.accel``/``gyro`` stay uncorrected. ArduPilot IMUs with
  it on stream SCALED_IMU* instead of HIGHRES_IMU (whose temperature is not the IMU's;
  ``msg=highres`` then streams thermally corrected samples). A thermal parameter
  written through the driver takes effect for the samples after its echo.

IDs: ArduPilot instance n has INS_ACC{,2,3}_ID / INS_GYR{,2,3}_ID (an IMU exists
where its id is non-zero; the params read after boot hold the *detected*
sensor's id). PX4 keeps no parameter with a running sensor's device id (it is in
uORB vehicle_imu only): give ``accel_id=`` per instance (from QGroundControl's
sensor page or ``listener vehicle_imu`` in the MAVLink shell); without it the
driver takes the calibrated slots (non-zero CAL_ACCn_ID) in slot order as
instances 0, 1, … (PX4's own choice at first calibration: the preferred slot is
the instance), and says so in ``ImuInfo.source`` ("slot assumed").

Board rotation (DESIGN section 10): samples are un-rotated by the board rotation
(ArduPilot AHRS_ORIENTATION with its custom rotations; PX4 SENS_BOARD_ROT with
the SENS_BOARD_X/Y/Z_OFF trims; :mod:`drivers.board_rotation`) and then
un-corrected, so they come in the frame the calibration is stored in;
:meth:`MavlinkDriver.board_rotation` gives R (stored → vehicle).

Threads: one *link* thread, from ``open()`` to ``close()``, reads bytes in bulk,
parses them, routes PARAM_VALUE / STATUSTEXT / COMMAND_ACK / AUTOPILOT_VERSION
to the caller waiting for them, and turns IMU messages into batches while
streaming (the base class's reader thread hands them to the consumer). It also
watches for silence: a vehicle sends HEARTBEAT at 1 Hz whatever else it does,
so ``link_timeout`` s without a byte means the link is gone — the only sign of
it over UDP, and of a half-open TCP connection.

Over ``udpin`` the station learns the vehicle's address from its datagrams:
requests go to the address that sends the vehicle's own messages (its system
id), and follow it if it changes (a restarted SITL or router).

Modules, one job each, combined here as mixins: ``connection`` (the link thread,
silence, reconnects, commands), ``param_protocol`` (PARAM_* get / list / set with
read-back), ``sample_stream`` (IMU messages → batches per instance), ``firmware``
(ArduPilot / PX4 IMUs, calibration params, board rotation, thermal compensation,
overriding settings), ``reboot`` (reboot, pre-arm checks).
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as dialect

from drivers.base import DeviceInfo, Driver, ImuInfo, SampleBatch
from drivers.convention import CalibrationConvention, Correction
from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import DeviceTimeout, DriverError, UnsupportedOperation
from drivers.mavlink import params as P
from drivers.mavlink import thermal as TH
from drivers.mavlink.connection import (
    AUTOPILOTS,
    FOREIGN_MAX,
    PENDING_MAX,
    REBOOT_SILENCE_S,
    ConnectionMixin,
    _Waiter,
)
from drivers.mavlink.firmware import ROTATION_PARAMS, FirmwareMixin
from drivers.mavlink.link import Link
from drivers.mavlink.param_protocol import ECHO_GRACE_S, ENCODING, ParamProtocolMixin, _Param
from drivers.mavlink.reboot import CHECK_PREFIXES, IMU_CHECK_WORDS, PREARM_TEXT_S, RebootMixin
from drivers.mavlink.sample_stream import BATCH_WALL_S, SampleStreamMixin
from drivers.mavlink.stream import ClockTracker, FrameParser

# the names below moved to the modules of one job each; kept importable from here
__all__ = [
    "AUTOPILOTS",
    "BATCH_WALL_S",
    "CHECK_PREFIXES",
    "ECHO_GRACE_S",
    "ENCODING",
    "FOREIGN_MAX",
    "GCS_COMPID",
    "GCS_SYSID",
    "IMU_CHECK_WORDS",
    "PENDING_MAX",
    "PREARM_TEXT_S",
    "REBOOT_SILENCE_S",
    "ROTATION_PARAMS",
    "MavlinkDriver",
    "firmware_string",
    "parse_id_list",
    "parse_imu_list",
    "unique_id_of",
]

MAV = dialect
GCS_SYSID, GCS_COMPID = 255, MAV.MAV_COMP_ID_MISSIONPLANNER


def firmware_string(autopilot: str, version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major<<24 | minor<<16 | patch<<8 | type) → text."""
    if not version:
        return ""
    major, minor, patch, kind = (
        (version >> 24) & 0xFF,
        (version >> 16) & 0xFF,
        (version >> 8) & 0xFF,
        version & 0xFF,
    )
    label = {"ardupilot": "ArduPilot", "px4": "PX4"}.get(autopilot, "MAVLink")
    tag = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc", 255: ""}.get(kind, f"-{kind}")
    return f"{label} {major}.{minor}.{patch}{tag}"


def parse_imu_list(text: str | None) -> list[int] | None:
    """``imu=0,2`` → [0, 2]; absent or ``all`` → None (every IMU the vehicle has)."""
    if text is None or text.strip().lower() in ("", "all"):
        return None
    out: list[int] = []
    for part in text.split(","):
        try:
            n = int(part)
        except ValueError:
            raise BadDeviceString(
                f"imu={text!r}: give IMU instances such as imu=0 or imu=0,2"
            ) from None
        if not 0 <= n <= 2:
            raise BadDeviceString(f"imu={text}: MAVLink streams IMU instances 0, 1 and 2")
        if n not in out:
            out.append(n)
    return sorted(out)


def parse_id_list(text: str | None, key: str) -> list[int] | None:
    """``accel_id=1310988,1442060`` → the ids, one per instance (None when absent)."""
    if text is None or not text.strip():
        return None
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise BadDeviceString(f"{key}={text!r}: give device ids separated by commas") from None


def unique_id_of(msg: Any) -> str:
    """AUTOPILOT_VERSION's uid2 (18 bytes, hex) where set, else uid (64-bit hex); '' if neither."""
    uid2 = bytes(int(b) & 0xFF for b in (msg.uid2 or []))
    if any(uid2):
        return uid2.rstrip(b"\0").hex()
    return f"{int(msg.uid):016x}" if msg.uid else ""


class MavlinkDriver(
    ConnectionMixin,
    ParamProtocolMixin,
    SampleStreamMixin,
    FirmwareMixin,
    RebootMixin,
    Driver,
):
    """ArduPilot / PX4 over any pymavlink connection. See the module docstring."""

    scheme = "mavlink"

    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        if not spec.target:
            raise BadDeviceString(
                f"{spec.text!r} names no connection", hint="e.g. mavlink:tcp:127.0.0.1:5760"
            )
        self.profile = spec.opt("profile")
        if self.profile not in (None, "ardupilot", "px4"):
            raise BadDeviceString(f"profile={self.profile!r}: use ardupilot or px4")
        self.imu_select = parse_imu_list(spec.opt("imu"))
        #: the first IMU streamed (kept for single-IMU callers)
        self.imu = self.imu_select[0] if self.imu_select else 0
        self.accel_ids = parse_id_list(spec.opt("accel_id"), "accel_id")
        self.gyro_ids = parse_id_list(spec.opt("gyro_id"), "gyro_id")
        self.rate_hz = spec.opt_float("rate", 200.0)
        self.msg_pref = spec.opt("msg", "auto")
        if self.msg_pref not in ("auto", "highres", "scaled", "raw"):
            raise BadDeviceString(f"msg={self.msg_pref!r}: use auto, highres, scaled or raw")
        self.compensate = spec.opt("trunc", "1") not in ("0", "false", "no")
        self.timeout = spec.opt_float("timeout", 5.0)
        self.param_timeout = spec.opt_float("param_timeout", 1.0)
        self.retries = max(1, spec.opt_int("retries", 3))
        self.reconnect_tries = spec.opt_int("reconnect", 0)
        self.link_timeout = spec.opt_float("link_timeout", max(self.timeout, 3.0))
        if self.link_timeout <= 0:
            raise BadDeviceString(f"link_timeout={self.link_timeout:g}: must be positive")
        self.link = Link(spec.target, baud=spec.opt_int("baud", 115200))

        self._tx = MAV.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._tx_lock = threading.Lock()
        self._parser = FrameParser()
        self._link_thread: threading.Thread | None = None
        self._closed = threading.Event()
        self._link_error: DriverError | None = None
        self._waiters: list[_Waiter] = []
        self._waiters_lock = threading.Lock()
        self._heartbeat_seen = threading.Event()
        self._target = (1, 1)
        self._autopilot = "mavlink"
        self._vehicle_type = 0
        self._last_rx = 0.0
        self._lost_at: float | None = None  # UDP: silent since (waiting for it to come back)
        self.peer_changes = 0  # udpin: times the vehicle's address changed
        self.foreign_datagrams = 0  # udpin: datagrams from other senders, dropped
        self._foreign: dict[tuple[str, int], FrameParser] = {}  # their parsers
        self._statustexts: deque[tuple[int, float, str]] = deque(maxlen=64)
        self._status_seq = 0
        self._params: dict[str, _Param] = {}
        self._param_lock = threading.Lock()
        self._param_count: int | None = None
        self._listed: set[str] | None = None  # names of a complete PARAM_REQUEST_LIST

        self._convs: dict[int, CalibrationConvention] = {}
        self._corrections: dict[int, Correction] = {}
        #: per streamed IMU: the thermal compensation the vehicle applies (none: absent)
        self._thermal: dict[int, TH.ThermalUncorrection] = {}
        self._imus: list[ImuInfo] = []
        self._rotation: np.ndarray | None = None  # stored → vehicle
        self._rotation_inv: np.ndarray | None = None
        self._rotation_params: dict[str, float] = {}
        self._corrected_output = False
        self._streaming = False
        self._sources: dict[int, str] = {}  # instance → message type streamed
        self._candidates: dict[int, list[str]] = {}
        self._need_temperature = False  # a thermal session: only messages with the IMU's
        self._pending: dict[tuple[str, int], list[Any]] = {}
        self._pending_since = 0.0
        self._trackers: dict[tuple[str, int], ClockTracker] = {}
        self._seen_imu_types: set[str] = set()
        self._expect_drop = threading.Event()  # reboot: a lost link is expected
        self._dropped = threading.Event()
        self._batches: queue.SimpleQueue[SampleBatch | DriverError] = queue.SimpleQueue()
        self._malformed_seen = 0
        self._refresh_thread: threading.Thread | None = None
        self._stream_rate = self.rate_hz
        self._param_encoding: P.Encoding | None = None

    # ================================================================ lifecycle
    def open(self) -> DeviceInfo:
        self._closed.clear()
        self._link_error = None
        self._last_rx = 0.0
        self._lost_at = None
        # a new connection (after close or reboot): learn the vehicle and its values again
        self._heartbeat_seen.clear()
        self._expect_drop.clear()
        self._dropped.clear()
        self._parser = FrameParser()
        self._malformed_seen = 0
        with self._param_lock:
            self._params.clear()
        self._listed = None
        self.link.open()
        self._link_thread = threading.Thread(
            target=self._link_loop, name="mavlink-link", daemon=True
        )
        self._link_thread.start()
        try:
            return self._identify()
        except BaseException:
            self.close()
            raise

    def _identify(self) -> DeviceInfo:
        self._send(
            MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        )
        if not self._heartbeat_seen.wait(self.timeout):
            self._raise_link_error()
            raise DeviceTimeout(
                f"no HEARTBEAT from a vehicle on {self.spec.target} within {self.timeout:g} s",
                hint=self._no_heartbeat_hint(),
            )
        kind = self.profile or self._autopilot
        if kind not in ("ardupilot", "px4"):
            raise UnsupportedOperation(
                f"the vehicle on {self.spec.target} is neither ArduPilot nor PX4 "
                f"(HEARTBEAT autopilot {self._autopilot})",
                hint="add profile=ardupilot or profile=px4 if it follows one of their conventions",
            )
        self.profile = kind
        version = self._request_message(MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
        if version is None:  # firmware older than MAV_CMD_REQUEST_MESSAGE
            with self._waiting(lambda m: m._type == "AUTOPILOT_VERSION") as w:
                self._command(MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, wait=False)
                version = w.get(self.param_timeout)
        uid = unique_id_of(version) if version is not None else ""
        if version is not None:
            # the vehicle says how it encodes integer params; else the profile decides
            caps = int(version.capabilities)
            if caps & MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
                self._param_encoding = "bytewise"
            elif caps & MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
                self._param_encoding = "ccast"
        sysid, compid = self._target
        details: dict[str, Any] = {
            "system_id": sysid,
            "component_id": compid,
            "autopilot": self._autopilot,
            "vehicle_type": self._vehicle_type,
            "param_encoding": self._encoding(),
        }
        if version is not None:
            details.update(
                board_version=int(version.board_version),
                vendor_id=int(version.vendor_id),
                product_id=int(version.product_id),
                flight_sw_version=int(version.flight_sw_version),
            )
        else:
            details["warning"] = "no AUTOPILOT_VERSION: identity falls back to the system id"
        self._setup_imus()
        details["convention"] = self.profile
        details["imus"] = [i.as_dict() for i in self._imus]
        details["board_rotation"] = self._rotation_params
        self.info = DeviceInfo(
            kind=kind,
            unique_id=uid or f"{kind}-sys{sysid}",
            firmware=firmware_string(kind, int(version.flight_sw_version)) if version else "",
            name=f"{'ArduPilot' if kind == 'ardupilot' else 'PX4'} vehicle (system {sysid}, "
            f"IMU {', '.join(str(i.instance) for i in self._imus)})",
            details=details,
            imus=list(self._imus),
            identity_source="device" if uid else "port",
        )
        return self.info

    def close(self) -> None:
        self.stop()
        self._streaming = False
        self._closed.set()
        thread = self._link_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        self._link_thread = None
        self.link.close()
