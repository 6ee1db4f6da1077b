"""A custom CAN IMU described by DBC + TOML mapping:
``can:socketcan:can0?dbc=configs/can/imu.dbc&map=configs/can/imu.toml``.

``map`` defaults to ``configs/can/imu.toml``; ``dbc`` defaults to the file the
mapping names. Parameters go as one request frame (op GET/SET/SAVE, id,
float value) answered by one acknowledge frame holding the value the device
now stores and a status: ``unknown`` → UnknownParameter, ``refused`` →
WriteRefused, ``clamped`` or a different value → WriteMismatch,
``save_failed`` → WriteRefused. The device counts as unplugged when none of
its frames arrive for ``offline`` s.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from drivers.base import DeviceInfo, SampleBatch
from drivers.can.base import CanDriver
from drivers.can.dbc import DbcMapping, DbcSampleDecoder
from drivers.can.dronecan_driver import RATE_PARAM, float32_equal
from drivers.can.stream import ClockTracker
from drivers.device_string import DeviceSpec
from drivers.errors import (
    DeviceNotFound,
    DeviceTimeout,
    UnknownParameter,
    UnsupportedOperation,
    WriteMismatch,
    WriteRefused,
)

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MAP = REPO / "configs" / "can" / "imu.toml"


class DbcDriver(CanDriver):
    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        self.discover_s = spec.opt_float("discover", 2.0)
        self.mapping = DbcMapping.load(
            _resolve(spec.opt("map")) or DEFAULT_MAP, _resolve(spec.opt("dbc"))
        )
        self._decoder = DbcSampleDecoder(self.mapping)
        self._index = self.mapping.frame_index()
        self._ack_id = self.mapping.params.ack.frame_id if self.mapping.params else None
        self._acks: queue.Queue[dict[str, Any]] = queue.Queue()
        self._frames: list[tuple[int, bytes]] = []  # router → reader, under _frames_lock
        self._frames_lock = threading.Lock()
        self._param_lock = threading.Lock()

    # ----------------------------------------------------------------- router
    def _on_frame(self, msg: can.Message) -> None:
        k = self._index.get(msg.arbitration_id)
        if k is not None:
            self._last_seen = time.monotonic()
            if self._streaming:
                with self._frames_lock:
                    self._frames.append((k, bytes(msg.data)))
            return
        if msg.arbitration_id == self._ack_id:
            self._last_seen = time.monotonic()
            try:
                ack = self.mapping.params.ack.decode(bytes(msg.data), decode_choices=False)
            except Exception:  # cantools raises several types for a bad frame
                self._count(malformed=1)
                return
            self._acks.put(ack)

    # -------------------------------------------------------------- lifecycle
    def open(self) -> DeviceInfo:
        self._open_bus()
        try:
            deadline = time.monotonic() + self.discover_s
            while self._last_seen == 0 and time.monotonic() < deadline:
                if self._bus_error is not None:
                    raise self._bus_error
                time.sleep(0.01)
            ident = None
            if self._last_seen == 0 and self.mapping.params is not None:
                with contextlib.suppress(DeviceTimeout):  # a quiet IMU may still answer
                    ident = self._identity()
            if self._last_seen == 0:
                raise DeviceNotFound(
                    f"no frame of {self.mapping.name or 'the CAN IMU'} on "
                    f"{self.interface}:{self.channel} within {self.discover_s:g} s",
                    hint="check the bus bit rate, the wiring and that the DBC matches the device",
                )
            serial, firmware = ident or self._identity()
            self.info = DeviceInfo(
                kind=self.mapping.kind,
                unique_id=serial or f"{self.mapping.kind}-{self.interface}-{self.channel}",
                firmware=firmware,
                name=self.mapping.name,
                details={"bus": f"{self.interface}:{self.channel}", "mapping": self.mapping.source},
                identity_source="device" if serial else "port",
            )
            if self.mapping.params is not None:
                self._load_calibration()
        except BaseException:
            self.close()
            raise
        return self.info

    def _identity(self) -> tuple[str, str]:
        ident, out = self.mapping.identity, ["", ""]
        for i, key in enumerate(("serial", "firmware")):
            name = ident.get(key)
            if name and self.mapping.params and name in self.mapping.params.ids:
                try:
                    value = self.get_param(name)
                except UnknownParameter:
                    continue
                out[i] = f"{self.mapping.kind}-{int(value)}" if key == "serial" else f"{value:g}"
        return out[0], out[1]

    # ------------------------------------------------------------- parameters
    def _request(self, op: str, name: str | None, value: float = 0.0) -> dict[str, Any]:
        pf = self.mapping.params
        if pf is None:
            raise UnsupportedOperation(
                f"the mapping {self.mapping.source} defines no parameter frames"
            )
        if name is not None and name not in pf.ids:
            raise UnknownParameter(
                name, f"the mapping {self.mapping.source} has no parameter {name!r}"
            )
        pid = pf.ids[name] if name is not None else 0
        rs, acks = pf.request_signals, pf.ack_signals
        data = pf.request.encode({rs["op"]: pf.ops[op], rs["id"]: pid, rs["value"]: float(value)})
        msg = can.Message(
            arbitration_id=pf.request.frame_id,
            data=data,
            is_extended_id=pf.request.is_extended_frame,
        )
        with self._param_lock:
            for _ in range(self.retries):
                self._check_alive()
                while not self._acks.empty():  # stale answers of an earlier try
                    self._acks.get_nowait()
                self._send(msg)
                deadline = time.monotonic() + self.timeout_s
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        ack = self._acks.get(timeout=left)
                    except queue.Empty:
                        break
                    if int(ack[acks["op"]]) == pf.ops[op] and (
                        op == "save" or int(ack[acks["id"]]) == pid
                    ):
                        return ack
            self._check_alive()
            raise self._timeout_error(f"{op} {name or ''}".strip())

    def _status(self, ack: dict[str, Any]) -> str:
        pf = self.mapping.params
        code = int(ack[pf.ack_signals["status"]])
        for key, value in pf.status.items():
            if value == code:
                return key
        return f"status {code}"

    def get_param(self, name: str) -> float:
        ack = self._request("get", name)
        status = self._status(ack)
        if status == "unknown":
            raise UnknownParameter(name, f"the IMU has no parameter {name!r}")
        value = float(ack[self.mapping.params.ack_signals["value"]])
        self._remember(name, value)
        return value

    def set_param(self, name: str, value: float) -> float:
        ack = self._request("set", name, value)
        status = self._status(ack)
        if status == "unknown":
            raise UnknownParameter(name, f"the IMU has no parameter {name!r}")
        stored = float(ack[self.mapping.params.ack_signals["value"]])
        self._remember(name, stored)
        if status == "refused":
            raise WriteRefused(
                name, value, f"the IMU kept {stored!r}", hint="the parameter may be locked"
            )
        if status not in ("ok", "clamped"):
            raise WriteRefused(name, value, f"the IMU answered {status}")
        if not float32_equal(stored, float(value)):
            raise WriteMismatch(name, float(value), stored)
        return stored

    def save_params(self) -> None:
        ack = self._request("save", None)
        status = self._status(ack)
        if status != "ok":
            raise WriteRefused("(save)", 0.0, f"the IMU answered {status} to SAVE")

    def list_params(self) -> dict[str, float]:
        if self.mapping.params is None:
            raise UnsupportedOperation("the mapping defines no parameter frames")
        out = {}
        for name in self.mapping.params.ids:
            try:
                out[name] = self.get_param(name)
            except UnknownParameter:
                continue
        return out

    # -------------------------------------------------------------- streaming
    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        period = None
        if rate_hz and self.mapping.params and RATE_PARAM in self.mapping.params.ids:
            try:
                period = 1.0 / self.set_param(RATE_PARAM, rate_hz)
            except WriteMismatch as exc:
                period = 1.0 / exc.read_back
            except (UnknownParameter, WriteRefused):
                period = 1.0 / rate_hz
        tracker = ClockTracker(
            self.mapping.timestamp_bits, counter_modulo=self.mapping.counter_modulo, period_s=period
        )
        self._decoder.reset()
        with self._frames_lock:
            self._frames = []
        seen = self._decoder.malformed
        self._streaming = True
        try:
            while True:
                stopping = self._stop.wait(self.BATCH_S)
                gone = self._bus_error is not None or self._offline()
                with self._frames_lock:
                    items, self._frames = self._frames, []
                if items:
                    s = self._decoder.decode(items)
                    if len(s.timestamp_us):
                        yield from self._batches_from(
                            tracker, s.timestamp_us, s.counter, s.accel, s.gyro, s.temp
                        )
                bad = self._decoder.malformed - seen
                if bad:
                    seen += bad
                    self._count(malformed=bad)
                if stopping:
                    return
                if gone:
                    self._check_alive()
        finally:
            self._streaming = False


def _resolve(path: str | None) -> Path | None:
    """Paths in device strings are relative to the working directory, else to the repo."""
    if not path:
        return None
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return REPO / p
