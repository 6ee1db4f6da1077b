"""The simulated vehicle's transports (drivers/simulated/mavlink_vehicle.py): TCP (one
client at a time) and UDP (sending, listening or both), its run loops, and the routing
of requests to the parameter table and the firmware."""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from typing import Any, Self

from pymavlink.dialects.v20 import all as mav

TICK_S = 0.004  # wall seconds between stream ticks


class VehicleLinkMixin:
    """TCP / UDP: start, stop, serve clients, route their requests."""

    @property
    def port(self) -> int:
        """The vehicle's own port (TCP: listening; UDP: bound, and the source of its datagrams)."""
        assert self._bound_port is not None, "start() the vehicle first"
        return self._bound_port

    @property
    def url(self) -> str:
        """The station's pymavlink connection string for this vehicle."""
        if self.transport == "tcp":
            return f"tcp:{self.host}:{self.port}"
        if self.udp_out is not None:
            return f"udpin:{self.udp_out[0]}:{self.udp_out[1]}"  # the station listens there
        return f"udpout:{self.host}:{self.port}"  # the station sends to the vehicle first

    @property
    def listen_url(self) -> str | None:
        """UDP listening as well as sending: the string of a station that sends first."""
        if self.transport == "udp" and self.udp_listen:
            return f"udpout:{self.host}:{self.port}"
        return None

    def device_string(self, **options: Any) -> str:
        query = "&".join(f"{k}={v}" for k, v in options.items())
        return f"mavlink:{self.url}" + (f"?{query}" if query else "")

    def start(self) -> Self:
        if self.transport == "udp":
            return self._start_udp()
        self._listen()
        self.device.reset_clock()
        self._thread = threading.Thread(target=self._run, name="sim-mavlink", daemon=True)
        self._thread.start()
        return self

    def _listen(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, self._bound_port or self._want_port))
        server.listen(1)
        self._bound_port = server.getsockname()[1]
        server.settimeout(0.1)
        self._server = server

    def _start_udp(self) -> Self:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # listening: the given port (0 = any free); only sending: any free port
            sock.bind((self.host, self._want_port if self.udp_listen else 0))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._udp = sock
        self._bound_port = sock.getsockname()[1]
        self.device.reset_clock()
        self._thread = threading.Thread(target=self._run_udp, name="sim-mavlink-udp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        for sock in (self._client, self._server, self._udp):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------- loop
    def _run(self) -> None:
        while not self._stop.is_set():
            if self._reboot_step(time.monotonic()):
                # rebooting: the port is closed (a connection attempt is refused)
                if self._server is not None:
                    with contextlib.suppress(OSError):
                        self._server.close()
                    self._server = None
                self._tick(None)
                time.sleep(TICK_S)
                continue
            if self._server is None:
                try:
                    self._listen()  # back from a reboot: the same port again
                except OSError:
                    time.sleep(0.1)
                    continue
            try:
                client, _ = self._server.accept()  # type: ignore[union-attr]
            except TimeoutError:
                self._tick(None)  # the device clock runs on without a client
                continue
            except OSError:
                return
            self.clients += 1
            self._client = client
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._unplug_now.clear()
            try:
                self._serve(client)
            except OSError:
                pass  # the client went away
            finally:
                with contextlib.suppress(OSError):
                    client.close()
                self._client = None

    def _serve(self, client: socket.socket) -> None:
        cfg = self.config
        connected = time.monotonic()
        next_hb = connected
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        while not self._stop.is_set():
            now = time.monotonic()
            if self._unplug_now.is_set() or (
                cfg.unplug_after_s is not None and now - connected >= cfg.unplug_after_s
            ):
                return
            if self._reboot_step(now):
                return  # the reboot drops the connection
            out: list[bytes] = []
            silent = self._silent.is_set()  # hung: nothing out, what arrives is lost
            if now >= next_hb:
                next_hb = now + 1.0
                if not silent:
                    out.append(self._pack(self._heartbeat()))
                    out.append(self._pack(self._sys_status()))
            ready, _, _ = select.select([client], [], [], TICK_S)
            if ready:
                data = client.recv(65536)
                if not data:
                    return
                for msg in [] if silent else self._rx.parse_buffer(data) or []:
                    out.extend(self._handle(msg))
            out.extend(self._tick(None if silent else client))
            if out:
                client.sendall(b"".join(out))

    # -------------------------------------------------------------------- UDP
    def _run_udp(self) -> None:
        cfg, sock = self.config, self._udp
        assert sock is not None
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        next_hb = time.monotonic()
        first_sent: float | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            if (
                cfg.unplug_after_s is not None
                and first_sent is not None
                and now - first_sent >= cfg.unplug_after_s
                and not self._unplug_now.is_set()
            ):
                self.unplug()  # once; resume() lets it speak again
            silent = self._silent.is_set() or self._reboot_step(now)
            dests = self._udp_destinations()
            if now >= next_hb:
                next_hb = now + 1.0
                if dests and not silent:
                    self._udp_send(
                        [self._pack(self._heartbeat()), self._pack(self._sys_status())], dests
                    )
            try:
                ready, _, _ = select.select([sock], [], [], TICK_S)
            except (OSError, ValueError):
                return
            if ready:
                for data, addr in self._udp_drain(sock):
                    if silent:
                        continue  # unplugged: what arrives is lost
                    if addr not in self.udp_peers:
                        self.udp_peers.add(addr)
                        self.clients += 1
                    if self.udp_listen:
                        self._udp_client = addr  # streams follow the station that spoke last
                    replies: list[bytes] = []
                    for msg in self._rx.parse_buffer(data) or []:
                        replies.extend(self._handle(msg))
                    if replies:
                        self._udp_send(replies, [addr])  # to the sender, not to everyone
                dests = self._udp_destinations()
            stream = self._tick(bool(dests) and not silent)
            if stream:
                self._udp_send(stream, dests)
                if first_sent is None:
                    first_sent = now

    def _udp_destinations(self) -> list[tuple[str, int]]:
        dests = [self.udp_out] if self.udp_out is not None else []
        if self._udp_client is not None and self._udp_client not in dests:
            dests.append(self._udp_client)
        return dests

    @staticmethod
    def _udp_drain(sock: socket.socket) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while True:
            try:
                out.append(sock.recvfrom(65535))
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # ICMP for an earlier datagram to a station not listening (yet)
            except OSError:
                return out

    def _udp_send(self, frames: list[bytes], dests: list[tuple[str, int]]) -> None:
        sock, limit = self._udp, self.config.udp_pack
        if sock is None:
            return
        if limit > 0:
            datagrams, cur, size = [], [], 0
            for f in frames:
                if cur and size + len(f) > limit:
                    datagrams.append(b"".join(cur))
                    cur, size = [], 0
                cur.append(f)
                size += len(f)
            if cur:
                datagrams.append(b"".join(cur))
        else:
            datagrams = frames
        for addr in dests:
            for d in datagrams:
                try:
                    sock.sendto(d, addr)
                    self.udp_datagrams_sent += 1
                except OSError:
                    self.udp_send_errors += 1  # lost, as a datagram may be

    # --------------------------------------------------------------- requests
    def _handle(self, msg: Any) -> list[bytes]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index >= 0 and not name:
                if msg.param_index < len(self._names):
                    return [self._param_value(self._names[msg.param_index])]
                return []
            return [self._param_value(name)] if name in self.params else []
        if kind == "PARAM_REQUEST_LIST":
            keep = self.rng.random(len(self._names)) >= self.config.list_drop
            return [self._param_value(n) for n, k in zip(self._names, keep, strict=True) if k]
        if kind == "PARAM_SET":
            return self._param_set(msg)
        if kind == "COMMAND_LONG":
            return self._command(msg)
        return []
