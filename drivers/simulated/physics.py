"""The one physics core behind every simulated device and simulated recording.

* :class:`ImuIntrinsics` — the sensor error model of DESIGN section 2 with
  known truth (``a_body = Ta Ka (a_raw + ba)``), and its inverse that turns
  true specific force / rate into raw readings.
* :class:`MotionSchedule` — an orientation trajectory made of segments: still
  holds and smooth single-axis rotations (minimum-jerk angle profile), so
  orientation, body rate and gravity are analytic and mutually consistent.
  Segments can be appended while streaming (a device following prompts).
* :class:`SimulatedImu` — samples a schedule at a fixed rate on a device
  clock, through the error model, with white noise and optional bias drift.
* :func:`simulate_recording` — a whole offline session (initial still period,
  N poses spread over the sphere, optional bumps) with its truth.

Frames: world z is up. An accelerometer at rest measures the specific force
``R_wb^T @ [0, 0, g]`` (pointing up, magnitude g). "Gravity direction in the
body" below means that unit vector (the direction the accelerometer reads).
All vectorised over samples: no Python loop per sample.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

GRAVITY = 9.80665
UP = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- model
def accel_matrix(misalignment: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """T·K for the accelerometer; misalignment = [a_yz, a_zy, a_zx]."""
    a_yz, a_zy, a_zx = misalignment
    t = np.array([[1.0, -a_yz, a_zy], [0.0, 1.0, -a_zx], [0.0, 0.0, 1.0]])
    return t @ np.diag(scale)


def gyro_matrix(misalignment: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """T·K for the gyroscope; misalignment = [g_yz, g_zy, g_xz, g_zx, g_xy, g_yx]."""
    g_yz, g_zy, g_xz, g_zx, g_xy, g_yx = misalignment
    t = np.array([[1.0, -g_yz, g_zy], [g_xz, 1.0, -g_zx], [-g_xy, g_yx, 1.0]])
    return t @ np.diag(scale)


@dataclass
class ImuIntrinsics:
    """Truth of one sensor in DESIGN section 2's convention (raw units per SI)."""

    acc_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acc_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    acc_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(6))
    gyro_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, np.asarray(getattr(self, name), dtype=float))

    @property
    def acc_matrix(self) -> np.ndarray:
        return accel_matrix(self.acc_misalignment, self.acc_scale)

    @property
    def gyro_matrix(self) -> np.ndarray:
        return gyro_matrix(self.gyro_misalignment, self.gyro_scale)

    def raw_from_true(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Invert the model: true (n, 3) m/s² and rad/s → raw readings (n, 3)."""
        acc_raw = np.linalg.solve(self.acc_matrix, accel.T).T - self.acc_bias
        gyro_raw = np.linalg.solve(self.gyro_matrix, gyro.T).T - self.gyro_bias
        return acc_raw, gyro_raw

    def true_from_raw(
        self, acc_raw: np.ndarray, gyro_raw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return (acc_raw + self.acc_bias) @ self.acc_matrix.T, (
            gyro_raw + self.gyro_bias
        ) @ self.gyro_matrix.T

    @classmethod
    def random(cls, rng: np.random.Generator, units: str = "si") -> ImuIntrinsics:
        """Plausible MEMS errors. ``units``: ``si`` (raw in m/s², rad/s), ``g``
        (raw accel in g, gyro in deg/s) or ``counts`` (16-bit ADC with a 32768
        offset, ~413 counts per m/s² and ~4772 per rad/s like the Xsens data)."""
        acc_mis = rng.normal(0, 0.01, 3)
        gyro_mis = rng.normal(0, 0.01, 6)
        acc_scale_err = 1 + rng.normal(0, 0.02, 3)
        gyro_scale_err = 1 + rng.normal(0, 0.02, 3)
        if units == "si":
            acc_scale, gyro_scale = acc_scale_err, gyro_scale_err
            acc_bias = rng.normal(0, 0.2, 3)
            gyro_bias = rng.normal(0, 0.01, 3)
        elif units == "g":
            acc_scale = GRAVITY * acc_scale_err
            gyro_scale = (math.pi / 180) * gyro_scale_err
            acc_bias = rng.normal(0, 0.02, 3)
            gyro_bias = rng.normal(0, 0.5, 3)
        elif units == "counts":
            acc_scale = acc_scale_err / 413.0
            gyro_scale = gyro_scale_err / 4772.0
            acc_bias = -32768 + rng.normal(0, 80, 3)
            gyro_bias = -32768 + rng.normal(0, 50, 3)
        else:
            raise ValueError(f"units must be si, g or counts, not {units!r}")
        return cls(acc_mis, acc_scale, acc_bias, gyro_mis, gyro_scale, gyro_bias)

    def to_json(self) -> dict[str, Any]:
        return {
            "accelerometer": {
                "misalignment": self.acc_misalignment.tolist(),
                "scale": self.acc_scale.tolist(),
                "bias": self.acc_bias.tolist(),
            },
            "gyroscope": {
                "misalignment": self.gyro_misalignment.tolist(),
                "scale": self.gyro_scale.tolist(),
                "bias": self.gyro_bias.tolist(),
            },
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ImuIntrinsics:
        a, g = data["accelerometer"], data["gyroscope"]
        return cls(
            a["misalignment"], a["scale"], a["bias"], g["misalignment"], g["scale"], g["bias"]
        )


@dataclass
class NoiseModel:
    """White noise per sample (in SI, before the error model) and slow drifts."""

    acc_std: float = 0.01  # m/s² per sample
    gyro_std: float = 0.002  # rad/s per sample
    gyro_bias_walk: float = 0.0  # rad/s/√s random walk of the gyro bias
    temp_c: float = 25.0
    temp_drift_c_per_s: float = 0.0
    acc_bias_per_c: float = 0.0  # raw units per °C (all axes)
    gyro_bias_per_c: float = 0.0


# ----------------------------------------------------------------------- schedule
def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and ds/dτ on τ ∈ [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    return s, ds


@dataclass
class Segment:
    """From ``t0`` for ``duration`` s: rotate about body axis ``axis`` by ``angle`` rad
    (0 for a still hold), starting from orientation ``start`` (world-from-body)."""

    t0: float
    duration: float
    start: Rotation
    axis: np.ndarray
    angle: float

    @property
    def t1(self) -> float:
        return self.t0 + self.duration

    @property
    def end(self) -> Rotation:
        return self.start * Rotation.from_rotvec(self.axis * self.angle)


class MotionSchedule:
    """Piecewise trajectory of still holds and smooth rotations; holds forever past the end."""

    def __init__(self, start: Rotation | None = None, t0: float = 0.0) -> None:
        self.segments: list[Segment] = []
        self._start = start if start is not None else Rotation.identity()
        self._t_end = t0
        self._starts = np.empty(0)

    @property
    def t_end(self) -> float:
        return self._t_end

    @property
    def final(self) -> Rotation:
        return self.segments[-1].end if self.segments else self._start

    def gravity_dir_at_end(self) -> np.ndarray:
        return self.final.inv().apply(UP)

    def _append(self, seg: Segment) -> None:
        self.segments.append(seg)
        self._t_end = seg.t1
        self._starts = np.append(self._starts, seg.t0)

    def hold(self, duration: float) -> None:
        self._append(Segment(self._t_end, duration, self.final, np.array([1.0, 0, 0]), 0.0))

    def rotate(self, axis_body: np.ndarray, angle: float, duration: float) -> None:
        axis = np.asarray(axis_body, float)
        axis = axis / np.linalg.norm(axis)
        self._append(Segment(self._t_end, duration, self.final, axis, float(angle)))

    def move_to(
        self,
        gravity_dir: np.ndarray,
        duration: float,
        rng: np.random.Generator | None = None,
        twist: float = 0.6,
    ) -> None:
        """Rotate so that the accelerometer reads gravity along ``gravity_dir`` (body frame).

        The axis is drawn from the plane of all single-axis rotations that do it
        (``twist`` ∈ [0, 1] mixes in a random share beyond the shortest one), so
        motions excite all gyro axes.
        """
        target = np.asarray(gravity_dir, float)
        target = target / np.linalg.norm(target)
        current = self.gravity_dir_at_end()
        # body rotation R with R @ target == current (g_body_new = R^T g_body_old)
        diff = current - target
        if np.linalg.norm(diff) < 1e-9:
            self.hold(duration)
            return
        shortest = np.cross(target, current)
        if np.linalg.norm(shortest) < 1e-9:  # opposite: any perpendicular axis
            shortest = np.cross(target, [1.0, 0, 0] if abs(target[0]) < 0.9 else [0, 1.0, 0])
        shortest /= np.linalg.norm(shortest)
        axis = shortest
        if rng is not None and twist > 0:
            # other valid axes lie in the plane perpendicular to `diff`
            other = np.cross(diff / np.linalg.norm(diff), shortest)
            phi = rng.uniform(-twist, twist) * (math.pi / 2)
            axis = math.cos(phi) * shortest + math.sin(phi) * other
        axis /= np.linalg.norm(axis)
        p_t = target - axis * (axis @ target)
        p_c = current - axis * (axis @ current)
        angle = math.atan2(axis @ np.cross(p_t, p_c), p_t @ p_c)
        self.rotate(axis, angle, duration)

    def evaluate(self, t: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """Orientation (world-from-body) and body rate (n, 3) rad/s at times ``t`` (n,)."""
        t = np.asarray(t, float)
        if not self.segments:
            return Rotation.concatenate([self._start] * max(len(t), 1))[: len(t)], np.zeros(
                (len(t), 3)
            )
        idx = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self.segments) - 1)
        t0 = self._starts[idx]
        dur = np.array([s.duration for s in self.segments])[idx]
        angle = np.array([s.angle for s in self.segments])[idx]
        axis = np.array([s.axis for s in self.segments])[idx]
        tau = np.where(dur > 0, (t - t0) / np.where(dur > 0, dur, 1.0), 1.0)
        s, ds = _min_jerk(tau)
        s = np.where(t < t0, 0.0, s)
        starts = Rotation.concatenate([seg.start for seg in self.segments])[idx]
        rot = starts * Rotation.from_rotvec(axis * (angle * s)[:, None])
        inside = (tau > 0) & (tau < 1)
        rate = axis * (angle * ds / np.where(dur > 0, dur, 1.0) * inside)[:, None]
        return rot, rate


def sphere_directions(n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """n unit vectors spread evenly over the sphere (Fibonacci lattice, randomly rotated)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z**2)
    phi = i * math.pi * (3 - math.sqrt(5))
    dirs = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    if rng is not None:
        dirs = Rotation.random(random_state=rng).apply(dirs)
        dirs = dirs[rng.permutation(n)]
    return dirs


# ------------------------------------------------------------------------ sensor
class SimulatedImu:
    """Samples a schedule at ``rate_hz`` on the device clock through the error model.

    ``sample(n)`` returns the next n samples; times are ``k / rate_hz`` (k the
    sample index), so the device clock is exact and monotonic.
    """

    def __init__(
        self,
        intrinsics: ImuIntrinsics,
        schedule: MotionSchedule,
        rate_hz: float = 100.0,
        noise: NoiseModel | None = None,
        gravity: float = GRAVITY,
        seed: int | None = 0,
    ) -> None:
        self.intrinsics = intrinsics
        self.schedule = schedule
        self.rate_hz = float(rate_hz)
        self.noise = noise or NoiseModel()
        self.gravity = float(gravity)
        self.rng = np.random.default_rng(seed)
        self.index = 0
        self._gyro_walk = np.zeros(3)

    @property
    def time(self) -> float:
        return self.index / self.rate_hz

    def true_motion(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True specific force (n, 3) m/s² and body rate (n, 3) rad/s at times t.

        The rotation is about the sensor origin, so no centripetal term.
        """
        rot, rate = self.schedule.evaluate(t)
        return rot.inv().apply(UP * self.gravity), rate

    def sample(self, n: int) -> dict[str, np.ndarray]:
        """Next ``n`` samples: keys ``t`` (n,), ``accel``/``gyro`` (n, 3) raw, ``temp`` (n,),
        ``accel_true``/``gyro_true`` (n, 3) SI."""
        k = self.index + np.arange(n)
        t = k / self.rate_hz
        self.index += n
        acc_true, gyro_true = self.true_motion(t)
        nm = self.noise
        acc = acc_true + self.rng.normal(0.0, nm.acc_std, (n, 3))
        gyro = gyro_true + self.rng.normal(0.0, nm.gyro_std, (n, 3))
        if nm.gyro_bias_walk > 0:
            steps = self.rng.normal(0.0, nm.gyro_bias_walk / math.sqrt(self.rate_hz), (n, 3))
            walk = self._gyro_walk + np.cumsum(steps, axis=0)
            self._gyro_walk = walk[-1]
            gyro = gyro + walk
        temp = nm.temp_c + nm.temp_drift_c_per_s * t
        acc_raw, gyro_raw = self.intrinsics.raw_from_true(acc, gyro)
        if nm.acc_bias_per_c or nm.gyro_bias_per_c:
            dtemp = (temp - nm.temp_c)[:, None]
            acc_raw = acc_raw - nm.acc_bias_per_c * dtemp
            gyro_raw = gyro_raw - nm.gyro_bias_per_c * dtemp
        return {
            "t": t,
            "accel": acc_raw,
            "gyro": gyro_raw,
            "temp": temp,
            "accel_true": acc_true,
            "gyro_true": gyro_true,
        }


# ------------------------------------------------------------- offline recording
@dataclass
class SimulatedRecording:
    t: np.ndarray  # (n,) s
    accel: np.ndarray  # (n, 3) raw
    gyro: np.ndarray  # (n, 3) raw
    temp: np.ndarray  # (n,) °C
    intrinsics: ImuIntrinsics
    poses: np.ndarray  # (m, 3) gravity directions (body) of the holds, in order
    holds: np.ndarray  # (m, 2) start/end time of each hold, s
    rate_hz: float
    gravity: float
    config: dict[str, Any]

    def truth_json(self) -> dict[str, Any]:
        return {
            "schema": "station.simulation-truth/1",
            "gravity": self.gravity,
            "rate_hz": self.rate_hz,
            **self.intrinsics.to_json(),
            "poses": self.poses.tolist(),
            "holds_s": self.holds.tolist(),
            "config": self.config,
        }

    def write_truth(self, path: str) -> None:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.truth_json(), fh, indent=2)


@dataclass
class RecordingConfig:
    """What :func:`simulate_recording` produces. Defaults match the issue's
    accuracy benchmark (30 s still, 30 poses of 3–5 s, 100 Hz)."""

    seed: int = 0
    poses: int = 30
    rate_hz: float = 100.0
    init_still_s: float = 30.0
    hold_s: tuple[float, float] = (3.0, 5.0)
    move_s: tuple[float, float] = (1.5, 3.0)
    acc_noise: float = 0.01
    gyro_noise: float = 0.002
    units: str = "si"  # si | g | counts
    gravity: float = GRAVITY
    bumps: int = 0  # holds disturbed by a short knock (a small fast rotation there and back)
    gyro_bias_walk: float = 0.0
    # --- real-sensor quirks (all off by default: the recording is then unchanged)
    #: native sample rates of the accelerometer and gyro, Hz (0: rate_hz); their
    #: samples are brought to rate_hz by ``resample``: "hold" (the latest native
    #: sample repeated) or "linear" (interpolated between native samples)
    acc_native_hz: float = 0.0
    gyro_native_hz: float = 0.0
    resample: str = "hold"
    #: timestamps: jitter (std, s, of each stamp about its true sample time;
    #: clipped at ±0.4 periods), then a coarse clock tick (stamps floored to it, s)
    jitter_s: float = 0.0
    clock_tick_s: float = 0.0
    #: isolated samples dropped (a lossy link)
    drop: int = 0
    #: raw readings clipped to ±range (raw units; 0: no limit): saturation
    acc_range: float = 0.0
    gyro_range: float = 0.0


def simulate_recording(
    cfg: RecordingConfig | None = None, intrinsics: ImuIntrinsics | None = None
) -> SimulatedRecording:
    """A whole offline session with known truth. Vectorised: one pass over all samples."""
    cfg = cfg or RecordingConfig()
    rng = np.random.default_rng(cfg.seed)
    intr = intrinsics if intrinsics is not None else ImuIntrinsics.random(rng, cfg.units)
    start = Rotation.random(random_state=rng)
    sched = MotionSchedule(start)
    sched.hold(cfg.init_still_s)
    holds = [(0.0, cfg.init_still_s)]
    poses = [sched.gravity_dir_at_end()]
    bump_holds = set(
        rng.choice(np.arange(cfg.poses), size=min(cfg.bumps, cfg.poses), replace=False).tolist()
    )
    for k, direction in enumerate(sphere_directions(cfg.poses, rng)):
        sched.move_to(direction, float(rng.uniform(*cfg.move_s)), rng)
        hold = float(rng.uniform(*cfg.hold_s))
        t0 = sched.t_end
        if k in bump_holds:
            # a knock in the middle of the hold: 3° there and back in 0.2 s
            axis = rng.normal(size=3)
            first = hold * 0.5
            sched.hold(first)
            sched.rotate(axis, math.radians(3.0), 0.1)
            sched.rotate(axis, -math.radians(3.0), 0.1)
            sched.hold(hold - first)
            hold += 0.2
        else:
            sched.hold(hold)
        holds.append((t0, t0 + hold))
        poses.append(sched.gravity_dir_at_end())
    sched.move_to(poses[-1], 0.1)  # trailing: end on a hold
    n = math.ceil(sched.t_end * cfg.rate_hz) + 1
    noise = NoiseModel(
        acc_std=cfg.acc_noise, gyro_std=cfg.gyro_noise, gyro_bias_walk=cfg.gyro_bias_walk
    )
    imu = SimulatedImu(intr, sched, cfg.rate_hz, noise, cfg.gravity, seed=int(rng.integers(2**31)))
    native = (cfg.acc_native_hz or cfg.rate_hz) != cfg.rate_hz or (
        cfg.gyro_native_hz or cfg.rate_hz
    ) != cfg.rate_hz
    s = _sample_native(imu, n, cfg) if native else imu.sample(n)
    t, accel, gyro, temp = s["t"], s["accel"], s["gyro"], s["temp"]
    if cfg.acc_range > 0:
        accel = np.clip(accel, -cfg.acc_range, cfg.acc_range)
    if cfg.gyro_range > 0:
        gyro = np.clip(gyro, -cfg.gyro_range, cfg.gyro_range)
    t, accel, gyro, temp, stream = stream_quirks(
        t, accel, gyro, temp, seed=cfg.seed, rate_hz=cfg.rate_hz, drop=cfg.drop,
        clock_tick_s=cfg.clock_tick_s, jitter_s=cfg.jitter_s,
    )  # fmt: skip
    cfg_json = asdict(cfg)
    cfg_json["hold_s"] = list(cfg.hold_s)
    cfg_json["move_s"] = list(cfg.move_s)
    cfg_json.update(stream)
    return SimulatedRecording(
        t=t,
        accel=accel,
        gyro=gyro,
        temp=temp,
        intrinsics=intr,
        poses=np.array(poses),
        holds=np.array(holds),
        rate_hz=cfg.rate_hz,
        gravity=cfg.gravity,
        config=cfg_json,
    )


def _resample(t_nat: np.ndarray, x_nat: np.ndarray, t_out: np.ndarray, mode: str) -> np.ndarray:
    """Native samples x_nat (m, 3) at t_nat (m,) brought to t_out (n,): "hold" repeats
    the latest native sample (a register read faster than it updates), "linear"
    interpolates between the two around each output time."""
    if mode == "hold":
        i = np.clip(np.searchsorted(t_nat, t_out + 1e-12, side="right") - 1, 0, len(t_nat) - 1)
        return x_nat[i]
    if mode == "linear":
        return np.column_stack([np.interp(t_out, t_nat, x_nat[:, c]) for c in range(3)])
    raise ValueError(f"resample must be 'hold' or 'linear', not {mode!r}")


def _sample_native(imu: SimulatedImu, n: int, cfg: RecordingConfig) -> dict[str, np.ndarray]:
    """:meth:`SimulatedImu.sample` for sensors with their own native rates: each
    sensor sampled (truth + white noise per *native* sample) on its own clock,
    then held or interpolated to the common rate. Noise per native sample is the
    config's, so a held stream has correlated noise (n output samples carry the
    information of n × native/rate independent ones)."""
    t = np.arange(n) / cfg.rate_hz
    nm = imu.noise
    out: dict[str, np.ndarray] = {"t": t}
    for key, native, std in (
        ("accel", cfg.acc_native_hz or cfg.rate_hz, nm.acc_std),
        ("gyro", cfg.gyro_native_hz or cfg.rate_hz, nm.gyro_std),
    ):
        m = math.ceil(t[-1] * native) + 2
        t_nat = np.arange(m) / native
        acc_true, gyro_true = imu.true_motion(t_nat)
        x = (acc_true if key == "accel" else gyro_true) + imu.rng.normal(0.0, std, (m, 3))
        if key == "gyro" and nm.gyro_bias_walk > 0:
            steps = imu.rng.normal(0.0, nm.gyro_bias_walk / math.sqrt(native), (m, 3))
            x = x + np.cumsum(steps, axis=0)
        out[key + "_true_native"] = x
        out[key] = _resample(t_nat, x, t, cfg.resample)
    acc_raw, gyro_raw = imu.intrinsics.raw_from_true(out["accel"], out["gyro"])
    out["accel"], out["gyro"] = acc_raw, gyro_raw
    out["temp"] = nm.temp_c + nm.temp_drift_c_per_s * t
    imu.index += n
    return out


def stream_quirks(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray | None,
    seed: int = 0,
    rate_hz: float = 100.0,
    drop: int = 0,
    clock_tick_s: float = 0.0,
    jitter_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    """What a real link and clock do to a stream: ``drop`` isolated samples (away
    from the ends, each its own gap), stamps jittered (std ``jitter_s`` s, clipped
    at ±0.4 periods), then floored to a coarse ``clock_tick_s``. Returns the new
    arrays and a dict for the truth file (``dropped_indices``, ``clock_tick_s``,
    ``jitter_s``; empty when nothing was done)."""
    info: dict[str, Any] = {}
    if drop:
        rng = np.random.default_rng(seed + 7919)
        n = t.shape[0]
        if drop * 3 > n:
            raise ValueError(f"cannot drop {drop} samples of {n}")
        picks = np.sort(rng.choice(np.arange(1, (n - 1) // 3), size=drop, replace=False)) * 3
        keep = np.ones(n, bool)
        keep[picks] = False
        t, accel, gyro = t[keep], accel[keep], gyro[keep]
        temp = None if temp is None else temp[keep]
        info["dropped_indices"] = picks.tolist()
    if jitter_s > 0:
        rng = np.random.default_rng(seed + 104729)
        lim = 0.4 / rate_hz
        t = t + np.clip(rng.normal(0.0, jitter_s, t.shape[0]), -lim, lim)
        info["jitter_s"] = jitter_s
    if clock_tick_s > 0:
        # the device clock has a coarse tick: stamps repeat at a steady rate
        t = np.floor(t / clock_tick_s + 1e-9) * clock_tick_s
        info["clock_tick_s"] = clock_tick_s
    return t, accel, gyro, temp, info
