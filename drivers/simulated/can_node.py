"""A simulated CAN IMU node on a python-can bus, wrapping a :class:`SimulatedDevice`.

Two protocols:

* ``dronecan``: NodeStatus at ``status_hz`` (1 Hz default), GetNodeInfo (name,
  16-byte unique id from the seed, software version), RawIMU at the rate
  asked (``imu.rate_hz``; the device's base rate divided by an integer, the
  integrals are true means over the sub-samples), param GetSet (by name or
  index; a refused param keeps its value, an out-of-range value is clamped;
  the answer is always the stored value; an unknown name gets an empty
  answer), ExecuteOpcode SAVE/ERASE. Runs ``dronecan``'s Node over
  :class:`drivers.can.dronecan_adapter.PythonCanAdapter`; RawIMU is encoded
  by the lean codec of :mod:`drivers.can.wire`.
* ``dbc``: the custom IMU of ``configs/can/imu.dbc`` + ``imu.toml`` — three
  sample frames per sample and PARAM_REQ → PARAM_ACK with a status
  (ok / unknown / refused / clamped / save_failed).

Streamed values are corrected with the node's current calibration params
(:mod:`drivers.can.convention`), like a real node's output. Temperature: the
DBC IMU sends it in its TEMP signal; the DroneCAN node (RawIMU has none) broadcasts
``uavcan.equipment.device.Temperature`` (id 1110, kelvin, ``device_id`` = its node id)
at ``temp_hz`` (10 Hz). It is constant (25 °C) or, with ``thermal=ramp|selfheat``,
follows :mod:`drivers.simulated.thermal` (the offsets too), as ``sim:?thermal=``. :meth:`unplug`
stops answering and shuts the node's bus (the node goes silent: the station
sees its NodeStatus stop), :meth:`replug` puts it back (power-cycled or not,
or as another node with another unique id); :attr:`ignore` names params whose
requests get no answer (a timeout), :attr:`refuse` params that are locked.
The virtual interface connects buses of one process only.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import dronecan
import numpy as np
from dronecan import uavcan

from drivers.can import wire
from drivers.can.convention import CanImuConvention
from drivers.can.dronecan_adapter import PythonCanAdapter
from drivers.device_string import DeviceSpec
from drivers.simulated.device import SimulatedDevice
from drivers.simulated.thermal import ThermalModel

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MAP = REPO / "configs" / "can" / "imu.toml"
FIRMWARE = (1, 4, 0x5A1C0DE)  # major, minor, vcs commit of the simulated firmware

#: the factory calibration the node starts with (so un-applying it is visible)
FACTORY = {
    "imu.acc.off_x": 0.05,
    "imu.acc.off_y": -0.03,
    "imu.acc.off_z": 0.02,
    "imu.acc.m_xx": 1.01,
    "imu.acc.m_yy": 0.99,
    "imu.acc.m_zz": 1.005,
    "imu.acc.m_xy": 0.002,
    "imu.gyr.off_x": 0.002,
    "imu.gyr.off_y": -0.001,
    "imu.gyr.off_z": 0.0015,
    "imu.gyr.m_xx": 1.002,
}


_SHARED: dict[tuple[str, str, int], SimulatedCanNode] = {}
_SHARED_LOCK = threading.Lock()


@dataclass
class NodeParam:
    value: float
    default: float
    lo: float | None = None
    hi: float | None = None
    integer: bool = False


class _QuietAdapter(PythonCanAdapter):
    """Drops the frames of one service response (a param the node ignores)."""

    def __init__(self, bus: Any) -> None:
        super().__init__(bus)
        self.drop_response = False

    def send_frame(self, frame: Any) -> None:
        if self.drop_response and frame.id & 0x80 and not frame.id & 0x8000:
            if frame.data and frame.data[-1] & 0x40:  # last frame of that response
                self.drop_response = False
            return
        super().send_frame(frame)


class SimulatedCanNode:
    """See the module docstring. Start with :meth:`start`, end with :meth:`stop`."""

    MAX_BATCH = 64  # base-rate samples taken from the device per loop

    def __init__(
        self,
        device: SimulatedDevice,
        *,
        interface: str = "virtual",
        channel: str = "0",
        bus: can.BusABC | None = None,
        protocol: str = "dronecan",
        node_id: int = 42,
        rate_hz: float | None = None,
        status_hz: float = 1.0,
        refuse: tuple[str, ...] | list[str] = (),
        ignore: tuple[str, ...] | list[str] = (),
        mapping: Any = None,
        name: str = "org.station.sim_imu",
        seed: int = 0,
        fail_save: bool = False,
        thermal: dict[str, str] | None = None,
        temp_hz: float = 10.0,
    ) -> None:
        if protocol not in ("dronecan", "dbc"):
            raise ValueError(f"protocol must be dronecan or dbc, not {protocol!r}")
        self.device = device
        self.interface, self.channel = interface, channel
        self._bus = bus
        self._own_bus = bus is None
        self.protocol = protocol
        self.node_id = int(node_id)
        self.status_hz = float(status_hz)
        self.refuse = set(refuse)
        self.ignore = set(ignore)
        self.mute = False  # answer no request at all
        self.fail_save = fail_save
        self.name = name
        self.unique_id = hashlib.sha256(f"sim-can-{seed}".encode()).digest()[:16]
        self.serial = int.from_bytes(self.unique_id[:3], "big")  # < 2^24: exact in float32
        self.saves = 0
        self.requests = 0
        self.bad_frames = 0
        self.base_rate = float(device.rate_hz)
        self.params = self._initial_params(rate_hz or self.base_rate)
        self.saved = {k: p.value for k, p in self.params.items()}
        self._conv = CanImuConvention()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tid = 0
        self._counter = 0
        self._leftover: dict[str, np.ndarray] | None = None
        self.sent_samples = 0
        self.last_timestamp_us = -1  # of the last sample sent
        self._ts_offset_us = 0  # device clock at the last reboot
        #: the unit whose clock ``_ts_offset_us`` is, and the clocks of units pulled for
        #: another (one node object plays several units: each keeps its own clock)
        self._clock_unit = self.unique_id
        self._unit_clocks: dict[bytes, int] = {}
        self._node: Any = None
        self.skip = 0  # publish nothing for this many samples (a gap: ids and clock still advance)
        self.error: BaseException | None = None
        #: temperature profile and the offsets that follow it (None: constant board temp)
        self.thermal = ThermalModel.from_options(thermal or {}, seed)
        self.temp_hz = float(temp_hz)
        self._temp_tid = 0
        self._next_temp_t = 0.0  # device time of the next Temperature broadcast
        self.temps_sent = 0
        #: pulled by :meth:`unplug` and not yet put back (a shared node stays this node)
        self.unplugged = False
        self.replugs = 0
        self._continue_clock = False  # the next start keeps the device clock running
        if protocol == "dbc":
            from drivers.can.dbc import DbcMapping

            self.mapping = (
                mapping
                if isinstance(mapping, DbcMapping)
                else DbcMapping.load(mapping or DEFAULT_MAP)
            )
        else:
            self.mapping = None

    # ---------------------------------------------------------------- params
    def _initial_params(self, rate_hz: float) -> dict[str, NodeParam]:
        conv = CanImuConvention()
        limits = conv.limits()
        params = {}
        for name, default in conv.defaults().items():
            lo, hi = limits[name]
            params[name] = NodeParam(FACTORY.get(name, default), default, lo, hi)
        params["imu.rate_hz"] = NodeParam(self.base_rate, self.base_rate, 1.0, self.base_rate)
        params["dev.serial"] = NodeParam(float(self.serial), float(self.serial), integer=True)
        params["dev.firmware"] = NodeParam(FIRMWARE[0] + FIRMWARE[1] / 10, 0.0)
        params["imu.rate_hz"].value = self._rate_for(rate_hz)
        return params

    def _rate_for(self, asked: float) -> float:
        k = max(1, round(self.base_rate / max(float(asked), 1e-9)))
        return self.base_rate / k

    def set_value(self, name: str, value: float) -> tuple[float, str]:
        """Apply a write as the firmware would; returns (stored value, status)."""
        with self._lock:
            p = self.params[name]
            if name in self.refuse or name.startswith("dev."):
                return p.value, "refused"
            v = float(np.float32(value))
            clamped = v
            if p.lo is not None:
                clamped = max(clamped, p.lo)
            if p.hi is not None:
                clamped = min(clamped, p.hi)
            if name == "imu.rate_hz":
                clamped = self._rate_for(clamped)
            if p.integer:
                clamped = float(round(clamped))
            p.value = float(np.float32(clamped))
            return p.value, "ok" if np.float32(clamped) == np.float32(v) else "clamped"

    def save(self) -> bool:
        with self._lock:
            if self.fail_save:
                return False
            self.saved = {k: p.value for k, p in self.params.items()}
            self.saves += 1
            return True

    def reboot(self) -> None:
        """A power cycle: saved params come back, the clock, uptime and counters restart."""
        with self._lock:
            for name, p in self.params.items():
                p.value = self.saved.get(name, p.default)
            self._ts_offset_us = round(self.device.imu.time * 1e6)
            self._tid = 0
            self._counter = 0
            if self._node is not None:
                self._node.start_time_monotonic = time.monotonic()

    def reboot_values(self) -> dict[str, float]:
        """What the node would hold after a power cycle (the saved values)."""
        return dict(self.saved)

    # -------------------------------------------------------------- lifecycle
    @classmethod
    def shared(cls, spec: DeviceSpec) -> SimulatedCanNode:
        """The running node for this device string's bus and node id, started on first use.

        It stays "plugged in" for the life of the process, so a driver that is
        closed and opened again (one session after another in ``station serve``)
        finds the parameters it wrote, like a real device on the bench.
        """
        key = (
            spec.target,
            spec.opt("protocol") or ("dbc" if spec.opt("dbc") else "dronecan"),
            spec.opt_int("node", 42),
        )
        with _SHARED_LOCK:
            node = _SHARED.get(key)
            # an unplugged node is waited for, not replaced (it comes back by replug())
            if node is None or not (node.running or node.unplugged):
                node = cls.from_spec(spec)
                node.start()
                _SHARED[key] = node
            return node

    @staticmethod
    def stop_shared() -> None:
        """Stop every node started by :meth:`shared`."""
        with _SHARED_LOCK:
            nodes = list(_SHARED.values())
            _SHARED.clear()
        for node in nodes:
            node.stop()

    @classmethod
    def from_spec(cls, spec: DeviceSpec) -> SimulatedCanNode:
        """Build from a ``can:virtual:CH?...&simulate=1`` device string (seed, rate, speed)."""
        interface, _, channel = spec.target.partition(":")
        protocol = spec.opt("protocol") or ("dbc" if spec.opt("dbc") else "dronecan")
        device = SimulatedDevice(
            seed=spec.opt_int("seed", 0),
            rate_hz=spec.opt_float("rate", 200.0),
            speed=spec.opt_float("speed", 1.0),
        )
        thermal = {k: v for k, v in spec.options.items() if k.startswith("thermal")}
        mapping = None
        if protocol == "dbc":
            from drivers.can.dbc import DbcMapping

            mapping = DbcMapping.load(spec.opt("map") or DEFAULT_MAP, spec.opt("dbc"))
        return cls(
            device,
            interface=interface,
            channel=channel,
            protocol=protocol,
            node_id=spec.opt_int("node", 42) or 42,
            status_hz=spec.opt_float("status_hz", 1.0),
            mapping=mapping,
            seed=spec.opt_int("seed", 0),
            thermal=thermal or None,
            temp_hz=spec.opt_float("temp_hz", 10.0),
        )

    def start(self) -> None:
        if self._bus is None:
            self._bus = can.Bus(
                interface=self.interface, channel=self.channel, receive_own_messages=False
            )
        self._stop.clear()
        target = self._run_dronecan if self.protocol == "dronecan" else self._run_dbc
        self._thread = threading.Thread(
            target=self._guard, args=(target,), name="sim-can-node", daemon=True
        )
        self._thread.start()

    def _guard(self, target: Any) -> None:
        try:
            target()
        except Exception as exc:  # the bus went away under us, or a bug: kept for the caller
            if not self._stop.is_set():
                self.error = exc

    def stop(self) -> None:
        """Stop answering and streaming, and shut the node's bus."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        if self._bus is not None and self._own_bus:
            with contextlib.suppress(Exception):
                self._bus.shutdown()
            self._bus = None

    def unplug(self) -> None:
        """A pulled connector: the node falls silent (no NodeStatus, no samples, no answers)
        until :meth:`replug`."""
        self.stop()
        self.unplugged = True

    def replug(self, *, power_cycle: bool = True, unique_seed: int | None = None) -> None:
        """Put the node back on the bus after :meth:`unplug`. ``power_cycle``: it was
        powered by the connector, so it restarts (saved params back, its clock and uptime
        from 0); else its clock ran on meanwhile (the samples of the gap are never sent).
        ``unique_seed``: another unit with the same node id is plugged in (another unique
        id and serial, and its own clock: a unit plugged back keeps the clock it had)."""
        if not self.unplugged:
            self.unplug()
        if unique_seed is not None:
            self._set_identity(unique_seed)
        self._take_unit_clock()
        if power_cycle:
            self.reboot()
            self._continue_clock = False
        else:
            self._continue_clock = True
        self._leftover = None  # a sample being averaged when the connector went is lost
        self.replugs += 1
        self.unplugged = False
        self.start()

    def _set_identity(self, seed: int) -> None:
        """Become another unit: its unique id (DroneCAN) and its serial parameter (what a
        DBC IMU is told apart by), current and saved, so a power cycle keeps it."""
        self.unique_id = hashlib.sha256(f"sim-can-{seed}".encode()).digest()[:16]
        self.serial = int.from_bytes(self.unique_id[:3], "big")  # < 2^24: exact in float32
        with self._lock:
            p = self.params["dev.serial"]
            p.value = p.default = float(self.serial)
            self.saved["dev.serial"] = float(self.serial)

    def _take_unit_clock(self) -> None:
        """The unit plugged in brings its own clock: another unit's power cycle (a refused
        unit plugged in meanwhile) did not restart it. The clock of the unit pulled is put
        away for its return; a unit never seen before takes the clock as it is."""
        if self.unique_id == self._clock_unit:
            return
        with self._lock:
            self._unit_clocks[self._clock_unit] = self._ts_offset_us
            self._ts_offset_us = self._unit_clocks.pop(self.unique_id, self._ts_offset_us)
            self._clock_unit = self.unique_id

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _pace_device(self) -> None:
        """At a stream start: pace the device from now, or (plugged back without a power
        cycle) let its clock have run on: what it sampled while unplugged is lost."""
        if self._continue_clock:
            self._continue_clock = False
            self.device.due_samples()
        else:
            self.device.reset_clock()

    # ------------------------------------------------------------- sampling
    def _due(self) -> dict[str, np.ndarray] | None:
        """Samples due now, averaged over the decimation factor (None if none complete)."""
        # bounded per loop so that requests are answered in time even when the
        # device clock runs faster than the bus can carry (the clock then lags)
        s = self.device.due_samples(self.MAX_BATCH)
        if self.thermal is not None and len(s["t"]):  # the raw sensor drifts with temperature
            s["accel"], s["gyro"], s["temp"] = self.thermal.apply(
                s["t"], s["accel"], s["gyro"], -self.device.intrinsics.acc_bias
            )
        if self._leftover is not None:
            s = {
                k: np.concatenate([self._leftover[k], s[k]]) for k in ("t", "accel", "gyro", "temp")
            }
        k = max(1, round(self.base_rate / self.params["imu.rate_hz"].value))
        n = len(s["t"]) // k
        used = n * k
        self._leftover = {key: s[key][used:] for key in ("t", "accel", "gyro", "temp")}
        if n == 0:
            return None
        with self._lock:
            corr = self._conv.correction({name: p.value for name, p in self.params.items()})
        acc = s["accel"][:used].reshape(n, k, 3).mean(axis=1)
        gyr = s["gyro"][:used].reshape(n, k, 3).mean(axis=1)
        acc, gyr = corr.apply(acc, gyr)
        t = s["t"][:used].reshape(n, k)[:, -1]
        temp = s["temp"][:used].reshape(n, k).mean(axis=1)
        return {
            "t": t,
            "accel": acc,
            "gyro": gyr,
            "temp": temp,
            "interval": np.full(n, k / self.base_rate),
        }

    # -------------------------------------------------------------- DroneCAN
    def _run_dronecan(self) -> None:
        bus = self._bus
        adapter = _QuietAdapter(bus)
        self._adapter = adapter
        info = uavcan.protocol.GetNodeInfo.Response()
        info.name = self.name
        info.software_version.major = FIRMWARE[0]
        info.software_version.minor = FIRMWARE[1]
        info.software_version.optional_field_flags = 1
        info.software_version.vcs_commit = FIRMWARE[2]
        info.hardware_version.major = 2
        info.hardware_version.unique_id = list(self.unique_id)
        node = dronecan.node.Node(
            adapter,
            node_id=self.node_id,
            node_status_interval=1.0 / self.status_hz,
            mode=uavcan.protocol.NodeStatus().MODE_OPERATIONAL,
            node_info=info,
        )
        self._node = node
        node.add_handler(uavcan.protocol.param.GetSet, self._on_getset)
        node.add_handler(uavcan.protocol.param.ExecuteOpcode, self._on_opcode)
        self._mute_node_info_when_muted(node)
        node._send_node_status()  # announce at once, then every 1/status_hz
        self._pace_device()
        raw_id = wire.message_id(wire.RAW_IMU_ID, self.node_id)
        while not self._stop.is_set():
            try:
                node.spin(0.002)
            except (can.CanError, OSError):
                raise
            except Exception:  # dronecan raises several types for a broken transfer
                self.bad_frames += 1  # a real node carries on
            due = self._due()
            if due is None:
                continue
            ts = np.rint(due["t"] * 1e6).astype(np.int64) - self._ts_offset_us
            # the temperature first: it holds for the samples after it (as the driver takes it)
            self._send_temperature(float(due["t"][0]), float(due["temp"][0]))
            payloads = wire.encode_raw_imu(ts, due["interval"], due["gyro"], due["accel"])
            for i, payload in enumerate(payloads):
                if self.skip > 0:
                    self.skip -= 1
                    self._tid = (self._tid + 1) & 0x1F
                    continue
                for data in wire.transfer_frames(payload, self._tid, wire.RAW_IMU_BASE_CRC):
                    bus.send(can.Message(arbitration_id=raw_id, data=data, is_extended_id=True))
                self._tid = (self._tid + 1) & 0x1F
                self.sent_samples += 1
                self.last_timestamp_us = int(ts[i])

    def _send_temperature(self, t: float, temp_c: float) -> None:
        """uavcan.equipment.device.Temperature of the sensor at ``temp_hz`` (device time)."""
        if self.temp_hz <= 0 or t < self._next_temp_t:
            return
        self._next_temp_t = t + 1.0 / self.temp_hz
        payload = wire.encode_temperature(self.node_id, temp_c)
        data = payload + bytes([0xC0 | self._temp_tid])
        self._temp_tid = (self._temp_tid + 1) & 0x1F
        msg_id = wire.message_id(wire.TEMPERATURE_ID, self.node_id)
        self._bus.send(can.Message(arbitration_id=msg_id, data=data, is_extended_id=True))
        self.temps_sent += 1

    def _mute_node_info_when_muted(self, node: Any) -> None:
        """Mute GetNodeInfo too when :attr:`mute` is set (the node's built-in handler)."""
        handlers = node._handler_dispatcher._handlers
        for i, (dtype, call, sniff) in enumerate(handlers):
            if dtype == uavcan.protocol.GetNodeInfo:

                def muted(transfer: Any, _call: Any = call) -> None:
                    if self.mute:
                        self._adapter.drop_response = True
                    _call(transfer)

                handlers[i] = (dtype, muted, sniff)

    def _on_getset(self, event: Any) -> Any:
        self.requests += 1
        req = event.request
        resp = uavcan.protocol.param.GetSet.Response()
        name = req.name.decode()
        if not name:
            names = list(self.params)
            if req.index >= len(names):
                return resp  # past the end: empty answer
            name = names[req.index]
        if self.mute or name in self.ignore:
            self._adapter.drop_response = True
            return resp
        p = self.params.get(name)
        if p is None:
            return resp  # unknown: empty answer
        field = dronecan.get_active_union_field(req.value)
        if field == "real_value":
            self.set_value(name, req.value.real_value)
        elif field == "integer_value":
            self.set_value(name, req.value.integer_value)
        resp.name = name
        if p.integer:
            resp.value = uavcan.protocol.param.Value(integer_value=int(p.value))
            resp.default_value = uavcan.protocol.param.Value(integer_value=int(p.default))
        else:
            resp.value = uavcan.protocol.param.Value(real_value=p.value)
            resp.default_value = uavcan.protocol.param.Value(real_value=p.default)
            if p.lo is not None:
                resp.min_value = uavcan.protocol.param.NumericValue(real_value=p.lo)
            if p.hi is not None:
                resp.max_value = uavcan.protocol.param.NumericValue(real_value=p.hi)
        return resp

    def _on_opcode(self, event: Any) -> Any:
        resp = uavcan.protocol.param.ExecuteOpcode.Response()
        if self.mute:
            self._adapter.drop_response = True
            return resp
        if event.request.opcode == event.request.OPCODE_SAVE:
            resp.ok = self.save()
        else:  # ERASE: back to defaults
            with self._lock:
                for p in self.params.values():
                    p.value = p.default
            resp.ok = True
        return resp

    # ------------------------------------------------------------------- DBC
    def _run_dbc(self) -> None:
        from drivers.can.dbc import encode_sample_frames

        bus = self._bus
        m = self.mapping
        pf = m.params
        req_id = pf.request.frame_id if pf is not None else -1
        self._pace_device()
        while not self._stop.is_set():
            msg = bus.recv(timeout=0.002)
            while msg is not None:
                if msg.arbitration_id == req_id and not msg.is_extended_id:
                    self._on_dbc_request(msg)
                msg = bus.recv(timeout=0)
            due = self._due()
            if due is None:
                continue
            n = len(due["t"])
            ts = np.rint(due["t"] * 1e6).astype(np.int64) - self._ts_offset_us
            counter = (self._counter + np.arange(n)) % m.counter_modulo
            self._counter = (self._counter + n) % m.counter_modulo
            drop = min(self.skip, n)
            self.skip -= drop
            n -= drop
            keep = slice(drop, None)
            for frame_id, data in encode_sample_frames(
                m, ts[keep], counter[keep], due["accel"][keep], due["gyro"][keep], due["temp"][keep]
            ):
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            self.sent_samples += n
            if n:
                self.last_timestamp_us = int(ts[-1])

    def _on_dbc_request(self, msg: can.Message) -> None:
        pf = self.mapping.params
        try:
            req = pf.request.decode(bytes(msg.data), decode_choices=False)
        except Exception:  # a broken request frame: a real IMU ignores it too
            return
        self.requests += 1
        rs, acks = pf.request_signals, pf.ack_signals
        op, pid = int(req[rs["op"]]), int(req[rs["id"]])
        name = pf.names.get(pid)
        if self.mute or (name is not None and name in self.ignore):
            return
        status, value = "ok", 0.0
        if op == pf.ops["save"]:
            status = "ok" if self.save() else "save_failed"
        elif name is None or name not in self.params:
            status = "unknown"
        elif op == pf.ops["set"]:
            value, status = self.set_value(name, float(req[rs["value"]]))
        else:
            value = self.params[name].value
        data = pf.ack.encode(
            {
                acks["op"]: op,
                acks["id"]: pid,
                acks["value"]: value,
                acks["status"]: pf.status[status],
            }
        )
        self._bus.send(can.Message(arbitration_id=pf.ack.frame_id, data=data, is_extended_id=False))
