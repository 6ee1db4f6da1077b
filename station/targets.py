"""From a calibration record to what the device will hold: the write plan and the review.

* :func:`fit_models` — which model to fit for the values to write, from the
  device's :class:`drivers.convention.CalibrationConvention` (ArduPilot and PX4
  hold offsets and per-axis accel scale only, gyro offsets only).
* :func:`correction_from_record` — the record's ``matrix``/``offset`` as a
  :class:`drivers.convention.Correction` (SI units: drivers stream SI).
* :func:`build_write_plan` — parameter writes old → new, in write order, plus
  the firmware's extra writes, with the convention's valid ranges checked.
* :func:`review_checks` — pass/fail of the review against the profile's
  ``[limits]`` (docs/contracts.md section 4) and the plan's range checks.
* :func:`verify_checks` — the verification of the corrected stream after a write.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.convention import CalibrationConvention, Correction
from station.errors import StationError
from station.products import gyro_scale_held

#: relative tolerance of a read-back (devices store float32: 2^-23 ≈ 1.2e-7)
READ_BACK_RTOL = 1e-6
READ_BACK_ATOL = 1e-9

#: defaults of the verification step when the profile names none
DEFAULT_VERIFY_ACCEL_NORM_MAX = 0.05  # m/s², | |a| − g |
DEFAULT_VERIFY_GYRO_MAX = 0.01  # rad/s, |ω| when still


class TargetError(StationError):
    code = "target_error"


def fit_models(convention: CalibrationConvention | None) -> tuple[str, str]:
    """(accel_model, gyro_model) for ``FitOptions`` of the model the device stores.

    A device that stores none or only offsets still gets the smallest model the
    engine fits (``scale_bias`` accel, ``bias`` gyro); the write plan then
    takes only what the convention holds.
    """
    if convention is None:
        return "full", "full"
    accel = "full" if convention.accel_model == "full" else "scale_bias"
    gyro = convention.gyro_model if convention.gyro_model in ("full", "scale_bias") else "bias"
    return accel, gyro


def stores_full_model(convention: CalibrationConvention | None) -> bool:
    return fit_models(convention) == ("full", "full")


def correction_from_record(record: Mapping[str, Any]) -> Correction:
    """The record's correction ``body = matrix @ (raw − offset)`` (shapes (3, 3), (3,))."""
    try:
        acc, gyr = record["accelerometer"], record["gyroscope"]
        corr = Correction(
            accel_matrix=np.asarray(acc["matrix"], float).reshape(3, 3),
            accel_offset=np.asarray(acc["offset"], float).reshape(3),
            gyro_matrix=np.asarray(gyr["matrix"], float).reshape(3, 3),
            gyro_offset=np.asarray(gyr["offset"], float).reshape(3),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise TargetError(f"the calibration record lacks a usable matrix/offset ({exc})") from None
    for arr in (corr.accel_matrix, corr.accel_offset, corr.gyro_matrix, corr.gyro_offset):
        if not np.all(np.isfinite(arr)):
            raise TargetError("the calibration record holds non-finite values")
    return corr


@dataclass
class ParamChange:
    """One parameter: ``old`` as read from the device (None if unreadable), ``new`` to write."""

    name: str
    old: float | None
    new: float
    extra: bool = False  # a firmware bookkeeping write, not a calibration value
    range: tuple[float, float] | None = None

    @property
    def in_range(self) -> bool:
        if self.range is None:
            return True
        lo, hi = self.range
        return lo <= self.new <= hi

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "old": self.old, "new": self.new, "extra": self.extra}


@dataclass
class WritePlan:
    convention: str
    changes: list[ParamChange] = field(default_factory=list)
    reboot_required: bool = False

    @property
    def out_of_range(self) -> list[ParamChange]:
        return [c for c in self.changes if not c.in_range]

    def params(self) -> dict[str, float]:
        """Calibration values to write, by name (the API's ``params``)."""
        return {c.name: c.new for c in self.changes if not c.extra}

    def as_list(self) -> list[dict[str, Any]]:
        return [c.as_dict() for c in self.changes]


def build_write_plan(
    convention: CalibrationConvention,
    record: Mapping[str, Any],
    read_param: Callable[[str], float],
) -> WritePlan:
    """Old → new for every parameter the convention writes, then the extra writes.

    ``record`` is the fit of the model the device stores; ``read_param`` reads
    one current value from the device (its errors propagate: the device must
    answer before anything is written).
    """
    new = convention.to_params(correction_from_record(record))
    order = [n for n in convention.param_names() if n in new] + [
        n for n in new if n not in convention.param_names()
    ]
    limits = convention.limits()
    current: dict[str, float] = {}
    changes: list[ParamChange] = []
    for name in order:
        value = float(new[name])
        if not math.isfinite(value):
            raise TargetError(f"the fit gives a non-finite value for {name}")
        old = float(read_param(name))
        current[name] = old
        changes.append(ParamChange(name, old, value, range=limits.get(name)))
    for name, value in convention.extra_writes(dict(current)).items():
        try:
            old = float(read_param(name))
        except Exception:  # a firmware bookkeeping value may not be readable before it is set
            old = None
        changes.append(ParamChange(name, old, float(value), extra=True, range=limits.get(name)))
    return WritePlan(convention.name, changes, bool(convention.reboot_required))


def read_back_matches(written: float, read_back: float) -> bool:
    return bool(
        np.isclose(read_back, written, rtol=READ_BACK_RTOL, atol=READ_BACK_ATOL)
        or np.float32(read_back) == np.float32(written)
    )


def _check(name: str, value: float | None, limit: float | None, ok: bool) -> dict[str, Any]:
    return {
        "name": name,
        "value": None if value is None else float(value),
        "limit": None if limit is None else float(limit),
        "pass": bool(ok),
    }


def review_checks(
    stored: Mapping[str, Any],
    limits: Mapping[str, Any] | None,
    plan: WritePlan | None = None,
    *,
    full: Mapping[str, Any] | None = None,
    gyro_model: str = "full",
) -> list[dict[str, Any]]:
    """Checks ``{"name", "value", "limit", "pass"}`` of the review.

    ``stored``: the record of the model the device stores; ``limits``: the
    profile's ``[limits]`` (all optional; unknown keys ignored); ``plan``:
    its parameters are checked against the convention's valid ranges.
    Quality flags of severity ``error`` fail the review too.

    ``gyro_residual_rms_max`` applies to the stored model when it holds a gyro
    scale; a device that stores only gyro offsets (``gyro_model="bias"``)
    cannot hold what a bias-only residual measures (the gyro's scale and
    misalignment), so there it checks the data's quality on the ``full``
    model's residual instead (both residuals are in the review).
    """
    limits = dict(limits or {})
    acc, gyr = stored.get("accelerometer", {}), stored.get("gyroscope", {})
    checks: list[dict[str, Any]] = []

    def lim(key: str, value: float) -> None:
        if key in limits and limits[key] is not None:
            checks.append(_check(key, value, limits[key], value <= float(limits[key])))

    lim("accel_residual_rms_max", float(acc.get("residual_rms", math.nan)))
    gyro_src = full if (gyro_model == "bias" and full is not None) else stored
    lim("gyro_residual_rms_max", float(gyro_src.get("gyroscope", {}).get("residual_rms", math.nan)))
    if checks and checks[-1]["name"] == "gyro_residual_rms_max" and gyro_scale_held(gyro_src):
        # the motions determined no gyro scale (held at the unit's nominal, model bias):
        # the residual is what the sensor's own scale error leaves over the turns, not
        # a measure of the fit; the bias comes from the still poses
        checks[-1].update(
            {
                "pass": True,
                "applies": False,
                "note": "not checked: the motions do not determine the gyroscope scale (held "
                "at nominal), so the residual shows the sensor's scale error over the turns",
            }
        )
    units = (stored.get("units") or {}).get("accelerometer", "m/s^2")
    if units in ("m/s^2", "m/s²", "si"):
        scale = np.asarray(acc.get("scale", [1, 1, 1]), float)
        lim("accel_scale_max_dev", float(np.max(np.abs(scale - 1.0))))
    lim("accel_offset_max", float(np.max(np.abs(np.asarray(acc.get("offset", [0, 0, 0]), float)))))
    lim("gyro_offset_max", float(np.max(np.abs(np.asarray(gyr.get("offset", [0, 0, 0]), float)))))
    flags = (stored.get("quality") or {}).get("flags") or []
    errors = [f for f in flags if isinstance(f, dict) and f.get("severity") == "error"]
    checks.append(_check("quality_errors", len(errors), 0, not errors))
    if plan is not None:
        for change in plan.changes:
            if change.range is not None:
                lo, hi = change.range
                checks.append(
                    _check(
                        f"range:{change.name}",
                        change.new,
                        hi if change.new > hi else lo if change.new < lo else hi,
                        change.in_range,
                    )
                )
    return checks


def verify_checks(
    accel: np.ndarray,
    gyro: np.ndarray,
    gravity: float,
    limits: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Check a still stretch of the device's corrected output.

    ``accel`` (n, 3) m/s², ``gyro`` (n, 3) rad/s, corrected by the device with
    its new values. Limits: profile keys ``verify_accel_norm_max`` (m/s²) and
    ``verify_gyro_max`` (rad/s), else the module defaults.
    """
    limits = dict(limits or {})
    acc_max = float(limits.get("verify_accel_norm_max") or DEFAULT_VERIFY_ACCEL_NORM_MAX)
    gyr_max = float(limits.get("verify_gyro_max") or DEFAULT_VERIFY_GYRO_MAX)
    norm = float(np.linalg.norm(accel.mean(axis=0)))
    acc_err = norm - gravity
    gyro_norm = float(np.linalg.norm(gyro.mean(axis=0)))
    ok_a, ok_g = abs(acc_err) <= acc_max, gyro_norm <= gyr_max
    parts = [
        f"|a| = {norm:.4f} m/s² (g = {gravity:.5f}, error {acc_err:+.4f}, limit ±{acc_max:g})",
        f"|ω| = {gyro_norm:.5f} rad/s (limit {gyr_max:g})",
    ]
    verdict = "the device's corrected output checks out" if ok_a and ok_g else "verification failed"
    return {
        "ok": bool(ok_a and ok_g),
        "accel_norm_error": acc_err,
        "gyro_norm": gyro_norm,
        "samples": int(accel.shape[0]),
        "checks": [
            _check("verify_accel_norm_max", abs(acc_err), acc_max, ok_a),
            _check("verify_gyro_max", gyro_norm, gyr_max, ok_g),
        ],
        "message": f"{verdict}: " + "; ".join(parts),
    }
