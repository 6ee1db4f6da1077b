"""Temperature calibration: sensor offsets (and accel scale) as polynomials in temperature.

Pure numpy/scipy, no project imports (DESIGN section 1).

Sign convention: everything here is an **offset** in the firmware's sense, what the
raw reading shows in excess of the truth (``raw = truth + offset(T)``), i.e. minus
the model bias of DESIGN section 2. Both firmwares subtract such an offset:
ArduPilot ``v -= poly(T - 35) - poly(CALTEMP - 35)`` (AP_InertialSensor_tempcal.cpp,
``correct_sensor``), PX4 ``data - thermal_offset - offset``
(src/lib/sensor_calibration/Accelerometer.hpp, ``Correct``).

The station's fit (:func:`fit_thermal`) works on still segments, possibly at several
poses: the data are averaged in blocks of ``bin_s`` seconds; per IMU axis the block
means are ``pose constant + p(T)`` (accel: one constant per pose, which removes the
gravity component of that pose exactly, axis by axis; gyro: one constant, the rate
is zero at rest) with ``p`` a cubic in ``z = (T - t_center) / half_span`` without a
constant term for the accelerometer (its absolute offset at a temperature belongs
to the multi-position fit) and with one for the gyroscope. Where the accelerometer
was held at poses with different gravity components along an axis at several
temperatures, a linear scale-temperature coefficient is fitted too (``raw =
(1 + k (T - t_center)) g_pose + ...``); no firmware stores it, so it is reported only.

Robust: Huber IRLS on the block means (scale from the MAD). Honest 1-sigma: the
noise is modelled as white plus a random-walk drift (white variance from neighbouring
blocks; the drift intensity by restricted maximum likelihood pooled over the three
axes, its posterior mean under a prior uniform in the intensity, or at least a known
``ThermalOptions.drift_walk``) and the covariance is the sandwich ``B X^T W S W X B``
under that noise covariance ``S``: slow drift makes the blocks correlated, which a
plain LS covariance would ignore. ``n_eff`` is the effective number of independent
blocks.

The firmware's own on-board methods, re-implemented for comparisons, are in
:mod:`station.calibration.thermal_onboard`; a thermal plan and its progress in
:mod:`station.calibration.thermal_plan`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from station.calibration.errors import CalibrationError, InvalidInputError
from station.calibration.thermal_noise import (
    DriftEvidence,
    drift_evidence,
    pool_groups,
    pooled_drift_intensity,
)

SENSORS = ("accelerometer", "gyroscope")
AXES = ("x", "y", "z")

# ArduPilot AP_InertialSensor_tempcal.cpp: "#define TEMP_REFERENCE 35.0" (fixed
# reference of the stored polynomial in current ArduPilot) and "#define SCALE_FACTOR
# 1.0e6" (stored coefficients are the polynomial's times 1e6).
ARDUPILOT_TEMP_REFERENCE = 35.0
ARDUPILOT_SCALE_FACTOR = 1.0e6
# AP_InertialSensor_tempcal.cpp: TEMP_RANGE_MIN is 10 in current ArduPilot (the span
# learning needs before it may finish); the first version (4.1 development) had 15
# and a reference at mid-range (0.5 * (TMAX + start temperature)).
ARDUPILOT_TEMP_RANGE_MIN = {"current": 10.0, "original": 15.0}
# AP_InertialSensor_tempcal.cpp, Learn::add_sample: a bin closes after at least 100
# samples and a filtered temperature rise of 0.5 °C; Learn::reset:
# temp_filter.set_cutoff_frequency(1000, 0.5) (a 2-pole Butterworth as if sampled at
# 1 kHz, cutoff 0.5 Hz, whatever the real rate).
ARDUPILOT_BIN_MIN_SAMPLES = 100
ARDUPILOT_BIN_MIN_RISE_C = 0.5
ARDUPILOT_TEMP_FILTER = (1000.0, 0.5)
# PX4 temperature_calibration/task.cpp: defaults of SYS_CAL_TDEL (24 °C rise needed),
# SYS_CAL_TMIN (5 °C: wait until at least this warm) and SYS_CAL_TMAX (10 °C: refuse to
# start warmer than this, TC_ERROR_INITIAL_TEMP_TOO_HIGH).
PX4_SYS_CAL_TDEL = 24.0
PX4_SYS_CAL_TMIN = 5.0
PX4_SYS_CAL_TMAX = 10.0
#: span the station recommends (ArduPilot's original code wanted 15 °C; more is better)
RECOMMENDED_SPAN_C = 15.0


class ThermalSpanError(CalibrationError):
    """The temperature did not vary enough for a polynomial in temperature."""

    code = "thermal_span_too_small"


# ------------------------------------------------------------------ inputs
@dataclass
class StillSegment:
    """One still interval: the device did not move, the temperature may have changed.

    ``t`` (n,) s device clock, ``accel`` (n, 3) and ``gyro`` (n, 3) uncorrected raw
    (SI for firmware parameters: m/s², rad/s), ``temp`` (n,) °C. ``pose`` labels the
    orientation: segments with the same label were at the same orientation (the
    accelerometer's gravity component is removed per pose).
    """

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray
    pose: int = 0


@dataclass(frozen=True)
class ThermalOptions:
    """``bin_s``: block length (s) the samples are averaged over; ``huber_k``: Huber
    threshold in robust sigmas; ``min_span_c``: below this span the fit is refused;
    ``fit_scale``: try the accelerometer scale-temperature coefficient where observable;
    ``gyro_per_pose``: one gyro constant per pose (absorbs the Earth's rate, ≤ 7.3e-5
    rad/s, which differs between poses) instead of one for all."""

    bin_s: float = 2.0
    huber_k: float = 2.5
    irls_iterations: int = 12
    min_span_c: float = 3.0
    fit_scale: bool = True
    gyro_per_pose: bool = False
    grid_points: int = 61
    #: known drift (random-walk) intensity per sensor, raw units/√s (e.g. the product's
    #: Allan-deviation spec); used as a floor of the estimate, which one record
    #: determines poorly. Keys "accelerometer", "gyroscope"; None: estimate only.
    drift_walk: Mapping[str, float] | None = None


# ----------------------------------------------------------- polynomials
def shift_polynomial(
    coef: np.ndarray, cov: np.ndarray | None, old_ref: float, new_ref: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Re-express ``sum c_k (T - old_ref)^k`` about ``new_ref``.

    ``coef`` (..., 4) lowest order first, ``cov`` (..., 4, 4) or None. Exact linear
    map (binomial expansion), so the covariance maps as ``J C J^T``.
    """
    d = float(new_ref) - float(old_ref)
    j = np.zeros((4, 4))
    for k in range(4):  # c_k (x' + d)^k = sum_m binom(k, m) d^(k-m) x'^m
        for m in range(k + 1):
            j[m, k] = math.comb(k, m) * d ** (k - m)
    new = np.asarray(coef, float) @ j.T
    new_cov = None if cov is None else j @ np.asarray(cov, float) @ j.T
    return new, new_cov


def eval_polynomial(coef: np.ndarray, ref: float, temp: np.ndarray) -> np.ndarray:
    """``coef`` (3, 4) lowest order first about ``ref`` at ``temp`` (n,) → (n, 3)."""
    x = np.asarray(temp, float)[:, None] - ref
    c = np.asarray(coef, float)
    return c[:, 0] + x * (c[:, 1] + x * (c[:, 2] + x * c[:, 3]))


@dataclass
class FirmwarePolynomial:
    """A thermal correction as a firmware applies it: ``offset(T)`` per axis.

    ``coef`` (3, 4) lowest order first about ``reference`` °C, the temperature clamped
    to ``[tmin, tmax]`` as both firmwares do (ArduPilot ``constrain_float(temperature,
    temp_min, temp_max)`` in correct_sensor; PX4 ``calc_thermal_offsets_3D``).
    """

    coef: np.ndarray
    reference: float
    tmin: float
    tmax: float
    method: str = ""

    def offset(self, temp: np.ndarray) -> np.ndarray:
        return eval_polynomial(self.coef, self.reference, np.clip(temp, self.tmin, self.tmax))

    def relative(self, temp: np.ndarray, t_cal: float) -> np.ndarray:
        """Offset change from ``t_cal`` (where the multi-position offsets were taken)."""
        return self.offset(np.asarray(temp, float)) - self.offset(np.array([t_cal]))


# ----------------------------------------------------------------- result
@dataclass
class SensorThermal:
    """One sensor's thermal fit. Polynomials about ``ThermalFit.t_center``."""

    coef: np.ndarray  # (3, 4) offset polynomial in x = T - t_center, lowest order first
    cov: np.ndarray  # (3, 4, 4)
    constant_known: bool  # gyro: c0 is the absolute offset; accel: c0 = 0 (pose constants)
    residual_rms: np.ndarray  # (3,) of the block means, raw units
    n_blocks: int
    n_eff: np.ndarray  # (3,) effective independent blocks
    outliers: np.ndarray  # (3,) blocks with Huber weight < 0.5
    drift_walk: np.ndarray  # (3,) random-walk intensity of the residuals, raw units/√s
    scale_tc: np.ndarray  # (3,) per °C (NaN where not observable)
    scale_tc_std: np.ndarray
    scale_observable: np.ndarray  # (3,) bool
    pose_constants: dict[int, np.ndarray] = field(default_factory=dict)
    plot: dict[str, np.ndarray] = field(default_factory=dict)
    #: records (IMUs of one board, units of one run) the drift intensity was pooled over
    drift_pooled: int = 1

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2), 0.0))


@dataclass
class ThermalFit:
    """Result of :func:`fit_thermal`; ``to_record()`` is JSON-serialisable."""

    t_center: float
    t_min: float
    t_max: float
    accelerometer: SensorThermal
    gyroscope: SensorThermal
    samples: int
    bin_s: float
    flags: list[dict[str, str]] = field(default_factory=list)

    @property
    def span(self) -> float:
        return self.t_max - self.t_min

    def sensor(self, name: str) -> SensorThermal:
        if name not in SENSORS:
            raise InvalidInputError(f"sensor must be one of {SENSORS}, not {name!r}")
        return getattr(self, name)

    def coefficients(self, sensor: str, reference: float) -> tuple[np.ndarray, np.ndarray]:
        """(3, 4) coefficients about ``reference`` °C and their (3, 4, 4) covariance."""
        s = self.sensor(sensor)
        c, cov = shift_polynomial(s.coef, s.cov, self.t_center, reference)
        return c, cov

    def offset(self, sensor: str, temp: np.ndarray) -> np.ndarray:
        """Fitted offset (n, 3) at ``temp`` (n,) °C (accel: relative to t_center)."""
        s = self.sensor(sensor)
        return eval_polynomial(s.coef, self.t_center, np.asarray(temp, float))

    def offset_std(self, sensor: str, temp: np.ndarray, *, relative_to: float | None = None):
        """1-sigma (n, 3) of the fitted offset (of its change from ``relative_to``)."""
        s = self.sensor(sensor)
        x = np.asarray(temp, float) - self.t_center
        v = np.stack([np.ones_like(x), x, x**2, x**3], axis=1)
        if relative_to is not None:
            x0 = relative_to - self.t_center
            v = v - np.array([1.0, x0, x0**2, x0**3])
        var = np.einsum("nk,akl,nl->na", v, s.cov, v)
        return np.sqrt(np.maximum(var, 0.0))

    def as_firmware(
        self, sensor: str, reference: float, *, drop_constant: bool
    ) -> FirmwarePolynomial:
        c, _ = self.coefficients(sensor, reference)
        if drop_constant:
            c = c.copy()
            c[:, 0] = 0.0
        return FirmwarePolynomial(c, reference, self.t_min, self.t_max, "station")

    def to_record(self) -> dict[str, Any]:
        def sensor_record(s: SensorThermal) -> dict[str, Any]:
            return {
                "reference_c": self.t_center,
                "coefficients": s.coef.tolist(),
                "covariance": s.cov.tolist(),
                "std": s.std.tolist(),
                "constant_known": bool(s.constant_known),
                "residual_rms": s.residual_rms.tolist(),
                "n_blocks": int(s.n_blocks),
                "n_eff": s.n_eff.tolist(),
                "outlier_blocks": s.outliers.astype(int).tolist(),
                "drift_walk": s.drift_walk.tolist(),
                "drift_pooled_records": int(s.drift_pooled),
                "scale_tc_per_c": [None if not np.isfinite(v) else float(v) for v in s.scale_tc],
                "scale_tc_std": [None if not np.isfinite(v) else float(v) for v in s.scale_tc_std],
                "scale_observable": [bool(v) for v in s.scale_observable],
                "plot": {k: np.asarray(v).tolist() for k, v in s.plot.items()},
            }

        return {
            "schema": "station.thermal/1",
            "offset_sign": "raw = truth + offset(T) (the firmware's sense; minus the model bias)",
            "polynomial": "offset(T) = c0 + c1 x + c2 x^2 + c3 x^3, x = T - reference_c",
            "temperature": {
                "min": self.t_min,
                "max": self.t_max,
                "center": self.t_center,
                "span": self.span,
                "recommended_span": RECOMMENDED_SPAN_C,
            },
            "samples": self.samples,
            "bin_s": self.bin_s,
            "accelerometer": sensor_record(self.accelerometer),
            "gyroscope": sensor_record(self.gyroscope),
            "flags": list(self.flags),
        }


# ------------------------------------------------------------------- blocks
def _check_segments(segments: Sequence[StillSegment]) -> None:
    if not segments:
        raise InvalidInputError(
            "no still segments were given", hint="record the device still while it warms"
        )
    for i, s in enumerate(segments):
        n = np.shape(s.t)[0]
        shapes = (np.shape(s.accel), np.shape(s.gyro), np.shape(s.temp))
        if shapes != ((n, 3), (n, 3), (n,)):
            raise InvalidInputError(
                f"segment {i}: t {np.shape(s.t)}, accel {shapes[0]}, gyro {shapes[1]}, "
                f"temp {shapes[2]} do not fit together (want (n,), (n,3), (n,3), (n,))"
            )
        for name in ("t", "accel", "gyro", "temp"):
            if not np.all(np.isfinite(getattr(s, name))):
                raise InvalidInputError(
                    f"segment {i}: {name} holds NaN or inf",
                    hint="the device must send a temperature with every sample",
                )
        if n > 1 and np.any(np.diff(s.t) <= 0):
            raise InvalidInputError(f"segment {i}: time is not strictly increasing")


def block_means(segments: Sequence[StillSegment], bin_s: float) -> dict[str, np.ndarray]:
    """Average each segment in blocks of ``bin_s`` s (a shorter last block is kept when
    it has at least half the samples of a full one). Keys: ``temp`` (m,), ``accel``,
    ``gyro`` (m, 3), ``pose``, ``segment``, ``count`` (m,), ``t`` (m,) block mid time."""
    ids, offset, keep_rows = [], 0, []
    for k, s in enumerate(segments):
        t = np.asarray(s.t, float)
        b = np.floor((t - t[0]) / bin_s).astype(np.int64)
        ids.append(b + offset)
        keep_rows.append(np.full(b.max() + 1 if len(b) else 0, k))
        offset += int(b.max()) + 1 if len(b) else 0
    bid = np.concatenate(ids)
    seg_of_block = np.concatenate(keep_rows)
    cat = {
        n: np.concatenate([np.asarray(getattr(s, n), float) for s in segments])
        for n in ("t", "accel", "gyro", "temp")
    }
    count = np.bincount(bid, minlength=offset).astype(float)
    out = {"count": count, "segment": seg_of_block}
    out["pose"] = np.array([segments[k].pose for k in seg_of_block], dtype=np.int64)
    for n in ("t", "temp"):
        out[n] = np.bincount(bid, cat[n], minlength=offset) / np.maximum(count, 1)
    for n in ("accel", "gyro"):
        out[n] = (
            np.stack([np.bincount(bid, cat[n][:, a], minlength=offset) for a in range(3)], axis=1)
            / np.maximum(count, 1)[:, None]
        )
    full = np.median(count[count > 0]) if np.any(count > 0) else 0
    good = count >= max(2.0, 0.5 * full)
    return {k: v[good] for k, v in out.items()}


# ------------------------------------------------------------- robust fit
def _huber_irls(x: np.ndarray, y: np.ndarray, k: float, iterations: int):
    """Huber-weighted least squares; returns (beta, weights, residuals)."""
    w = np.ones_like(y)
    beta = np.linalg.lstsq(x, y, rcond=None)[0]
    for _ in range(iterations):
        r = y - x @ beta
        scale = 1.4826 * np.median(np.abs(r - np.median(r)))
        if not scale > 0:
            break
        a = np.abs(r) / (k * scale)
        w_new = np.where(a <= 1.0, 1.0, 1.0 / np.maximum(a, 1e-300))
        sw = np.sqrt(w_new)
        beta_new = np.linalg.lstsq(x * sw[:, None], y * sw, rcond=None)[0]
        done = np.allclose(beta_new, beta, rtol=1e-10, atol=1e-14 * (1 + np.abs(beta).max()))
        beta, w = beta_new, w_new
        if done:
            break
    return beta, w, y - x @ beta


def _model_cov(
    x: np.ndarray, w: np.ndarray, tb: np.ndarray, s_w2: float, q: float
) -> tuple[np.ndarray, float]:
    """Sandwich covariance of the weighted LS fit under white noise + random walk.

    ``cov = B X^T W S W X B`` with ``B = (X^T W X)^-1`` and ``S = s_w^2 I + q min(t_i, t_j)``
    (the drift's covariance since the start); (cov, n_eff)."""
    n = x.shape[0]
    bread = np.linalg.pinv((x * w[:, None]).T @ x)
    u = x * w[:, None]
    meat = s_w2 * (u.T @ u)
    # sum_ij min(t_i, t_j) u_i u_j^T without the (n, n) matrix: with times sorted,
    # min(t_i, t_j) = sum over k <= min(i, j) of dt_k, so it is sum_k dt_k C_k C_k^T
    # with C_k the sum of the rows from k on
    order = np.argsort(tb, kind="stable")
    ts = tb[order] - tb.min()
    dt = np.diff(np.concatenate([[0.0], ts]))
    c = np.cumsum(u[order][::-1], axis=0)[::-1]
    ones = np.arange(n, 0, -1, dtype=float)
    if q > 0:
        meat += q * ((c * dt[:, None]).T @ c)
    cov = bread @ meat @ bread
    # effective independent blocks: n times the white-noise variance of the mean over
    # the model's (n for white noise, fewer with drift)
    trace = n * s_w2 + q * float(np.sum(ts))
    total = n * s_w2 + q * float(np.sum(dt * ones**2))
    n_eff = float(np.clip(n * trace / max(total, 1e-300), 1.0, n))
    return cov, n_eff


@dataclass
class _SensorDesign:
    """One sensor's robust fit before its noise model: what :func:`_sensor_result` needs."""

    sensor: str
    blocks: dict[str, np.ndarray]
    ind: np.ndarray  # (m, npose) pose indicator columns (gyro: one column of ones)
    per_pose: bool
    fits: list  # per axis (x, y, beta, w, r, use_scale)
    evidence: DriftEvidence


def _sensor_design(
    blocks: dict[str, np.ndarray],
    sensor: str,
    t_center: float,
    half_span: float,
    opt: ThermalOptions,
    accel_offset: np.ndarray | None,
) -> _SensorDesign:
    key = "accel" if sensor == "accelerometer" else "gyro"
    y_all = blocks[key]
    temp = blocks["temp"]
    z = (temp - t_center) / half_span
    poses = np.unique(blocks["pose"])
    per_pose = sensor == "accelerometer" or opt.gyro_per_pose
    if per_pose:
        ind = (blocks["pose"][:, None] == poses[None, :]).astype(float)
    else:
        ind = np.ones((len(temp), 1))
    m = len(temp)
    fits = []
    for a in range(3):
        y = y_all[:, a]
        cols = [ind, np.stack([z, z**2, z**3], axis=1)]
        use_scale = False
        if sensor == "accelerometer" and opt.fit_scale and len(poses) >= 2:
            g_pose = np.array([np.mean(y[blocks["pose"] == p]) for p in poses])
            # the scale acts on the reading without the static offset; an error there
            # leaks k * offset into the linear term, so take the multi-position offset,
            # else the midpoint of opposite poses (faces at about +g and -g)
            if accel_offset is not None:
                g_pose = g_pose - accel_offset[a]
            elif g_pose.max() - g_pose.min() > 1.5 * 9.80665:
                g_pose = g_pose - 0.5 * (g_pose.max() + g_pose.min())
            use_scale = _scale_observable(g_pose, poses, blocks["pose"], temp)
            if use_scale:
                g_block = g_pose[np.searchsorted(poses, blocks["pose"])]
                cols.append((g_block * z)[:, None])
        x = np.concatenate(cols, axis=1)
        if m <= x.shape[1] + 2:
            raise ThermalSpanError(
                f"{m} blocks of {opt.bin_s:g} s are too few for the {x.shape[1]} terms "
                f"of the {sensor} fit",
                hint="record longer (the fit wants minutes of still data over the ramp)",
            )
        beta, w, r = _huber_irls(x, y, opt.huber_k, opt.irls_iterations)
        fits.append((x, y, beta, w, r, use_scale))
    # pseudo-observations with Huber-clipped residuals: outliers do not inflate the noise
    evidence = drift_evidence(
        [f[0] for f in fits], [f[1] - f[4] + f[3] * f[4] for f in fits], blocks["t"]
    )
    return _SensorDesign(sensor, blocks, ind, per_pose, fits, evidence)


def _sensor_result(
    d: _SensorDesign, half_span: float, t_center: float, q: float, opt: ThermalOptions
) -> tuple[SensorThermal, list[dict[str, str]]]:
    """Coefficients, covariance under white noise + drift of intensity ``q``, plot."""
    sensor, blocks, ind, per_pose, fits = d.sensor, d.blocks, d.ind, d.per_pose, d.fits
    key = "accel" if sensor == "accelerometer" else "gyro"
    temp = blocks["temp"]
    poses = np.unique(blocks["pose"])
    s_w2 = d.evidence.white
    flags: list[dict[str, str]] = []
    m = len(temp)
    coef = np.zeros((3, 4))
    cov = np.zeros((3, 4, 4))
    rms, neff, outl, bw = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    stc, stc_sd = np.full(3, np.nan), np.full(3, np.nan)
    observable = np.zeros(3, bool)
    pose_const: dict[int, np.ndarray] = {int(p): np.zeros(3) for p in poses}
    corrected = np.zeros((m, 3))
    raw_plot = np.zeros((m, 3))
    weights = np.zeros((m, 3))
    scale_to = np.diag([half_span, half_span**2, half_span**3])  # z-coefs → x-coefs
    for a, (x, y, beta, w, r, use_scale) in enumerate(fits):
        c_z, n_eff = _model_cov(x, w, blocks["t"], float(s_w2[a]), q)
        npose = ind.shape[1]
        poly_z = beta[npose : npose + 3]
        poly_cov_z = c_z[npose : npose + 3, npose : npose + 3]
        coef[a, 1:] = poly_z / np.diag(scale_to)
        cov[a, 1:, 1:] = poly_cov_z / np.outer(np.diag(scale_to), np.diag(scale_to))
        if not per_pose:  # the gyro's constant is the absolute offset at t_center
            coef[a, 0] = beta[0]
            cov[a, 0, 0] = c_z[0, 0]
            cov[a, 0, 1:] = c_z[0, 1:4] / np.diag(scale_to)
            cov[a, 1:, 0] = cov[a, 0, 1:]
        for i, p in enumerate(poses if per_pose else poses[:1]):
            pose_const[int(p)][a] = beta[i]
        if use_scale:
            stc[a] = beta[-1] / half_span
            stc_sd[a] = math.sqrt(max(c_z[-1, -1], 0.0)) / half_span
            observable[a] = True
        const_part = ind @ beta[:npose]
        raw_plot[:, a] = y - (const_part if per_pose else 0.0)
        if use_scale:
            raw_plot[:, a] -= x[:, -1] * beta[-1]
        corrected[:, a] = y - x @ beta + (0.0 if per_pose else beta[0])
        rms[a] = math.sqrt(float(np.sum(w * r**2) / max(np.sum(w), 1)))
        neff[a], outl[a], bw[a] = n_eff, int(np.sum(w < 0.5)), math.sqrt(q)
        weights[:, a] = w
    if np.any(outl > 0.05 * m):
        flags.append(
            {
                "code": f"thermal_{key}_outliers",
                "severity": "warning",
                "message": f"{sensor}: {int(outl.max())} of {m} blocks down-weighted as outliers "
                "(bumps or steps during the ramp?)",
            }
        )
    order = np.argsort(temp, kind="stable")
    grid = np.linspace(temp.min(), temp.max(), opt.grid_points)
    xg = grid - t_center
    curve = coef[:, 0] + xg[:, None] * (
        coef[:, 1] + xg[:, None] * (coef[:, 2] + xg[:, None] * coef[:, 3])
    )
    v = np.stack([np.ones_like(xg), xg, xg**2, xg**3], axis=1)
    band = np.sqrt(np.maximum(np.einsum("nk,akl,nl->na", v, cov, v), 0.0))
    plot = {
        "temp": temp[order],
        "raw": raw_plot[order],
        "corrected": corrected[order],
        "weight": weights[order],
        "grid_temp": grid,
        "curve": curve,
        "band": band,
    }
    res = SensorThermal(
        coef, cov, not per_pose, rms, m, neff, outl, bw, stc, stc_sd, observable, pose_const, plot
    )
    return res, flags


def _scale_observable(
    g_pose: np.ndarray, poses: np.ndarray, block_pose: np.ndarray, temp: np.ndarray
) -> bool:
    """Scale over temperature is separable from the offset only where poses with
    clearly different gravity components were each seen over a temperature range.
    Margins (0.25 g, 3 °C) keep the decision away from floating-point ties."""
    spans = np.array([np.ptp(temp[block_pose == p]) for p in poses])
    g = 9.80665
    up = (g_pose > 0.25 * g) & (spans >= 3.0)
    down = (g_pose < -0.25 * g) & (spans >= 3.0)
    return bool(up.any() and down.any())


@dataclass
class _ImuDesign:
    t_min: float
    t_max: float
    samples: int
    flags: list[dict[str, str]]
    sensors: dict[str, _SensorDesign]

    @property
    def t_center(self) -> float:
        return 0.5 * (self.t_min + self.t_max)

    @property
    def half_span(self) -> float:
        return 0.5 * (self.t_max - self.t_min)


def _imu_design(
    segments: Sequence[StillSegment], opt: ThermalOptions, accel_offset: np.ndarray | None
) -> _ImuDesign:
    _check_segments(segments)
    blocks = block_means(segments, opt.bin_s)
    temp = blocks["temp"]
    if len(temp) < 8:
        raise ThermalSpanError(
            f"only {len(temp)} blocks of {opt.bin_s:g} s of still data",
            hint="record at least several minutes still over the temperature ramp",
        )
    t_min, t_max = float(temp.min()), float(temp.max())
    span = t_max - t_min
    if span < opt.min_span_c:
        raise ThermalSpanError(
            f"the temperature covered only {span:.1f} °C ({t_min:.1f} to {t_max:.1f} °C); "
            f"a polynomial in temperature needs at least {opt.min_span_c:g} °C",
            hint=f"ramp the chamber (or let the board warm) over {RECOMMENDED_SPAN_C:g} °C or more",
        )
    t_center, half = 0.5 * (t_min + t_max), 0.5 * span
    flags: list[dict[str, str]] = []
    if span < RECOMMENDED_SPAN_C:
        flags.append(
            {
                "code": "thermal_span_short",
                "severity": "warning",
                "message": f"the temperature covered {span:.1f} °C; {RECOMMENDED_SPAN_C:g} °C or "
                "more is recommended (ArduPilot's learning wanted 15 °C, now 10 °C)",
            }
        )
    sensors = {
        "accelerometer": _sensor_design(blocks, "accelerometer", t_center, half, opt, accel_offset),
        "gyroscope": _sensor_design(blocks, "gyroscope", t_center, half, opt, None),
    }
    n = int(sum(len(s.t) for s in segments))
    return _ImuDesign(t_min, t_max, n, flags, sensors)


def fit_thermal(
    segments: Sequence[StillSegment],
    *,
    options: ThermalOptions | None = None,
    accel_offset: np.ndarray | None = None,
) -> ThermalFit:
    """Fit offset(T) per axis for the accelerometer and gyroscope of one IMU.

    ``segments``: still intervals (see :class:`StillSegment`), raw uncorrected data.
    ``accel_offset`` (3,): the multi-position fit's offset (raw units), only used to
    take the gravity component of each pose for the scale term (default 0).
    Raises InvalidInputError (shapes, NaN), ThermalSpanError (span or data too small).
    The drift intensity comes from this record alone; for the IMUs of one board (or
    the units of one fixture run) :func:`fit_thermal_imus` pools it.
    """
    offsets = None if accel_offset is None else {"imu": accel_offset}
    return fit_thermal_imus({"imu": segments}, options=options, accel_offsets=offsets)["imu"]


def fit_thermal_imus(
    segments: Mapping[str, Sequence[StillSegment]],
    *,
    options: ThermalOptions | None = None,
    accel_offsets: Mapping[str, np.ndarray] | None = None,
    pool_drift: bool = True,
) -> dict[str, ThermalFit]:
    """:func:`fit_thermal` for several IMUs that went through one ramp together (a
    board's IMUs, a fixture's units), keyed as ``segments``.

    With ``pool_drift`` the random-walk intensity of each sensor type is one value for
    the IMUs of one kind (white noise within ``thermal_noise.POOL_WHITE_RATIO``): their
    likelihoods multiply, which determines it far better than one record does (see
    :mod:`station.calibration.thermal_noise`). Everything else is per IMU. Errors as
    :func:`fit_thermal`, naming the IMU."""
    opt = options or ThermalOptions()
    if not opt.bin_s > 0:
        raise InvalidInputError(f"bin_s must be positive, not {opt.bin_s!r}")
    if not segments:
        raise InvalidInputError("no IMU was given", hint="pass each IMU's still segments")
    designs: dict[str, _ImuDesign] = {}
    for name, segs in segments.items():
        off = None if accel_offsets is None else accel_offsets.get(name)
        try:
            designs[name] = _imu_design(segs, opt, off)
        except CalibrationError as e:
            if len(segments) > 1:
                e.message = f"{name}: {e.message}"
                e.args = (e.message,)
            raise
    names = list(designs)
    out_sensors: dict[str, dict[str, tuple[SensorThermal, list]]] = {n: {} for n in names}
    for sensor in SENSORS:
        evidence = [designs[n].sensors[sensor].evidence for n in names]
        groups = pool_groups(evidence) if pool_drift else [[i] for i in range(len(names))]
        for group in groups:
            q = pooled_drift_intensity([evidence[i] for i in group])
            if opt.drift_walk and opt.drift_walk.get(sensor) is not None:
                q = max(q, float(opt.drift_walk[sensor]) ** 2)
            for i in group:
                d = designs[names[i]]
                res, f = _sensor_result(d.sensors[sensor], d.half_span, d.t_center, q, opt)
                res.drift_pooled = len(group)
                out_sensors[names[i]][sensor] = (res, f)
    fits: dict[str, ThermalFit] = {}
    for n in names:
        d = designs[n]
        (acc, f1), (gyr, f2) = out_sensors[n]["accelerometer"], out_sensors[n]["gyroscope"]
        fits[n] = ThermalFit(
            d.t_center, d.t_min, d.t_max, acc, gyr, d.samples, opt.bin_s, d.flags + f1 + f2
        )
    return fits


def segments_from_intervals(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    *,
    pose_tolerance_deg: float = 10.0,
) -> list[StillSegment]:
    """Still segments from a recording and its still intervals (sample index ranges
    ``[starts[k], ends[k])``, e.g. the static detector's), poses labelled by their mean
    gravity direction: intervals within ``pose_tolerance_deg`` of an earlier pose share
    its label (first come, first labelled: deterministic)."""
    starts, ends = np.asarray(starts, int), np.asarray(ends, int)
    if starts.shape != ends.shape or np.any(ends <= starts):
        raise InvalidInputError("still intervals must be pairs start < end (sample indices)")
    means = np.array([np.mean(accel[a:b], axis=0) for a, b in zip(starts, ends, strict=True)])
    dirs = means / np.maximum(np.linalg.norm(means, axis=1, keepdims=True), 1e-12)
    cos_tol = math.cos(math.radians(pose_tolerance_deg))
    labels: list[int] = []
    centres: list[np.ndarray] = []
    for d in dirs:  # one step per interval (tens), not per sample
        hit = [i for i, c in enumerate(centres) if float(c @ d) >= cos_tol]
        if hit:
            labels.append(hit[0])
        else:
            centres.append(d)
            labels.append(len(centres) - 1)
    return [
        StillSegment(t[a:b], accel[a:b], gyro[a:b], temp[a:b], pose)
        for a, b, pose in zip(starts, ends, labels, strict=True)
    ]


# ------------------------------------------------------------ verification
def verify_two_temperatures(
    low: StillSegment,
    high: StillSegment,
    *,
    fit: ThermalFit | None = None,
    corrected: bool = True,
    k_sigma: float = 4.0,
    floor: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Check thermally corrected still data at two temperatures (same pose).

    With ``corrected`` True the segments are the device's output with its thermal
    correction on; else the ``fit`` is applied here first. The mean readings at the
    two temperatures must agree per axis within ``k_sigma`` × (noise of the two means,
    from their own scatter, + the fit's band of the change between the two
    temperatures) + ``floor`` (raw units per sensor; default accel 0.003 m/s²,
    gyro 2e-4 rad/s). Returns ``{"ok", "temps", "sensors": {name: {"difference",
    "limit", "ok"}}}``.
    """
    if low.pose != high.pose:
        raise InvalidInputError("the two verification segments must be at the same pose")
    floors = {"accelerometer": 0.003, "gyroscope": 2e-4, **(floor or {})}
    ta, tb = float(np.mean(low.temp)), float(np.mean(high.temp))
    out: dict[str, Any] = {"temps": [ta, tb], "sensors": {}}
    ok_all = True
    for sensor, key in (("accelerometer", "accel"), ("gyroscope", "gyro")):
        ya, yb = np.asarray(getattr(low, key), float), np.asarray(getattr(high, key), float)
        if not corrected:
            if fit is None:
                raise InvalidInputError("uncorrected data need the fit to correct them")
            ya = ya - fit.offset(sensor, low.temp)
            yb = yb - fit.offset(sensor, high.temp)
        diff = yb.mean(axis=0) - ya.mean(axis=0)
        var = ya.var(axis=0) / _n_eff_series(ya) + yb.var(axis=0) / _n_eff_series(yb)
        if fit is not None:
            var = var + fit.offset_std(sensor, np.array([tb]), relative_to=ta)[0] ** 2
        limit = k_sigma * np.sqrt(var) + floors[sensor]
        ok = np.abs(diff) <= limit
        ok_all &= bool(ok.all())
        out["sensors"][sensor] = {
            "difference": diff.tolist(),
            "limit": limit.tolist(),
            "ok": bool(ok.all()),
        }
    out["ok"] = ok_all
    return out


def _n_eff_series(y: np.ndarray) -> np.ndarray:
    """Effective number of independent samples per column (AR(1) approximation)."""
    n = y.shape[0]
    if n < 4:
        return np.full(y.shape[1], float(max(n, 1)))
    d = y - y.mean(axis=0)
    rho = np.sum(d[1:] * d[:-1], axis=0) / np.maximum(np.sum(d * d, axis=0), 1e-300)
    rho = np.clip(rho, 0.0, 0.99)
    return n * (1 - rho) / (1 + rho)


_MOVED = {
    "ardupilot_learn": "station.calibration.thermal_onboard",
    "px4_onboard_fit": "station.calibration.thermal_onboard",
    "ThermalPlan": "station.calibration.thermal_plan",
    "thermal_progress": "station.calibration.thermal_plan",
}


def __getattr__(name: str) -> Any:
    """Names that moved to modules of their own stay importable from here (the import
    line of docs/contracts.md 9.1); imported on first use, as they import this module."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
