"""``serial:PORT?baud=921600&format=csv|vectornav|witmotion``: IMUs on a serial port.

Options (device string):

* ``baud`` (115200); ``format`` (csv): ``csv`` | ``vectornav`` | ``witmotion``.
* ``rate`` (Hz): the device's output rate. Needed to stamp streams that carry
  no time (VectorNav without its time field, CSV without a ``t`` column,
  WitMotion without time frames); otherwise used for gap detection (else
  estimated from the timestamps).
* ``wrap``: modulus of the device clock in seconds (CSV; VectorNav's time field
  wraps at 2³² µs and WitMotion's time of day at 86400 s by themselves).
* CSV: ``columns`` (``t,ax,ay,az,gx,gy,gz,temp``), ``t_unit`` (s|ms|us),
  ``accel_unit`` (m/s2|g|mg), ``gyro_unit`` (rad/s|deg/s|mrad/s).
* ``params`` (auto): ``station`` (the device runs the station firmware and
  speaks its parameter protocol), ``none``, or ``auto`` (probe with ``$PINFO``).
* ``param_timeout`` (0.5 s per try, 3 tries); ``open_timeout`` (3 s for the
  first good samples).

Reading is in bulk (``read(in_waiting or 1)`` with a short timeout), never
``readline()``. One port-reader thread parses everything, routes protocol
replies to the waiting caller, stamps samples with the device clock
(:mod:`drivers.serial.timing`) and un-applies the firmware's correction at the
exact sample where a parameter change took effect on the device.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
from collections.abc import Iterator

import numpy as np

from drivers.base import DeviceInfo, Driver, SampleBatch
from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    DriverError,
    UnknownParameter,
    UnsupportedOperation,
    WriteMismatch,
    WriteRefused,
)
from drivers.serial import station_protocol as sp
from drivers.serial.frames import Parsed
from drivers.serial.param_client import ParamClient, answers_kind, answers_name
from drivers.serial.timing import Timeline

FORMATS = ("csv", "vectornav", "witmotion")
TEXT_FORMATS = ("csv", "vectornav")


def make_parser(spec: DeviceSpec):
    """The stream parser for the device string's ``format``."""
    fmt = spec.opt("format", "csv")
    if fmt == "csv":
        from drivers.serial.csv_format import DEFAULT_COLUMNS, CsvParser

        cols = spec.opt("columns")
        return CsvParser(
            cols.split(",") if cols else DEFAULT_COLUMNS,
            spec.opt("t_unit", "s"),
            spec.opt("accel_unit", "m/s2"),
            spec.opt("gyro_unit", "rad/s"),
        )
    if fmt == "vectornav":
        from drivers.serial.vectornav import VectorNavParser

        tf = spec.opt("time_field", "auto")
        return VectorNavParser(None if tf == "auto" else tf not in ("0", "false", "no"))
    if fmt == "witmotion":
        from drivers.serial.witmotion import WitMotionParser

        return WitMotionParser()
    raise BadDeviceString(
        f"unknown serial format {fmt!r} in {spec.text!r}", hint=f"use one of {', '.join(FORMATS)}"
    )


class SerialDriver(Driver):
    scheme = "serial"

    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        if not spec.target:
            raise BadDeviceString(
                f"no port in {spec.text!r}", hint="e.g. serial:/dev/ttyUSB0?format=vectornav"
            )
        self.port = spec.target
        self.fmt = spec.opt("format", "csv")
        self.baud = spec.opt_int("baud", 115200)
        self.rate_hz = spec.opt_float("rate", 0.0) or None
        self.param_mode = spec.opt("params", "auto")
        if self.param_mode not in ("auto", "station", "none"):
            raise BadDeviceString(
                f"params={self.param_mode!r} in {spec.text!r}", hint="use auto, station or none"
            )
        if self.fmt not in TEXT_FORMATS and self.param_mode == "station":
            raise BadDeviceString(
                f"format {self.fmt} cannot carry the station's parameter protocol",
                hint="use params=none, or a text format (csv, vectornav)",
            )
        self.param_timeout = spec.opt_float("param_timeout", 0.5)
        self.open_timeout = spec.opt_float("open_timeout", 3.0)
        make_parser(spec)  # validate the format options now, not on the reader thread
        self._ser = None
        self._io: threading.Thread | None = None
        self._closing = threading.Event()
        self._handoff: queue.Queue[SampleBatch | DriverError] = queue.Queue()
        self._streaming = False
        self._corrected = False
        self._first_data = threading.Event()
        self._first_unstamped = False
        self._link_error: DriverError | None = None
        self._has_params = False
        self._convention = None
        self._correction = None
        self.client: ParamClient | None = None
        self._timeline: Timeline | None = None

    # ------------------------------------------------------------- lifecycle
    def open(self) -> DeviceInfo:
        import serial

        if self._io is not None:
            self.close()
        self._closing.clear()
        self._first_data.clear()
        self._link_error = None
        self._handoff = queue.Queue()  # nothing of an earlier connection leaks into this one
        self._has_params, self._convention, self._correction = False, None, None
        self._parser = make_parser(self.spec)
        if getattr(self, "_timeline", None) is None:
            # kept across reconnects: the stream's time stays monotonic (a device that
            # restarted meanwhile shows as a reboot)
            self._timeline = Timeline(self.rate_hz, self._wrap_s())
        try:
            self._ser = serial.Serial(self.port, self.baud, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            if not os.path.exists(self.port):
                raise DeviceNotFound(
                    f"no serial port {self.port}",
                    hint="check the cable and the port name (station devices lists ports)",
                ) from None
            raise DeviceNotFound(
                f"cannot open {self.port}: {exc}", hint="is another program using the port?"
            ) from None
        self.client = ParamClient(self._write, self.param_timeout, 3, self._on_value)
        self._io = threading.Thread(target=self._io_loop, name="serial-io", daemon=True)
        self._io.start()
        try:
            self._await_first_data()
            details: dict = {"port": self.port, "format": self.fmt, "baud": self.baud}
            info = self._probe_firmware() if self._wants_params() else None
            if info is not None:
                uid, firmware, name = info
                details["simulated"] = name.startswith("simulated")
            else:
                uid, firmware, name = self._port_identity(), "", f"{self.fmt} IMU on {self.port}"
        except DriverError:
            self.close()
            raise
        details["params"] = self._has_params
        self.info = DeviceInfo(f"serial-{self.fmt}", uid, firmware, name, details)
        return self.info

    def close(self) -> None:
        self._closing.set()
        if self.client is not None:  # a caller waiting for a reply must not wait 3 timeouts
            self.client.fail(DeviceDisconnected(f"{self.port} was closed"))
        io = self._io
        if io is not None and io is not threading.current_thread():
            io.join(timeout=2.0)
        self._io = None
        if self._ser is not None:
            with contextlib.suppress(Exception):  # closing a vanished port may fail
                self._ser.close()
            self._ser = None

    def _wrap_s(self) -> float | None:
        if self.fmt == "vectornav":
            from drivers.serial.vectornav import TIME_WRAP_S

            return TIME_WRAP_S
        if self.fmt == "witmotion":
            from drivers.serial.witmotion import DAY_S

            return DAY_S
        wrap = self.spec.opt_float("wrap", 0.0)
        if wrap and self.fmt == "csv":
            from drivers.serial.csv_format import TIME_UNITS

            wrap *= TIME_UNITS.get(self.spec.opt("t_unit", "s"), 1.0)
        return wrap or None

    def _await_first_data(self) -> None:
        if not self._first_data.wait(self.open_timeout):
            if self._link_error is not None:
                raise self._link_error
            raise DeviceTimeout(
                f"no {self.fmt} samples from {self.port} in {self.open_timeout:g} s",
                hint="check the baud rate, the format option and that the device streams",
            )
        if self._link_error is not None:
            raise self._link_error
        if self._first_unstamped and not self.rate_hz:
            raise BadDeviceString(
                f"the {self.fmt} stream on {self.port} carries no timestamps",
                hint="give the device's output rate, e.g. rate=400 in the device string",
            )

    def _wants_params(self) -> bool:
        return self.param_mode != "none" and self.fmt in TEXT_FORMATS

    def _probe_firmware(self) -> tuple[str, str, str] | None:
        """PINFO then PLIST; None when the device does not answer (auto mode)."""
        assert self.client is not None
        try:
            msg, _ = self.client.request(
                ("PINFO",), answers_kind("PINFO"), tries=3 if self.param_mode == "station" else 2
            )
        except DeviceTimeout:
            if self.param_mode == "station":
                raise DeviceTimeout(
                    f"the device on {self.port} does not answer the station's parameter protocol",
                    hint="flash the station firmware or use params=none",
                ) from None
            return None
        if msg.kind != "PINFO":
            return None
        from drivers.sim import StationConvention

        self._convention = StationConvention()
        self._has_params = True
        self.list_params()  # the current correction, to un-apply it from the stream
        return msg.field(0) or self._port_identity(), msg.field(1), msg.field(2)

    def _port_identity(self) -> str:
        from drivers.discovery import port_identity

        return port_identity(self.port)

    # ------------------------------------------------------------- port I/O
    def _write(self, data: bytes) -> None:
        import serial

        ser = self._ser
        if ser is None:
            raise DeviceDisconnected(f"{self.port} is closed", hint="open the device first")
        try:
            ser.write(data)
        except (serial.SerialException, OSError) as exc:
            raise DeviceDisconnected(f"write to {self.port} failed: {exc}") from None

    def _io_loop(self) -> None:
        import serial

        ser = self._ser
        try:
            while not self._closing.is_set():
                try:
                    data = ser.read(ser.in_waiting or 1)
                except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                    if self._closing.is_set():
                        return
                    self._lost(f"{self.port}: {exc}")
                    return
                if not data:
                    if not os.path.exists(self.port):
                        self._lost(f"{self.port} vanished")
                        return
                    continue
                self._handle(self._parser.feed(data))
        except Exception as exc:  # a bug must not hang callers: report it as typed
            self._lost(f"serial reader stopped: {exc!r}")

    def _lost(self, why: str) -> None:
        err = DeviceDisconnected(
            f"device disconnected ({why})", hint="check the cable, then reconnect"
        )
        self._link_error = err
        self._first_data.set()
        if self.client is not None:
            self.client.fail(err)
        self._handoff.put(err)

    def _handle(self, parsed: Parsed) -> None:
        """Stamp, un-correct and queue samples; route replies at their place."""
        streaming = self._streaming
        if streaming and parsed.malformed:
            self._count(malformed=parsed.malformed)
        pos = 0
        for at, line in parsed.replies:
            self._samples(parsed, pos, at, streaming)
            pos = at
            msg = sp.decode(line)
            if msg is None:
                if streaming:
                    self._count(malformed=1)
            elif self.client is not None:
                self.client.feed(msg)
        self._samples(parsed, pos, len(parsed), streaming)

    def _samples(self, p: Parsed, a: int, b: int, streaming: bool) -> None:
        if b <= a:
            return
        if not self._first_data.is_set():
            self._first_unstamped = bool(np.isnan(p.t[a:b]).all())
            self._first_data.set()
        s = self._timeline.stamp(p.t[a:b], p.k[a:b])
        if not streaming:
            return
        keep = s.keep
        unstamped = int(np.count_nonzero(~keep))
        self._count(gaps=s.gaps, lost_samples=s.lost, reboots=s.reboots, malformed=unstamped)
        acc, gyr = p.accel[a:b][keep], p.gyro[a:b][keep]
        if self._correction is not None and not self._corrected:
            acc, gyr = self._correction.unapply(acc, gyr)
        temp = p.temp[a:b][keep] if p.temp is not None else None
        self._handoff.put(SampleBatch(s.t[keep], acc, gyr, temp))

    def _on_value(self, name: str, value: float) -> None:
        """A PVAL in the stream: the device now applies this value (reader thread)."""
        conv, client = self._convention, self.client
        if conv is not None and client is not None and name in conv.param_names():
            self._correction = conv.correction(client.values)

    # ------------------------------------------------------------- streaming
    def start(self, rate_hz: float | None = None) -> None:
        """Start delivering batches. The device's rate is set on the device
        itself (``rate_hz`` is not sent: the formats have no rate command)."""
        if self._io is None:
            raise DeviceDisconnected(f"{self.port} is not open", hint="call open() first")
        super().start(rate_hz)

    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        while True:  # samples that arrived before start() are not this stream's
            try:
                item = self._handoff.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, DriverError):
                raise item
        self._streaming = True
        try:
            while not self._stop.is_set():
                try:
                    item = self._handoff.get(timeout=0.1)
                except queue.Empty:
                    continue
                if isinstance(item, DriverError):
                    raise item
                yield item
        finally:
            self._streaming = False

    # ------------------------------------------------------------ parameters
    def _params_client(self) -> ParamClient:
        if self._link_error is not None:
            raise self._link_error
        if not self._has_params or self.client is None:
            raise UnsupportedOperation(
                f"the {self.fmt} device on {self.port} does not speak the station's "
                "parameter protocol",
                hint="only devices running the station firmware take parameters over serial",
            )
        return self.client

    @staticmethod
    def _raise_perr(msg: sp.Message, name: str, value: float | None = None) -> None:
        code, text = msg.field(0), msg.field(2)
        if code == "UNKNOWN":
            raise UnknownParameter(name)
        if code in ("REFUSED", "BADVALUE"):
            raise WriteRefused(name, value if value is not None else float("nan"), text or None)
        raise UnsupportedOperation(f"the device answered {code}: {text}")

    def get_param(self, name: str) -> float:
        msg, _ = self._params_client().request(("PGET", name), answers_name(name))
        if msg.kind == "PERR":
            self._raise_perr(msg, name)
        return sp.parse_value(msg.field(1))

    def set_param(self, name: str, value: float) -> float:
        value = float(value)
        if not np.isfinite(value):
            raise WriteRefused(name, value, "not a finite number")
        msg, _ = self._params_client().request(
            ("PSET", name, sp.format_value(value)), answers_name(name)
        )
        if msg.kind == "PERR":
            self._raise_perr(msg, name, value)
        stored = sp.parse_value(msg.field(1))
        from drivers.sim import same_float32

        if not same_float32(stored, value):
            raise WriteMismatch(name, value, stored)
        return stored

    def save_params(self) -> None:
        msg, _ = self._params_client().request(("PSAVE",), answers_kind("PACK", "SAVE"))
        if msg.kind == "PERR":
            raise WriteRefused("(save)", float("nan"), msg.field(2) or msg.field(0))

    def list_params(self) -> dict[str, float]:
        msg, lines = self._params_client().request(
            ("PLIST",), answers_kind("PACK", "LIST"), collect=True
        )
        if msg.kind == "PERR":
            raise UnsupportedOperation(f"the device cannot list parameters: {msg.field(2)}")
        out = {}
        for m in lines:
            try:
                out[m.field(0)] = sp.parse_value(m.field(1))
            except ValueError:
                continue
        expected = msg.field(1)
        if expected.isdigit() and int(expected) != len(out):
            raise DeviceTimeout(
                f"parameter list incomplete: {len(out)} of {expected} values arrived",
                hint="the link may be dropping bytes; try a lower rate or another cable",
            )
        return out

    # ---------------------------------------------------------------- extras
    def set_corrected_output(self, corrected: bool) -> None:
        self._corrected = bool(corrected)

    def convention(self, imu: int = 0):
        return self._convention

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        """Simulated devices move there (``$PPOSE``); real devices ignore it."""
        if not (self.info and self.info.details.get("simulated")) or self.client is None:
            return
        g = np.zeros(3) if target_gravity is None else np.asarray(target_gravity, float)
        with contextlib.suppress(DriverError):  # a hint only; a lost link surfaces on the stream
            self.client.send(("PPOSE", *(f"{x:.6f}" for x in g)))
