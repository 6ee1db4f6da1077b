"""A small fake driver for the session tests: a SimulatedDevice behind a
flight-controller-like parameter store (offsets + per-axis accel scale), with
fault injection controlled by the test."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np

from drivers.base import DeviceInfo, Driver, SampleBatch
from drivers.convention import CalibrationConvention, Correction
from drivers.device_string import parse_device_string
from drivers.errors import DeviceDisconnected, WriteRefused
from drivers.simulated.device import OperatorConfig, SimulatedDevice
from drivers.simulated.physics import ImuIntrinsics

AXES = "XYZ"


class ScaleBiasConvention(CalibrationConvention):
    """Accel offset + per-axis scale, gyro offset (like ArduPilot/PX4), SI units."""

    name = "fake-fc"
    accel_model = "scale_bias"
    gyro_model = "bias"

    def param_names(self) -> list[str]:
        return (
            [f"ACC_OFF_{a}" for a in AXES]
            + [f"ACC_SCALE_{a}" for a in AXES]
            + [f"GYR_OFF_{a}" for a in AXES]
        )

    def defaults(self) -> dict[str, float]:
        d = {n: 0.0 for n in self.param_names()}
        d.update({f"ACC_SCALE_{a}": 1.0 for a in AXES})
        return d

    def correction(self, params: dict[str, float]) -> Correction:
        return Correction(
            accel_matrix=np.diag([params[f"ACC_SCALE_{a}"] for a in AXES]),
            accel_offset=np.array([params[f"ACC_OFF_{a}"] for a in AXES]),
            gyro_offset=np.array([params[f"GYR_OFF_{a}"] for a in AXES]),
        )

    def to_params(self, correction: Correction) -> dict[str, float]:
        out = {f"ACC_OFF_{a}": float(correction.accel_offset[i]) for i, a in enumerate(AXES)}
        out.update(
            {f"ACC_SCALE_{a}": float(correction.accel_matrix[i, i]) for i, a in enumerate(AXES)}
        )
        out.update({f"GYR_OFF_{a}": float(correction.gyro_offset[i]) for i, a in enumerate(AXES)})
        return out

    def limits(self) -> dict[str, tuple[float, float]]:
        out = {f"ACC_OFF_{a}": (-3.5, 3.5) for a in AXES}
        out.update({f"ACC_SCALE_{a}": (0.8, 1.2) for a in AXES})
        out.update({f"GYR_OFF_{a}": (-0.5, 0.5) for a in AXES})
        return out


def scale_bias_intrinsics(seed: int = 0) -> ImuIntrinsics:
    """A sensor the fake flight controller can hold exactly (no misalignment, unit gyro scale)."""
    rng = np.random.default_rng(seed)
    return ImuIntrinsics(
        acc_scale=1 + rng.normal(0, 0.02, 3),
        acc_bias=rng.normal(0, 0.2, 3),
        gyro_bias=rng.normal(0, 0.01, 3),
    )


class FakeDriver(Driver):
    """Streams the SimulatedDevice's raw samples (the 'uncorrected' output), paced
    by its device clock. ``convention=None``: a device that stores nothing."""

    scheme = "sim"

    def __init__(
        self,
        device: SimulatedDevice,
        *,
        convention: CalibrationConvention | None = None,
        unplug_at: float | None = None,
        reboot_at: float | None = None,
        refuse: tuple[str, ...] = (),
        batch_s: float = 0.01,
    ) -> None:
        super().__init__(parse_device_string("sim:?fake=1"))
        self.device = device
        self._convention = convention
        self.params = convention.defaults() if convention is not None else {}  # type: ignore[attr-defined]
        self.saved = dict(self.params)
        self.unplug_at = unplug_at
        self.reboot_at = reboot_at  # device s: the clock then restarts from 0
        self.refuse = set(refuse)
        self.batch_s = batch_s
        self.corrected = False
        self.prompts: list[np.ndarray | None] = []
        self.writes: list[tuple[str, float]] = []
        self.opened = False

    def open(self) -> DeviceInfo:
        self.opened = True
        self.info = DeviceInfo(kind="fake", unique_id="FAKE-1", firmware="fake 1", name="fake IMU")
        return self.info

    def close(self) -> None:
        self._stop.set()
        self.opened = False

    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        dev = self.device
        dev.reset_clock()
        step = max(self.batch_s / dev.speed, 0.002)
        while not self._stop.is_set():
            time.sleep(step)
            s = dev.due_samples()
            t, acc, gyr = s["t"], s["accel"], s["gyro"]
            if self.unplug_at is not None and t.size and t[-1] >= self.unplug_at:
                keep = t < self.unplug_at
                if keep.any():
                    yield SampleBatch(t[keep], acc[keep], gyr[keep])
                raise DeviceDisconnected("fake device unplugged", hint="plug it back in")
            if self.reboot_at is not None and t.size:
                t = np.where(t >= self.reboot_at, t - self.reboot_at, t)
            if self.corrected and self._convention is not None:
                acc, gyr = self._convention.correction(self.params).apply(acc, gyr)
            if t.size:
                yield SampleBatch(t, acc, gyr, s["temp"])

    def get_param(self, name: str) -> float:
        return self.params[name]

    def set_param(self, name: str, value: float) -> float:
        if name in self.refuse:
            raise WriteRefused(name, value, "write-protected")
        self.writes.append((name, float(value)))
        self.params[name] = float(np.float32(value))
        return self.params[name]

    def save_params(self) -> None:
        self.saved = dict(self.params)

    def set_corrected_output(self, corrected: bool) -> None:
        self.corrected = bool(corrected)

    def convention(self, imu: int = 0) -> CalibrationConvention | None:
        return self._convention

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        self.prompts.append(None if target_gravity is None else np.array(target_gravity))
        self.device.request_pose(target_gravity)


def fake_device(
    seed: int = 0,
    speed: float = 200.0,
    warmup_s: float = 12.0,
    hold_s: tuple[float, float] = (4.0, 4.5),
    intrinsics: ImuIntrinsics | None = None,
    scripted: bool = True,
) -> SimulatedDevice:
    return SimulatedDevice(
        intrinsics if intrinsics is not None else scale_bias_intrinsics(seed),
        seed=seed,
        rate_hz=100.0,
        speed=speed,
        operator=OperatorConfig(
            warmup_s=warmup_s, hold_s=hold_s, move_s=(1.5, 2.0), scripted=scripted
        ),
    )
