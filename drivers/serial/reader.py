"""The serial port reader, in its own process (or, ``reader=thread``, a thread).

The station's interpreter is shared by the API, the fits and the session
threads; a port read there waits for the GIL behind them, and parameter
replies queued seconds behind samples at 1 000 lines/s on a loaded 2-core
machine. So one small process per serial device owns the port:

* it reads in bulk (``select`` + ``read(in_waiting)``), parses the chunks
  (:mod:`drivers.serial.frames` parsers), counts every torn or corrupt
  fragment, stamps the samples (:class:`drivers.serial.timing.Timeline`, with
  the :class:`drivers.serial.clock.ArrivalClock` on streams without time) and
  sends numpy blocks on the *data* pipe;
* every parameter-protocol reply goes at once on the *control* pipe, ahead
  of the samples of its chunk, so a reply never waits behind samples; it is
  also kept in its block (with its position) so that the driver applies a
  parameter change at the exact sample where the device applied it;
* it writes what the driver sends on the control pipe (requests) to the port.

The driver opens the port itself (pyserial: the errors, the baud, raw mode)
and hands the descriptor to the child; while the child starts (Python and
numpy: ~0.5 s) a thread of the driver reads the port into a buffer, handed
over with the init message, so nothing is lost meanwhile (a pty that closes
discards what was not read).

Messages (pickled tuples), child → driver, data pipe: ``("block", Block)``,
``("lost", why)`` then EOF; control pipe: ``("ready",)``, then ``("opened",
{})`` (or ``("error", kind, message, hint)``), then ``("reply", line)`` and
``("lost", why)``. Driver → child, control pipe: ``("init", spec_text,
timeline_state, prefix_bytes, prefix_arrival)``, then ``("write", bytes)``,
``("close",)``. The child ends when the driver closes the control pipe or
dies (EOF), or the port goes away.

Run as ``python -m drivers.serial.reader DATA_FD CONTROL_FD PORT_FD`` (the driver does).
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.device_string import DeviceSpec, parse_device_string
from drivers.serial.frames import Parsed
from drivers.serial.timing import Timeline

#: a block is sent at least this often while data flows (s), and at once with a reply
SEND_EVERY_S = 0.01


@dataclass
class Block:
    """Parsed and stamped samples of one or more reads (sent to the driver).

    ``t`` (n,) float64 s, monotonic, NaN where a sample could not be stamped
    (``keep`` False); ``accel``/``gyro`` (n, 3) as the device sent them;
    ``temp`` (n,) or None; ``replies``: protocol lines with the number of
    samples before each; counters since the previous block.
    """

    t: np.ndarray
    keep: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None
    replies: list[tuple[int, bytes]] = field(default_factory=list)
    gaps: int = 0
    lost: int = 0
    reboots: int = 0
    malformed: int = 0
    raw_unstamped: bool = False  # every sample came without device time
    clock: dict[str, Any] | None = None  # ArrivalClock.state() where it runs
    timeline: dict[str, Any] | None = None  # Timeline state, to carry across a reopen

    def __len__(self) -> int:
        return int(self.t.shape[0])


def timeline_state(tl: Timeline) -> dict[str, Any]:
    return {k: getattr(tl, k) for k in ("dt", "_last_raw", "_last_k", "_t_last", "_dts")}


def restore_timeline(tl: Timeline, state: dict[str, Any] | None) -> None:
    for k, v in (state or {}).items():
        setattr(tl, k, v)


class StreamDecoder:
    """Bytes with their arrival time in, stamped :class:`Block`s out (no I/O).

    The same code runs in the reader process and in tests/benchmarks that feed
    recorded bytes. ``clock``: ``auto`` (arrival discipline on streams stamped by
    sample index at a known ``rate``), ``index`` (never), ``arrival`` (as auto).
    """

    def __init__(self, spec: DeviceSpec, timeline: dict[str, Any] | None = None) -> None:
        from drivers.serial import make_parser, wrap_seconds

        self.spec = spec
        self.parser = make_parser(spec, resync=True)
        self.rate_hz = spec.opt_float("rate", 0.0) or None
        self.timeline = Timeline(self.rate_hz, wrap_seconds(spec))
        restore_timeline(self.timeline, timeline)
        self.clock_mode = spec.opt("clock", "auto")
        self.clock = None  # made on the first samples without time
        self._source = None  # "device" | "sample_index"
        #: protocol lines of the last feed, at once (their blocks may be held back)
        self.replies: list[bytes] = []

    def feed(self, data: bytes, arrival: float) -> list[Block]:
        """Parse ``data`` read at host time ``arrival`` (s, monotonic). The blocks due
        are returned; the protocol replies of ``data`` are in :attr:`replies` at once."""
        parsed = self.parser.feed(data)
        self.replies = [line for _, line in parsed.replies]
        return self._stamp_due(parsed, arrival)

    def flush(self) -> list[Block]:
        if self.clock is None:
            return []
        return [self._stamp(p, k) for k, p in self.clock.flush()]

    def clock_state(self) -> dict[str, Any]:
        if self.clock is not None:
            return self.clock.state()
        source = self._source or "unknown"
        return {"source": source, "rate_hz": self.rate_hz}

    def _stamp_due(self, parsed: Parsed, arrival: float) -> list[Block]:
        if len(parsed) and self._source is None:
            self._source = "sample_index" if np.isnan(parsed.t).all() else "device"
            if (
                self._source == "sample_index"
                and self.rate_hz
                and self.clock_mode in ("auto", "arrival")
            ):
                from drivers.serial.clock import ArrivalClock

                self.clock = ArrivalClock(self.rate_hz)
        timed = bool(len(parsed)) and not np.isnan(parsed.t).all()
        if self.clock is not None and timed:
            # the stream is device-timed after all: its first samples came untimed
            # (a connection opened after a time frame, e.g. a WitMotion 0x50 torn at a
            # replug). What the clock holds goes out first, so the order stays.
            held = [self._stamp(p, k) for k, p in self.clock.flush()]
            self.clock, self._source = None, "device"
            return [*held, self._stamp(parsed, parsed.k)]
        if self.clock is None or timed:
            return [self._stamp(parsed, parsed.k)]
        return [self._stamp(p, k) for k, p in self.clock.push(arrival, parsed.k, parsed)]

    def _stamp(self, p: Parsed, k: np.ndarray) -> Block:
        s = self.timeline.stamp(p.t, k)
        return Block(
            s.t,
            s.keep,
            p.accel,
            p.gyro,
            p.temp,
            p.replies,
            s.gaps,
            s.lost,
            s.reboots,
            p.malformed,
            bool(len(p)) and bool(np.isnan(p.t).all()),
            self.clock.state() if self.clock is not None else None,
            timeline_state(self.timeline),
        )


# --------------------------------------------------------------------- the child
def _write_all(fd: int, data: bytes, timeout_s: float = 1.0) -> None:
    """Write everything to the (non-blocking) port within ``timeout_s`` (OSError else)."""
    view = memoryview(data)
    deadline = time.monotonic() + timeout_s
    while view:
        try:
            n = os.write(fd, view)
            view = view[n:]
        except BlockingIOError:
            left = deadline - time.monotonic()
            if left <= 0:
                raise OSError("write timed out") from None
            select.select([], [fd], [], left)


def serve(
    spec_text: str,
    timeline: dict | None,
    data_conn: Any,
    ctl_conn: Any,
    fd: int,
    prefix: bytes = b"",
    prefix_arrival: float | None = None,
) -> None:
    """Own the port ``fd`` (opened and set up by the driver) until told to close, the
    driver goes, or the port does. ``prefix``: bytes the driver read while this
    reader started (arrived by ``prefix_arrival``)."""
    spec = parse_device_string(spec_text, check=False)
    port = spec.target
    try:
        decoder = StreamDecoder(spec, timeline)
    except Exception as exc:  # the options were checked by the driver: a bug, but typed
        ctl_conn.send(("error", "bad", f"{exc}", None))
        return
    os.set_blocking(fd, False)
    ctl_conn.send(("opened", {"pid": os.getpid()}))
    pending: list[Block] = []
    last_send = time.monotonic()

    def send_blocks() -> None:
        nonlocal last_send
        for b in pending:
            data_conn.send(("block", b))
        pending.clear()
        last_send = time.monotonic()

    def lost(why: str) -> None:
        pending.extend(decoder.flush())
        send_blocks()
        with contextlib.suppress(OSError):
            ctl_conn.send(("lost", why))
        with contextlib.suppress(OSError):
            data_conn.send(("lost", why))

    def take(data: bytes, arrival: float) -> None:
        blocks = decoder.feed(data, arrival)
        for line in decoder.replies:  # replies first, on their own pipe, never held back
            ctl_conn.send(("reply", line))
        pending.extend(b for b in blocks if len(b) or b.replies or b.malformed)
        if any(b.replies for b in blocks):
            send_blocks()

    try:
        if prefix:
            take(prefix, prefix_arrival or time.monotonic())
        cfd = ctl_conn.fileno()
        while True:
            wait = SEND_EVERY_S if pending else 0.2
            r, _, _ = select.select([fd, cfd], [], [], wait)
            if cfd in r:
                try:
                    msg = ctl_conn.recv()
                except (EOFError, OSError):
                    return  # the driver closed or died
                if msg[0] == "close":
                    return
                if msg[0] == "write":
                    try:
                        _write_all(fd, msg[1])
                    except OSError as exc:
                        lost(f"write to {port} failed: {exc}")
                        return
            if fd in r:
                try:
                    data = os.read(fd, 1 << 16)
                except BlockingIOError:
                    data = None
                except OSError as exc:
                    lost(f"{port}: {exc}")
                    return
                if data == b"" and not os.path.exists(port):
                    lost(f"{port} vanished")
                    return
                if data:
                    take(data, time.monotonic())
            elif not r and not os.path.exists(port):
                lost(f"{port} vanished")
                return
            if pending and time.monotonic() - last_send >= SEND_EVERY_S:
                send_blocks()
    except (BrokenPipeError, ConnectionResetError, EOFError):
        return  # the driver is gone


def main(argv: list[str] | None = None) -> int:
    """``DATA_FD CONTROL_FD PORT_FD``: say ready, take the init message, serve."""
    from multiprocessing.connection import Connection

    args = sys.argv[1:] if argv is None else argv
    data_conn, ctl_conn, fd = Connection(int(args[0])), Connection(int(args[1])), int(args[2])
    try:
        ctl_conn.send(("ready",))
        msg = ctl_conn.recv()
    except (EOFError, OSError):
        return 0
    if msg[0] != "init":
        return 2
    with contextlib.suppress(KeyboardInterrupt):
        serve(msg[1], msg[2], data_conn, ctl_conn, fd, msg[3], msg[4])
    with contextlib.suppress(OSError):
        data_conn.close()
        ctl_conn.close()
        os.close(fd)
    return 0


if __name__ == "__main__":
    # run the importable module's main, so that pickled Blocks name drivers.serial.reader
    from drivers.serial.reader import main as _main

    sys.exit(_main())
