"""A byte pipe to a vehicle, opened from a pymavlink connection string.

pymavlink's ``mavlink_connection`` opens the link (tcp:, udpin:, udpout:,
serial paths with a baud rate, …); this module only moves bytes through it in
bulk — our own parser (:mod:`drivers.mavlink.stream`) does the decoding. TCP
and serial are read directly (select + ``recv``/``read(in_waiting)``) so that a
closed peer is told apart from "no data yet", which pymavlink's ``recv`` does not.
"""

from __future__ import annotations

import contextlib
import io
import select
import socket
import time
from typing import Any

from pymavlink import mavutil

from drivers.errors import DeviceDisconnected, DeviceNotFound

CHUNK = 65536


class Link:
    """Bytes in and out of one connection. ``read`` blocks up to ``timeout`` s."""

    def __init__(self, url: str, baud: int = 115200) -> None:
        self.url = url
        self.baud = baud
        self.conn: Any = None
        self._sock: socket.socket | None = None
        self._serial: Any = None

    def open(self) -> None:
        try:
            # pymavlink prints retry chatter; one attempt, quietly
            with contextlib.redirect_stdout(io.StringIO()):
                self.conn = mavutil.mavlink_connection(
                    self.url, baud=self.baud, retries=0, autoreconnect=False, source_system=255
                )
        except (OSError, ValueError) as exc:
            raise DeviceNotFound(
                f"cannot open MAVLink connection {self.url!r}: {exc}",
                hint="is the vehicle (or `station simulate mavlink`) running, and the "
                "address/port or serial path right?",
            ) from None
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket) and port.type == socket.SOCK_STREAM:
            self._sock = port
        elif port is not None and hasattr(port, "in_waiting"):
            self._serial = port
            port.timeout = 0.05

    def read(self, timeout: float) -> bytes:
        """Whatever arrived within ``timeout`` s (possibly b""). Raises DeviceDisconnected."""
        if self._sock is not None:
            try:
                ready, _, _ = select.select([self._sock], [], [], timeout)
                if not ready:
                    return b""
                data = self._sock.recv(CHUNK)
            except (BlockingIOError, InterruptedError):
                return b""
            except (OSError, ValueError) as exc:
                raise DeviceDisconnected(f"connection to {self.url} lost: {exc}") from None
            if not data:
                raise DeviceDisconnected(
                    f"the vehicle at {self.url} closed the connection",
                    hint="check the cable/network; add reconnect=1 to the device string "
                    "to reconnect by itself",
                )
            return data
        if self._serial is not None:
            try:
                waiting = self._serial.in_waiting
                return self._serial.read(waiting or 1)
            except Exception as exc:  # pyserial raises SerialException/OSError on unplug
                raise DeviceDisconnected(f"serial port {self.url} lost: {exc}") from None
        data = self.conn.recv(CHUNK) if self.conn is not None else b""
        if not data:
            time.sleep(min(timeout, 0.005))
        return bytes(data or b"")

    def write(self, data: bytes) -> None:
        try:
            if self._sock is not None:
                view = memoryview(data)
                while view:
                    _, ready, _ = select.select([], [self._sock], [], 1.0)
                    if not ready:
                        raise DeviceDisconnected(f"cannot send to {self.url}: link stalled")
                    sent = self._sock.send(view)
                    view = view[sent:]
            elif self._serial is not None:
                self._serial.write(data)
            else:
                self.conn.write(data)
        except DeviceDisconnected:
            raise
        except (OSError, ValueError) as exc:
            raise DeviceDisconnected(f"cannot send to {self.url}: {exc}") from None

    def close(self) -> None:
        conn, self.conn = self.conn, None
        self._sock = self._serial = None
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()
