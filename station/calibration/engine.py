"""The calibration entry point: a recording's arrays in, a record of DESIGN section 3 out.

Pipeline: validate (the clock regularised: :mod:`timebase`; saturated samples
masked: :mod:`saturation`) → static detection (candidates chosen by information
among noise-consistent ones; the still start cut short when the device moved)
→ robust accelerometer fit on interval statistics → gyro bias from the initial
still period → gyro fit on the motions between static intervals (noise counted
by its effective samples, :mod:`effective_samples`; accelerometer uncertainty
carried over; the bias pooled over the still poses, or interpolated between
them, ``FitOptions.gyro_bias``) → noise (Allan) of the still period → quality flags.

By job: :mod:`options` (what to fit), :mod:`result` (what was found, the record),
:mod:`inputs` (the arrays checked), :mod:`observability` (the largest model the
poses determine), :mod:`fit_flags` (the quality flags); this module runs them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from station.calibration import (
    accel_fit,
    effective_samples,
    gyro_fit,
    noise,
    quality,
    saturation,
    units,
)
from station.calibration.errors import FitFailedError, TooFewPosesError
from station.calibration.fit_flags import (
    DRIFT_CHI2_FLAG,
    _gyro_drift,
    _quality_flags,
    _saturated_intervals,
    _saturation_flags,
)
from station.calibration.inputs import _validate
from station.calibration.model import accel_dr_dtheta, accel_matrix, gyro_matrix
from station.calibration.observability import _fit_accel_observable, _fit_gyro_observable
from station.calibration.options import GYRO_BIAS_OPTIONS, MIN_INTERVALS, FitOptions
from station.calibration.result import CalibrationResult
from station.calibration.static_detection import detect_static, sample_rate

#: public names, as before the split by job (options, result, inputs, fit_flags,
#: observability): the names other modules import from here are re-exported
__all__ = [
    "DRIFT_CHI2_FLAG",
    "GYRO_BIAS_OPTIONS",
    "MIN_INTERVALS",
    "CalibrationResult",
    "FitOptions",
    "Progress",
    "calibrate",
]

Progress = Callable[[str, float], None]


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

    def fit_accel_stage(model: str, held: list[int] | None = None) -> accel_fit.AccelFit:
        return accel_fit.fit_accel(
            st,
            gravity,
            theta0=None if theta0 is None else theta0.copy(),
            model=model,
            robust=opts.robust,
            outlier_sigma=opts.outlier_sigma,
            inflation=si.accel_inflation,
            exclude=accel_exclude,
            held=None if not held else np.asarray(held, int),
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
        bias_model: str,
        g_model: str = opts.gyro_model,
        nominal: float | None = None,
        held: list[int] | None = None,
    ) -> tuple[gyro_fit.GyroFit, str, float | None]:
        """The gyro fit of one model; ``nominal``: the scale the ``bias`` model holds
        (default: the unit's, told from a ``scale_bias`` fit first), and the held
        scales' value with ``held`` (indices < 9 kept at 0 / ``nominal``)."""
        if held:
            th0 = th_g0.copy()
            th0[[i for i in held if i < 6]] = 0.0
            th0[[i for i in held if 6 <= i < 9]] = nominal
            gf = gyro_fit.fit_gyro(
                mo, u, sigma_u, th0, bias_std, raw_std, model=g_model,
                refine_bias=opts.refine_gyro_bias, robust=opts.robust,
                outlier_sigma=opts.outlier_sigma, du_dtheta_a=du, accel_cov=af.cov,
                bias_model=bias_model, exclude=g_exclude, held=np.asarray(held, int),
            )  # fmt: skip
            return (gf, *units.gyro_units(gf.theta[6:9]))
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
        accel_free=af.free,
        gyro_free=gf.free,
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
