"""The calibration entry point: a recording's arrays in, a record of DESIGN section 3 out.

Pipeline: validate (the clock regularised: :mod:`timebase`; saturated samples
masked: :mod:`saturation`) → static detection (candidates chosen by information
among noise-consistent ones; the still start cut short when the device moved)
→ robust accelerometer fit on interval statistics → gyro bias from the initial
still period → gyro fit on the motions between static intervals (noise counted
by its effective samples, :mod:`effective_samples`; accelerometer uncertainty
carried over; the bias pooled over the still poses, or interpolated between
them, ``FitOptions.gyro_bias``) → noise (Allan) of the still period → quality flags.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from station.calibration import (
    accel_fit,
    effective_samples,
    gyro_fit,
    noise,
    quality,
    saturation,
    timebase,
    units,
)
from station.calibration.errors import FitFailedError, InvalidInputError, TooFewPosesError
from station.calibration.model import accel_dr_dtheta, accel_matrix, gyro_matrix
from station.calibration.static_detection import (
    DetectorConfig,
    StaticIntervals,
    detect_static,
    sample_rate,
)

Progress = Callable[[str, float], None]

#: FitOptions.gyro_bias values (see FitOptions)
GYRO_BIAS_OPTIONS = ("pooled", "interpolated", "auto")
#: the gyro_bias_drift flag fires above this reduced χ² of the still poses' rates
DRIFT_CHI2_FLAG = 9.0
#: fewest static intervals (the initial still period included) the engine fits: 9 give
#: the 9 accelerometer parameters and 8 motions for the 12 gyro ones; below
#: quality.RECOMMENDED_POSES the fit says so (few_poses) and its std is honest
MIN_INTERVALS = 9


def _default_detector() -> DetectorConfig:
    return DetectorConfig(min_intervals=MIN_INTERVALS)


@dataclass(frozen=True)
class FitOptions:
    """What to fit.

    accel_model: ``full`` | ``scale_bias`` (misalignment fixed at 0).
    gyro_model: ``full`` | ``scale_bias`` | ``bias`` (T = I, K = nominal scale of
    the detected unit; only the bias from the still period).
    refine_gyro_bias: fit the gyro bias jointly, with the still-period estimate as a prior.
    robust: drop (and report) poses and motions whose residual is an outlier.
    gyro_bias: how the gyro bias behaves over the session.
      ``pooled`` (default): one constant bias, measured by every still pose together.
      ``interpolated``: the bias may drift; during each motion it is linear in
      time between the biases at the still poses before and after it (each
      pose's bias measured by its mean gyro, its noise known from the pose's
      length, and tied to its neighbours by a random walk whose size the poses
      show), so the drift does not leak into misalignment and scale. The
      record's gyroscope ``bias`` (and ``offset``, ``std.bias``) is then the
      bias of the initial still period (the first static interval); every
      pose's is in ``gyroscope.bias_series``. See gyro_fit's module docstring.
      ``auto``: ``pooled``, refitted as ``interpolated`` when the pooled fit
      raises the ``gyro_bias_drift`` flag (identical to ``pooled`` otherwise).
    gyro_nominal_scale: the raw gyro unit's nominal scale when the caller knows it
      (e.g. 1.0: the station's drivers hand rad/s, drivers/units.py). The ``bias``
      model holds the scale there, and motions that cannot determine the scale
      (face poses turned by 180° barely turn about some axes) fall back to the
      ``bias`` model at it instead of the ``gyro_unobservable`` error; None: the
      unit is told from the fitted scales (counts have no nominal).
    """

    accel_model: str = "full"
    gyro_model: str = "full"
    refine_gyro_bias: bool = True
    robust: bool = True
    outlier_sigma: float = 5.0
    detector: DetectorConfig = field(default_factory=_default_detector)
    gyro_bias: str = "pooled"
    gyro_nominal_scale: float | None = None

    def __post_init__(self) -> None:
        if self.gyro_nominal_scale is not None and not (
            math.isfinite(self.gyro_nominal_scale) and self.gyro_nominal_scale > 0
        ):
            raise InvalidInputError(
                f"gyro_nominal_scale must be a positive number, not {self.gyro_nominal_scale!r}"
            )
        if self.accel_model not in ("full", "scale_bias"):
            raise InvalidInputError(
                f"accel_model must be 'full' or 'scale_bias', not {self.accel_model!r}"
            )
        if self.gyro_model not in ("full", "scale_bias", "bias"):
            raise InvalidInputError(
                f"gyro_model must be 'full', 'scale_bias' or 'bias', not {self.gyro_model!r}"
            )
        if self.gyro_bias not in GYRO_BIAS_OPTIONS:
            raise InvalidInputError(
                f"gyro_bias must be 'pooled', 'interpolated' or 'auto', not {self.gyro_bias!r}"
            )


@dataclass
class CalibrationResult:
    """Everything the fit found. Arrays in DESIGN section 2 order; matrices (3, 3)
    with ``a_body = accel_matrix @ (a_raw − accel_offset)`` (likewise gyro)."""

    accel_theta: np.ndarray
    accel_std: np.ndarray
    accel_cov: np.ndarray
    gyro_theta: np.ndarray
    gyro_std: np.ndarray
    gyro_cov: np.ndarray
    accel_residual_rms: float
    gyro_residual_rms: float
    gravity: float
    samples: int
    rate_hz: float
    intervals: StaticIntervals
    options: FitOptions
    poses: list[dict]
    motions: list[dict]
    flags: list[dict]
    noise: dict
    units: dict
    timings: dict
    details: dict = field(default_factory=dict)
    #: the gyro bias model the fit used (``pooled`` | ``interpolated``) and, with
    #: ``interpolated``, the per-pose series (:class:`gyro_fit.GyroFit` ``biases``,
    #: plus ``pose``: the index in ``poses`` of each used interval)
    gyro_bias_model: str = "pooled"
    gyro_bias_series: dict | None = None
    #: the models the fit used: the requested ones, or smaller ones when the poses
    #: cannot determine a parameter group (``held`` says which and why)
    accel_model_used: str = ""
    gyro_model_used: str = ""
    held: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.accel_model_used = self.accel_model_used or self.options.accel_model
        self.gyro_model_used = self.gyro_model_used or self.options.gyro_model

    @property
    def accel_matrix(self) -> np.ndarray:
        return accel_matrix(self.accel_theta)

    @property
    def accel_offset(self) -> np.ndarray:
        return -self.accel_theta[6:9].copy()

    @property
    def gyro_matrix(self) -> np.ndarray:
        return gyro_matrix(self.gyro_theta)

    @property
    def gyro_offset(self) -> np.ndarray:
        return -self.gyro_theta[9:12].copy()

    @property
    def static_intervals(self) -> int:
        return len(self.intervals)

    def apply(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Calibrate raw (n, 3) samples to body-frame m/s² and rad/s."""
        return (accel - self.accel_offset) @ self.accel_matrix.T, (
            gyro - self.gyro_offset
        ) @ self.gyro_matrix.T

    def _gyro_bias_extras(self) -> dict[str, Any]:
        """With the interpolated bias: the per-pose series and its drift range."""
        ser = self.gyro_bias_series
        if ser is None:
            return {}
        b = np.asarray(ser["bias"])
        return {
            "bias_series": {
                "pose": [int(p) for p in ser["pose"]],
                "t": np.asarray(ser["t"]).tolist(),
                "bias": b.tolist(),
                "std": np.asarray(ser["std"]).tolist(),
                "measured": np.asarray(ser["measured"]).tolist(),
                "used": [bool(x) for x in ser["used"]],
            },
            "bias_drift_range": (b.max(axis=0) - b.min(axis=0)).tolist(),
            "bias_walk": np.asarray(ser["walk"]).tolist(),
        }

    def to_record(self) -> dict[str, Any]:
        """DESIGN section 3 record plus extras (docs/contracts.md section 1); JSON-serialisable."""
        a, g = self.accel_theta, self.gyro_theta
        sa, sg = self.accel_std, self.gyro_std
        return {
            "schema": "station.calibration/1",
            "model": "tedaldi",
            "gravity": float(self.gravity),
            "samples": int(self.samples),
            "rate_hz": float(self.rate_hz),
            "static_intervals": len(self.intervals),
            "accelerometer": {
                "misalignment": a[0:3].tolist(),
                "scale": a[3:6].tolist(),
                "bias": a[6:9].tolist(),
                "matrix": self.accel_matrix.tolist(),
                "offset": self.accel_offset.tolist(),
                "std": {
                    "misalignment": sa[0:3].tolist(),
                    "scale": sa[3:6].tolist(),
                    "bias": sa[6:9].tolist(),
                },
                "residual_rms": float(self.accel_residual_rms),
                "model": self.accel_model_used,
                "model_requested": self.options.accel_model,
            },
            "gyroscope": {
                "misalignment": g[0:6].tolist(),
                "scale": g[6:9].tolist(),
                "bias": g[9:12].tolist(),
                "matrix": self.gyro_matrix.tolist(),
                "offset": self.gyro_offset.tolist(),
                "std": {
                    "misalignment": sg[0:6].tolist(),
                    "scale": sg[6:9].tolist(),
                    "bias": sg[9:12].tolist(),
                },
                "residual_rms": float(self.gyro_residual_rms),
                "model": self.gyro_model_used,
                "model_requested": self.options.gyro_model,
                "bias_model": self.gyro_bias_model,
                "bias_model_requested": self.options.gyro_bias,
                **self._gyro_bias_extras(),
            },
            "model_used": {
                "accelerometer": self.accel_model_used,
                "gyroscope": self.gyro_model_used,
                "requested": {
                    "accelerometer": self.options.accel_model,
                    "gyroscope": self.options.gyro_model,
                },
                "held": self.held,
            },
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "quality": {"flags": self.flags, **self.details.get("quality", {})},
            "detector": self.details.get("detector", {}),
            "poses": self.poses,
            "motions": self.motions,
            "noise": self.noise,
            "units": self.units,
        }


# ------------------------------------------------------------------- validation
def _validate(
    t: Any, accel: Any, gyro: Any, gravity: float, init_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict | None]:
    """Arrays as float64, checked; the clock regularised (:func:`timebase.regularise`,
    whose report is the fourth value, None when the stamps were used as they are)."""
    try:
        t = np.asarray(t, dtype=float)
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"the recording is not numeric: {exc}") from exc
    if t.ndim != 1:
        raise InvalidInputError(f"t must have shape (n,), not {t.shape}")
    for name, x in (("accel", accel), ("gyro", gyro)):
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] != t.shape[0]:
            raise InvalidInputError(
                f"{name} must have shape ({t.shape[0]}, 3) like t, not {x.shape}",
                hint="accelerometer and gyroscope must have one row per timestamp",
            )
    for name, x in (("t", t), ("accel", accel), ("gyro", gyro)):
        bad = ~np.isfinite(x)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(len(t), -1).any(axis=1))
            raise InvalidInputError(
                f"{name} has {len(rows)} rows with NaN or inf (first at row {rows[0]})",
                hint="remove or repair those rows",
            )
    if t.shape[0] < 10:
        raise InvalidInputError(f"the recording has only {t.shape[0]} samples")
    t, timing = timebase.regularise(t)
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise InvalidInputError(
            f"timestamps do not increase at row {i + 1} ({t[i]:.6f} → {t[i + 1]:.6f} s)",
            hint="time must be monotonic seconds; re-time a quantised clock from the sample index",
        )
    med = float(np.median(dt))
    if np.any(dt > 10 * med):
        i = int(np.flatnonzero(dt > 10 * med)[0])
        raise InvalidInputError(
            f"a gap of {dt[i]:.3f} s at row {i + 1} (the sample period is {med:.4f} s)",
            hint="the recording lost data there; record again or split it",
        )
    if not (gravity > 0 and math.isfinite(gravity)):
        raise InvalidInputError(f"gravity must be a positive number of m/s², not {gravity}")
    if not (init_s > 0 and math.isfinite(init_s)):
        raise InvalidInputError(f"init_s must be a positive number of seconds, not {init_s}")
    return t, accel, gyro, timing


# -------------------------------------------------------------------- helpers
def _static_samples(
    accel: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The static samples [starts, ends) of accel (n, 3), component-first (3, N),
    and the offset of each interval in them."""
    lens = ends - starts
    offs = np.cumsum(lens) - lens
    idx = np.arange(int(lens.sum())) + np.repeat(starts - offs, lens)
    return np.ascontiguousarray(accel.T)[:, idx], offs


def _norm_errors(x_t: np.ndarray, theta: np.ndarray, gravity: float) -> np.ndarray:
    """|Ta Ka (a + b)| − g (N,), m/s², of raw samples x_t (3, N)."""
    r = accel_matrix(theta) @ (x_t + theta[6:9, None])
    return np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) - gravity


def _per_pose_rms(err: np.ndarray, offs: np.ndarray, lens: np.ndarray) -> np.ndarray:
    return np.sqrt(np.add.reduceat(err * err, offs) / lens)


def _nominal_accel_theta(theta: np.ndarray, unit_scale: float | None) -> np.ndarray:
    """The 'before calibration' model: no misalignment, the unit's nominal scale
    (the mean fitted scale for counts), zero bias (the 32768 offset for counts near it)."""
    th = np.zeros(9)
    s = unit_scale if unit_scale is not None else float(np.mean(theta[3:6]))
    th[3:6] = s
    if unit_scale is None:
        th[6:9] = np.where(np.abs(theta[6:9] + 32768.0) < 4096.0, -32768.0, theta[6:9])
    return th


def _noop(stage: str, fraction: float) -> None:
    return None


# ------------------------------------------------------------------ calibrate
def calibrate(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    gravity: float = 9.80665,
    init_s: float = 30.0,
    options: FitOptions | None = None,
    progress: Progress | None = None,
) -> CalibrationResult:
    """Fit the accelerometer and gyroscope of one recording.

    t: (n,) s, device clock, monotonic; accel, gyro: (n, 3) raw, any units
    (counts, g, m/s²; counts, deg/s, rad/s); gravity: local g, m/s²; init_s:
    the initial still period, s. Raises a :class:`CalibrationError` subclass
    with a plain message and hint on unusable input.
    """
    opts = options or FitOptions()
    report = progress or _noop
    t_start = time.perf_counter()
    t, accel, gyro, timing = _validate(t, accel, gyro, gravity, init_s)
    n = t.shape[0]
    rate = sample_rate(t)
    flags: list[dict] = []
    # real-sensor quirks (clock, saturation): what was done goes to flags and the record
    quirks: dict[str, Any] = {}
    if timing is not None:
        quirks["clock"] = {k: v for k, v in timing.items() if k != "message"}
        flags.append(quality.flag("clock_regularised", "info", timing["message"]))
    acc_sat = saturation.saturated_mask(accel)
    gyr_sat = saturation.saturated_mask(gyro)

    # ---------------------------------------------------------------- detect
    report("detect", 0.0)
    sums = accel_fit.CumulativeSums(accel)
    try:
        si = detect_static(
            t, accel, init_s, opts.detector, gravity=gravity, sums=sums, gyro=gyro,
            progress=lambda f: report("detect", 0.9 * f),
            exclude=acc_sat if acc_sat.any() else None,
        )  # fmt: skip
    except TooFewPosesError as exc:
        if exc.found < exc.needed:
            raise
        # enough still poses, but no candidate set of them could be fitted: the poses
        # do not spread (e.g. all in one plane); "add 1 more pose" would mislead
        raise quality.PoseCoverageError(
            f"found {exc.found} still poses, but they cannot determine the accelerometer: "
            "no fit of them converged (the poses do not spread over enough directions, "
            "e.g. one axis never pointed up or down)",
            hint="add poses with each axis pointing up and with it pointing down "
            "(a few seconds each) and calibrate again",
            missing=[],
            parameters=list(quality.ACCEL_NAMES),
        ) from exc
    if si.init_warning:
        flags.append(quality.flag("init_period_shortened", "warning", si.init_warning))
        quirks["init_s_used"] = si.n_init / rate
    t_detect = time.perf_counter()
    report("detect", 1.0)

    # ---------------------------------------------------------- accelerometer
    report("accelerometer", 0.0)
    st = sums.stats(si.starts, si.ends)  # O(intervals), from the detector's prefix sums
    theta0 = si.accel_theta.copy() if si.accel_theta is not None else None

    # the still start is kept as the first interval even when an axis sat at its
    # rail there (its gyro and noise are still good): the accel fit leaves it out
    accel_exclude = _saturated_intervals(acc_sat, si) if acc_sat.any() else None

    def fit_accel_stage(model: str) -> accel_fit.AccelFit:
        return accel_fit.fit_accel(
            st,
            gravity,
            theta0=None if theta0 is None else theta0.copy(),
            model=model,
            robust=opts.robust,
            outlier_sigma=opts.outlier_sigma,
            inflation=si.accel_inflation,
            exclude=accel_exclude,
        )

    held: list[dict] = []
    af, accel_model_used = _fit_accel_observable(
        fit_accel_stage, opts.accel_model, st, gravity, held, flags,
        min_hold_s=opts.detector.min_interval_s,
    )  # fmt: skip
    th_a = af.theta
    a_unit, a_nominal = units.accel_units(th_a[3:6])
    k = len(si)
    m_a = accel_matrix(th_a)
    lens = si.ends - si.starts
    static_t, offs = _static_samples(accel, si.starts, si.ends)
    err_after = _norm_errors(static_t, th_a, gravity)
    th_nom = _nominal_accel_theta(th_a, a_nominal)
    err_before = _norm_errors(static_t, th_nom, gravity)
    del static_t
    used = ~af.outlier
    rms_after = _per_pose_rms(err_after, offs, lens)
    rms_before = _per_pose_rms(err_before, offs, lens)
    # over the static samples of the poses the fit used (outlier poses left out)
    accel_rms = float(np.sqrt(np.sum(rms_after[used] ** 2 * lens[used]) / np.sum(lens[used])))
    r_means = (st.mean + th_a[6:9]) @ m_a.T
    r_norm = np.linalg.norm(r_means, axis=1)
    u = r_means / r_norm[:, None]
    t_accel = time.perf_counter()
    report("accelerometer", 1.0)

    # ------------------------------------------------------------- gyroscope
    report("gyroscope", 0.0)
    n_init = si.n_init or int(np.searchsorted(t - t[0], init_s, side="left"))
    g_init = gyro[:n_init]
    bias0 = -g_init.mean(axis=0)
    # held / resampled gyro streams repeat their noise: n samples hold n/τ independent
    # ones, so the per-sample noise is counted √τ larger wherever it is divided by √n
    g_eff = effective_samples.inflation(g_init)
    raw_std = g_init.std(axis=0, ddof=1) * math.sqrt(g_eff["factor"])
    bias_std = raw_std / math.sqrt(n_init)
    # direction noise of each static mean, rad; and its dependence on the accel fit
    sigma_u = af.scale_factor / (gravity * np.sqrt(st.n))
    v = st.mean + th_a[6:9]
    dr = accel_dr_dtheta(th_a, v)
    proj = (np.eye(3)[None, :, :] - u[:, :, None] * u[:, None, :]) / r_norm[:, None, None]
    du = proj @ dr
    mo = gyro_fit.build_motions(t, gyro, si.starts, si.ends, used)
    g_exclude = None
    if gyr_sat.any():  # motions during which the gyro saturated integrate wrongly
        c = np.concatenate([[0], np.cumsum(gyr_sat)])
        first = si.ends[mo.src] - 1
        g_exclude = c[si.starts[mo.dst] + 1] > c[first]
        quirks["gyro_saturated_motions"] = int(g_exclude.sum())
    if acc_sat.any():
        quirks["accel_saturated_samples"] = int(acc_sat.sum())
    s0 = units.snap_gyro_scale(gyro_fit.initial_scale(mo, u, bias0))
    th_g0 = np.concatenate([np.zeros(6), np.full(3, s0), bias0])
    dt = 1.0 / rate

    def fit_gyro_stage(
        bias_model: str, g_model: str = opts.gyro_model, nominal: float | None = None
    ) -> tuple[gyro_fit.GyroFit, str, float | None]:
        """The gyro fit of one model; ``nominal``: the scale the ``bias`` model holds
        (default: the unit's, told from a ``scale_bias`` fit first)."""
        if g_model == "bias" and nominal is None:
            nominal = opts.gyro_nominal_scale  # a known unit: no scale fit needed first
        if g_model != "bias" or nominal is None:
            fit_model = "scale_bias" if g_model == "bias" else g_model
            gf = gyro_fit.fit_gyro(
                mo, u, sigma_u, th_g0, bias_std, raw_std, model=fit_model,
                refine_bias=opts.refine_gyro_bias, robust=opts.robust,
                outlier_sigma=opts.outlier_sigma, du_dtheta_a=du, accel_cov=af.cov,
                bias_model=bias_model, exclude=g_exclude,
            )  # fmt: skip
            g_unit, g_nominal = units.gyro_units(gf.theta[6:9])
            if g_model != "bias":
                return gf, g_unit, g_nominal
            nominal = g_nominal if g_nominal is not None else float(np.mean(gf.theta[6:9]))
        else:
            g_unit, g_nominal = units.gyro_units(np.full(3, nominal))
        th_b = np.concatenate([np.zeros(6), np.full(3, nominal), bias0])
        gf = gyro_fit.fit_gyro(
            mo, u, sigma_u, th_b, bias_std, raw_std, model="bias", robust=False,
            bias_model=bias_model, exclude=g_exclude,
        )  # fmt: skip
        return gf, g_unit, g_nominal

    def gyro_noise(th: np.ndarray) -> dict:
        gyr_cal = (gyro[:n_init] + th[9:12]) @ gyro_matrix(th).T
        return noise.noise_report(gyr_cal, dt, "gyroscope")

    auto = opts.gyro_bias == "auto"
    first_bias_model = "pooled" if auto else opts.gyro_bias
    gyro_first_model = opts.gyro_model
    try:
        gf, g_unit, g_nominal = fit_gyro_stage(first_bias_model)
    except FitFailedError:
        if opts.gyro_model != "full":
            raise
        # the full model can fail where the motions leave a direction unseen (no turn
        # about one axis): the smaller model may still converge; the observability
        # check below then says what was held and why
        try:
            gf, g_unit, g_nominal = fit_gyro_stage(first_bias_model, "scale_bias")
            gyro_first_model = "scale_bias"
        except FitFailedError:
            if opts.gyro_nominal_scale is None:
                raise
            # neither converges: the bias alone, the scale held at the known unit's
            gf, g_unit, g_nominal = fit_gyro_stage(
                first_bias_model, "bias", opts.gyro_nominal_scale
            )
            gyro_first_model = "bias"
    g_noise = None
    auto_chi2 = None
    if auto:
        # interpolate only when the pooled fit sees the drift (the gyro_bias_drift flag)
        g_noise = gyro_noise(gf.theta)
        _, auto_chi2 = _gyro_drift(gyro, si, gf.theta, g_noise, rate)
        if auto_chi2 > DRIFT_CHI2_FLAG:
            gf, g_unit, g_nominal = fit_gyro_stage("interpolated", gyro_first_model)
            g_noise = None
    gf, g_unit, g_nominal, gyro_model_used, reduced = _fit_gyro_observable(
        fit_gyro_stage, gf, g_unit, g_nominal, gyro_first_model, held, flags,
        full_failed=gyro_first_model != opts.gyro_model,
        known_nominal=opts.gyro_nominal_scale,
    )  # fmt: skip
    if reduced:
        g_noise = None  # the noise report is of the calibrated gyro: recompute
    th_g = gf.theta
    gyro_rms = float(np.sqrt(np.mean(gf.angle[~gf.outlier] ** 2)))
    flags.extend(_saturation_flags(acc_sat, quirks))
    t_gyro = time.perf_counter()
    report("gyroscope", 1.0)

    # ----------------------------------------------------------------- noise
    acc_cal = (accel[:n_init] + th_a[6:9]) @ m_a.T
    noise_block = {
        "accelerometer": noise.noise_report(acc_cal, dt, "accelerometer"),
        "gyroscope": g_noise if g_noise is not None else gyro_noise(th_g),
        "init_s": float(init_s),
        "init_s_used": float(n_init / rate),
        # integrated autocorrelation time τ of the still noise (1: white): the fit
        # counts n/τ independent samples (see effective_samples)
        "effective_samples": {
            "accelerometer": {
                "factor": float(si.accel_inflation),
                "samples": int(n_init),
                "effective_samples": float(n_init / si.accel_inflation),
            },
            "gyroscope": g_eff,
        },
    }
    report("noise", 1.0)

    # --------------------------------------------------------------- quality
    q_details: dict = {}
    flags.extend(
        _quality_flags(
            af, gf, si, st, th_a, th_g, a_unit, a_nominal, g_unit, g_nominal, gravity,
            accel, gyro, opts, q_details, noise_block, rate,
        )
    )  # fmt: skip
    poses = [
        {
            "interval": [int(si.starts[i]), int(si.ends[i] - 1)],
            "t": [float(t[si.starts[i]]), float(t[si.ends[i] - 1])],
            "samples": int(st.n[i]),
            "gravity_dir": u[i].tolist(),
            "accel_residual_rms_before": float(rms_before[i]),
            "accel_residual_rms_after": float(rms_after[i]),
            "mean_norm_error": float(r_norm[i] - gravity),
            "outlier": bool(af.outlier[i]),
        }
        for i in range(k)
    ]
    durations = gf.motions.durations()
    motions = [
        {
            "from": int(gf.motions.src[j]),
            "to": int(gf.motions.dst[j]),
            "gyro_residual_rad": float(gf.angle[j]),
            "duration_s": float(durations[j]),
            "outlier": bool(gf.outlier[j]),
        }
        for j in range(len(gf.angle))
    ]
    t_end = time.perf_counter()
    timings = {
        "detect": t_detect - t_start,
        "accelerometer": t_accel - t_detect,
        "gyroscope": t_gyro - t_accel,
        "noise_quality": t_end - t_gyro,
        "total": t_end - t_start,
    }
    return CalibrationResult(
        accel_theta=th_a,
        accel_std=af.std,
        accel_cov=af.cov,
        gyro_theta=th_g,
        gyro_std=gf.std,
        gyro_cov=gf.cov,
        accel_residual_rms=accel_rms,
        gyro_residual_rms=gyro_rms,
        gravity=gravity,
        samples=n,
        rate_hz=rate,
        intervals=si,
        options=opts,
        poses=poses,
        motions=motions,
        flags=flags,
        noise=noise_block,
        units={
            "accelerometer": a_unit,
            "gyroscope": g_unit,
            "accelerometer_scale_per_unit": float(np.mean(th_a[3:6])),
            "gyroscope_scale_per_unit": float(np.mean(th_g[6:9])),
        },
        timings=timings,
        accel_model_used=accel_model_used,
        gyro_model_used=gyro_model_used,
        held=held,
        gyro_bias_model=gf.bias_model,
        gyro_bias_series=(
            None
            if gf.biases is None
            else {**gf.biases, "pose": np.append(gf.motions.src, gf.motions.dst[-1])}
        ),
        details={
            "quality": {
                "accel_outliers": int(af.outlier.sum()),
                "gyro_outliers": int(gf.outlier.sum()),
                "accel_noise_sigma": af.sigma,
                "accel_fit_sigma": af.scale_factor,
                "gyro_chi2_red": gf.chi2_red,
                "gyro_rate_noise": gf.sigma_rate,
                "gyro_bias_model": gf.bias_model,
                **({} if auto_chi2 is None else {"gyro_bias_auto_drift_chi2": auto_chi2}),
                "input": quirks,
                **q_details,
            },
            "detector": {
                "k": si.k,
                "threshold": si.threshold,
                "init_variance": si.init_variance,
                "window_samples": si.window,
                "sweep": si.sweep,
                "choice": si.choice,
            },
        },
    )


def _saturated_intervals(mask: np.ndarray, si: StaticIntervals) -> np.ndarray:
    """(K,) bool: the static intervals holding a masked (saturated) sample."""
    c = np.concatenate([[0], np.cumsum(mask)])
    return c[si.ends] > c[si.starts]


def _saturation_flags(acc_sat: np.ndarray, quirks: dict) -> list[dict]:
    """Warnings for the saturated samples the fit left out (quirks from calibrate)."""
    out = []
    if acc_sat.any():
        out.append(
            quality.flag(
                "accel_saturated_excluded",
                "warning",
                f"{int(acc_sat.sum())} accelerometer samples were at the end of the sensor's range: "
                "no still pose holds them (a pose with a clipped axis has the wrong norm)",
            )
        )
    n_mot = quirks.get("gyro_saturated_motions", 0)
    if n_mot:
        out.append(
            quality.flag(
                "gyro_saturated_excluded",
                "warning",
                f"the gyroscope saturated during {n_mot} motion(s) between poses: they were left "
                "out of the gyro fit; turn more slowly or select a larger gyro range",
            )
        )
    return out


# -------------------------------------------------------------- observability
def _gravity_dirs(af: accel_fit.AccelFit, st: accel_fit.IntervalStats) -> np.ndarray:
    """Unit gravity direction (K, 3) of the poses the accel fit used, body frame."""
    r = (st.mean[~af.outlier] + af.theta[6:9]) @ accel_matrix(af.theta).T
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _fit_accel_observable(
    fit: Callable[[str], accel_fit.AccelFit],
    model: str,
    st: accel_fit.IntervalStats,
    gravity: float,
    held: list[dict],
    flags: list[dict],
    min_hold_s: float = 1.5,
) -> tuple[accel_fit.AccelFit, str]:
    """Fit the largest accelerometer model the poses determine (quality module,
    "observability"): the requested one; with misalignment held at 0 when the
    poses do not determine it (a warning flag and a ``held`` entry say so); a
    :class:`quality.PoseCoverageError` when not even the per-axis scales and biases
    are determined, naming the axis directions no pose had near vertical."""
    af = fit(model)
    nat = quality.accel_natural_std(af.theta, af.std, gravity)
    weak = quality.undetermined(nat, af.free, 3, quality.SPREAD_ACCEL_BIAS_G)
    if weak and model == "full":
        u = _gravity_dirs(af, st)
        mis = weak.get("misalignment", [])
        reduced = fit("scale_bias")
        weak2 = quality.undetermined(
            quality.accel_natural_std(reduced.theta, reduced.std, gravity),
            reduced.free, 3, quality.SPREAD_ACCEL_BIAS_G,
        )  # fmt: skip
        if not weak2:
            names = [quality.ACCEL_MISALIGNMENT_NAMES[i] for i in (mis or [0, 1, 2])]
            stds = ", ".join(
                f"{n} {quality.fmt_std(nat[i], 'misalignment')}"
                for n, i in zip(names, mis or [0, 1, 2], strict=True)
            )
            if quality.near_faces(u):
                why = "every pose is near one of the six faces (an axis vertical), which cannot show misalignment"
            else:
                pairs = sorted({quality.ACCEL_MISALIGNMENT_AXES[n] for n in names})
                why = f"no pose tilts {' or '.join(pairs)} together"
            need = "; ".join(
                f"{n}: a pose with {quality.ACCEL_MISALIGNMENT_AXES[n]} both ~45° from vertical"
                for n in names
            )
            held.append(
                {
                    "sensor": "accelerometer",
                    "group": "misalignment",
                    "parameters": list(quality.ACCEL_MISALIGNMENT_NAMES),
                    "value": 0.0,
                    "std_if_fitted": {
                        n: float(nat[i]) for n, i in zip(names, mis or [0, 1, 2], strict=True)
                    },
                    # what the requested model's fit gave (rad): for comparison only
                    "fitted": dict(
                        zip(quality.ACCEL_MISALIGNMENT_NAMES, af.theta[0:3].tolist(), strict=True)
                    ),
                    "limit": quality.SPREAD_MISALIGNMENT,
                    "why": why,
                }
            )
            flags.append(
                quality.flag(
                    "accel_model_reduced",
                    "warning",
                    f"the poses do not determine the accelerometer misalignment (1σ {stds}; "
                    f"a sensor's is typically within ±{math.degrees(quality.SPREAD_MISALIGNMENT):.2g}°): "
                    f"{why}. Fitted scale and bias "
                    "only, misalignment held at 0 (model scale_bias). To determine it, add "
                    f"poses tilted between the axes ({need})",
                )
            )
            return reduced, "scale_bias"
        if not (weak.get("scale") or weak.get("bias")):
            # only the smaller model shows them: report its numbers (the directions
            # stay the requested model's: a degenerate smaller fit can distort them)
            weak = weak2
            nat = quality.accel_natural_std(reduced.theta, reduced.std, gravity)
    if weak.get("scale") or weak.get("bias"):
        u = _gravity_dirs(af, st)  # the requested model's fit
        idx = weak.get("scale", []) + weak.get("bias", [])
        axes = sorted({i % 3 for i in idx})
        missing = quality.missing_axes(u, axes)
        cover = quality.pose_axis_coverage(u)
        params = ", ".join(
            f"{quality.ACCEL_NAMES[i]} ({quality.fmt_std(nat[i], 'scale' if i < 6 else 'bias')})"
            for i in idx
        )
        if missing:
            # u is the still accelerometer's reading: it points up, so +x along u is "x up"
            where = "; ".join(
                f"no still pose had {m[1]} pointing {'up' if m[0] == '+' else 'down'} "
                f"(the closest was {cover['xyz'.index(m[1]), '+-'.index(m[0])]:.0f}° from it)"
                for m in missing
            )
            hint = (
                "hold the device still with "
                + " and with ".join(
                    f"its {m[1]} axis pointing {'up' if m[0] == '+' else 'down'}" for m in missing
                )
                + " (a few seconds each) besides the poses recorded, and calibrate again; "
                f"if the recording has such poses, they were not found still: hold each at "
                f"least {min_hold_s:g} s without touching the device"
            )
        else:
            where = "the poses do not spread over enough directions"
            hint = (
                "add poses spread over the sphere (each axis pointing up and down) and "
                "calibrate again"
            )
        raise quality.PoseCoverageError(
            f"the poses cannot determine the accelerometer's {params}: {where}",
            hint=hint,
            missing=missing,
            parameters=[quality.ACCEL_NAMES[i] for i in idx],
        )
    return af, model


def _fit_gyro_observable(
    fit: Callable[..., tuple[gyro_fit.GyroFit, str, float | None]],
    gf: gyro_fit.GyroFit,
    g_unit: str,
    g_nominal: float | None,
    model: str,
    held: list[dict],
    flags: list[dict],
    full_failed: bool = False,
    known_nominal: float | None = None,
) -> tuple[gyro_fit.GyroFit, str, float | None, str, bool]:
    """The largest gyroscope model the motions determine: the requested one, then
    misalignment held at 0 (``scale_bias``), then scale held at the unit's nominal
    (``bias``, only when the unit is known: told from the scales the motions do
    determine, or ``known_nominal``); an error flag when even that is not
    possible. Returns (fit, unit, nominal, model used, refitted?)."""
    names6 = list(quality.GYRO_MISALIGNMENT_NAMES)
    used, refit = model, False
    theta_first = gf.theta.copy()  # the requested model's fit, for the held entries

    def weak_of(g: gyro_fit.GyroFit) -> tuple[dict[str, list[int]], np.ndarray]:
        nat = quality.gyro_natural_std(g.theta, g.std)
        free = g.free[g.free < 9] if len(g.free) else g.free
        return quality.undetermined(nat, free, 6, None), nat

    if model == "bias" and full_failed:
        # neither the full nor the scale_bias fit converged (FitOptions.gyro_nominal_scale)
        nominal = float(g_nominal if g_nominal is not None else known_nominal or 1.0)
        held.extend(
            [
                {
                    "sensor": "gyroscope", "group": "misalignment", "parameters": names6,
                    "value": 0.0, "std_if_fitted": {}, "limit": quality.SPREAD_MISALIGNMENT,
                    "why": "no gyroscope model with scale converged on these motions",
                },
                {
                    "sensor": "gyroscope", "group": "scale", "parameters": ["s_x", "s_y", "s_z"],
                    "value": nominal, "std_if_fitted": {}, "limit": quality.SPREAD_SCALE,
                    "why": "no gyroscope model with scale converged on these motions",
                },
            ]
        )  # fmt: skip
        flags.append(
            quality.flag(
                "gyro_model_reduced",
                "warning",
                f"no gyroscope model with scale converged on these motions: the gyro is left "
                f"at its nominal scale for {g_unit} without misalignment, bias fitted (model "
                "bias). To calibrate its scale, turn the device about each of its three axes "
                "between poses, by 90° or more",
            )
        )
        return gf, g_unit, g_nominal, "bias", True
    weak, nat = weak_of(gf)
    if full_failed:
        # the full fit did not converge: already the smaller model (gf is scale_bias)
        refit = True
        held.append(
            {
                "sensor": "gyroscope",
                "group": "misalignment",
                "parameters": names6,
                "value": 0.0,
                "std_if_fitted": {},
                "limit": quality.SPREAD_MISALIGNMENT,
                "why": "the full gyroscope fit did not converge on these motions",
            }
        )
        flags.append(
            quality.flag(
                "gyro_model_reduced",
                "warning",
                "the full gyroscope model did not converge on these motions: fitted scale and "
                "bias only, misalignment held at 0 (model scale_bias). To determine it, turn "
                "the device about each of its three axes between poses, by 90° or more",
            )
        )
    smaller: tuple | None = None
    if weak.get("misalignment") and used == "full":
        mis = weak["misalignment"]
        stds = ", ".join(f"{names6[i]} {quality.fmt_std(nat[i], 'misalignment')}" for i in mis)
        try:
            smaller = fit(gf.bias_model, "scale_bias")
        except FitFailedError:
            smaller = None  # the smaller model diverges too: try holding the scale below
        if smaller is None:
            weak.setdefault("scale", [i for i in range(6, 9) if nat[i] > quality.SPREAD_SCALE])
            if not weak["scale"]:
                weak["scale"] = [6 + int(np.argmax(nat[6:9]))]
        else:
            gf, g_unit, g_nominal = smaller
    if weak.get("misalignment") and used == "full" and smaller is not None:
        used, refit = "scale_bias", True
        held.append(
            {
                "sensor": "gyroscope",
                "group": "misalignment",
                "parameters": names6,
                "value": 0.0,
                "std_if_fitted": {names6[i]: float(nat[i]) for i in mis},
                "fitted": dict(zip(names6, theta_first[0:6].tolist(), strict=True)),
                "limit": quality.SPREAD_MISALIGNMENT,
                "why": "the motions between the poses do not turn the device enough about each axis",
            }
        )
        flags.append(
            quality.flag(
                "gyro_model_reduced",
                "warning",
                f"the motions do not determine the gyroscope misalignment (1σ {stds}; a "
                f"sensor's is typically within ±{math.degrees(quality.SPREAD_MISALIGNMENT):.2g}°): "
                "fitted scale and bias only, misalignment held at 0 (model "
                "scale_bias). To determine it, turn the device about each of its three axes "
                "between poses, by 90° or more, and add poses",
            )
        )
        weak, nat = weak_of(gf)
    if weak.get("scale") and used != "bias":
        sc = weak["scale"]
        stds = ", ".join(f"s_{'xyz'[i - 6]} {quality.fmt_std(nat[i], 'scale')}" for i in sc)
        about = ", ".join("xyz"[i - 6] for i in sc)
        seen = [i for i in range(6, 9) if i not in sc]
        if seen:  # the unit from the scales the motions did determine
            g_unit, g_nominal = units.gyro_units(gf.theta[seen])
        if g_nominal is None and known_nominal is not None:  # the caller knows the unit
            g_unit, g_nominal = units.gyro_units(np.full(3, known_nominal))
            if g_nominal is None:  # a unit outside the table (counts): held at it all the same
                g_nominal = float(known_nominal)
        if g_nominal is not None:
            held_at = float(g_nominal)  # (a unit outside the table fits back as None)
            gf, g_unit, g_nominal = fit(gf.bias_model, "bias", g_nominal)
            if used == "full":  # the bias model holds the misalignment too
                held.append(
                    {
                        "sensor": "gyroscope",
                        "group": "misalignment",
                        "parameters": names6,
                        "value": 0.0,
                        "std_if_fitted": {names6[i]: float(nat[i]) for i in range(6)},
                        "limit": quality.SPREAD_MISALIGNMENT,
                        "why": "held with the scale (model bias)",
                    }
                )
            used, refit = "bias", True
            held.append(
                {
                    "sensor": "gyroscope",
                    "group": "scale",
                    "parameters": ["s_x", "s_y", "s_z"],
                    "value": held_at,
                    "std_if_fitted": {f"s_{'xyz'[i - 6]}": float(nat[i]) for i in sc},
                    "limit": quality.SPREAD_SCALE,
                    "why": f"the motions do not turn the device enough about {about}",
                }
            )
            flags.append(
                quality.flag(
                    "gyro_model_reduced",
                    "warning",
                    f"the motions do not determine the gyroscope scale (1σ {stds}): the gyro is "
                    f"left at its nominal scale for {g_unit} without misalignment, bias fitted "
                    f"(model bias). To calibrate its scale, turn the device about {about} between poses",
                )
            )
        else:
            flags.append(
                quality.flag(
                    "gyro_unobservable",
                    "error",
                    f"the motions cannot determine the gyroscope scale ({stds}; 1σ) and the raw "
                    f"unit ({g_unit}) has no nominal scale to hold it at: turn the device about "
                    f"{about} (by 90° or more) between poses and record again",
                )
            )
    return gf, g_unit, g_nominal, used, refit


def _gyro_drift(
    gyro: np.ndarray, si: StaticIntervals, th_g: np.ndarray, gyro_noise: dict, rate: float
) -> tuple[float, float]:
    """Largest still-pose rate (rad/s) and the reduced χ² of all of them (the
    ``gyro_bias_drift`` flag's statistic, :func:`quality.bias_drift`) at gyro parameters th_g."""
    rates, lens = quality.gyro_still_rates(gyro, si.starts, si.ends, th_g)
    allan = gyro_noise["allan"]
    return quality.bias_drift(
        rates[1:], lens[1:] / rate, np.asarray(allan["tau_s"]), np.asarray(allan["adev"])
    )  # the initial still period itself is the reference


def _quality_flags(
    af: accel_fit.AccelFit,
    gf: gyro_fit.GyroFit,
    si: StaticIntervals,
    st: accel_fit.IntervalStats,
    th_a: np.ndarray,
    th_g: np.ndarray,
    a_unit: str,
    a_nominal: float | None,
    g_unit: str,
    g_nominal: float | None,
    gravity: float,
    accel: np.ndarray,
    gyro: np.ndarray,
    opts: FitOptions,
    details: dict,
    noise_block: dict,
    rate: float,
) -> list[dict]:
    out: list[dict] = []
    drift, drift_chi2 = _gyro_drift(gyro, si, th_g, noise_block["gyroscope"], rate)
    details["gyro_still_rate_max"] = drift
    details["gyro_bias_drift_chi2"] = drift_chi2
    if drift_chi2 > DRIFT_CHI2_FLAG:
        if gf.bias_model == "interpolated":
            effect = (
                "the bias was interpolated between the poses, so the drift does not leak into "
                "misalignment and scale; the bias reported is the initial still period's"
            )
        else:
            effect = (
                "the gyroscope fit is less accurate (the interpolated gyro bias model avoids this)"
            )
        out.append(
            quality.flag(
                "gyro_bias_drift",
                "warning",
                f"the gyro bias changed during the recording (still poses read up to "
                f"{np.degrees(drift):.3f} °/s, {math.sqrt(drift_chi2):.0f}× the noise): {effect}; "
                "let the device warm up before calibrating",
            )
        )
    k_used = int((~af.outlier).sum())
    if k_used < quality.RECOMMENDED_POSES:
        out.append(
            quality.flag(
                "few_poses",
                "warning",
                f"only {k_used} still poses were usable (the initial still period included): the "
                "fit is less certain and its std says by how much; "
                f"{quality.RECOMMENDED_POSES} or more spread over the sphere give a reliable "
                f"calibration — add {quality.RECOMMENDED_POSES - k_used} more",
            )
        )
    for name, x in (("accelerometer", accel), ("gyroscope", gyro)):
        for ax, end, count in quality.saturated_axes(x):
            out.append(
                quality.flag(
                    f"{name[:5]}_saturated",
                    "warning",
                    f"the {name} {'xyz'[ax]} axis is stuck at its {end}imum ({count} samples): the sensor "
                    "saturated; move more gently or select a larger range",
                )
            )
    if af.outlier.any():
        out.append(
            quality.flag(
                "accel_outlier_poses",
                "warning",
                f"{int(af.outlier.sum())} still pose(s) did not fit the others (bumped or drifting) and were "
                "left out: " + ", ".join(str(i) for i in np.flatnonzero(af.outlier)),
            )
        )
    if gf.outlier.any():
        out.append(
            quality.flag(
                "gyro_outlier_motions",
                "warning",
                f"{int(gf.outlier.sum())} motion(s) between poses did not fit the others and were left out: "
                + ", ".join(
                    f"{gf.motions.src[j]}→{gf.motions.dst[j]}" for j in np.flatnonzero(gf.outlier)
                ),
            )
        )
    if not 9.7 < gravity < 9.9:
        out.append(
            quality.flag(
                "unusual_gravity",
                "warning",
                f"gravity {gravity:g} m/s² is not an Earth surface value (9.78–9.83): scales come out in "
                "the wrong unit; give the local g in m/s²",
            )
        )
    s_mean = float(np.mean(th_a[3:6]))
    if a_nominal is not None and abs(s_mean / a_nominal - 1) > 0.05:
        out.append(
            quality.flag(
                "accel_units",
                "warning",
                f"the data look like {a_unit} but the fit needs a scale {s_mean / a_nominal:.3f}× the "
                f"nominal: the gravity value ({gravity:g}) or the unit may be wrong",
            )
        )
    out.append(
        quality.flag(
            "units",
            "info",
            f"raw units detected: accelerometer {a_unit}, gyroscope {g_unit}",
        )
    )
    if g_nominal is not None and abs(float(np.mean(th_g[6:9])) / g_nominal - 1) > 0.05:
        out.append(
            quality.flag(
                "gyro_units",
                "warning",
                f"the gyro data look like {g_unit} but the fit needs a scale "
                f"{float(np.mean(th_g[6:9])) / g_nominal:.3f}× the nominal",
            )
        )
    return out
