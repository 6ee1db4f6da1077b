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
"""

from __future__ import annotations

import contextlib
import itertools
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pymavlink.dialects.v20 import all as dialect

from drivers import board_rotation as BR
from drivers.base import DeviceInfo, Driver, ImuInfo, SampleBatch
from drivers.convention import CalibrationConvention, Correction
from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import (
    DeviceDisconnected,
    DeviceTimeout,
    DriverError,
    UnknownParameter,
    UnsupportedOperation,
    WriteMismatch,
    WriteRefused,
)
from drivers.mavlink import params as P
from drivers.mavlink import thermal as TH
from drivers.mavlink.convention import ArdupilotConvention, Px4Convention, find_px4_slot
from drivers.mavlink.link import Link
from drivers.mavlink.stream import (
    HIGHRES,
    IMU_TYPES,
    MSG_IDS,
    RAW,
    SCALED,
    ClockTracker,
    FrameParser,
    decode_imu,
    tick_units,
)

MAV = dialect
AUTOPILOTS = {MAV.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", MAV.MAV_AUTOPILOT_PX4: "px4"}
ENCODING: dict[str, P.Encoding] = {"ardupilot": "ccast", "px4": "bytewise", "mavlink": "ccast"}
GCS_SYSID, GCS_COMPID = 255, MAV.MAV_COMP_ID_MISSIONPLANNER
BATCH_WALL_S = 0.02  # hand a batch over at least every 20 ms
PENDING_MAX = 20000  # messages kept per source before the source is chosen
ROTATION_PARAMS = frozenset(
    {"AHRS_ORIENTATION", "AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW", "SENS_BOARD_ROT"}
    | set(BR.PX4_TRIMS)
)
ECHO_GRACE_S = 0.25  # s to wait for the echo of a new value after another PARAM_VALUE
REBOOT_SILENCE_S = 1.5  # after a reboot command: this long without a byte = it went down
PREARM_TEXT_S = 1.5  # s to collect the STATUSTEXT replies to MAV_CMD_RUN_PREARM_CHECKS
#: STATUSTEXT prefixes of a failed check (ArduPilot AP_Arming check_failed: "PreArm: ";
#: PX4 commander HealthAndArmingChecks mavlink_log_critical: "Preflight Fail: ")
CHECK_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail:")
#: texts of the checks about the IMU calibration (AP_Arming.cpp ins_checks; PX4
#: HealthAndArmingChecks/checks/accelerometerCheck.cpp, imuConsistencyCheck.cpp)
IMU_CHECK_WORDS = ("accel", "gyro", "imu")
FOREIGN_MAX = 16  # udpin: other senders whose partial frames are kept apart


@dataclass
class _Param:
    value: float
    type: int
    index: int


class _Waiter:
    """A caller waiting for messages that ``match``; the link thread feeds it."""

    def __init__(self, match: Callable[[Any], bool]) -> None:
        self.match = match
        self.q: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def get(self, timeout: float) -> Any:
        try:
            item = self.q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None
        if isinstance(item, DriverError):
            raise item
        return item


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


#: which written parameters each overriding setting replaces (for the read-back after a reboot)
_OVERRIDE_AFFECTS = {
    "INS_GYR_CAL": r"^INS_GYR\d?OFFS_[XYZ]$",
    "SENS_IMU_AUTOCAL": r"^CAL_(ACC|GYRO)\d_[XYZ]OFF$",
}


class MavlinkDriver(Driver):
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
        )
        return self.info

    def _no_heartbeat_hint(self) -> str:
        link = self.link
        if link.udp == "in":
            host, port = link.local or ("?", 0)
            if not self._last_rx:
                return (
                    f"nothing arrived on UDP {host}:{port}: is the vehicle sending to this "
                    f"address and port (SITL --out, mavproxy --out udp:{host}:{port}, the "
                    "companion computer's router)? Check the address, the port and any firewall"
                )
            return (
                f"datagrams arrive on UDP {host}:{port} but none carries a vehicle's "
                "HEARTBEAT: is it a ground station, not the vehicle, that sends there?"
            )
        if link.udp == "out":
            host, port = link.peer or ("?", 0)
            return (
                f"no answer from UDP {host}:{port}: is the vehicle listening there? UDP gives "
                "no error when nothing listens; a vehicle that sends to the station instead "
                "needs mavlink:udpin:HOST:PORT"
            )
        return "is this the vehicle's MAVLink port (and baud rate)?"

    def _silence_error(self, silent: float) -> DeviceDisconnected:
        link, lt = self.link, self.link_timeout
        waited = link.datagram and self.reconnect_tries > 0
        again = (
            f", {self.reconnect_tries} × {lt:g} s of it waiting to hear it again" if waited else ""
        )
        wait_hint = ""
        if self.reconnect_tries <= 0:
            wait_hint = (
                f"; add reconnect=N to the device string to wait up to N × {lt:g} s for it "
                "to come back"
                if link.datagram
                else "; add reconnect=N to the device string to reconnect by itself"
            )
        if not link.datagram:
            return DeviceDisconnected(
                f"nothing from the vehicle on {self.spec.target} for {silent:.1f} s, not even a "
                f"HEARTBEAT{again}: the link is lost",
                hint=f"check the cable, power and link{wait_hint}",
            )
        # UDP: say where the vehicle should be sending (udpin) or listening (udpout)
        if link.udp == "in":
            host, port = link.local or ("?", 0)
            where, check = (
                f"on {self.spec.target}",
                f"still sends to {host}:{port} (its --out / mavproxy --out / the companion "
                "computer's router, and the network between)",
            )
        else:
            host, port = link.peer or ("?", 0)
            where, check = (
                f"at UDP {host}:{port}",
                f"still listens at {host}:{port}, and the network between",
            )
        return DeviceDisconnected(
            f"nothing from the vehicle {where} for {silent:.1f} s, not even a HEARTBEAT{again}: "
            "the link is lost (UDP has no connection, so silence is how a lost vehicle shows)",
            hint=f"check that the vehicle is powered and {check}{wait_hint}",
        )

    # ------------------------------------------------------------- IMUs, params
    def _read_many(self, names: list[str]) -> dict[str, float | None]:
        """Read several parameters at once: every request sent, then the missing ones
        again (``retries`` rounds of ``param_timeout``). None: the vehicle has no such
        parameter (it kept sending but never answered). Raises DeviceTimeout when the
        link itself is silent."""
        sysid, compid = self._target
        wanted = [n for n in dict.fromkeys(names) if len(n) <= 16]
        if self._listed is not None:
            wanted = [n for n in wanted if n in self._listed]
        got: dict[str, float | None] = dict.fromkeys(names)
        missing = set(wanted)
        t0 = time.monotonic()
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) in missing
        ) as w:
            for _ in range(self.retries):
                for name in sorted(missing):
                    self._send(
                        MAV.MAVLink_param_request_read_message(sysid, compid, name.encode(), -1)
                    )
                deadline = time.monotonic() + self.param_timeout
                while missing and time.monotonic() < deadline:
                    msg = w.get(deadline - time.monotonic())
                    if msg is not None:
                        missing.discard(P.param_name(msg.param_id))
                if not missing:
                    break
        self._raise_link_error()
        if missing and not self._alive_since(t0):
            raise DeviceTimeout(
                f"no answer from the vehicle for {', '.join(sorted(missing))}",
                hint="the link seems silent: check the connection",
            )
        with self._param_lock:
            for name in wanted:
                if name not in missing and name in self._params:
                    got[name] = self._params[name].value
        return got

    def _setup_imus(self) -> None:
        """Find the vehicle's IMUs (or the selected ones), their conventions, the board
        rotation and the corrections the vehicle applies now."""
        imus, convs = self._ardupilot_imus() if self.profile == "ardupilot" else self._px4_imus()
        if self.imu_select is None and self.msg_pref in ("highres", "raw"):
            # HIGHRES_IMU carries the primary IMU only, RAW_IMU instance 0 (module docstring)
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

    def _candidate_types(self, instance: int) -> list[str]:
        """The messages that may carry IMU ``instance``, best first (module docstring)."""
        scaled = SCALED[instance]
        if self.msg_pref == "highres":
            return [HIGHRES]
        if self.msg_pref == "scaled":
            return [scaled]
        if self.msg_pref == "raw":
            return [RAW]
        if self.profile == "ardupilot":
            if instance in self._thermal or self._need_temperature:
                # HIGHRES_IMU carries the barometer's temperature, not the one the thermal
                # correction used (drivers/mavlink/thermal.py): un-apply from SCALED_IMU
                return [scaled, RAW] if instance == 0 else [scaled]
            return [HIGHRES, scaled, RAW] if instance == 0 else [scaled]
        return [scaled]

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

    def close(self) -> None:
        self.stop()
        self._streaming = False
        self._closed.set()
        thread = self._link_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        self._link_thread = None
        self.link.close()

    def _raise_link_error(self) -> None:
        if self._link_error is not None:
            raise self._link_error

    # =============================================================== link thread
    def _link_loop(self) -> None:
        next_heartbeat = time.monotonic() + 1.0
        datagram = self.link.datagram
        while not self._closed.is_set():
            try:
                heard = self._receive_datagrams() if datagram else self._receive()
                now = time.monotonic()
                if heard:
                    self._last_rx = now
                    if self._lost_at is not None:
                        self._link_back()
                elif (
                    self._expect_drop.is_set()
                    and self._last_rx
                    and now - self._last_rx > REBOOT_SILENCE_S
                ):
                    raise DeviceDisconnected("silent after the reboot command")
                elif (
                    self._heartbeat_seen.is_set()
                    and self._last_rx
                    and now - self._last_rx > self.link_timeout
                    and not self._silent_link(now)
                ):
                    raise self._silence_error(now - self._last_rx)
            except DeviceDisconnected as exc:
                self._flush(force=True)
                if self._closed.is_set():
                    return
                if self._expect_drop.is_set():
                    self._dropped.set()  # the reboot took the link down, as it should
                    return
                if not datagram and self.reconnect_tries > 0 and self._reconnect():
                    self._last_rx = time.monotonic()
                    continue
                self._fail(exc)
                return
            except Exception as exc:  # a bug: still typed for the caller
                self._fail(DeviceDisconnected(f"MAVLink link stopped: {exc!r}"))
                return
            self._flush()
            if now >= next_heartbeat:
                next_heartbeat = now + 1.0
                with contextlib.suppress(DriverError):
                    self._send(
                        MAV.MAVLink_heartbeat_message(
                            MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                        )
                    )

    def _receive(self) -> bool:
        data = self.link.read(0.01)
        if not data:
            return False
        self._dispatch(self._parser.feed(data))
        self._count_malformed()
        return True

    def _receive_datagrams(self) -> bool:
        """UDP: parse each datagram, learn the vehicle's address; True if the vehicle spoke.

        ``udpout``: everything that arrives is the vehicle's. ``udpin``: only datagrams
        from the vehicle's address (:attr:`Link.peer`) are used; others (another ground
        station, a second vehicle, garbage) get a parser of their own, so a partial frame
        of theirs cannot spoil the vehicle's, and are dropped unless they carry the
        vehicle's own messages: then that address becomes the peer (a restarted vehicle).
        """
        link = self.link
        heard = False
        for data, addr in link.read_datagrams(0.01):
            if link.udp != "in" or addr == link.peer:
                self._dispatch(self._parser.feed(data))
                heard = True
                continue
            parser = self._foreign.get(addr)
            if parser is None:
                if len(self._foreign) >= FOREIGN_MAX:
                    self._foreign.clear()
                parser = self._foreign[addr] = FrameParser()
            msgs = parser.feed(data)
            if msgs and self._from_vehicle(msgs):
                if link.peer is not None:
                    self.peer_changes += 1
                    self._foreign[link.peer] = self._parser  # if the old address speaks again
                del self._foreign[addr]
                self._parser, self._malformed_seen = parser, parser.malformed
                link.peer = addr  # before dispatching: replies to what it asks go there
                self._dispatch(msgs)
                heard = True
            else:
                self.foreign_datagrams += 1
        self._count_malformed()
        return heard

    def _from_vehicle(self, msgs: list[Any]) -> bool:
        if self._heartbeat_seen.is_set():
            sysid = self._target[0]
            return any(m.get_srcSystem() == sysid for m in msgs)
        return any(
            m._type == "HEARTBEAT" and m.autopilot != MAV.MAV_AUTOPILOT_INVALID for m in msgs
        )

    def _count_malformed(self) -> None:
        if self._parser.malformed != self._malformed_seen:
            self._count(malformed=self._parser.malformed - self._malformed_seen)
            self._malformed_seen = self._parser.malformed

    def _silent_link(self, now: float) -> bool:
        """The link has been silent past ``link_timeout``. True: go on waiting (UDP with
        ``reconnect``, nothing to reopen), False: the link is lost."""
        if not self.link.datagram or self.reconnect_tries <= 0:
            return False
        if self._lost_at is None:
            self._lost_at = self._last_rx
            self._flush(force=True)
        return now - self._last_rx <= self.link_timeout * (1 + self.reconnect_tries)

    def _link_back(self) -> None:
        """UDP: the vehicle speaks again after a silence longer than ``link_timeout``."""
        self._lost_at = None
        self._count(reconnects=1)
        if self._streaming:
            with contextlib.suppress(DriverError):
                self._send_intervals(self._stream_rate, wait=False)
        self._refresh_async()

    def _fail(self, exc: DriverError) -> None:
        self._link_error = exc
        self._batches.put(exc)
        with self._waiters_lock:
            for w in self._waiters:
                w.q.put(exc)

    def _reconnect(self) -> bool:
        for _ in range(self.reconnect_tries):
            if self._closed.is_set():
                return False
            time.sleep(0.5)
            self.link.close()
            try:
                self.link.open()
            except DriverError:
                continue
            self._parser = FrameParser()
            self._malformed_seen = 0
            self._count(reconnects=1)
            if self._streaming:
                self._send_intervals(self._stream_rate, wait=False)
            self._refresh_async()
            return True
        return False

    def _imu_instance(self, m: Any, t: str) -> int:
        """The IMU instance an IMU message carries (module docstring)."""
        if t == HIGHRES:
            # ArduPilot fills id with the primary IMU; PX4 leaves it 0 (its primary)
            return int(m.id) if self.profile == "ardupilot" else 0
        if t == RAW:
            return int(m.id)
        return SCALED.index(t)

    def _dispatch(self, msgs: list[Any]) -> None:
        streaming = self._streaming
        pending, candidates, sources = self._pending, self._candidates, self._sources
        for m in msgs:
            t = m._type
            if t in IMU_TYPES:
                if not streaming:
                    continue
                self._seen_imu_types.add(t)
                inst = self._imu_instance(m, t)
                wanted = candidates.get(inst)
                if wanted is None or t not in wanted:
                    continue
                chosen = sources.get(inst)
                if chosen is not None and t != chosen:
                    continue
                key = (t, inst)
                bucket = pending.get(key)
                if bucket is None:
                    bucket = pending[key] = []
                    if not self._pending_since:
                        self._pending_since = time.monotonic()
                if len(bucket) < PENDING_MAX:
                    bucket.append(m)
                elif chosen is not None:
                    self._count(dropped_samples=1)  # never silently
                continue
            if t == "HEARTBEAT":
                self._on_heartbeat(m)
            elif t == "PARAM_VALUE":
                self._on_param_value(m)
            elif t == "STATUSTEXT":
                self._status_seq += 1
                self._statustexts.append((self._status_seq, time.monotonic(), P.param_name(m.text)))
            if self._waiters:
                with self._waiters_lock:
                    waiters = list(self._waiters)
                for w in waiters:
                    if w.match(m):
                        w.q.put(m)

    def _on_heartbeat(self, m: Any) -> None:
        if m.autopilot == MAV.MAV_AUTOPILOT_INVALID or self._heartbeat_seen.is_set():
            return  # another GCS, or already bound to the vehicle
        self._target = (m.get_srcSystem(), m.get_srcComponent())
        self._autopilot = AUTOPILOTS.get(m.autopilot, f"autopilot {m.autopilot}")
        self._vehicle_type = int(m.type)
        self._heartbeat_seen.set()

    def _encoding(self) -> P.Encoding:
        if self._param_encoding is not None:
            return self._param_encoding
        return ENCODING.get(self.profile or self._autopilot, "ccast")

    def _on_param_value(self, m: Any) -> None:
        name = P.param_name(m.param_id)
        ptype = int(m.param_type)
        value = P.decode_value(P.value_bytes(m), ptype, self._encoding())
        with self._param_lock:
            old = self._params.get(name)
            index = int(m.param_index)
            if index >= 0xFFFF and old is not None:
                index = old.index
            self._params[name] = _Param(value, ptype, index)
            if m.param_count and m.param_count < 0xFFFF:
                self._param_count = int(m.param_count)

    # ------------------------------------------------------------------ batches
    def _flush(self, force: bool = False) -> None:
        if not self._sources or not self._pending_since:
            return
        if not force and time.monotonic() - self._pending_since < BATCH_WALL_S:
            return
        self._pending_since = 0.0
        first = self._imus[0].instance if self._imus else 0
        rebooted = False
        for inst, source in list(self._sources.items()):
            msgs = self._pending.pop((source, inst), None)
            if msgs:
                rebooted |= self._flush_one(inst, source, msgs, count_reboots=inst == first)
        if rebooted:
            # a rebooted ArduPilot may have re-learnt its gyro offsets (INS_GYR_CAL)
            self._refresh_async()

    def _flush_one(self, inst: int, source: str, msgs: list[Any], count_reboots: bool) -> bool:
        """One IMU's messages → batches (stored frame, uncorrected). True on a reboot."""
        arrays = decode_imu(source, msgs, self.compensate)
        key = (source, inst)
        tracker = self._trackers.get(key)
        if tracker is None:
            tracker = self._trackers[key] = ClockTracker(*tick_units(source))
        t, events = tracker.convert(arrays.ticks)
        if events.gaps or events.reboots:
            self._count(
                gaps=events.gaps,
                lost_samples=events.lost,
                reboots=events.reboots if count_reboots else 0,
            )
        accel, gyro = arrays.accel, arrays.gyro
        rot_inv = self._rotation_inv
        if rot_inv is not None:
            # the firmware rotates the corrected samples into the vehicle frame last:
            # undo that first (v_stored = R⁻¹ v_vehicle), then the correction
            accel, gyro = accel @ rot_inv.T, gyro @ rot_inv.T
        correction = self._corrections.get(inst)
        corrected = self._corrected_output  # one verdict for the whole batch
        if not corrected and correction is not None:
            accel, gyro = correction.unapply(accel, gyro)
        # HIGHRES_IMU's temperature is the barometer's (module docstring): not the IMU's
        temp = None if source == HIGHRES else arrays.temp
        thermal = self._thermal.get(inst)
        if thermal is not None and not corrected:
            # the firmware subtracted the thermal offset right before the CAL offset:
            # add it back at the streamed temperature (drivers/mavlink/thermal.py)
            unit, _ = tick_units(source)
            offsets = thermal.offsets(arrays.ticks * unit, temp)
            if offsets is not None:
                accel, gyro = accel + offsets[0], gyro + offsets[1]
        cuts = [0, *(i for i in events.epoch_starts if i > 0), len(t)]
        for a, b in itertools.pairwise(cuts):
            if b > a:
                self._batches.put(
                    SampleBatch(
                        t[a:b],
                        accel[a:b],
                        gyro[a:b],
                        None if temp is None else temp[a:b],
                        inst,
                        corrected,
                    )
                )
        return bool(events.reboots)

    def _refresh_async(self) -> None:
        if self._refresh_thread is not None and self._refresh_thread.is_alive():
            return

        def refresh() -> None:
            with contextlib.suppress(DriverError):
                self._load_correction()

        self._refresh_thread = threading.Thread(target=refresh, name="mavlink-refresh", daemon=True)
        self._refresh_thread.start()

    # ================================================================ streaming
    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        self._raise_link_error()
        self._stream_rate = float(rate_hz or self.rate_hz)
        self._sources = {}
        self._pending = {}
        self._pending_since = 0.0
        self._trackers = {}
        while True:  # drop leftovers of an earlier stream
            try:
                self._batches.get_nowait()
            except queue.Empty:
                break
        self._streaming = True
        try:
            self._send_intervals(self._stream_rate, wait=True)
            self._choose_sources()
            while not self._stop.is_set():
                try:
                    item = self._batches.get(timeout=0.1)
                except queue.Empty:
                    continue
                if isinstance(item, DriverError):
                    raise item
                yield item
        finally:
            self._streaming = False

    def _send_intervals(self, rate_hz: float, wait: bool) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL per IMU: its best message first, the next only
        if refused (each message type asked once)."""
        interval_us = 1e6 / rate_hz
        if not wait:
            types = set(self._sources.values()) or {c[0] for c in self._candidates.values()}
            for msg_type in sorted(types):
                self._command(
                    MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us, wait=False
                )
            return
        results: dict[str, int | None] = {}
        for inst in sorted(self._candidates):
            for msg_type in self._candidates[inst]:
                if msg_type not in results:
                    results[msg_type] = self._command(
                        MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us
                    )
                result = results[msg_type]
                if result == MAV.MAV_RESULT_ACCEPTED or result is None:
                    break  # accepted; or no ACK at all (old firmware): take what it streams

    def _choose_sources(self) -> None:
        """Lock each IMU onto the best of its messages the vehicle actually sends."""
        deadline = time.monotonic() + self.timeout
        first_seen: dict[int, float] = {}
        while time.monotonic() < deadline:
            self._raise_link_error()
            now = time.monotonic()
            for inst, wanted in self._candidates.items():
                if inst in self._sources:
                    continue
                present = [t for t in wanted if self._pending.get((t, inst))]
                if not present:
                    continue
                first_seen.setdefault(inst, now)
                if present[0] == wanted[0] or now - first_seen[inst] > 0.3:
                    # the best, or the best that showed up within 0.3 s of the first
                    self._sources[inst] = present[0]
                    for other in wanted:
                        if other != present[0]:
                            self._pending.pop((other, inst), None)
            if len(self._sources) == len(self._candidates):
                self._stop_unused_streams()
                return
            time.sleep(0.01)
        missing = sorted(set(self._candidates) - set(self._sources))
        names = "; ".join(f"IMU {i}: {', '.join(self._candidates[i])}" for i in missing)
        raise DeviceTimeout(
            f"the vehicle sends none of the messages for {names} within {self.timeout:g} s",
            hint="check the imu= option and the vehicle's stream rates (SRn_RAW_SENS / MAV_n_MODE)",
        )

    def _stop_unused_streams(self) -> None:
        """Ask the vehicle to stop the IMU messages no IMU uses (MAV_CMD_SET_MESSAGE_INTERVAL
        −1): a vehicle streaming HIGHRES_IMU and SCALED_IMU* at full rate would spend
        the link (and this process) on messages thrown away."""
        used = set(self._sources.values())
        unused = set(self._seen_imu_types) - used
        for candidates in self._candidates.values():
            unused |= set(candidates) - used
        for msg_type in sorted(unused):
            with contextlib.suppress(DriverError):
                self._command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], -1, wait=False)

    @property
    def source(self) -> str | None:
        """The message type streamed for the first IMU (None before ``start``)."""
        return self._sources.get(self.imu)

    @property
    def sources(self) -> dict[int, str]:
        """IMU instance → the message type streamed for it."""
        return dict(self._sources)

    @property
    def parser(self) -> FrameParser:
        return self._parser

    # ================================================================= sending
    def _send(self, msg: Any) -> None:
        self._raise_link_error()
        if self._closed.is_set():
            raise DeviceDisconnected(f"the MAVLink driver for {self.spec.target} is closed")
        with self._tx_lock:
            data = msg.pack(self._tx)
            self._tx.seq = (self._tx.seq + 1) % 256
        self.link.write(data)

    @contextlib.contextmanager
    def _waiting(self, match: Callable[[Any], bool]) -> Iterator[_Waiter]:
        waiter = _Waiter(match)
        with self._waiters_lock:
            self._waiters.append(waiter)
        try:
            self._raise_link_error()
            yield waiter
        finally:
            with self._waiters_lock:
                self._waiters.remove(waiter)

    def _command(
        self, command: int, *params: float, wait: bool = True, timeout: float | None = None
    ) -> int | None:
        """COMMAND_LONG with retries; the COMMAND_ACK result, or None without one."""
        args = [float(p) for p in params] + [0.0] * (7 - len(params))
        sysid, compid = self._target
        if not wait:
            self._send(MAV.MAVLink_command_long_message(sysid, compid, command, 0, *args))
            return None
        timeout = self.param_timeout if timeout is None else timeout
        with self._waiting(lambda m: m._type == "COMMAND_ACK" and m.command == command) as w:
            for attempt in range(self.retries):
                self._send(MAV.MAVLink_command_long_message(sysid, compid, command, attempt, *args))
                ack = w.get(timeout)
                if ack is not None:
                    return int(ack.result)
        return None

    def _request_message(self, msg_id: int, msg_type: str) -> Any:
        """MAV_CMD_REQUEST_MESSAGE; the message, or None if the vehicle does not send it."""
        sysid, compid = self._target
        with self._waiting(lambda m: m._type == msg_type) as w:
            for attempt in range(self.retries):
                self._send(
                    MAV.MAVLink_command_long_message(
                        sysid,
                        compid,
                        MAV.MAV_CMD_REQUEST_MESSAGE,
                        attempt,
                        msg_id,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )
                msg = w.get(self.param_timeout)
                if msg is not None:
                    return msg
        return None

    # =============================================================== parameters
    def _alive_since(self, t0: float) -> bool:
        return self._last_rx > t0

    def get_param(self, name: str) -> float:
        return self._read_param(name).value

    def _read_param(self, name: str) -> _Param:
        if len(name) > 16:
            raise UnknownParameter(name, f"{name!r} is longer than MAVLink's 16-character names")
        if self._listed is not None and name not in self._listed:
            raise UnknownParameter(name, f"the vehicle has no parameter {name!r} (not in its list)")
        sysid, compid = self._target
        t0 = time.monotonic()
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) == name
        ) as w:
            for _ in range(self.retries):
                self._send(MAV.MAVLink_param_request_read_message(sysid, compid, name.encode(), -1))
                if w.get(self.param_timeout) is not None:
                    with self._param_lock:
                        return self._params[name]
        self._raise_link_error()
        if self._alive_since(t0):
            raise UnknownParameter(
                name,
                f"the vehicle has no parameter {name!r} (no answer to {self.retries} requests "
                "while it kept sending)",
                hint="check the name and the firmware; some parameters appear only once a feature is enabled",
            )
        raise DeviceTimeout(
            f"no answer from the vehicle for {name} after {self.retries} tries",
            hint="the link seems silent: check the connection",
        )

    def list_params(self) -> dict[str, float]:
        """All parameters (PARAM_REQUEST_LIST, then missing indices re-requested one by one)."""
        sysid, compid = self._target
        got: dict[int, str] = {}
        with self._waiting(lambda m: m._type == "PARAM_VALUE") as w:
            self._send(MAV.MAVLink_param_request_list_message(sysid, compid))
            count: int | None = None
            for round_ in range(self.retries + 1):
                while True:
                    msg = w.get(self.param_timeout)
                    if msg is None:
                        break
                    if msg.param_count and msg.param_count < 0xFFFF:
                        count = int(msg.param_count)
                    if msg.param_index < 0xFFFF:
                        got[int(msg.param_index)] = P.param_name(msg.param_id)
                    if count is not None and len(got) >= count:
                        break
                if count is None:
                    self._raise_link_error()
                    raise DeviceTimeout("the vehicle did not answer PARAM_REQUEST_LIST")
                missing = [i for i in range(count) if i not in got]
                if not missing:
                    break
                if round_ == self.retries:
                    raise DeviceTimeout(
                        f"{len(missing)} of {count} parameters never arrived "
                        f"(after {self.retries} re-requests)",
                        hint="the link may be overloaded: lower the stream rate and retry",
                    )
                for i in missing:
                    self._send(MAV.MAVLink_param_request_read_message(sysid, compid, b"", i))
        names = set(got.values())
        self._listed = names
        with self._param_lock:
            return {n: self._params[n].value for n in sorted(names) if n in self._params}

    def set_param(self, name: str, value: float) -> float:
        entry = self._params.get(name) or self._read_param(name)
        ptype, old = entry.type, entry.value
        try:
            wire = P.encode_value(value, ptype, self._encoding())
        except ValueError as exc:
            raise WriteRefused(
                name, value, f"station: {exc}", hint="not sent to the vehicle"
            ) from None
        expected = float(round(value)) if ptype in P.INT_TYPES else float(np.float32(value))
        sysid, compid = self._target
        status_mark = self._status_seq
        echo = None
        with self._waiting(
            lambda m: m._type == "PARAM_VALUE" and P.param_name(m.param_id) == name
        ) as w:
            for _ in range(self.retries):
                self._send(MAV.MAVLink_param_set_message(sysid, compid, name.encode(), wire, ptype))
                echo = w.get(self.param_timeout)
                if echo is None:
                    continue
                # a PARAM_VALUE of this name may be a late answer to an earlier read (a
                # refresh after a reconnect): give the echo of the new value a moment
                deadline = time.monotonic() + ECHO_GRACE_S
                while not self._echo_is(echo, expected, ptype):
                    later = w.get(deadline - time.monotonic())
                    if later is None:
                        break
                    echo = later
                break
        if echo is None:
            self._raise_link_error()
            with self._param_lock:
                self._params.pop(name, None)  # its value on the vehicle is unknown now
            raise DeviceTimeout(
                f"no echo for {name}={value!r} after {self.retries} tries",
                hint="the vehicle may or may not hold the new value: read it back before going on",
            )
        got = P.decode_value(P.value_bytes(echo), int(echo.param_type), self._encoding())
        if any(
            name in c.param_names() or name in (getattr(c, "acc_id", ""),)
            for c in self._convs.values()
        ):
            # whatever the vehicle now holds is what it applies to its stream
            self._refresh_correction_from_cache()
        elif name in ROTATION_PARAMS or name.startswith("CUST_ROT"):
            self._load_correction()  # the board rotation the vehicle applies changed
        elif self._is_thermal_param(name):
            # the vehicle applies its new thermal compensation from now on
            names = self._thermal_flag_names()
            with self._param_lock:
                flags = {n: (self._params[n].value if n in self._params else None) for n in names}
            self._load_thermal(flags, cached=True)
        if P.same_value(got, expected, ptype):
            return got
        if P.same_value(got, old, ptype):
            reason = self._status_since(status_mark, wait=0.3)
            raise WriteRefused(
                name,
                value,
                reason or "the vehicle kept the old value",
                hint="the vehicle is unchanged",
            )
        raise WriteMismatch(name, expected, got)

    def _echo_is(self, msg: Any, expected: float, ptype: int) -> bool:
        value = P.decode_value(P.value_bytes(msg), int(msg.param_type), self._encoding())
        return P.same_value(value, expected, ptype)

    def _status_since(self, mark: int, wait: float) -> str:
        deadline = time.monotonic() + wait
        while True:
            texts = [text for seq, _, text in list(self._statustexts) if seq > mark]
            if texts or time.monotonic() >= deadline:
                return "; ".join(texts)
            time.sleep(0.01)

    def save_params(self) -> None:
        """ArduPilot and PX4 both store a parameter when it is set; PX4 is also asked
        to write its storage now (MAV_CMD_PREFLIGHT_STORAGE) so a power cut right
        after the write cannot lose it."""
        if self.profile != "px4":
            return
        result = self._command(
            MAV.MAV_CMD_PREFLIGHT_STORAGE, 1, 0, timeout=max(self.param_timeout, 2.0)
        )
        if result is None:
            raise DeviceTimeout("the vehicle did not acknowledge MAV_CMD_PREFLIGHT_STORAGE")
        if result != MAV.MAV_RESULT_ACCEPTED:
            raise WriteRefused("(parameter storage)", 1.0, f"MAV_RESULT {result}")

    # ================================================================== extras
    def set_corrected_output(self, corrected: bool) -> None:
        self._corrected_output = bool(corrected)

    def require_temperature(self) -> None:
        """Stream only messages that carry each IMU's own temperature (before ``start``).

        HIGHRES_IMU's temperature is the barometer's on both firmwares (module
        docstring), so ArduPilot's IMU 0 goes to SCALED_IMU, else RAW_IMU (both with
        IMU 0's temperature, GCS_Common.cpp ``send_scaled_imu`` / ``send_raw_imu``);
        the other instances and PX4 already use SCALED_IMU*. ``msg=highres`` cannot
        give it: refused with what to change."""
        if self.msg_pref == "highres":
            raise BadDeviceString(
                "msg=highres: HIGHRES_IMU carries the barometer's temperature, not the IMU's, "
                "and a temperature calibration needs the IMU's",
                hint="use msg=scaled in the device string (or leave msg out: the station then "
                "picks SCALED_IMU/RAW_IMU by itself)",
            )
        self._need_temperature = True
        self._candidates = {i: self._candidate_types(i) for i in self._candidates}
        for info in self._imus:  # what DeviceInfo says is streamed
            _, sep, rest = (info.source or "").partition("; ")
            info.source = " or ".join(self._candidates.get(info.instance, [])) + sep + rest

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

    # ---------------------------------------------------------- reboot, checks
    def reboot(self, timeout_s: float = 60.0) -> DeviceInfo:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1: reboot the autopilot), wait for
        the link to drop (TCP/serial closed, or ``REBOOT_SILENCE_S`` s without a byte),
        reconnect (TCP/serial reopened; UDP: listen again until it speaks), identify it
        again and restart streaming if it was streaming. Returns the new DeviceInfo.

        Raises WriteRefused when the vehicle refuses the command (e.g. armed),
        DeviceTimeout when it does not go down or does not come back within ``timeout_s``.
        """
        was_streaming, rate = self.streaming, self._stream_rate
        deadline = time.monotonic() + float(timeout_s)
        self.stop()
        self._expect_drop.set()
        self._dropped.clear()
        result = self._command(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0)
        if result is not None and result not in (
            MAV.MAV_RESULT_ACCEPTED,
            MAV.MAV_RESULT_IN_PROGRESS,
        ):
            self._expect_drop.clear()
            raise WriteRefused(
                "(reboot)",
                1.0,
                f"the vehicle refused MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (MAV_RESULT {result})",
                hint="disarm the vehicle, then reboot it (or power-cycle it)",
            )
        while not self._dropped.wait(0.05):
            if time.monotonic() > deadline:
                self._expect_drop.clear()
                raise DeviceTimeout(
                    f"the vehicle on {self.spec.target} did not restart within {timeout_s:g} s "
                    "of the reboot command (its link never dropped)",
                    hint="power-cycle it to apply parameters that take effect at boot",
                )
        self.close()
        last: DriverError | None = None
        while time.monotonic() < deadline:
            try:
                info = self.open()
                break
            except DriverError as exc:  # not back yet: port closed, no HEARTBEAT yet
                last = exc
                time.sleep(0.3)
        else:
            raise DeviceTimeout(
                f"the vehicle on {self.spec.target} did not come back within {timeout_s:g} s "
                f"of the reboot ({last.message if last else 'no answer'})",
                hint="check it powers up and its link; the written parameters are stored on it",
            )
        self._count(reboots=1)
        if was_streaming:
            self.start(rate)
        return info

    def device_checks(self) -> list[dict[str, Any]]:
        """The vehicle's own pre-arm verdict, asked for now.

        MAV_CMD_RUN_PREARM_CHECKS (ArduPilot GCS_Common.cpp handle_command_run_prearm_checks;
        PX4 commander) makes it run its checks and report each failure as a STATUSTEXT
        ("PreArm: …" ArduPilot AP_Arming check_failed, "Preflight Fail: …" PX4
        HealthAndArmingChecks). SYS_STATUS then carries the verdict:
        MAV_SYS_STATUS_PREARM_CHECK (0x10000000) in onboard_control_sensors_health
        (ArduPilot libraries/GCS_MAVLink/GCS.cpp update_sensor_status_flags: enabled
        when arming checks are, healthy when armed or AP_Notify pre_arm_check; PX4
        src/modules/mavlink/streams/SYS_STATUS.hpp: healthy when it can arm in the
        current mode). ArduPilot's accelerometer rule (AP_Arming.cpp ins_checks ->
        AP_InertialSensor::accel_calibrated_ok_all): every detected accel's saved
        INS_ACCn_ID matches it (compared at boot), its offsets are not all exactly 0 and
        its scale not 0, else "3D Accel calibration needed". PX4's
        (accelerometerCheck.cpp): a CAL_ACCn_ID holds the sensor's id, else
        "Accel n uncalibrated".

        Returns ``[{"name", "pass", "message"}]``: ``prearm`` (the SYS_STATUS bit and
        every failure text), ``imu_calibration`` (no failure text about accels, gyros or
        IMUs), then one ``prearm_text`` entry per failure text.
        """
        mark = self._status_seq
        result = self._command(MAV.MAV_CMD_RUN_PREARM_CHECKS)
        time.sleep(0)  # the replies follow the ACK
        deadline = time.monotonic() + PREARM_TEXT_S
        texts: list[str] = []
        while time.monotonic() < deadline:
            texts = [
                text
                for seq, _, text in list(self._statustexts)
                if seq > mark and text.startswith(CHECK_PREFIXES)
            ]
            time.sleep(0.05)
        status = self._request_message(MAV.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS")
        bit = MAV.MAV_SYS_STATUS_PREARM_CHECK
        healthy = None if status is None else bool(status.onboard_control_sensors_health & bit)
        checking = status is not None and bool(status.onboard_control_sensors_enabled & bit)
        texts = list(dict.fromkeys(texts))
        imu_texts = [t for t in texts if any(w in t.lower() for w in IMU_CHECK_WORDS)]
        if healthy is None:
            verdict = "no SYS_STATUS from the vehicle"
        elif not checking:  # ArduPilot ARMING_CHECK=0: the bit is present but not enabled
            healthy = None
            verdict = "the vehicle runs no pre-arm checks (e.g. ArduPilot ARMING_CHECK=0)"
        else:
            verdict = "pre-arm checks pass" if healthy else "pre-arm checks fail"
        checks: list[dict[str, Any]] = [
            {
                "name": "prearm",
                "pass": bool(healthy) and not texts,
                "message": "; ".join([verdict, *texts])
                + (
                    ""
                    if result in (None, MAV.MAV_RESULT_ACCEPTED)
                    else f" (MAV_CMD_RUN_PREARM_CHECKS: MAV_RESULT {result})"
                ),
            },
            {
                "name": "imu_calibration",
                "pass": not imu_texts and healthy is not None,
                "message": "; ".join(imu_texts)
                or ("the vehicle reports no IMU check failing" if healthy is not None else verdict),
            },
        ]
        checks += [{"name": "prearm_text", "pass": False, "message": t} for t in texts]
        return checks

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

    def statustexts(self) -> list[str]:
        """Recent STATUSTEXT messages, oldest first."""
        return [text for _, _, text in list(self._statustexts)]
