"""The observability policy: the largest model the poses determine (docs/contracts.md,
"Observability"): per parameter first, then whole groups, else a refusal (accelerometer)
or an error flag (gyroscope), each with what was held and why.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from station.calibration import (
    accel_fit,
    gyro_fit,
    quality,
    units,
)
from station.calibration.errors import FitFailedError
from station.calibration.model import accel_matrix


# -------------------------------------------------------------- observability
def _gravity_dirs(af: accel_fit.AccelFit, st: accel_fit.IntervalStats) -> np.ndarray:
    """Unit gravity direction (K, 3) of the poses the accel fit used, body frame."""
    r = (st.mean[~af.outlier] + af.theta[6:9]) @ accel_matrix(af.theta).T
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _fit_accel_partial(
    fit: Callable[..., accel_fit.AccelFit],
    af: accel_fit.AccelFit,
    reduced: accel_fit.AccelFit,
    st: accel_fit.IntervalStats,
    gravity: float,
    held: list[dict],
    flags: list[dict],
) -> accel_fit.AccelFit | None:
    """Hold at 0 only the accelerometer misalignments the poses do not determine
    (e.g. no pose tilts x and z together: a_zy), the rest of the full model fitted.
    None when that does not settle (every misalignment, or a scale or bias,
    undetermined, or scales off the ``reduced`` (scale_bias) fit's by more than a
    sensor's spread: a degenerate minimum): the caller holds the whole group."""
    nat0 = quality.accel_natural_std(af.theta, af.std, gravity)
    weak = quality.undetermined(nat0, af.free, 3, quality.SPREAD_ACCEL_BIAS_G)
    hold: set[int] = set()
    cur = af
    for _ in range(3):  # three misalignments at most
        new = set(weak.get("misalignment", [])) - hold
        if not new:
            return None  # a scale or bias undetermined with the misalignments held
        # a free undetermined misalignment also blurs the scales it trades with:
        # hold it first, then see what is still undetermined
        hold |= new
        if len(hold) >= 3:
            return None
        cur = fit("full", sorted(hold))
        weak = quality.undetermined(
            quality.accel_natural_std(cur.theta, cur.std, gravity),
            cur.free, 3, quality.SPREAD_ACCEL_BIAS_G,
        )  # fmt: skip
        if not weak:
            break
    else:
        return None
    if np.any(np.abs(cur.theta[3:6] / reduced.theta[3:6] - 1) > quality.SPREAD_SCALE):
        return None  # holding fewer misalignments moved a scale beyond a sensor's spread
    names = [quality.ACCEL_MISALIGNMENT_NAMES[i] for i in sorted(hold)]
    u = _gravity_dirs(af, st)
    why = (
        "every pose is near one of the six faces (an axis vertical), which cannot show them"
        if quality.near_faces(u)
        else "no pose tilts "
        + " or ".join(quality.ACCEL_MISALIGNMENT_AXES[n] for n in names)
        + " together"
    )
    held.append(
        {
            "sensor": "accelerometer",
            "group": "misalignment",
            "parameters": names,
            "value": 0.0,
            "std_if_fitted": {n: float(nat0[i]) for n, i in zip(names, sorted(hold), strict=True)},
            "fitted": {n: float(af.theta[i]) for n, i in zip(names, sorted(hold), strict=True)},
            "limit": quality.SPREAD_MISALIGNMENT,
            "why": why,
        }
    )
    stds = ", ".join(
        f"{n} {quality.fmt_std(nat0[i], 'misalignment')}"
        for n, i in zip(names, sorted(hold), strict=True)
    )
    need = "; ".join(
        f"{n}: a pose with {quality.ACCEL_MISALIGNMENT_AXES[n]} both ~45° from vertical"
        for n in names
    )
    flags.append(
        quality.flag(
            "accel_model_reduced",
            "warning",
            f"the poses do not determine the accelerometer misalignment {', '.join(names)} (1σ {stds}): "
            f"{why}. Held at 0, the other parameters fitted (model partial). To determine it, "
            f"add poses tilted between the axes ({need})",
        )
    )
    return cur


def _fit_accel_observable(
    fit: Callable[..., accel_fit.AccelFit],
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
            # scales and biases are determined: hold only the misalignments that are not
            part = _fit_accel_partial(fit, af, reduced, st, gravity, held, flags)
            if part is not None:
                return part, "partial"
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
    """The largest gyroscope model the motions determine: the requested one, with
    only the parameters the motions do not determine held (misalignments at 0,
    scales at the unit's nominal: :func:`_fit_gyro_partial`); when that does not
    settle, whole groups: misalignment held at 0 (``scale_bias``), then scale held
    at the unit's nominal (``bias``, only when the unit is known: told from the scales
    the motions do determine, or ``known_nominal``); an error flag when even that is
    not possible. Returns (fit, unit, nominal, model used, refitted?)."""
    names6 = list(quality.GYRO_MISALIGNMENT_NAMES)
    if model == "bias" and full_failed:
        # neither the full nor the scale_bias fit converged (FitOptions.gyro_nominal_scale)
        nominal = float(g_nominal if g_nominal is not None else known_nominal or 1.0)
        why = "no gyroscope model with scale converged on these motions"
        held.extend(
            [
                {
                    "sensor": "gyroscope", "group": "misalignment", "parameters": names6,
                    "value": 0.0, "std_if_fitted": {}, "limit": quality.SPREAD_MISALIGNMENT,
                    "why": why,
                },
                {
                    "sensor": "gyroscope", "group": "scale", "parameters": ["s_x", "s_y", "s_z"],
                    "value": nominal, "std_if_fitted": {}, "limit": quality.SPREAD_SCALE,
                    "why": why,
                },
            ]
        )  # fmt: skip
        flags.append(
            quality.flag(
                "gyro_model_reduced",
                "warning",
                f"{why}: the gyro is left at its nominal scale for {g_unit} without "
                "misalignment, bias fitted (model bias). To calibrate its scale, turn the "
                "device about each of its three axes between poses, by 90° or more",
            )
        )
        return gf, g_unit, g_nominal, "bias", True
    if not full_failed:
        if not _gyro_weak(gf)[0]:
            return gf, g_unit, g_nominal, model, False  # every parameter determined
        part = _fit_gyro_partial(fit, gf, model, held, flags)
        if part is not None:
            return part
    names6 = list(quality.GYRO_MISALIGNMENT_NAMES)
    used, refit = model, False
    theta_first = gf.theta.copy()  # the requested model's fit, for the held entries

    def weak_of(g: gyro_fit.GyroFit) -> tuple[dict[str, list[int]], np.ndarray]:
        nat = quality.gyro_natural_std(g.theta, g.std)
        free = g.free[g.free < 9] if len(g.free) else g.free
        return quality.undetermined(nat, free, 6, None), nat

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


def _gyro_weak(g: gyro_fit.GyroFit) -> tuple[dict[str, list[int]], np.ndarray]:
    """Gyro parameters the fit ``g`` does not determine (quality.undetermined), and
    the natural 1σ of all."""
    nat = quality.gyro_natural_std(g.theta, g.std)
    free = g.free[g.free < 9] if len(g.free) else g.free
    return quality.undetermined(nat, free, 6, None), nat


def _fit_gyro_partial(
    fit: Callable[..., tuple[gyro_fit.GyroFit, str, float | None]],
    gf: gyro_fit.GyroFit,
    model: str,
    held: list[dict],
    flags: list[dict],
) -> tuple[gyro_fit.GyroFit, str, float | None, str, bool] | None:
    """Hold only the gyro parameters the motions do not determine (e.g. motions
    that never turn about z: s_z at the unit's nominal and the misalignments the
    fit then cannot see at 0, the rest fitted), refitting until every free one
    is determined. None when that does not settle (a whole group undetermined,
    no nominal scale for the unit, a refit that fails): the caller holds whole
    groups. With nothing undetermined, ``gf`` as it is."""
    weak, nat0 = _gyro_weak(gf)
    g_unit, g_nominal = units.gyro_units(gf.theta[6:9])
    if not weak:
        return gf, g_unit, g_nominal, model, False
    theta_first = gf.theta.copy()
    hold: set[int] = set()
    cur = gf
    for _ in range(4):  # each round holds more of 9 parameters; a few rounds settle
        new = set(weak.get("misalignment", []) if model == "full" else [])
        new |= set(weak.get("scale", []))
        if weak.get("misalignment") and model != "full":
            return None
        if not new:
            break
        hold |= new
        scales = sorted(i for i in hold if i >= 6)
        if len(scales) == 3 or (hold >= set(range(6)) and not scales):
            return None  # a whole group: the caller's named smaller models say it best
        if scales:
            g_unit, g_nominal = units.gyro_units(
                theta_first[[i for i in range(6, 9) if i not in hold]]
            )
            if g_nominal is None:
                return None  # counts: no nominal to hold a scale at (the caller's error flag)
        try:
            cur, _, _ = fit(cur.bias_model, model, g_nominal, sorted(hold))
        except FitFailedError:
            return None
        weak, _ = _gyro_weak(cur)
    else:
        return None
    if weak:
        return None
    names6 = list(quality.GYRO_MISALIGNMENT_NAMES)
    mis = sorted(i for i in hold if i < 6)
    scales = sorted(i for i in hold if i >= 6)
    parts = []
    if mis:
        held.append(
            {
                "sensor": "gyroscope",
                "group": "misalignment",
                "parameters": [names6[i] for i in mis],
                "value": 0.0,
                "std_if_fitted": {names6[i]: float(nat0[i]) for i in mis},
                "fitted": {names6[i]: float(theta_first[i]) for i in mis},
                "limit": quality.SPREAD_MISALIGNMENT,
                "why": "the motions between the poses do not turn the device enough to show them",
            }
        )
        parts.append(
            "misalignment "
            + ", ".join(f"{names6[i]} (1σ {quality.fmt_std(nat0[i], 'misalignment')})" for i in mis)
            + " held at 0"
        )
    about = ", ".join("xyz"[i - 6] for i in scales)
    if scales:
        held.append(
            {
                "sensor": "gyroscope",
                "group": "scale",
                "parameters": [f"s_{'xyz'[i - 6]}" for i in scales],
                "value": float(g_nominal),
                "std_if_fitted": {f"s_{'xyz'[i - 6]}": float(nat0[i]) for i in scales},
                "fitted": {f"s_{'xyz'[i - 6]}": float(theta_first[i]) for i in scales},
                "limit": quality.SPREAD_SCALE,
                "why": f"the motions do not turn the device enough about {about}",
            }
        )
        parts.append(
            "scale "
            + ", ".join(
                f"s_{'xyz'[i - 6]} (1σ {quality.fmt_std(nat0[i], 'scale')})" for i in scales
            )
            + f" held at the nominal {g_nominal:g} for {g_unit}"
        )
    used = "partial"
    todo = (
        f"turn the device about {about} between poses, by 90° or more"
        if scales
        else "turn the device about each of its three axes between poses, by 90° or more"
    )
    flags.append(
        quality.flag(
            "gyro_model_reduced",
            "warning",
            "the motions do not determine every gyroscope parameter: "
            + "; ".join(parts)
            + f"; the others fitted (model {used}). To determine them, {todo}",
        )
    )
    return cur, *units.gyro_units(cur.theta[6:9]), used, True
