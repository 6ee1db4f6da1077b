"""MAVLink driver: ArduPilot and PX4 flight controllers (DESIGN section 5).

Device string: ``mavlink:CONNECTION?options`` where CONNECTION is pymavlink's
(``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550`` — the station listens and the
vehicle, SITL ``--out`` or ``mavproxy --out`` sends to it —, ``udpout:HOST:PORT``
— the station sends first to a vehicle listening there —, ``/dev/ttyACM0``).
Options:

=================  ==========================================================
``profile``        ``ardupilot`` | ``px4`` (default: from HEARTBEAT.autopilot)
``imu``            IMU instance 0..2 (HIGHRES_IMU ``id`` / SCALED_IMU, _IMU2, _IMU3)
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
``accel_id``       PX4: the accelerometer's device id, to find its CAL_ACCn slot
``gyro_id``        PX4: likewise for CAL_GYROn (default: the accel slot)
=================  ==========================================================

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
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as dialect

from drivers.base import DeviceInfo, Driver, SampleBatch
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


def unique_id_of(msg: Any) -> str:
    """AUTOPILOT_VERSION's uid2 (18 bytes, hex) where set, else uid (64-bit hex); '' if neither."""
    uid2 = bytes(int(b) & 0xFF for b in (msg.uid2 or []))
    if any(uid2):
        return uid2.rstrip(b"\0").hex()
    return f"{int(msg.uid):016x}" if msg.uid else ""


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
        self.imu = spec.opt_int("imu", 0)
        if not 0 <= self.imu <= 2:
            raise BadDeviceString(f"imu={self.imu}: MAVLink streams IMU instances 0, 1 and 2")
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

        self._conv: CalibrationConvention | None = None
        self._correction: Correction | None = None
        self._corrected_output = False
        self._streaming = False
        self._source: str | None = None
        self._pending: dict[str, list[Any]] = {}
        self._pending_since = 0.0
        self._trackers: dict[str, ClockTracker] = {}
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
            "imu": self.imu,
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
        self._conv = self._make_convention()
        self._load_correction()
        details["convention"] = self._conv.name
        self.info = DeviceInfo(
            kind=kind,
            unique_id=uid or f"{kind}-sys{sysid}",
            firmware=firmware_string(kind, int(version.flight_sw_version)) if version else "",
            name=f"{'ArduPilot' if kind == 'ardupilot' else 'PX4'} vehicle (system {sysid}, IMU {self.imu})",
            details=details,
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

    def _make_convention(self) -> CalibrationConvention:
        if self.profile == "ardupilot":
            return ArdupilotConvention(self.imu)
        accel_id, gyro_id = self.spec.opt("accel_id"), self.spec.opt("gyro_id")
        accel_slot = gyro_slot = self.imu
        if accel_id is not None or gyro_id is not None:
            ids: dict[str, float] = {}
            for kind in ("ACC", "GYRO"):
                for n in range(Px4Convention.SLOTS):
                    with contextlib.suppress(UnknownParameter):
                        ids[f"CAL_{kind}{n}_ID"] = self.get_param(f"CAL_{kind}{n}_ID")
            if accel_id is not None:
                accel_slot = find_px4_slot(ids, "ACC", int(accel_id))
                gyro_slot = accel_slot
            if gyro_id is not None:
                gyro_slot = find_px4_slot(ids, "GYRO", int(gyro_id))
        return Px4Convention(accel_slot, gyro_slot)

    def _load_correction(self) -> None:
        """Read the vehicle's calibration params and build the correction it applies."""
        conv = self._conv
        assert conv is not None
        names = conv.read_names()  # type: ignore[attr-defined]
        values = {name: self.get_param(name) for name in names}
        rotation = values.get("AHRS_ORIENTATION", values.get("SENS_BOARD_ROT", 0.0))
        if rotation:
            name = "AHRS_ORIENTATION" if "AHRS_ORIENTATION" in values else "SENS_BOARD_ROT"
            # Refused rather than handled: un-applying needs the firmware's whole
            # rotation table, and a wrong entry would silently corrupt every sample.
            raise UnsupportedOperation(
                f"{name} is {rotation:g}: the board is mounted rotated, and this driver only "
                "un-applies calibrations of an unrotated board",
                hint=f"calibrate the IMU on the bench with {name}=0, then set it back",
            )
        self._correction = conv.correction(values)
        if isinstance(conv, ArdupilotConvention):
            conv.acc_id_value = values[conv.acc_id]

    def _refresh_correction_from_cache(self) -> None:
        conv = self._conv
        if conv is None:
            return
        with self._param_lock:
            values = {k: self._params[k].value for k in conv.param_names() if k in self._params}
        if len(values) == len(conv.param_names()):
            self._correction = conv.correction(values)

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

    def _dispatch(self, msgs: list[Any]) -> None:
        streaming, imu = self._streaming, self.imu
        pending = self._pending
        for m in msgs:
            t = m._type
            if t in IMU_TYPES:
                if not streaming:
                    continue
                if t in (HIGHRES, RAW):
                    if m.id != imu:
                        continue
                elif t != SCALED[imu]:
                    continue
                if self._source is not None and t != self._source:
                    continue
                bucket = pending.get(t)
                if bucket is None:
                    bucket = pending[t] = []
                    if not self._pending_since:
                        self._pending_since = time.monotonic()
                if len(bucket) < PENDING_MAX:
                    bucket.append(m)
                elif t == self._source:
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
        source = self._source
        if source is None or not self._pending_since:
            return
        if not force and time.monotonic() - self._pending_since < BATCH_WALL_S:
            return
        msgs = self._pending.pop(source, None)
        self._pending_since = 0.0
        if not msgs:
            return
        arrays = decode_imu(source, msgs, self.compensate)
        tracker = self._trackers.get(source)
        if tracker is None:
            tracker = self._trackers[source] = ClockTracker(*tick_units(source))
        t, events = tracker.convert(arrays.ticks)
        if events.gaps or events.reboots:
            self._count(gaps=events.gaps, lost_samples=events.lost, reboots=events.reboots)
        accel, gyro = arrays.accel, arrays.gyro
        correction = self._correction
        if not self._corrected_output and correction is not None:
            accel, gyro = correction.unapply(accel, gyro)
        temp = arrays.temp
        cuts = [0, *(i for i in events.epoch_starts if i > 0), len(t)]
        for a, b in itertools.pairwise(cuts):
            if b > a:
                self._batches.put(
                    SampleBatch(t[a:b], accel[a:b], gyro[a:b], None if temp is None else temp[a:b])
                )
        if events.reboots:
            # a rebooted ArduPilot may have re-learnt its gyro offsets (INS_GYR_CAL)
            self._refresh_async()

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
        self._source = None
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
            self._choose_source()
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

    def _wanted_types(self) -> list[str]:
        scaled = [SCALED[self.imu]] + (
            [RAW] if self.profile == "ardupilot" and self.imu == 0 else []
        )
        return {
            "auto": [HIGHRES, *scaled],
            "highres": [HIGHRES],
            "scaled": [SCALED[self.imu]],
            "raw": [RAW],
        }[self.msg_pref]

    def _send_intervals(self, rate_hz: float, wait: bool) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the best message first; the next only if refused."""
        interval_us = 1e6 / rate_hz
        for msg_type in self._wanted_types():
            if not wait:
                self._command(
                    MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us, wait=False
                )
                continue
            result = self._command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us)
            if result == MAV.MAV_RESULT_ACCEPTED or result is None:
                # accepted; or no ACK at all (old firmware): take whatever it streams
                return

    def _choose_source(self) -> None:
        """Lock onto the best IMU message the vehicle actually sends."""
        wanted = self._wanted_types()
        deadline = time.monotonic() + self.timeout
        first_seen: float | None = None
        while time.monotonic() < deadline:
            self._raise_link_error()
            present = [t for t in wanted if self._pending.get(t)]
            if present and (
                present[0] == wanted[0]
                or (first_seen is not None and time.monotonic() - first_seen > 0.3)
            ):
                self._source = present[0]
                for other in wanted:
                    if other != self._source:
                        self._pending.pop(other, None)
                return
            if present and first_seen is None:
                first_seen = time.monotonic()  # give the better message a moment to show up
            time.sleep(0.01)
        raise DeviceTimeout(
            f"the vehicle sends none of {', '.join(wanted)} for IMU {self.imu} "
            f"within {self.timeout:g} s",
            hint="check the imu= option and the vehicle's stream rates (SRn_RAW_SENS / MAV_n_MODE)",
        )

    @property
    def source(self) -> str | None:
        """The IMU message type being streamed (None before ``start``)."""
        return self._source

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
                if echo is not None:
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
        if self._conv is not None and name in self._conv.param_names():
            # whatever the vehicle now holds is what it applies to its stream
            self._refresh_correction_from_cache()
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

    def convention(self, imu: int = 0) -> CalibrationConvention | None:
        return self._conv

    @property
    def correction(self) -> Correction | None:
        """The correction the vehicle applies now (from its params), un-applied from samples."""
        return self._correction

    def statustexts(self) -> list[str]:
        """Recent STATUSTEXT messages, oldest first."""
        return [text for _, _, text in list(self._statustexts)]
