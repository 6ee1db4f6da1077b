"""Thermal sessions' plans and progress: the ``[thermal]`` table of a plan
(configs/plans/thermal-*.toml) and the temperature covered and bins filled so far."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from station.calibration.errors import InvalidInputError


@dataclass(frozen=True)
class ThermalPlan:
    """The ``[thermal]`` table of a plan (configs/plans/thermal-*.toml); see
    docs/contracts.md for every field. Temperatures °C, durations as named."""

    mode: str = "chamber"  # chamber | selfheat
    t_start_c: float | None = 0.0  # chamber: soak here first (selfheat: None = ambient)
    t_end_c: float | None = 50.0  # chamber: ramp to here (selfheat: None = plateau)
    ramp_c_per_min: float = 0.5  # chamber set-point ramp
    soak_min: float = 30.0  # chamber: hold at t_start_c before the ramp
    min_span_c: float = 15.0  # covered span needed before the fit may start
    bin_c: float = 1.0  # progress: temperature bins of this width
    bin_min_s: float = 20.0  # still seconds a bin needs to count as filled
    pose_temps_c: tuple[float, ...] = ()  # run the plan's pose targets at these temperatures
    pose_tolerance_c: float = 2.0
    still_fraction_min: float = 0.8  # of the recording, else a warning
    max_duration_min: float = 240.0
    plateau_c_per_min: float = 0.05  # selfheat: done when warming slower than this
    bin_s: float = 2.0  # ThermalOptions.bin_s of the fit

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ThermalPlan:
        """Validate a ``[thermal]`` table; raises InvalidInputError naming the field."""
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InvalidInputError(f"unknown [thermal] field(s): {', '.join(unknown)}")
        kw = dict(data)
        if kw.get("mode", "chamber") not in ("chamber", "selfheat"):
            raise InvalidInputError("[thermal] mode must be 'chamber' or 'selfheat'")
        if kw.get("mode") == "selfheat":  # no set points: the board warms by itself
            kw.setdefault("t_start_c", None)
            kw.setdefault("t_end_c", None)
        if "pose_temps_c" in kw:
            kw["pose_temps_c"] = tuple(float(v) for v in kw["pose_temps_c"])
        plan = cls(**kw)
        for name in (
            "ramp_c_per_min",
            "min_span_c",
            "bin_c",
            "bin_min_s",
            "max_duration_min",
            "bin_s",
        ):
            v = getattr(plan, name)
            if not isinstance(v, (int, float)) or not v > 0:
                raise InvalidInputError(f"[thermal] {name} must be a positive number, not {v!r}")
        if plan.mode == "chamber" and (plan.t_start_c is None or plan.t_end_c is None):
            raise InvalidInputError("[thermal] a chamber plan needs t_start_c and t_end_c")
        if plan.mode == "chamber" and abs(plan.t_end_c - plan.t_start_c) < plan.min_span_c:
            raise InvalidInputError(
                f"[thermal] the ramp {plan.t_start_c:g}..{plan.t_end_c:g} °C is shorter than "
                f"min_span_c {plan.min_span_c:g} °C"
            )
        return plan


def thermal_progress(
    temp: np.ndarray, still: np.ndarray, rate_hz: float, plan: ThermalPlan
) -> dict[str, Any]:
    """Progress of a thermal session from its samples so far.

    ``temp`` (n,) °C, ``still`` (n,) bool (the live detector's verdict), ``rate_hz``.
    Returns ``covered_c`` (span of still temperatures), ``span_needed_c``, ``bins_filled``
    / ``bins_total`` (bins of ``bin_c`` over the planned range, or over what was
    covered in self-heating, with at least ``bin_min_s`` still), ``still_fraction``,
    ``fraction`` (0..1, the smaller of span and bins) and ``ready`` (the fit may start).
    """
    temp = np.asarray(temp, float)
    still = np.asarray(still, bool)
    ts = temp[still & np.isfinite(temp)]
    covered = float(np.ptp(ts)) if len(ts) else 0.0
    if plan.mode == "chamber":
        lo, hi = sorted((float(plan.t_start_c), float(plan.t_end_c)))
    else:
        lo, hi = (float(ts.min()), float(ts.max())) if len(ts) else (0.0, 0.0)
        hi = max(hi, lo + plan.min_span_c)
    nb = max(1, math.ceil((hi - lo) / plan.bin_c - 1e-9))
    idx = np.clip(np.floor((ts - lo) / plan.bin_c).astype(np.int64), 0, nb - 1)
    inside = (ts >= lo - plan.bin_c) & (ts <= hi + plan.bin_c)
    seconds = np.bincount(idx[inside], minlength=nb) / rate_hz
    filled = int(np.sum(seconds >= plan.bin_min_s))
    span_frac = min(1.0, covered / plan.min_span_c)
    bin_frac = filled / nb
    frac = min(span_frac, bin_frac) if plan.mode == "chamber" else span_frac
    return {
        "covered_c": covered,
        "span_needed_c": plan.min_span_c,
        "bins_filled": filled,
        "bins_total": nb,
        "still_fraction": float(still.mean()) if len(still) else 0.0,
        "fraction": float(frac),
        "ready": bool(covered >= plan.min_span_c and (plan.mode != "chamber" or bin_frac >= 0.9)),
    }
