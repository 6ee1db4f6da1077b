"""A simulated serial IMU on a pseudo-terminal, running the station's firmware.

It streams CSV, VectorNav ``$VNIMU`` or WitMotion binary frames at a fixed
rate on the device clock, and (text formats) answers the station's parameter
line protocol (docs/serial-protocol.md) on the same line. Its output is
corrected with its current parameters like a real firmware's. Faults by
option: refused writes, silent (unanswered) writes, wrong stored values,
corrupted lines, and an unplug (the master side is closed, so the slave
port vanishes) and a replug (a new pseudo-terminal). Every format carries the
sensor temperature (°C): constant (25 °C, the board's) or, with ``thermal=``, a chamber
ramp or self-heating whose offsets follow the curves of :mod:`drivers.simulated.thermal`
(as ``sim:?thermal=``).

Open the printed slave path with ``serial:PATH?format=...``; the peer keeps a
slave descriptor in raw mode so that nothing is echoed before the station
opens the port. A real USB serial device comes back at another ``/dev/pts``-like
node but at the same stable name (``/dev/serial/by-id/...``, made by udev):
with ``link=PATH`` the peer keeps such a name, a symlink to its current pty,
removed while it is unplugged, so a station opened on the link sees the port
go away (EIO, then ENOENT) and come back at the same path.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from collections.abc import Iterable, Mapping

import numpy as np

from drivers.errors import DriverError, UnknownParameter, WriteRefused
from drivers.serial import csv_format, vectornav, witmotion
from drivers.serial import station_protocol as sp
from drivers.sim import FIRMWARE, StationFirmware
from drivers.simulated.device import OperatorConfig, SimulatedDevice
from drivers.simulated.physics import ImuIntrinsics, NoiseModel
from drivers.simulated.thermal import ThermalModel

FORMATS = ("csv", "vectornav", "witmotion")


class SerialPeer:
    """A simulated serial device. ``start()`` returns the slave path.

    Args:
        fmt: ``csv`` | ``vectornav`` | ``witmotion``.
        rate_hz, speed, seed: the device (speed = device clock / wall clock).
        time_field: VectorNav only: append the ``T<µs>`` field (else unstamped lines).
        clock_offset_s: the device clock at the first sample (to exercise counter wraps).
        refuse, mismatch, silent: parameter names for fault injection.
        garbage: fraction of lines/samples sent corrupted (counted by the station).
        unplug_after: device seconds after which the port vanishes.
        reboot_after: device seconds after which the device restarts once: its clock
            starts again at 0, unsaved parameters are lost, and it sends ``$PINFO``
            and its values (as for ``$PLIST``) before the next sample.
        max_fifo: bytes the peer buffers when the reader is slow; beyond, it drops
            (as a UART would), counted in ``dropped_bytes``.
        thermal: ``sim:`` thermal options (``{"thermal": "ramp", "thermal_from": "5",
            ...}``, :meth:`ThermalModel.from_options`); the truth is ``self.thermal.truth``.
        link: a stable path (symlink) the peer points at its current pty, as udev's
            ``/dev/serial/by-id`` names; ``start()`` then returns it.
    """

    def __init__(
        self,
        fmt: str = "vectornav",
        *,
        rate_hz: float = 400.0,
        speed: float = 1.0,
        seed: int = 0,
        time_field: bool = True,
        clock_offset_s: float = 0.0,
        refuse: Iterable[str] = (),
        mismatch: Iterable[str] = (),
        silent: Iterable[str] = (),
        garbage: float = 0.0,
        unplug_after: float | None = None,
        reboot_after: float | None = None,
        batch_ms: float = 10.0,
        warmup_s: float = 35.0,
        scripted: bool = True,
        noise: float = 1.0,
        max_fifo: int = 1 << 20,
        device: SimulatedDevice | None = None,
        thermal: Mapping[str, str] | None = None,
        link: str | None = None,
    ) -> None:
        if fmt not in FORMATS:
            raise DriverError(f"unknown serial format {fmt!r}", hint=f"one of {', '.join(FORMATS)}")
        self.fmt = fmt
        self.rate_hz = float(rate_hz)
        self.speed = float(speed)
        self.seed = seed
        self.time_field = time_field
        self.clock_offset_s = clock_offset_s
        self.garbage = float(garbage)
        self.unplug_after = unplug_after
        self.reboot_after = reboot_after
        self.reboots = 0
        self.batch_s = batch_ms / 1000.0
        self.max_fifo = max_fifo
        self.warmup_s = warmup_s
        self.device = device or SimulatedDevice(
            seed=seed,
            rate_hz=rate_hz,
            speed=speed,
            noise=NoiseModel(acc_std=0.01 * noise, gyro_std=0.002 * noise),
            operator=OperatorConfig(warmup_s=warmup_s, scripted=scripted),
        )
        self.firmware = StationFirmware(refuse, mismatch, silent)
        #: temperature profile and the offsets that follow it (None: constant board temp)
        self.thermal = ThermalModel.from_options(thermal or {}, seed)
        self.unique_id = f"SERSIM-{seed}"
        self._unit = seed  # the unit plugged in (replug(unit_seed=)) and the others' errors
        self._units: dict[int, ImuIntrinsics] = {}
        self.rng = np.random.default_rng(seed + 1)
        self.lines_sent = 0
        self.corrupted = 0
        self.dropped_bytes = 0
        self.commands = 0
        self.path = ""
        self.link = link
        self.pty_path = ""
        self.replugs = 0
        #: device seconds of the last sample sent before each unplug
        self.unplug_times: list[float] = []
        self._continue_clock = False  # the next stream start keeps the device clock running
        self._master = -1
        self._slave = -1
        self._out = bytearray()
        self._cmd = b""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.unplugged = threading.Event()

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> str:
        """Open the pseudo-terminal, start streaming, return the path to open (the link
        when there is one, else the slave path)."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation before the station opens it
        os.set_blocking(self._master, False)
        self.pty_path = os.ttyname(self._slave)
        if self.link is not None:
            self._point_link(self.pty_path)
        self.path = self.link or self.pty_path
        self._stop.clear()
        self.unplugged.clear()
        self._thread = threading.Thread(target=self._run, name="serial-peer", daemon=True)
        self._thread.start()
        return self.path

    def _point_link(self, target: str) -> None:
        """Make ``link`` name ``target`` atomically (a reader never sees a half-made link)."""
        assert self.link is not None
        tmp = f"{self.link}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(target, tmp)
        os.replace(tmp, self.link)

    def _drop_link(self) -> None:
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)

    def replug(
        self,
        *,
        unique_id: str | None = None,
        power_cycle: bool = True,
        unit_seed: int | None = None,
    ) -> str:
        """Plug the device back in after :meth:`unplug` (or ``unplug_after``): a new pty,
        the same stable ``link``. ``power_cycle``: the device was powered by the cable, so
        it restarts (its clock from 0, unsaved parameters lost); else its clock ran on
        while the cable was out (the samples of the gap are never sent). ``unique_id``:
        another device is plugged in at that path (it answers ``$PINFO`` with that id).
        ``unit_seed``: another unit of the same type is plugged in, with its own sensor
        errors (drawn from that seed; the unit of the peer's own seed is the first one),
        and nothing else to tell it by when it sends no id (``params=none``)."""
        if not self.unplugged.is_set():
            self.unplug()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.unplug_after = None  # the fault happened once
        if unique_id is not None:
            self.unique_id = unique_id
        if unit_seed is not None and unit_seed != self._unit:
            self._units[self._unit] = self.device.imu.intrinsics
            intr = self._units.get(unit_seed)
            if intr is None:
                intr = ImuIntrinsics.random(np.random.default_rng(unit_seed))
            self._unit = unit_seed
            self.device.intrinsics = self.device.imu.intrinsics = intr
        if power_cycle:
            # its clock starts again at 0 from the next sample on (the physics goes on)
            self.clock_offset_s = -self.device.imu.index / self.rate_hz
            self.firmware.reboot()
            self.reboots += 1
            self._continue_clock = False
        else:
            self._continue_clock = True
        self.replugs += 1
        return self.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self._close_fds()
        self._drop_link()

    def unplug(self) -> None:
        """Close the master side: the station's reads fail and the port vanishes."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        if not self.unplugged.is_set():  # ``unplug_after`` may have pulled it already
            self.unplug_thread()

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> SerialPeer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---------------------------------------------------------------------- loop
    def _run(self) -> None:
        dev = self.device
        if self._continue_clock:
            # the device ran on while unplugged: what it sampled meanwhile is lost
            self._continue_clock = False
            dev.due_samples()
        else:
            dev.reset_clock()
        step = max(self.batch_s / self.speed, 0.001)
        next_batch = time.monotonic()
        try:
            while not self._stop.is_set():
                wait = max(next_batch - time.monotonic(), 0.0)
                want_write = [self._master] if self._out else []
                r, w, _ = select.select([self._master], want_write, [], wait)
                if r:
                    self._read_commands()
                if w:
                    self._flush()
                if time.monotonic() >= next_batch:
                    next_batch += step
                    if self._send_samples():
                        self._flush()
                        # the bytes already on the wire reach the station; then the cable goes
                        self._stop.wait(0.25)
                        self._flush()
                        self.unplug_thread()
                        return
                    self._flush()
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EBADF):
                raise

    def unplug_thread(self) -> None:
        self._drop_link()  # as udev removes the by-id name when the adapter goes
        self._close_fds()
        self.unplug_times.append((self.device.imu.index - 1) / self.rate_hz + self.clock_offset_s)
        self.unplugged.set()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                break
            del self._out[:n]
        if len(self._out) > self.max_fifo:  # the reader stopped reading: a UART drops
            self.dropped_bytes += len(self._out) - self.max_fifo
            del self._out[: len(self._out) - self.max_fifo]

    def _send_samples(self) -> bool:
        """Encode the due samples; True when the unplug time was reached."""
        s = self.device.due_samples()
        unplug = False
        if self.unplug_after is not None:
            keep = s["t"] < self.unplug_after
            unplug = not keep.all()
            s = {k: v[keep] for k, v in s.items()}
        if self.reboot_after is not None and s["t"].size and s["t"][-1] >= self.reboot_after:
            before = s["t"] < self.reboot_after
            self._encode({k: v[before] for k, v in s.items()})
            self._reboot()
            s = {k: v[~before] for k, v in s.items()}
        self._encode(s)
        return unplug

    def _reboot(self) -> None:
        """The device restarts: unsaved params are lost, its clock starts again at 0,
        and (text formats) it announces itself and its values before any sample."""
        self.reboots += 1
        self.clock_offset_s = -float(self.reboot_after)
        self.reboot_after = None
        self.firmware.reboot()
        if self.fmt != "witmotion":
            self._out += self._answer(sp.encode("PINFO")) + self._answer(sp.encode("PLIST"))
            self.commands -= 2

    def _encode(self, s: dict[str, np.ndarray]) -> None:
        t = s["t"]
        if t.size == 0:
            return
        acc, gyr = s["accel"], s["gyro"]
        if self.thermal is not None:  # the raw sensor drifts with its temperature
            acc, gyr, s["temp"] = self.thermal.apply(t, acc, gyr, -self.device.intrinsics.acc_bias)
        if self.fmt != "witmotion":  # our firmware streams corrected output
            acc, gyr = self.firmware.output(acc, gyr)
        t_dev = t + self.clock_offset_s
        if self.fmt == "csv":
            data = csv_format.encode(t_dev, acc, gyr, s["temp"])
        elif self.fmt == "vectornav":
            t_us = np.round(t_dev * 1e6).astype(np.int64) if self.time_field else None
            data = vectornav.encode(acc, gyr, s["temp"], t_us)
        else:
            data = witmotion.encode(acc, gyr, s["temp"], t_dev)
        if self.garbage > 0:
            data = self._corrupt(data, t.size)
        self.lines_sent += int(t.size)
        self._out += data

    def _corrupt(self, data: bytes, n: int) -> bytes:
        """Corrupt a share of the samples: two junk bytes in a text line, a flipped
        byte in a binary frame. The checksum (or the CSV syntax) exposes each."""
        bad = np.flatnonzero(self.rng.random(n) < self.garbage)
        if bad.size == 0:
            return data
        self.corrupted += int(bad.size)
        if self.fmt == "witmotion":
            per = len(data) // n
            buf = bytearray(data)
            for i in bad.tolist():
                buf[i * per + per - 5] ^= 0x5A
            return bytes(buf)
        lines = data.split(b"\n")
        for i in bad.tolist():
            mid = len(lines[i]) // 2
            lines[i] = lines[i][:mid] + b"#~" + lines[i][mid:]
        return b"\n".join(lines)

    # ----------------------------------------------------------------- protocol
    def _read_commands(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        if self.fmt == "witmotion":
            return  # a WitMotion device does not speak the station's protocol
        self._cmd += data
        *lines, self._cmd = self._cmd.split(b"\n")
        if len(self._cmd) > 4096:
            self._cmd = b""
        for line in lines:
            if line.strip():
                self._out += self._answer(line)

    def _answer(self, line: bytes) -> bytes:
        self.commands += 1
        msg = sp.decode(line)
        if msg is None:
            return sp.encode("PERR", "BADCS", "", "bad checksum or framing")
        fw = self.firmware
        try:
            if msg.kind == "PGET":
                name = msg.field(0)
                return sp.encode("PVAL", name, sp.format_value(fw.get(name)))
            if msg.kind == "PSET":
                name = msg.field(0)
                try:
                    value = float(msg.field(1))
                except ValueError:
                    return sp.encode("PERR", "BADVALUE", name, "value is not a number")
                if name in fw.silent and name in fw.params:
                    return b""
                return sp.encode("PVAL", name, sp.format_value(fw.set(name, value)))
            if msg.kind == "PSAVE":
                fw.save()
                return sp.encode("PACK", "SAVE")
            if msg.kind == "PLIST":
                out = [sp.encode("PVAL", k, sp.format_value(v)) for k, v in fw.params.items()]
                return b"".join(out) + sp.encode("PACK", "LIST", str(len(out)))
            if msg.kind == "PINFO":
                # the station connected: the simulated operator keeps the device still
                # for the warm-up (with a margin for a motion under way), as a person would
                self.device.hold_still(self.warmup_s + 5.0)
                return sp.encode("PINFO", self.unique_id, FIRMWARE, f"simulated {self.fmt} IMU")
            if msg.kind == "PPOSE":
                g = np.array([float(x) for x in msg.fields[:3]])
                self.device.request_pose(g if np.linalg.norm(g) > 0 else None)
                return sp.encode("PACK", "POSE")
        except UnknownParameter as exc:
            return sp.encode("PERR", "UNKNOWN", exc.name, "no such parameter")
        except WriteRefused as exc:
            return sp.encode("PERR", "REFUSED", exc.name, exc.reason or "refused")
        except (ValueError, IndexError):
            pass
        return sp.encode("PERR", "BADCMD", "", f"command {msg.kind} not understood")
