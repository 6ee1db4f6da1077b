"""The MAVLink driver's link thread and its requests (drivers/mavlink/driver.py).

The link thread reads bytes in bulk, parses them, routes PARAM_VALUE / STATUSTEXT /
COMMAND_ACK / AUTOPILOT_VERSION to the caller waiting for them (:class:`_Waiter`),
queues IMU messages while streaming, watches for silence (a vehicle sends HEARTBEAT
at 1 Hz), reconnects, and over ``udpin`` follows the vehicle's address. Requests:
COMMAND_LONG with retries and MAV_CMD_REQUEST_MESSAGE.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable, Iterator
from typing import Any

from pymavlink.dialects.v20 import all as dialect

from drivers.errors import DeviceDisconnected, DriverError
from drivers.mavlink import params as P
from drivers.mavlink.stream import IMU_TYPES, FrameParser

MAV = dialect
AUTOPILOTS = {MAV.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", MAV.MAV_AUTOPILOT_PX4: "px4"}
PENDING_MAX = 20000  # messages kept per source before the source is chosen
REBOOT_SILENCE_S = 1.5  # after a reboot command: this long without a byte = it went down
FOREIGN_MAX = 16  # udpin: other senders whose partial frames are kept apart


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


class ConnectionMixin:
    """The link thread, its silence watch and reconnects; commands and waiting for replies."""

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
                    self._expect_drop.is_set()
                    and self._last_rx
                    and now - self._last_rx > REBOOT_SILENCE_S
                ):
                    raise DeviceDisconnected("silent after the reboot command")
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
                if self._expect_drop.is_set():
                    self._dropped.set()  # the reboot took the link down, as it should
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
        streaming = self._streaming
        pending, candidates, sources = self._pending, self._candidates, self._sources
        for m in msgs:
            t = m._type
            if t in IMU_TYPES:
                if not streaming:
                    continue
                self._seen_imu_types.add(t)
                inst = self._imu_instance(m, t)
                wanted = candidates.get(inst)
                if wanted is None or t not in wanted:
                    continue
                chosen = sources.get(inst)
                if chosen is not None and t != chosen:
                    continue
                key = (t, inst)
                bucket = pending.get(key)
                if bucket is None:
                    bucket = pending[key] = []
                    if not self._pending_since:
                        self._pending_since = time.monotonic()
                if len(bucket) < PENDING_MAX:
                    bucket.append(m)
                elif chosen is not None:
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

    def _status_since(self, mark: int, wait: float) -> str:
        deadline = time.monotonic() + wait
        while True:
            texts = [text for seq, _, text in list(self._statustexts) if seq > mark]
            if texts or time.monotonic() >= deadline:
                return "; ".join(texts)
            time.sleep(0.01)

    def statustexts(self) -> list[str]:
        """Recent STATUSTEXT messages, oldest first."""
        return [text for _, _, text in list(self._statustexts)]
