"""The MAVLink driver's sample streaming (drivers/mavlink/driver.py): which message
carries each IMU, asking the vehicle for it, choosing the source and turning the queued
messages into batches (stored frame, uncorrected; decoding in drivers/mavlink/stream.py)."""

from __future__ import annotations

import contextlib
import itertools
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

from pymavlink.dialects.v20 import all as dialect

from drivers.base import SampleBatch
from drivers.device_string import BadDeviceString
from drivers.errors import DeviceTimeout, DriverError
from drivers.mavlink.stream import (
    HIGHRES,
    MSG_IDS,
    RAW,
    SCALED,
    ClockTracker,
    FrameParser,
    decode_imu,
    tick_units,
)

MAV = dialect
BATCH_WALL_S = 0.02  # hand a batch over at least every 20 ms


class SampleStreamMixin:
    """IMU messages → SampleBatch per instance, while streaming."""

    def _candidate_types(self, instance: int) -> list[str]:
        """The messages that may carry IMU ``instance``, best first (driver.py docstring)."""
        scaled = SCALED[instance]
        if self.msg_pref == "highres":
            return [HIGHRES]
        if self.msg_pref == "scaled":
            return [scaled]
        if self.msg_pref == "raw":
            return [RAW]
        if self.profile == "ardupilot":
            if instance in self._thermal or self._need_temperature:
                # HIGHRES_IMU carries the barometer's temperature, not the one the thermal
                # correction used (drivers/mavlink/thermal.py): un-apply from SCALED_IMU
                return [scaled, RAW] if instance == 0 else [scaled]
            return [HIGHRES, scaled, RAW] if instance == 0 else [scaled]
        return [scaled]

    def _imu_instance(self, m: Any, t: str) -> int:
        """The IMU instance an IMU message carries (driver.py docstring)."""
        if t == HIGHRES:
            # ArduPilot fills id with the primary IMU; PX4 leaves it 0 (its primary)
            return int(m.id) if self.profile == "ardupilot" else 0
        if t == RAW:
            return int(m.id)
        return SCALED.index(t)

    # ------------------------------------------------------------------ batches
    def _flush(self, force: bool = False) -> None:
        if not self._sources or not self._pending_since:
            return
        if not force and time.monotonic() - self._pending_since < BATCH_WALL_S:
            return
        self._pending_since = 0.0
        first = self._imus[0].instance if self._imus else 0
        rebooted = False
        for inst, source in list(self._sources.items()):
            msgs = self._pending.pop((source, inst), None)
            if msgs:
                rebooted |= self._flush_one(inst, source, msgs, count_reboots=inst == first)
        if rebooted:
            # a rebooted ArduPilot may have re-learnt its gyro offsets (INS_GYR_CAL)
            self._refresh_async()

    def _flush_one(self, inst: int, source: str, msgs: list[Any], count_reboots: bool) -> bool:
        """One IMU's messages → batches (stored frame, uncorrected). True on a reboot."""
        arrays = decode_imu(source, msgs, self.compensate)
        key = (source, inst)
        tracker = self._trackers.get(key)
        if tracker is None:
            tracker = self._trackers[key] = ClockTracker(*tick_units(source))
        t, events = tracker.convert(arrays.ticks)
        if events.gaps or events.reboots:
            self._count(
                gaps=events.gaps,
                lost_samples=events.lost,
                reboots=events.reboots if count_reboots else 0,
            )
        accel, gyro = arrays.accel, arrays.gyro
        rot_inv = self._rotation_inv
        if rot_inv is not None:
            # the firmware rotates the corrected samples into the vehicle frame last:
            # undo that first (v_stored = R⁻¹ v_vehicle), then the correction
            accel, gyro = accel @ rot_inv.T, gyro @ rot_inv.T
        correction = self._corrections.get(inst)
        corrected = self._corrected_output  # one verdict for the whole batch
        if not corrected and correction is not None:
            accel, gyro = correction.unapply(accel, gyro)
        # HIGHRES_IMU's temperature is the barometer's (driver.py docstring): not the IMU's
        temp = None if source == HIGHRES else arrays.temp
        thermal = self._thermal.get(inst)
        if thermal is not None and not corrected:
            # the firmware subtracted the thermal offset right before the CAL offset:
            # add it back at the streamed temperature (drivers/mavlink/thermal.py)
            unit, _ = tick_units(source)
            offsets = thermal.offsets(arrays.ticks * unit, temp)
            if offsets is not None:
                accel, gyro = accel + offsets[0], gyro + offsets[1]
        cuts = [0, *(i for i in events.epoch_starts if i > 0), len(t)]
        for a, b in itertools.pairwise(cuts):
            if b > a:
                self._batches.put(
                    SampleBatch(
                        t[a:b],
                        accel[a:b],
                        gyro[a:b],
                        None if temp is None else temp[a:b],
                        inst,
                        corrected,
                    )
                )
        return bool(events.reboots)

    def _refresh_async(self) -> None:
        if self._refresh_thread is not None and self._refresh_thread.is_alive():
            return

        def refresh() -> None:
            with contextlib.suppress(DriverError):
                self._load_correction()

        self._refresh_thread = threading.Thread(target=refresh, name="mavlink-refresh", daemon=True)
        self._refresh_thread.start()

    # ================================================================ streaming
    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        self._raise_link_error()
        self._stream_rate = float(rate_hz or self.rate_hz)
        self._sources = {}
        self._pending = {}
        self._pending_since = 0.0
        self._trackers = {}
        while True:  # drop leftovers of an earlier stream
            try:
                self._batches.get_nowait()
            except queue.Empty:
                break
        self._streaming = True
        try:
            self._send_intervals(self._stream_rate, wait=True)
            self._choose_sources()
            yield from self._handed_over(self._batches)
        finally:
            self._streaming = False

    def _send_intervals(self, rate_hz: float, wait: bool) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL per IMU: its best message first, the next only
        if refused (each message type asked once)."""
        interval_us = 1e6 / rate_hz
        if not wait:
            types = set(self._sources.values()) or {c[0] for c in self._candidates.values()}
            for msg_type in sorted(types):
                self._command(
                    MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us, wait=False
                )
            return
        results: dict[str, int | None] = {}
        for inst in sorted(self._candidates):
            for msg_type in self._candidates[inst]:
                if msg_type not in results:
                    results[msg_type] = self._command(
                        MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], interval_us
                    )
                result = results[msg_type]
                if result == MAV.MAV_RESULT_ACCEPTED or result is None:
                    break  # accepted; or no ACK at all (old firmware): take what it streams

    def _choose_sources(self) -> None:
        """Lock each IMU onto the best of its messages the vehicle actually sends."""
        deadline = time.monotonic() + self.timeout
        first_seen: dict[int, float] = {}
        while time.monotonic() < deadline:
            self._raise_link_error()
            now = time.monotonic()
            for inst, wanted in self._candidates.items():
                if inst in self._sources:
                    continue
                present = [t for t in wanted if self._pending.get((t, inst))]
                if not present:
                    continue
                first_seen.setdefault(inst, now)
                if present[0] == wanted[0] or now - first_seen[inst] > 0.3:
                    # the best, or the best that showed up within 0.3 s of the first
                    self._sources[inst] = present[0]
                    for other in wanted:
                        if other != present[0]:
                            self._pending.pop((other, inst), None)
            if len(self._sources) == len(self._candidates):
                self._stop_unused_streams()
                return
            time.sleep(0.01)
        missing = sorted(set(self._candidates) - set(self._sources))
        names = "; ".join(f"IMU {i}: {', '.join(self._candidates[i])}" for i in missing)
        raise DeviceTimeout(
            f"the vehicle sends none of the messages for {names} within {self.timeout:g} s",
            hint="check the imu= option and the vehicle's stream rates (SRn_RAW_SENS / MAV_n_MODE)",
        )

    def _stop_unused_streams(self) -> None:
        """Ask the vehicle to stop the IMU messages no IMU uses (MAV_CMD_SET_MESSAGE_INTERVAL
        −1): a vehicle streaming HIGHRES_IMU and SCALED_IMU* at full rate would spend
        the link (and this process) on messages thrown away."""
        used = set(self._sources.values())
        unused = set(self._seen_imu_types) - used
        for candidates in self._candidates.values():
            unused |= set(candidates) - used
        for msg_type in sorted(unused):
            with contextlib.suppress(DriverError):
                self._command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_IDS[msg_type], -1, wait=False)

    @property
    def source(self) -> str | None:
        """The message type streamed for the first IMU (None before ``start``)."""
        return self._sources.get(self.imu)

    @property
    def sources(self) -> dict[int, str]:
        """IMU instance → the message type streamed for it."""
        return dict(self._sources)

    @property
    def parser(self) -> FrameParser:
        return self._parser

    def set_corrected_output(self, corrected: bool) -> None:
        self._corrected_output = bool(corrected)

    def require_temperature(self) -> None:
        """Stream only messages that carry each IMU's own temperature (before ``start``).

        HIGHRES_IMU's temperature is the barometer's on both firmwares (module
        docstring), so ArduPilot's IMU 0 goes to SCALED_IMU, else RAW_IMU (both with
        IMU 0's temperature, GCS_Common.cpp ``send_scaled_imu`` / ``send_raw_imu``);
        the other instances and PX4 already use SCALED_IMU*. ``msg=highres`` cannot
        give it: refused with what to change."""
        if self.msg_pref == "highres":
            raise BadDeviceString(
                "msg=highres: HIGHRES_IMU carries the barometer's temperature, not the IMU's, "
                "and a temperature calibration needs the IMU's",
                hint="use msg=scaled in the device string (or leave msg out: the station then "
                "picks SCALED_IMU/RAW_IMU by itself)",
            )
        self._need_temperature = True
        self._candidates = {i: self._candidate_types(i) for i in self._candidates}
        for info in self._imus:  # what DeviceInfo says is streamed
            _, sep, rest = (info.source or "").partition("; ")
            info.source = " or ".join(self._candidates.get(info.instance, [])) + sep + rest
