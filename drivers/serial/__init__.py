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
* ``reader`` (process): ``process`` — the port is read, parsed and stamped in
  a small process of its own (:mod:`drivers.serial.reader`), so that neither
  samples nor parameter replies wait for the station's busy interpreter —
  or ``thread`` (the same code on a thread of this process).
* ``clock`` (auto): streams without device time are stamped by sample index
  at ``rate``; ``auto`` disciplines that index by the arrival times
  (:mod:`drivers.serial.clock`: samples lost whole are found and inserted as
  gaps), ``index`` does not. How the clock was made is in
  ``DeviceInfo.details["clock"]`` (kept up to date while streaming).

Reading is in bulk (``read(in_waiting or 1)``), never ``readline()``. The
reader routes protocol replies to the waiting caller at once, on their own
pipe, and hands stamped numpy blocks to the driver, which un-applies the
firmware's correction at the exact sample where a parameter change took
effect on the device.
"""

from __future__ import annotations

import contextlib
import os
import queue
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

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
from drivers.serial.param_client import ParamClient, answers_kind, answers_name

FORMATS = ("csv", "vectornav", "witmotion")
TEXT_FORMATS = ("csv", "vectornav")


def make_parser(spec: DeviceSpec, *, resync: bool = False):
    """The stream parser for the device string's ``format``. ``resync``: the bytes come
    from a connection opened mid-stream (text formats drop their first partial line)."""
    parser = _make_parser(spec)
    if resync and hasattr(parser, "resync"):
        parser.resync = True
    return parser


def _make_parser(spec: DeviceSpec):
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


def wrap_seconds(spec: DeviceSpec) -> float | None:
    """Modulus of the stream's device clock in seconds (None: it never wraps)."""
    fmt = spec.opt("format", "csv")
    if fmt == "vectornav":
        from drivers.serial.vectornav import TIME_WRAP_S

        return TIME_WRAP_S
    if fmt == "witmotion":
        from drivers.serial.witmotion import DAY_S

        return DAY_S
    wrap = spec.opt_float("wrap", 0.0)
    if wrap and fmt == "csv":
        from drivers.serial.csv_format import TIME_UNITS

        wrap *= TIME_UNITS.get(spec.opt("t_unit", "s"), 1.0)
    return wrap or None


#: seconds to wait for the reader process to start (Python + numpy start-up)
READER_START_S = 15.0


class _Interim:
    """Reads the port into memory while the reader process starts (a pty that
    closes meanwhile would discard what was not read). ``stop()`` → (bytes, arrival)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()
        self.arrival: float | None = None
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="serial-interim", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select
        import time

        os.set_blocking(self.fd, False)
        while not self._halt.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.02)
            if not r:
                continue
            try:
                data = os.read(self.fd, 1 << 16)
            except BlockingIOError:
                continue
            except OSError:
                return
            if not data:
                return
            self.buf += data
            self.arrival = time.monotonic()

    def stop(self) -> tuple[bytes, float | None]:
        self._halt.set()
        self._thread.join(timeout=1.0)
        return bytes(self.buf), self.arrival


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
        self.reader_mode = spec.opt("reader", "process")
        make_parser(spec)  # validate the format options now, not in the reader
        self._proc: subprocess.Popen | None = None
        self._ser = None
        self._reader_thread: threading.Thread | None = None
        self._threads: list[threading.Thread] = []
        self._data = None  # Connection: blocks from the reader
        self._ctl = None  # Connection: replies from / writes to the reader
        self._ctl_lock = threading.Lock()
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
        self._stream_values: dict[str, float] = {}
        self._clock: dict = {"source": "unknown"}
        self.client: ParamClient | None = None
        self._timeline_state: dict | None = None  # kept across reopens: time stays monotonic

    # ------------------------------------------------------------- lifecycle
    def open(self) -> DeviceInfo:
        if self._data is not None:
            self.close()
        self._closing.clear()
        self._first_data.clear()
        self._link_error = None
        self._handoff = queue.Queue()  # nothing of an earlier connection leaks into this one
        self._has_params, self._convention, self._correction = False, None, None
        self._stream_values = {}
        if not os.path.exists(self.port):
            raise DeviceNotFound(
                f"no serial port {self.port}",
                hint="check the cable and the port name (station devices lists ports)",
            )
        self.client = ParamClient(self._write, self.param_timeout, 3, pump=self._pump)
        self._start_reader()
        try:
            self._await_first_data()
            details: dict = {"port": self.port, "format": self.fmt, "baud": self.baud}
            info = self._probe_firmware() if self._wants_params() else None
            source = "device"
            if info is not None:
                uid, firmware, name = info
                details["simulated"] = name.startswith("simulated")
                if not uid or uid == self._port_identity():
                    source = "port"  # the firmware named no unit: the port's identity
            else:
                uid, firmware, name = self._port_identity(), "", f"{self.fmt} IMU on {self.port}"
                source = "port"
        except DriverError:
            self.close()
            raise
        details["params"] = self._has_params
        details["reader"] = self.reader_mode
        details["clock"] = self._clock  # live: updated by the data thread
        self.info = DeviceInfo(
            f"serial-{self.fmt}", uid, firmware, name, details, identity_source=source
        )
        return self.info

    def _open_port(self):
        import serial

        try:
            return serial.Serial(self.port, self.baud, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            if not os.path.exists(self.port):
                raise DeviceNotFound(
                    f"no serial port {self.port}",
                    hint="check the cable and the port name (station devices lists ports)",
                ) from None
            raise DeviceNotFound(
                f"cannot open {self.port}: {exc}", hint="is another program using the port?"
            ) from None

    def _start_reader(self) -> None:
        """Open the port, start the reader (process or thread) on it, wait until it reads."""
        from multiprocessing import Pipe
        from urllib.parse import urlencode

        from drivers.serial import reader

        text = f"serial:{self.port}?{urlencode(self.spec.options)}"  # also for hand-built specs
        self._ser = self._open_port()
        fd = self._ser.fileno()
        data_r, data_w = Pipe(duplex=False)
        ctl, ctl_child = Pipe(duplex=True)
        self._data, self._ctl = data_r, ctl
        if self.reader_mode == "thread":
            self._reader_thread = threading.Thread(
                target=reader.serve,
                args=(text, self._timeline_state, data_w, ctl_child, fd),
                name="serial-reader",
                daemon=True,
            )
            self._reader_thread.start()
        else:
            prefix = _Interim(fd)  # reads the port while the child starts
            root = str(Path(__file__).resolve().parents[2])
            env = dict(os.environ)
            env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
            fds = (data_w.fileno(), ctl_child.fileno(), fd)
            try:
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "drivers.serial.reader", *map(str, fds)],
                    pass_fds=fds,
                    stdin=subprocess.DEVNULL,
                    env=env,
                    cwd=root,
                )
            except OSError as exc:
                prefix.stop()
                self.close()
                raise DeviceNotFound(f"cannot start the serial reader: {exc}") from None
            data_w.close()
            ctl_child.close()
            ready = ctl.poll(READER_START_S)
            buffered, arrival = prefix.stop()
            if not ready:
                self.close()
                raise DeviceTimeout(
                    f"the serial reader for {self.port} did not start in {READER_START_S:g} s",
                    hint="the machine may be overloaded; try again",
                )
            with contextlib.suppress(EOFError, OSError):
                ctl.recv()  # ("ready",)
                ctl.send(("init", text, self._timeline_state, buffered, arrival))
        if not ctl.poll(READER_START_S):
            self.close()
            raise DeviceTimeout(f"the serial reader for {self.port} did not start")
        try:
            first = ctl.recv()
        except (EOFError, OSError):
            first = ("error", "open", "the reader stopped", None)
        if first[0] != "opened":
            self.close()
            raise DeviceNotFound(
                f"cannot read {self.port}: {first[2]}", hint="is another program using the port?"
            )
        self._threads = [threading.Thread(target=self._data_loop, name="serial-data", daemon=True)]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._closing.set()
        if self.client is not None:  # a caller waiting for a reply must not wait 3 timeouts
            self.client.fail(DeviceDisconnected(f"{self.port} was closed"))
        if self._ctl is not None:
            with contextlib.suppress(Exception), self._ctl_lock:
                self._ctl.send(("close",))
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                proc.kill()  # our own child only
                proc.wait(timeout=3.0)
        rt, self._reader_thread = self._reader_thread, None
        if rt is not None and rt is not threading.current_thread():
            rt.join(timeout=2.0)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        for conn in (self._data, self._ctl):
            if conn is not None:
                with contextlib.suppress(Exception):
                    conn.close()
        self._data = self._ctl = None
        if self._ser is not None:
            with contextlib.suppress(Exception):  # closing a vanished port may fail
                self._ser.close()
            self._ser = None

    def _wrap_s(self) -> float | None:
        return wrap_seconds(self.spec)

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
        # a device of the station's firmware answers in milliseconds; allow a loaded host
        # 0.5 s a try all the same, or a busy moment at open would hide its parameters
        timeout, self.client.timeout = self.client.timeout, max(self.client.timeout, 0.5)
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
        finally:
            self.client.timeout = timeout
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
        ctl = self._ctl
        if ctl is None or self._link_error is not None:
            raise self._link_error or DeviceDisconnected(
                f"{self.port} is closed", hint="open the device first"
            )
        try:
            with self._ctl_lock:
                ctl.send(("write", data))
        except (OSError, ValueError) as exc:
            raise DeviceDisconnected(f"write to {self.port} failed: {exc}") from None

    def _pump(self, pending, timeout: float) -> bool:
        """Read replies straight from the reader on the caller's thread until ``pending``
        is answered (True) or ``timeout`` s pass: a reply never waits behind samples,
        nor for another thread of this busy interpreter to hand it over."""
        import time

        ctl, client = self._ctl, self.client
        deadline = time.monotonic() + timeout
        while not pending.done.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or ctl is None:
                break
            try:
                if not ctl.poll(min(left, 0.02)):
                    continue
                msg = ctl.recv()
            except (EOFError, OSError, ValueError):
                self._lost("the serial reader stopped")
                break
            if msg[0] == "reply":
                decoded = sp.decode(msg[1])
                if decoded is not None and client is not None:
                    client.feed(decoded)
            elif msg[0] == "lost":
                self._lost(msg[1])
        return pending.done.is_set()

    def _data_loop(self) -> None:
        data = self._data
        try:
            while True:
                msg = data.recv()
                if msg[0] == "block":
                    self._handle(msg[1])
                elif msg[0] == "lost":
                    self._lost(msg[1])
                    return
        except (EOFError, OSError, ValueError):
            if not self._closing.is_set():
                self._lost("the serial reader stopped")
        except Exception as exc:
            self._lost(f"serial reader stopped: {exc!r}")

    def _lost(self, why: str) -> None:
        if self._closing.is_set() or self._link_error is not None:
            return
        err = DeviceDisconnected(
            f"device disconnected ({why})", hint="check the cable, then reconnect"
        )
        self._link_error = err
        self._first_data.set()
        if self.client is not None:
            self.client.fail(err)
        self._handoff.put(err)

    def _handle(self, block) -> None:  # block: drivers.serial.reader.Block
        """Un-correct and queue a stamped block; apply parameter changes at their place."""
        self._timeline_state = block.timeline
        if block.clock is not None:
            self._clock.update(block.clock)
        elif self._clock.get("source") == "unknown" and len(block):
            self._clock.update(
                source="sample_index" if block.raw_unstamped else "device",
                rate_hz=self.rate_hz,
            )
        streaming = self._streaming
        if streaming and block.malformed:
            self._count(malformed=block.malformed)
        if streaming:
            self._count(gaps=block.gaps, lost_samples=block.lost, reboots=block.reboots)
        pos = 0
        for at, line in block.replies:
            self._samples(block, pos, at, streaming)
            pos = at
            msg = sp.decode(line)
            if msg is None:
                if streaming:
                    self._count(malformed=1)
            elif msg.kind == "PVAL":
                self._on_value(msg.field(0), msg.field(1))
        self._samples(block, pos, len(block), streaming)

    def _samples(self, b, lo: int, hi: int, streaming: bool) -> None:
        if hi <= lo:
            return
        if not self._first_data.is_set():
            self._first_unstamped = bool(b.raw_unstamped)
            self._first_data.set()
        if not streaming:
            return
        keep = b.keep[lo:hi]
        unstamped = int(np.count_nonzero(~keep))
        if unstamped:
            self._count(malformed=unstamped)
        acc, gyr = b.accel[lo:hi][keep], b.gyro[lo:hi][keep]
        corrected = self._corrected  # one verdict per batch
        if self._correction is not None and not corrected:
            acc, gyr = self._correction.unapply(acc, gyr)
        temp = b.temp[lo:hi][keep] if b.temp is not None else None
        self._handoff.put(SampleBatch(b.t[lo:hi][keep], acc, gyr, temp, corrected=corrected))

    def _on_value(self, name: str, text: str) -> None:
        """A PVAL in the stream: the device applies this value from here on (data thread)."""
        try:
            value = sp.parse_value(text)
        except ValueError:
            return
        self._stream_values[name] = value
        conv = self._convention
        if conv is not None and name in conv.param_names():
            self._correction = conv.correction(dict(self._stream_values))

    # ------------------------------------------------------------- streaming
    def start(self, rate_hz: float | None = None) -> None:
        """Start delivering batches. The device's rate is set on the device
        itself (``rate_hz`` is not sent: the formats have no rate command)."""
        if self._data is None:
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
            yield from self._handed_over(self._handoff)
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
