"""DroneCAN (UAVCAN v0) IMU node: ``can:virtual:0?protocol=dronecan&node=42``.

* Discovery: NodeStatus (341) of ``node=`` or, without it, of the only node
  on the bus; a node counts as unplugged when its NodeStatus stops for
  ``offline`` s (default 3, DroneCAN's OFFLINE_TIMEOUT_MS) or the bus fails.
* Identity: GetNodeInfo (1): name, 16-byte unique id (hex), software version.
* Samples: RawIMU (1003), decoded by the lean path of :mod:`drivers.can.wire`
  (integral / interval, µs timestamp; gaps from timestamp jumps and 5-bit
  transfer-id jumps).
* Temperature: RawIMU has none. A node that broadcasts
  ``uavcan.equipment.device.Temperature`` (1110, kelvin as float16) has its value
  held for the RawIMU samples that arrive after it (in arrival order), in °C, as
  ``SampleBatch.temp`` (NaN before the first one; None while the node sent none).
  The first ``device_id`` heard is the one followed (a node may report several
  devices); ``info.details["temperature"]`` says which.
* Parameters: param.GetSet (11) — a get first (for the value's type and the
  old value), then the set, whose response holds the stored value:
  kept old value → WriteRefused, another value (clamped) → WriteMismatch,
  empty response → UnknownParameter; param.ExecuteOpcode (10) SAVE.
  Services go through ``dronecan``'s Node over :class:`PythonCanAdapter`.
* Calibration (:mod:`drivers.can.convention`): the node streams data corrected
  with its ``imu.*`` params; the driver un-applies them unless
  ``set_corrected_output(True)``.

Options besides those of :mod:`drivers.can.base`: ``node`` (target node id),
``local`` (the station's own node id, default 127), ``discover`` (s to wait for
NodeStatus, default 3).
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import dronecan
import numpy as np
from dronecan import uavcan

from drivers.base import DeviceInfo, SampleBatch
from drivers.can import wire
from drivers.can.base import CanDriver
from drivers.can.dronecan_adapter import PythonCanAdapter
from drivers.can.stream import ClockTracker
from drivers.device_string import DeviceSpec
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DriverError,
    MalformedInput,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)

RATE_PARAM = "imu.rate_hz"  # the station's nodes take their RawIMU rate from this param


def float32_equal(a: float, b: float) -> bool:
    """Equal as float32 values travel (GetSet's real_value is float32)."""
    return abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b))


class _ServiceInbox:
    """Bus-like object for the dronecan Node: frames the router routed to us; sends pass through."""

    def __init__(self, driver: DroneCanDriver) -> None:
        self._driver = driver
        self.frames: queue.Queue[can.Message] = queue.Queue()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        try:
            if timeout is not None and timeout <= 0:
                return self.frames.get_nowait()
            return self.frames.get(timeout=timeout)
        except queue.Empty:
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._driver._send(msg)


class DroneCanDriver(CanDriver):
    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        self.node_id: int | None = spec.opt_int("node", 0) or None
        self.local_id = spec.opt_int("local", 127)
        self.discover_s = spec.opt_float("discover", 3.0)
        self._nodes: dict[int, tuple[float, wire.NodeStatus]] = {}
        self._imu = wire.TransferAssembler(wire.RAW_IMU_BASE_CRC)
        self._inbox = _ServiceInbox(self)
        self._node: Any = None
        self._svc_lock = threading.Lock()
        self._types: dict[str, str] = {}  # param name -> union field of its value
        self._uptime = 0
        self._restarted = False
        self._temp_device: int | None = None  # the Temperature device_id followed
        self._held_temp: float | None = None  # °C, for the samples until the next one

    # ---------------------------------------------------------------- router
    def _on_frame(self, msg: can.Message) -> None:
        if not msg.is_extended_id:
            return
        cid = msg.arbitration_id
        src = cid & 0x7F
        if cid & 0x80:  # service frame: only answers addressed to us
            if (cid >> 8) & 0x7F == self.local_id:
                self._inbox.frames.put(msg)
            return
        dtid = (cid >> 8) & 0xFFFF
        if src == self.node_id and dtid == wire.RAW_IMU_ID:
            if self._streaming:
                self._imu.feed(msg.data)
            return
        if src == self.node_id and dtid == wire.TEMPERATURE_ID:
            self._on_temperature(bytes(msg.data))
            return
        if dtid == wire.NODE_STATUS_ID and src:
            data = msg.data
            if len(data) == 8 and data[-1] & 0xC0 == 0xC0:
                status = wire.decode_node_status(bytes(data[:-1]))
                if status is not None:
                    now = time.monotonic()
                    self._nodes[src] = (now, status)
                    if src == self.node_id:
                        self._last_seen = now
                        if status.uptime_s < self._uptime:  # restarted: saved params are back
                            self._restarted = True
                        self._uptime = status.uptime_s
            else:
                self._count(malformed=1)

    def _on_temperature(self, data: bytes) -> None:
        """A Temperature of the IMU node (single frame): held for the samples after it."""
        if len(data) < 2 or data[-1] & 0xC0 != 0xC0:
            self._count(malformed=1)
            return
        decoded = wire.decode_temperature(data[:-1])
        if decoded is None:
            self._count(malformed=1)
            return
        device_id, temp_c, _flags = decoded
        if self._temp_device is None:
            self._temp_device = device_id
        if device_id != self._temp_device:
            return
        if self.info is not None and "temperature" not in self.info.details:
            self.info.details["temperature"] = (
                f"uavcan.equipment.device.Temperature device_id {device_id}"
            )
        if self._streaming:
            self._imu.mark(struct.pack("<d", temp_c))
        else:  # the reader is not running: it starts from this one
            self._held_temp = temp_c

    def _temperatures(self, items: list[tuple[int, bytes]]) -> np.ndarray | None:
        """(len(items),) °C in force at each item (the last Temperature before it, held
        across batches; NaN before the first); None while none ever came."""
        tids = np.fromiter((tid for tid, _ in items), np.int64, len(items))
        is_mark = tids == wire.MARK
        if not is_mark.any() and self._held_temp is None:
            return None
        values = np.full(len(items), np.nan)
        at = np.flatnonzero(is_mark)
        values[at] = [struct.unpack("<d", items[i][1])[0] for i in at.tolist()]  # few: 10 Hz
        idx = np.where(is_mark, np.arange(len(items)), -1)
        np.maximum.accumulate(idx, out=idx)
        before = np.nan if self._held_temp is None else self._held_temp
        temps = np.where(idx >= 0, values[np.maximum(idx, 0)], before)
        if at.size:
            self._held_temp = float(values[at[-1]])
        return temps

    # --------------------------------------------------------------- lifecycle
    def open(self) -> DeviceInfo:
        self._nodes.clear()  # what was heard before a reconnect no longer counts
        self._uptime, self._restarted = 0, False
        self._temp_device, self._held_temp = None, None
        self._open_bus()
        try:
            self._discover()
            self._node = dronecan.node.Node(
                PythonCanAdapter(self._inbox),
                node_id=self.local_id,
                mode=uavcan.protocol.NodeStatus().MODE_OPERATIONAL,
            )
            self.info = self._identify()
            self._load_calibration()
        except BaseException:
            self.close()
            raise
        return self.info

    def _discover(self) -> None:
        start = time.monotonic()
        first_seen: float | None = None
        while time.monotonic() - start < self.discover_s:
            if self._bus_error is not None:
                raise self._bus_error
            if self.node_id is not None and self.node_id in self._nodes:
                self._last_seen = self._nodes[self.node_id][0]
                return
            if self.node_id is None and self._nodes:
                first_seen = first_seen or time.monotonic()
                # wait one NodeStatus period more so that every node has spoken
                if time.monotonic() - first_seen > 1.1 or len(self._nodes) > 1:
                    break
            time.sleep(0.01)
        others = sorted(n for n in self._nodes if n != self.local_id)
        if self.node_id is None and len(others) == 1:
            self.node_id = others[0]
            self._last_seen = self._nodes[self.node_id][0]
            return
        where = f"{self.interface}:{self.channel}"
        if self.node_id is None and len(others) > 1:
            raise DeviceNotFound(
                f"several DroneCAN nodes on {where}: {', '.join(map(str, others))}",
                hint="choose one with node=ID in the device string",
            )
        seen = f" (seen: {', '.join(map(str, others))})" if others else ""
        target = f"node {self.node_id}" if self.node_id else "any DroneCAN node"
        raise DeviceNotFound(
            f"no NodeStatus from {target} on {where} within {self.discover_s:g} s{seen}",
            hint="check the node id, the bus bit rate and that the node is powered",
        )

    def _identify(self) -> DeviceInfo:
        resp = self._call(uavcan.protocol.GetNodeInfo.Request(), "GetNodeInfo")
        name = _text(resp.name)
        sw = resp.software_version
        firmware = f"{sw.major}.{sw.minor}"
        if sw.optional_field_flags & 1:
            firmware += f"+{sw.vcs_commit:08x}"
        uid = bytes(resp.hardware_version.unique_id.to_bytes()).hex()
        if not uid.strip("0"):
            uid = f"dronecan-node-{self.node_id}"  # a node without a unique id
        return DeviceInfo(
            kind="dronecan",
            unique_id=uid,
            firmware=firmware,
            name=name,
            details={
                "node_id": self.node_id,
                "hardware": f"{resp.hardware_version.major}.{resp.hardware_version.minor}",
                "uptime_s": int(resp.status.uptime_sec),
                "bus": f"{self.interface}:{self.channel}",
            },
        )

    def close(self) -> None:
        super().close()
        self._node = None

    # --------------------------------------------------------------- services
    def _call(self, request: Any, what: str) -> Any:
        """One service request with retries; returns the response payload."""
        return self._call_many([request], what)[0]

    def _call_many(self, requests: list[Any], what: str) -> list[Any]:
        """Service requests with retries, up to ``WINDOW`` outstanding at once; the
        responses in request order. Raises DeviceTimeout naming ``what``."""
        node = self._node
        if node is None or self.node_id is None:
            raise DeviceDisconnected("the CAN driver is not open")
        results: list[Any] = [None] * len(requests)
        with self._svc_lock:
            for _ in range(self.retries):
                todo = [i for i, r in enumerate(results) if r is None]
                if not todo:
                    break
                for lo in range(0, len(todo), self.WINDOW):
                    self._exchange(node, requests, results, todo[lo : lo + self.WINDOW])
            if any(r is None for r in results):
                self._check_alive()
                raise self._timeout_error(what)
        return results

    WINDOW = 8  # requests in flight at once: a node answers them one by one

    def _exchange(self, node: Any, requests: list[Any], results: list[Any], idx: list[int]) -> None:
        self._check_alive()
        boxes: dict[int, list[Any]] = {i: [] for i in idx}
        for i in idx:
            node.request(requests[i], self.node_id, boxes[i].append, timeout=self.timeout_s)
        deadline = time.monotonic() + self.timeout_s + 0.2
        while not all(boxes.values()) and time.monotonic() < deadline:
            try:
                node.spin(0.005)
            except DriverError:
                raise
            except (can.CanError, OSError) as exc:
                raise DeviceDisconnected(f"CAN bus failed: {exc}") from None
            except Exception:  # dronecan raises several types for a broken transfer
                self._count(malformed=1)  # a broken answer: it is asked again
        for i, box in boxes.items():
            if box and box[0] is not None:
                results[i] = box[0].response

    def _getset(self, name: str, value: Any = None) -> tuple[str, float, str]:
        """GetSet by name; returns (name, value, union field). Raises UnknownParameter."""
        req = uavcan.protocol.param.GetSet.Request(name=name)
        if value is not None:
            req.value = value
        resp = self._call(req, f"GetSet {name}")
        field = dronecan.get_active_union_field(resp.value)
        if field in (None, "empty"):
            raise UnknownParameter(name, f"node {self.node_id} has no parameter {name!r}")
        return _text(resp.name) or name, _value(resp.value, field, name), field

    def get_param(self, name: str) -> float:
        _, value, field = self._getset(name)
        self._types[name] = field
        self._remember(name, value)
        return value

    def _read_params(self, names: list[str]) -> dict[str, float]:
        """Several gets at once (pipelined). Raises UnknownParameter for the first missing one."""
        reqs = [uavcan.protocol.param.GetSet.Request(name=n) for n in names]
        out = {}
        for name, resp in zip(
            names, self._call_many(reqs, f"GetSet of {len(names)} params"), strict=True
        ):
            field = dronecan.get_active_union_field(resp.value)
            if field in (None, "empty"):
                raise UnknownParameter(name, f"node {self.node_id} has no parameter {name!r}")
            self._types[name] = field
            out[name] = _value(resp.value, field, name)
        return out

    def set_param(self, name: str, value: float) -> float:
        old = self.get_param(name)  # also learns the param's type: nodes refuse a wrong one
        field = self._types.get(name, "real_value")
        if field == "integer_value":
            if float(value) != int(value):
                raise WriteRefused(name, value, "the parameter is an integer")
            wire_value = uavcan.protocol.param.Value(integer_value=int(value))
        elif field == "boolean_value":
            wire_value = uavcan.protocol.param.Value(boolean_value=int(bool(value)))
        elif field == "real_value":
            wire_value = uavcan.protocol.param.Value(real_value=float(value))
        else:
            raise WriteRefused(name, value, f"the parameter holds a {field}, not a number")
        _, stored, _ = self._getset(name, wire_value)
        self._remember(name, stored)
        if float32_equal(stored, float(value)):
            return stored
        if float32_equal(stored, old):
            raise WriteRefused(
                name, value, f"the node kept its value {old!r}", hint="the parameter may be locked"
            )
        raise WriteMismatch(name, float(value), stored)

    def save_params(self) -> None:
        req = uavcan.protocol.param.ExecuteOpcode.Request(
            opcode=uavcan.protocol.param.ExecuteOpcode.Request().OPCODE_SAVE
        )
        resp = self._call(req, "ExecuteOpcode SAVE")
        if not resp.ok:
            raise WriteRefused(
                "(save)",
                0.0,
                "the node answered ExecuteOpcode SAVE with ok=false",
                hint="the node could not write its non-volatile storage",
            )

    def list_params(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for index in range(8192):  # GetSet's index is uint13
            resp = self._call(uavcan.protocol.param.GetSet.Request(index=index), "GetSet list")
            field = dronecan.get_active_union_field(resp.value)
            name = _text(resp.name)
            if field in (None, "empty") or not name:
                break
            try:
                out[name] = _value(resp.value, field, name)
            except MalformedInput:
                continue  # a string parameter: not a calibration value
        return out

    # -------------------------------------------------------------- streaming
    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        period = None
        if rate_hz:
            period = 1.0 / self._request_rate(rate_hz)
        tracker = ClockTracker(56, counter_modulo=32, period_s=period)
        self._imu.reset()
        malformed_seen = self._imu.malformed
        self._streaming = True
        try:
            while True:
                stopping = self._stop.wait(self.BATCH_S)
                gone = self._bus_error is not None or self._offline()
                items = self._imu.take()
                bad = self._imu.malformed - malformed_seen
                malformed_seen += bad
                if items:
                    temps = self._temperatures(items)
                    arrays, rejected = wire.decode_raw_imu(items)
                    bad += rejected
                    yield from self._batches_from(
                        tracker,
                        arrays.timestamp_us,
                        arrays.transfer_id,
                        arrays.accel,
                        arrays.gyro,
                        None if temps is None else temps[arrays.index],
                    )
                if bad:
                    self._count(malformed=bad)
                if stopping:
                    return
                if gone:
                    self._check_alive()
                if self._restarted:  # NodeStatus uptime went back, maybe before any sample did
                    self._restarted = False
                    self._refresh_calibration()
        finally:
            self._streaming = False

    def _request_rate(self, rate_hz: float) -> float:
        """Ask for ``rate_hz`` via ``imu.rate_hz`` where the node has it; return the rate in force."""
        try:
            return self.set_param(RATE_PARAM, rate_hz)
        except WriteMismatch as exc:
            return exc.read_back  # the node rounded it to a rate it can do
        except (UnknownParameter, WriteRefused):
            return rate_hz
        except DriverError:
            raise


def _text(array: Any) -> str:
    try:
        return array.decode()
    except (UnicodeDecodeError, ValueError):
        return bytes(array.to_bytes()).decode("utf-8", "replace")


def _value(value: Any, field: str, name: str) -> float:
    if field == "real_value":
        return float(value.real_value)
    if field == "integer_value":
        return float(value.integer_value)
    if field == "boolean_value":
        return float(value.boolean_value)
    raise MalformedInput(f"parameter {name!r} holds a {field}, not a number")
