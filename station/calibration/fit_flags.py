"""The quality flags of a fit: the gyro bias drift, few poses, saturation, outliers,
units and gravity (each a :func:`quality.flag`, in the record's ``quality.flags``).
"""

from __future__ import annotations

import math

import numpy as np

from station.calibration import (
    accel_fit,
    gyro_fit,
    quality,
)
from station.calibration.options import FitOptions
from station.calibration.static_detection import StaticIntervals

#: the gyro_bias_drift flag fires above this reduced χ² of the still poses' rates
DRIFT_CHI2_FLAG = 9.0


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
