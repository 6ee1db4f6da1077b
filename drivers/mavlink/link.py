"""A byte pipe to a vehicle, opened from a pymavlink connection string.

pymavlink's ``mavlink_connection`` opens the link (tcp:, serial paths with a
baud rate, …); this module only moves bytes through it in bulk — our own parser
(:mod:`drivers.mavlink.stream`) does the decoding. TCP and serial are read
directly (select + ``recv``/``read(in_waiting)``) so that a closed peer is told
apart from "no data yet", which pymavlink's ``recv`` does not.

UDP (``udpin:HOST:PORT`` / ``udp:HOST:PORT``: the station listens and the
vehicle sends to it; ``udpout:HOST:PORT``: the station sends to a vehicle
listening there) uses a socket of its own, with pymavlink's strings:

* ``udpin`` binds *without* SO_REUSEADDR (pymavlink sets it, and on Linux two
  ground stations may then bind one UDP port and silently split the vehicle's
  datagrams between them); a port in use is a clear :class:`DeviceNotFound`.
* ``udpin`` knows where to send only once the vehicle has sent: until then
  :meth:`Link.write` drops what it is given (``unsent`` counts it). The driver
  names the peer (:attr:`Link.peer`) from the datagrams that carry the
  vehicle's own messages, so requests go to the vehicle's address only — not
  to every address that ever sent something, as pymavlink's ``udpin`` does.
* Datagrams are drained in bulk (:meth:`Link.read_datagrams`) into a large
  receive buffer, each with its sender's address.
* UDP has no connection: nothing tells a lost vehicle from a quiet one except
  silence, which the driver watches (its ``link_timeout``).
"""

from __future__ import annotations

import contextlib
import errno
import io
import select
import socket
import time
from typing import Any

from pymavlink import mavutil

from drivers.errors import DeviceDisconnected, DeviceNotFound

CHUNK = 65536
TCP_CONNECT_S = 3.0  # s to wait for a TCP connection to be accepted
UDP_MAX = 65535
UDP_RCVBUF = 4 * 1024 * 1024  # asked for; the kernel caps it (net.core.rmem_max)
UDP_DRAIN_MAX = 4096  # datagrams taken in one read (the rest waits for the next)
UDP_SCHEMES = {"udpin": "in", "udp": "in", "udpout": "out"}

Address = tuple[str, int]


def udp_mode(url: str) -> str | None:
    """``"in"`` (station listens), ``"out"`` (station sends first) or None (not UDP)."""
    return UDP_SCHEMES.get(url.split(":", 1)[0])


class Link:
    """Bytes in and out of one connection. ``read`` blocks up to ``timeout`` s."""

    def __init__(self, url: str, baud: int = 115200) -> None:
        self.url = url
        self.baud = baud
        self.conn: Any = None
        self._sock: socket.socket | None = None
        self._serial: Any = None
        self._udp: socket.socket | None = None
        self.udp = udp_mode(url)
        #: UDP: where datagrams are sent (udpout: the given address; udpin: the vehicle's, once heard)
        self.peer: Address | None = None
        #: UDP: the address bound locally (udpin: HOST:PORT of the string)
        self.local: Address | None = None
        self.unsent = 0  # UDP writes dropped because no peer was known yet

    @property
    def datagram(self) -> bool:
        return self.udp is not None

    def open(self) -> None:
        if self.udp is not None:
            self._open_udp()
            return
        if self.url.startswith("tcp:"):
            self._open_tcp()
            return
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

    # ---------------------------------------------------------------- TCP
    def _open_tcp(self) -> None:
        """Connect with a bounded wait (pymavlink's connect has none: a peer whose
        listen backlog is full — a vehicle rebooting — would block for minutes)."""
        host, sep, port = self.url[4:].rpartition(":")
        if not sep or not port.isdigit():
            raise DeviceNotFound(
                f"{self.url!r} is not a TCP address", hint="e.g. mavlink:tcp:127.0.0.1:5760"
            )
        try:
            sock = socket.create_connection((host, int(port)), timeout=TCP_CONNECT_S)
        except OSError as exc:
            raise DeviceNotFound(
                f"cannot open MAVLink connection {self.url!r}: {exc.strerror or exc}",
                hint="is the vehicle (or `station simulate mavlink`) running, and the "
                "address/port right?",
            ) from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock
        self.conn = sock

    # ---------------------------------------------------------------- UDP
    def _udp_address(self) -> Address:
        rest = self.url.split(":", 1)[1]
        host, sep, port = rest.rpartition(":")
        try:
            number = int(port)
        except ValueError:
            number = -1
        if not sep or not host or not 0 <= number <= 65535:
            raise DeviceNotFound(
                f"{self.url!r} is not a UDP address",
                hint="UDP connection strings are udpin:HOST:PORT or udpout:HOST:PORT, "
                "e.g. udpin:127.0.0.1:14550",
            )
        try:
            return socket.gethostbyname(host), number
        except OSError as exc:
            raise DeviceNotFound(f"cannot resolve {host!r} in {self.url!r}: {exc}") from None

    def _open_udp(self) -> None:
        address = self._udp_address()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF)
            if self.udp == "in":
                try:
                    sock.bind(address)
                except OSError as exc:
                    if exc.errno == errno.EADDRINUSE:
                        raise DeviceNotFound(
                            f"UDP port {address[1]} on {address[0]} is already in use",
                            hint="another ground station (QGroundControl, MAVProxy, a second "
                            "station) listens there: close it, or have the vehicle send to "
                            "another port and use that one",
                        ) from None
                    raise DeviceNotFound(
                        f"cannot listen on UDP {address[0]}:{address[1]}: {exc.strerror or exc}",
                        hint="udpin takes an address of this computer (127.0.0.1, 0.0.0.0 or "
                        "one of its interfaces) and a free port",
                    ) from None
                self.local = sock.getsockname()
                self.peer = None
            else:
                self.peer = address
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._udp = sock

    def read_datagrams(self, timeout: float) -> list[tuple[bytes, Address]]:
        """UDP: the datagrams that arrived within ``timeout`` s, each with its sender."""
        sock = self._udp
        if sock is None:
            data = self.read(timeout)
            return [(data, self.peer or ("", 0))] if data else []
        out: list[tuple[bytes, Address]] = []
        try:
            ready, _, _ = select.select([sock], [], [], timeout)
            if not ready:
                return out
            recv = sock.recvfrom
            for _ in range(UDP_DRAIN_MAX):
                try:
                    out.append(recv(UDP_MAX))
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:
                    # an ICMP "port unreachable" for an earlier send: nothing listens there
                    # (yet); silence, not an error, is what tells a lost UDP vehicle
                    continue
        except (OSError, ValueError) as exc:
            if sock is not self._udp:  # closed under us
                return out
            raise DeviceDisconnected(f"UDP socket of {self.url} failed: {exc}") from None
        return out

    # ---------------------------------------------------------------- bytes
    def read(self, timeout: float) -> bytes:
        """Whatever arrived within ``timeout`` s (possibly b""). Raises DeviceDisconnected."""
        if self._udp is not None:
            return b"".join(data for data, _ in self.read_datagrams(timeout))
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
        if self.conn is None and self._udp is None:
            raise DeviceDisconnected(f"the link to {self.url} is closed")
        try:
            if self._udp is not None:
                peer = self.peer
                if peer is None:
                    self.unsent += 1  # udpin: the vehicle has not said where it is yet
                    return
                try:
                    self._udp.sendto(data, peer)
                except (BlockingIOError, ConnectionRefusedError):
                    self.unsent += 1  # a lost datagram, like any other on UDP
            elif self._sock is not None:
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
        udp, self._udp = self._udp, None
        self._sock = self._serial = None
        if udp is not None:
            with contextlib.suppress(OSError):
                udp.close()
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()
