"""Simulated temperature: a chamber ramp or self-heating, and offsets/scales that follow it.

Known truth for the tests, the benchmark and a newcomer's try:

* :class:`TemperatureProfile` — ``ramp`` (soak at ``start`` °C, ramp at ``rate`` °C/min
  to ``end``, hold) or ``selfheat`` (``ambient + rise (1 - exp(-t / tau))``, a board
  warming by itself after power-up), plus sensor noise.
* :class:`ThermalTruth` — per IMU: accel and gyro offset polynomials in temperature
  (cubic about ``REFERENCE_C``, the firmware's offset sign: ``raw = truth + offset``),
  an accelerometer scale-temperature coefficient (per °C) and a random-walk drift.
* :class:`ThermalModel` — applies both to raw samples of a stream (stateful: the drift
  and the noise carry over between calls), used by ``sim:?thermal=ramp``.
* :func:`simulate_thermal_session` — a whole offline session (still segments at one or
  several poses over the profile) with its truth, vectorised.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.simulated.physics import GRAVITY, ImuIntrinsics

REFERENCE_C = 25.0  # the truth polynomials' reference temperature


@dataclass(frozen=True)
class TemperatureProfile:
    """Sensor temperature over device time. ``kind``: ``ramp`` | ``selfheat``.

    ramp: ``start`` °C for ``soak_s``, then ``rate`` °C/min to ``end``, then hold.
    selfheat: ``start + (end - start) (1 - exp(-t / tau_s))``. ``noise_c``: white
    sensor noise (°C, 1-sigma), ``resolution_c``: quantisation step (0 = none).
    """

    kind: str = "ramp"
    start: float = 0.0
    end: float = 50.0
    rate: float = 0.5  # °C/min (ramp)
    soak_s: float = 60.0
    tau_s: float = 900.0  # selfheat time constant
    noise_c: float = 0.01
    resolution_c: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("ramp", "selfheat"):
            raise ValueError(f"thermal profile must be ramp or selfheat, not {self.kind!r}")
        if self.kind == "ramp" and not self.rate > 0:
            raise ValueError("ramp rate must be positive (°C/min)")
        if self.kind == "selfheat" and not self.tau_s > 0:
            raise ValueError("selfheat tau must be positive (s)")

    @property
    def duration_s(self) -> float:
        """Time to cover the profile (ramp: soak + ramp; selfheat: 4 tau, 98 %)."""
        if self.kind == "ramp":
            return self.soak_s + abs(self.end - self.start) / self.rate * 60.0
        return 4.0 * self.tau_s

    def true_temperature(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if self.kind == "selfheat":
            return self.start + (self.end - self.start) * (
                1.0 - np.exp(-np.maximum(t, 0) / self.tau_s)
            )
        sign = 1.0 if self.end >= self.start else -1.0
        ramp = np.clip(t - self.soak_s, 0.0, None) * self.rate / 60.0
        return self.start + sign * np.minimum(ramp, abs(self.end - self.start))

    def measured(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        temp = self.true_temperature(t) + rng.normal(0.0, self.noise_c, np.shape(t))
        if self.resolution_c > 0:
            temp = np.round(temp / self.resolution_c) * self.resolution_c
        return temp


@dataclass
class ThermalTruth:
    """One IMU's thermal behaviour. Polynomials (3, 4) lowest order first in
    ``x = T - REFERENCE_C`` (offset sign, SI units). ``accel_scale_tc`` (3,) per °C:
    the accelerometer's sensitivity is ``1 + k (T - REFERENCE_C)``. Drift: random walk
    of the offsets, per √s."""

    accel_coef: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    gyro_coef: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    accel_scale_tc: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_walk: float = 0.0
    gyro_walk: float = 0.0

    @classmethod
    def random(
        cls, rng: np.random.Generator, *, drift: float = 1.0, scale: bool = True
    ) -> ThermalTruth:
        """Plausible MEMS behaviour: accel ~3 mm/s²/°C, gyro ~1e-4 rad/s/°C, curved;
        ``drift`` multiplies the default random walks (accel 2e-5 m/s²/√s, gyro
        2e-6 rad/s/√s)."""
        a = np.zeros((3, 4))
        g = np.zeros((3, 4))
        a[:, 1] = rng.normal(0, 3e-3, 3)
        a[:, 2] = rng.normal(0, 4e-5, 3)
        a[:, 3] = rng.normal(0, 8e-7, 3)
        g[:, 0] = rng.normal(0, 5e-3, 3)
        g[:, 1] = rng.normal(0, 1e-4, 3)
        g[:, 2] = rng.normal(0, 2e-6, 3)
        g[:, 3] = rng.normal(0, 4e-8, 3)
        stc = rng.normal(0, 1e-4, 3) if scale else np.zeros(3)
        return cls(a, g, stc, 2e-5 * drift, 2e-6 * drift)

    def accel_offset(self, temp: np.ndarray) -> np.ndarray:
        return _poly(self.accel_coef, temp)

    def gyro_offset(self, temp: np.ndarray) -> np.ndarray:
        return _poly(self.gyro_coef, temp)

    def to_json(self) -> dict[str, Any]:
        return {
            "reference_c": REFERENCE_C,
            "accel_coef": self.accel_coef.tolist(),
            "gyro_coef": self.gyro_coef.tolist(),
            "accel_scale_tc": self.accel_scale_tc.tolist(),
            "accel_walk": self.accel_walk,
            "gyro_walk": self.gyro_walk,
        }


def _poly(coef: np.ndarray, temp: np.ndarray) -> np.ndarray:
    x = np.asarray(temp, float)[:, None] - REFERENCE_C
    return coef[:, 0] + x * (coef[:, 1] + x * (coef[:, 2] + x * coef[:, 3]))


class ThermalModel:
    """Applies a profile and a truth to raw samples as they stream (stateful)."""

    def __init__(self, profile: TemperatureProfile, truth: ThermalTruth, seed: int = 0) -> None:
        self.profile = profile
        self.truth = truth
        self.rng = np.random.default_rng(seed)
        self._walk_a = np.zeros(3)
        self._walk_g = np.zeros(3)
        self._t_last: float | None = None

    @classmethod
    def from_options(cls, options: Mapping[str, str], seed: int) -> ThermalModel | None:
        """Build from ``sim:`` device-string options (None without ``thermal=``):
        ``thermal=ramp|selfheat``, ``thermal_from`` (°C, 5), ``thermal_to`` (45),
        ``thermal_rate`` (°C/min, 1), ``thermal_tau`` (s, 600), ``thermal_soak`` (s, 30),
        ``thermal_drift`` (random-walk multiplier, 1)."""
        kind = options.get("thermal")
        if not kind:
            return None
        profile = TemperatureProfile(
            kind=kind,
            start=float(options.get("thermal_from", 5.0)),
            end=float(options.get("thermal_to", 45.0)),
            rate=float(options.get("thermal_rate", 1.0)),
            tau_s=float(options.get("thermal_tau", 600.0)),
            soak_s=float(options.get("thermal_soak", 30.0)),
        )
        rng = np.random.default_rng([seed, 7013])
        truth = ThermalTruth.random(rng, drift=float(options.get("thermal_drift", 1.0)))
        return cls(profile, truth, seed=int(rng.integers(2**31)))

    def apply(
        self,
        t: np.ndarray,
        accel: np.ndarray,
        gyro: np.ndarray,
        accel_offset0: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw (n, 3) samples at device times ``t`` (n,) → (accel, gyro, temp) with the
        thermal offsets, scale and drift added. ``accel_offset0`` (3,): the sensor's
        static raw offset (the scale acts on the reading without it)."""
        n = len(t)
        temp_true = self.profile.true_temperature(t)
        temp = self.profile.measured(t, self.rng)
        if n == 0:
            return accel, gyro, temp
        tr = self.truth
        dt = np.diff(np.concatenate([[t[0] if self._t_last is None else self._t_last], t]))
        dt = np.maximum(dt, 0.0)
        steps_a = self.rng.normal(0.0, 1.0, (n, 3)) * (tr.accel_walk * np.sqrt(dt))[:, None]
        steps_g = self.rng.normal(0.0, 1.0, (n, 3)) * (tr.gyro_walk * np.sqrt(dt))[:, None]
        walk_a = self._walk_a + np.cumsum(steps_a, axis=0)
        walk_g = self._walk_g + np.cumsum(steps_g, axis=0)
        self._walk_a, self._walk_g, self._t_last = walk_a[-1], walk_g[-1], float(t[-1])
        o0 = np.zeros(3) if accel_offset0 is None else np.asarray(accel_offset0, float)
        sens = 1.0 + tr.accel_scale_tc * (temp_true[:, None] - REFERENCE_C)
        acc = (accel - o0) * sens + o0 + tr.accel_offset(temp_true) + walk_a
        gyr = gyro + tr.gyro_offset(temp_true) + walk_g
        return acc, gyr, temp


# ----------------------------------------------------------- offline session
@dataclass
class ThermalSessionConfig:
    """:func:`simulate_thermal_session`. ``poses``: 1 = one orientation the whole
    time; 6 = the cube faces in turn, each held ``pose_hold_s`` (then a gap of
    ``move_s`` without samples, the motion), so scale is seen at many temperatures."""

    seed: int = 0
    profile: TemperatureProfile = field(default_factory=TemperatureProfile)
    rate_hz: float = 20.0
    duration_s: float | None = None  # default: the profile's duration + 5 min
    poses: int = 1
    pose_hold_s: float = 120.0
    move_s: float = 5.0
    acc_noise: float = 0.01
    gyro_noise: float = 0.002
    drift: float = 1.0
    scale: bool = True
    spikes: int = 0  # blocks of samples hit by a knock (outliers)


@dataclass
class ThermalSession:
    segments: list[dict[str, np.ndarray | int]]  # t, accel, gyro, temp, pose
    truth: ThermalTruth
    intrinsics: ImuIntrinsics
    config: ThermalSessionConfig


_FACES = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)


def simulate_thermal_session(cfg: ThermalSessionConfig | None = None) -> ThermalSession:
    """A whole still thermal session with known truth (vectorised over samples)."""
    cfg = cfg or ThermalSessionConfig()
    rng = np.random.default_rng(cfg.seed)
    intr = ImuIntrinsics.random(rng, "si")
    truth = ThermalTruth.random(rng, drift=cfg.drift, scale=cfg.scale)
    model = ThermalModel(cfg.profile, truth, seed=int(rng.integers(2**31)))
    duration = cfg.duration_s if cfg.duration_s is not None else cfg.profile.duration_s + 300.0
    n = int(duration * cfg.rate_hz)
    t = np.arange(n) / cfg.rate_hz
    if cfg.poses <= 1:
        dirs = Rotation.random(random_state=rng).inv().apply([0.0, 0.0, 1.0])[None, :]
        pose = np.zeros(n, dtype=np.int64)
        moving = np.zeros(n, bool)
    else:
        dirs = _FACES[: cfg.poses]
        period = cfg.pose_hold_s + cfg.move_s
        k = np.floor(t / period).astype(np.int64)
        pose = k % len(dirs)
        moving = (t - k * period) >= cfg.pose_hold_s
    acc_true = GRAVITY * dirs[pose]
    acc = acc_true + rng.normal(0.0, cfg.acc_noise, (n, 3))
    gyr = rng.normal(0.0, cfg.gyro_noise, (n, 3))
    acc_raw, gyr_raw = intr.raw_from_true(acc, gyr)
    acc_raw, gyr_raw, temp = model.apply(t, acc_raw, gyr_raw, -intr.acc_bias)
    if cfg.spikes:
        starts = rng.choice(n - 50, cfg.spikes, replace=False)
        for s in starts:  # a knock: a burst of large readings (few, not per sample)
            acc_raw[s : s + 20] += rng.normal(0, 2.0, (20, 3))
            gyr_raw[s : s + 20] += rng.normal(0, 0.5, (20, 3))
    # cut into still segments (a segment = one uninterrupted hold)
    still = ~moving
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    segments = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a < 10:
            continue
        segments.append(
            {
                "t": t[a:b],
                "accel": acc_raw[a:b],
                "gyro": gyr_raw[a:b],
                "temp": temp[a:b],
                "pose": int(pose[a]),
            }
        )
    return ThermalSession(segments, truth, intr, cfg)


def truth_offset_relative(
    truth: ThermalTruth, sensor: str, temp: np.ndarray, t_cal: float
) -> np.ndarray:
    """True offset change from ``t_cal`` (n, 3), SI (the part thermal calibration corrects)."""
    f = truth.accel_offset if sensor == "accelerometer" else truth.gyro_offset
    return f(np.asarray(temp, float)) - f(np.array([t_cal]))


def polynomial_about(coef: np.ndarray, new_ref: float) -> np.ndarray:
    """Truth polynomial (3, 4) re-expressed about ``new_ref`` (binomial shift)."""
    d = new_ref - REFERENCE_C
    j = np.zeros((4, 4))
    for k in range(4):
        for m in range(k + 1):
            j[m, k] = math.comb(k, m) * d ** (k - m)
    return np.asarray(coef, float) @ j.T
