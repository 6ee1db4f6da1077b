"""The simulated vehicle's IMU message emission (drivers/simulated/mavlink_vehicle.py):
sampling each tick, decimating to the rates asked for, and packing HIGHRES_IMU /
SCALED_IMU* / RAW_IMU as each firmware fills them."""

from __future__ import annotations

from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as mav
from scipy.signal import lfilter, lfilter_zi

MILLI_G = 9.80665 / 1000.0  # m/s² per mG, as ArduPilot's GRAVITY_MSS
BARO_TEMP_C = 31.5  # the barometer's temperature (HIGHRES_IMU's temperature field)


class VehicleStreamMixin:
    """IMU samples → the IMU messages due now."""

    def _scaled_ids(self) -> list[int]:
        return [
            mav.MAVLINK_MSG_ID_SCALED_IMU,
            mav.MAVLINK_MSG_ID_SCALED_IMU2,
            mav.MAVLINK_MSG_ID_SCALED_IMU3,
        ]

    def _supported(self, msg_id: int) -> bool:
        if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
            return self.config.highres
        if msg_id in self._scaled_ids():
            return self._scaled_ids().index(msg_id) < self.config.imus
        return msg_id == mav.MAVLINK_MSG_ID_RAW_IMU and self.config.flavour == "ardupilot"

    def _tick(self, client: Any) -> list[bytes]:
        """Sample what is due; with a client (truthy), the IMU messages to send."""
        s0 = self.device.due_samples()
        n = len(s0["t"])
        if n == 0:
            return []
        samples = [s0] + [imu.sample(n) for imu in self._extra_imus]
        for i, model in enumerate(self.thermal_models):
            s = samples[i]  # the sensor's reading drifts with its temperature (cfg.thermal)
            s["accel"], s["gyro"], s["temp"] = model.apply(
                s0["t"], s["accel"], s["gyro"], -self.intrinsics[i].acc_bias
            )
        with self._lock:
            t_dev = s0["t"] - self._boot_t
            usec = np.rint(t_dev * 1e6).astype(np.int64)
            if self.config.record_raw:
                for i, s in enumerate(samples):
                    self.raw_log[i].append((usec, s["accel"], s["gyro"], s["temp"]))
        ms = np.floor(t_dev * 1e3 + 1e-6).astype(np.int64) & 0xFFFFFFFF
        px4_tc = self.config.flavour == "px4" and (
            self.params["TC_A_ENABLE"][0] == 1 or self.params["TC_G_ENABLE"][0] == 1
        )
        if not client and not px4_tc:
            return []
        # the firmware corrects every sample, streamed or not (PX4's hold runs regardless)
        streamed = [
            self.output(i, s["accel"], s["gyro"], s["temp"], ms) for i, s in enumerate(samples)
        ]
        if not client:
            return []
        out: list[bytes] = []
        if self.config.lowpass_hz:
            streamed = [self._lowpass(i, a, g) for i, (a, g) in enumerate(streamed)]
        temps = [s["temp"] for s in samples]
        for msg_id, interval in list(self.intervals.items()):
            if interval is None:
                continue
            sel = self._due(msg_id, t_dev, interval)
            if sel.size == 0:
                continue
            self.last_sent_usec = int(usec[sel[-1]])
            if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
                # the primary IMU only (GCS_Common.cpp send_highres_imu / PX4 HIGHRES_IMU.hpp)
                acc, gyr = streamed[0]
                if self.config.flavour == "px4":
                    acc = acc - np.asarray(self.config.px4_ekf_accel_bias, float)
                out.extend(self._highres(0, usec[sel], acc[sel], gyr[sel]))
            elif msg_id in self._scaled_ids():
                i = self._scaled_ids().index(msg_id)
                acc, gyr = streamed[i]
                out.extend(self._scaled(msg_id, ms[sel], acc[sel], gyr[sel], temps[i][sel]))
            elif msg_id == mav.MAVLINK_MSG_ID_RAW_IMU:
                acc, gyr = streamed[0]
                out.extend(self._raw(usec[sel], acc[sel], gyr[sel], temps[0][sel]))
        return out

    def _lowpass(self, i: int, acc: np.ndarray, gyr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First-order low-pass at ``lowpass_hz`` (state kept across ticks), like the
        firmware's filtering of what it streams."""
        x = np.hstack([acc, gyr])
        rc = 1.0 / (2 * np.pi * float(self.config.lowpass_hz))
        alpha = (1.0 / self.config.rate_hz) / (rc + 1.0 / self.config.rate_hz)
        b, a = [alpha], [1.0, alpha - 1.0]
        state = self._lp_state.get(i)
        if state is None:
            state = lfilter_zi(b, a)[:, None] * x[:1]
        y, self._lp_state[i] = lfilter(b, a, x, axis=0, zi=state)
        return y[:, :3], y[:, 3:]

    def _due(self, msg_id: int, t: np.ndarray, interval_us: float) -> np.ndarray:
        """Indices of the samples to send at ``interval_us`` (decimation of the sample stream)."""
        k = np.floor(t * 1e6 / interval_us + 1e-6).astype(np.int64)
        last = self._last_k.get(msg_id, -1)
        prev = np.concatenate([[last], k[:-1]])
        sel = np.flatnonzero(k != prev)
        self._last_k[msg_id] = int(k[-1])
        return sel

    def _highres(self, i, usec, acc, gyr) -> list[bytes]:
        rows = np.column_stack([acc, gyr]).tolist()
        # temperature: the barometer's, as both firmwares fill it (fields_updated bit 12)
        return [
            self._pack(
                mav.MAVLink_highres_imu_message(
                    int(u), *row, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, BARO_TEMP_C, 0x1E3F, i
                )
            )
            for u, row in zip(usec.tolist(), rows, strict=True)
        ]

    @staticmethod
    def _int16(values: np.ndarray, lsb: float) -> np.ndarray:
        # the firmware's (int16_t) cast: truncation toward zero
        return np.clip(np.trunc(values / lsb), -32768, 32767).astype(np.int64)

    def _scaled(self, msg_id, ms, acc, gyr, temp) -> list[bytes]:
        cls = {
            mav.MAVLINK_MSG_ID_SCALED_IMU: mav.MAVLink_scaled_imu_message,
            mav.MAVLINK_MSG_ID_SCALED_IMU2: mav.MAVLink_scaled_imu2_message,
            mav.MAVLINK_MSG_ID_SCALED_IMU3: mav.MAVLink_scaled_imu3_message,
        }[msg_id]
        a, g = self._int16(acc, MILLI_G).tolist(), self._int16(gyr, 1e-3).tolist()
        cdeg = np.maximum(np.rint(temp * 100), 1).astype(np.int64).tolist()
        return [
            self._pack(cls(int(t), *ai, *gi, 0, 0, 0, tc))
            for t, ai, gi, tc in zip(ms.tolist(), a, g, cdeg, strict=True)
        ]

    def _raw(self, usec, acc, gyr, temp) -> list[bytes]:
        a, g = self._int16(acc, MILLI_G).tolist(), self._int16(gyr, 1e-3).tolist()
        cdeg = np.maximum(np.rint(temp * 100), 1).astype(np.int64).tolist()
        return [
            self._pack(mav.MAVLink_raw_imu_message(int(u), *ai, *gi, 0, 0, 0, 0, tc))
            for u, ai, gi, tc in zip(usec.tolist(), a, g, cdeg, strict=True)
        ]

    def _pack(self, msg: Any) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.messages_sent += 1
        return data

    def raw_temperatures(self, i: int = 0) -> np.ndarray:
        """The temperature (°C) of each raw sample of :meth:`raw_samples` (needs ``record_raw``)."""
        with self._lock:
            log = list(self.raw_log[i])
        return np.concatenate([x[3] for x in log]) if log else np.empty(0)

    def raw_samples(self, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw samples of IMU ``i`` sent so far (needs ``record_raw``): time_usec (n,)
        int64, accel (n, 3) m/s², gyro (n, 3) rad/s."""
        with self._lock:
            log = list(self.raw_log[i])
        if not log:
            return np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3))
        return (
            np.concatenate([x[0] for x in log]),
            np.concatenate([x[1] for x in log]),
            np.concatenate([x[2] for x in log]),
        )
