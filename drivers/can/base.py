"""What both CAN drivers share: the bus, one receive thread, the parameter cache.

``CanDriver(spec)`` builds the driver the device string asks for
(``protocol=dronecan``, the default, or ``protocol=dbc`` / a ``dbc=`` option).

One *router* thread owns ``bus.recv()`` and hands each frame to the
protocol's :meth:`CanDriver._on_frame` (a few µs per frame: sample frames
are collected for the stream, parameter answers go to a queue). The base
class's reader thread turns the collected frames into numpy batches every
``BATCH_S`` seconds (:meth:`CanDriver._read_batches`), so per-sample work is
vectorised.

Options common to both protocols (device-string query):
``bitrate`` (bus bit rate), ``timeout`` (s per request, default 0.5),
``retries`` (default 3), ``offline`` (s without traffic from the device before
it counts as unplugged, default 3), ``simulate=1`` (an in-process simulated
node on a ``virtual`` bus, for trying the station without hardware: started on
first open with ``seed``, ``rate``, ``speed`` — and ``thermal=ramp|selfheat`` with
the ``thermal_*`` options of ``sim:`` for a temperature that follows a profile,
``temp_hz`` for the DroneCAN node's Temperature rate — and kept running for the
process's life so its parameters survive a close and re-open).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import numpy as np

from drivers.base import Driver, SampleBatch
from drivers.can.bus import open_bus, split_target
from drivers.can.convention import CanImuConvention
from drivers.can.stream import ClockTracker
from drivers.convention import Correction
from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import DeviceDisconnected, DeviceTimeout, DriverError, UnknownParameter


class CanDriver(Driver):
    """python-can transport; see the module docstring. Dispatches on ``protocol``."""

    scheme = "can"
    BATCH_S = 0.01  # how often collected frames become a batch (s)

    def __new__(cls, spec: DeviceSpec) -> CanDriver:
        if cls is not CanDriver:
            return super().__new__(cls)
        protocol = spec.opt("protocol") or ("dbc" if spec.opt("dbc") else "dronecan")
        if protocol == "dronecan":
            from drivers.can.dronecan_driver import DroneCanDriver

            return super().__new__(DroneCanDriver)
        if protocol == "dbc":
            from drivers.can.dbc_driver import DbcDriver

            return super().__new__(DbcDriver)
        raise BadDeviceString(
            f"unknown CAN protocol {protocol!r} in {spec.text!r}",
            hint="use protocol=dronecan or protocol=dbc",
        )

    def __init__(self, spec: DeviceSpec) -> None:
        super().__init__(spec)
        self.interface, self.channel = split_target(spec)
        self.timeout_s = spec.opt_float("timeout", 0.5)
        self.retries = max(1, spec.opt_int("retries", 3))
        self.offline_s = spec.opt_float("offline", 3.0)
        self.simulate = (spec.opt("simulate") or "").lower() in ("1", "true", "yes")
        self.bus: can.BusABC | None = None
        self._router: threading.Thread | None = None
        self._closing = threading.Event()
        self._bus_error: DriverError | None = None
        self._last_seen = 0.0  # monotonic time of the device's last frame (liveness)
        self._streaming = False
        self._corrected = False
        self._params: dict[str, float] = {}  # calibration params as the device holds them
        self._correction: Correction | None = None
        self._convention: CanImuConvention | None = None
        self._sim: Any = None  # in-process simulated node when simulate=1
        self._send_lock = threading.Lock()

    # ------------------------------------------------------------- bus + router
    def _open_bus(self) -> None:
        self.bus = open_bus(self.spec)
        self._closing.clear()
        self._bus_error = None
        self._last_seen = 0.0
        self._router = threading.Thread(target=self._route, name="can-router", daemon=True)
        self._router.start()
        if self.simulate:  # after the bus is up, so its first NodeStatus is heard
            self._start_simulated_node()

    def _start_simulated_node(self) -> None:
        if self.interface != "virtual":
            raise BadDeviceString(
                "simulate=1 works on the virtual interface only",
                hint="use can:virtual:0?...&simulate=1",
            )
        from drivers.simulated.can_node import SimulatedCanNode

        self._sim = SimulatedCanNode.shared(self.spec)

    def _route(self) -> None:
        bus = self.bus
        assert bus is not None
        while not self._closing.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError, AttributeError) as exc:
                if not self._closing.is_set():
                    self._bus_error = DeviceDisconnected(
                        f"CAN bus {self.interface}:{self.channel} failed: {exc}",
                        hint="check the cable and the adapter, then reconnect",
                    )
                return
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            try:
                self._on_frame(msg)
            except Exception:  # a frame must never kill the router; count it
                self._count(malformed=1)

    def _on_frame(self, msg: can.Message) -> None:
        """Handle one received frame on the router thread (keep it cheap)."""
        raise NotImplementedError

    def _send(self, msg: can.Message) -> None:
        bus = self.bus
        if bus is None:
            raise DeviceDisconnected("the CAN bus is closed")
        try:
            with self._send_lock:
                bus.send(msg)
        except (can.CanError, OSError, ValueError) as exc:
            raise DeviceDisconnected(
                f"cannot send on {self.interface}:{self.channel}: {exc}"
            ) from None

    def _offline(self) -> bool:
        return self._last_seen > 0 and time.monotonic() - self._last_seen > self.offline_s

    def _check_alive(self) -> None:
        if self._bus_error is not None:
            raise self._bus_error
        if self._offline():
            raise DeviceDisconnected(
                f"the device on {self.interface}:{self.channel} went silent "
                f"(nothing for {self.offline_s:g} s)",
                hint="check that it is powered and plugged in, then reconnect",
            )

    def close(self) -> None:
        self._closing.set()
        if self._router is not None and self._router is not threading.current_thread():
            self._router.join(timeout=2.0)
        self._router = None
        if self.bus is not None:
            # shutting down a dead bus must not hide the real error
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None
        self._sim = None  # a shared simulated node stays plugged in (see SimulatedCanNode.shared)

    # ----------------------------------------------------------- calibration
    def convention(self, imu: int = 0) -> CanImuConvention | None:
        return self._convention

    def set_corrected_output(self, corrected: bool) -> None:
        self._corrected = bool(corrected)

    def start(self, rate_hz: float | None = None) -> None:
        if self._sim is not None and not self.streaming:
            # the simulated operator puts the device down when a stream starts (warmup)
            self._sim.device.hold_still(self._sim.device.operator.warmup_s)
        super().start(rate_hz)

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        """Moves the in-process simulated node (``simulate=1``); real devices ignore it."""
        if self._sim is not None:
            self._sim.device.request_pose(target_gravity)

    @property
    def simulated_node(self) -> Any:
        """The in-process simulated node when ``simulate=1``, else None."""
        return self._sim

    def _load_calibration(self) -> None:
        """Read the calibration params so streamed (corrected) data can be un-applied."""
        conv = CanImuConvention()
        try:
            values = self._read_params(conv.param_names())
        except UnknownParameter:
            self._convention = None  # a node without the station's calibration params
            self._correction = None
            return
        self._convention = conv
        self._params = values
        self._correction = conv.correction(values)

    def _read_params(self, names: list[str]) -> dict[str, float]:
        """Read several params (protocols that can, pipeline the requests)."""
        return {name: self.get_param(name) for name in names}

    def _remember(self, name: str, value: float) -> None:
        """Keep the cached correction in step with what the device now holds."""
        if self._convention is not None and name in self._params:
            self._params[name] = value
            self._correction = self._convention.correction(self._params)

    def _uncorrect(
        self, accel: np.ndarray, gyro: np.ndarray, corrected: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        corr = self._correction
        if corrected or corr is None:
            return accel, gyro
        return corr.unapply(accel, gyro)

    # -------------------------------------------------------------- streaming
    def _batches_from(
        self,
        tracker: ClockTracker,
        raw_us: np.ndarray,
        counter: np.ndarray | None,
        accel: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None,
    ) -> Iterator[SampleBatch]:
        """Track the clock, count gaps/reboots, un-apply, and split per epoch.

        After a reboot the node holds its *saved* parameters again, so the
        cached correction is read afresh before that epoch is un-applied.
        """
        res = tracker.process(raw_us, counter)
        self._count(
            gaps=res.gaps, lost_samples=res.lost, reboots=res.reboots, malformed=res.duplicates
        )
        acc, gyr = accel[res.keep], gyro[res.keep]
        tmp = None if temp is None else temp[res.keep]
        for lo, hi in res.epochs:
            if lo in res.reboot_at:
                self._refresh_calibration()
            corrected = self._corrected  # one verdict per batch
            a, g = self._uncorrect(acc[lo:hi], gyr[lo:hi], corrected)
            tb = None if tmp is None else tmp[lo:hi]
            yield SampleBatch(res.t[lo:hi], a, g, tb, corrected=corrected)

    def _refresh_calibration(self) -> None:
        """Re-read the calibration params (after a device reboot); keeps the old ones on failure."""
        if self._convention is None:
            return
        with contextlib.suppress(DriverError):
            self._load_calibration()

    def _timeout_error(self, what: str) -> DeviceTimeout:
        return DeviceTimeout(
            f"no answer to {what} after {self.retries} tries of {self.timeout_s:g} s",
            hint="check that the device is powered and on this bus; raise timeout= if it is slow",
        )
