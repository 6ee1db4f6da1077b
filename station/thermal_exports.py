"""Thermal calibration files: parameter files for each firmware and the residual plot.

* :func:`render_thermal_parm` — Mission Planner ``NAME,VALUE`` (or MAVProxy ``NAME
  VALUE`` padded to 16 columns) with ``#`` comment lines (DESIGN section 6).
* :func:`render_thermal_params` — QGroundControl ``.params``: tab-separated
  ``vehicle-id component-id name value type`` (9 float, 6 int32) under the header
  ``# Vehicle-Id Component-Id Name Value Type``.
* :func:`render_thermal_svg` — raw and corrected offset over temperature per axis (like
  ArduPilot's Tools/scripts/tempcal_IMU.py plots), the fitted curve and its 1-sigma
  band, as a self-contained SVG (no plotting library needed).

The API route is ``GET /api/calibrations/{id}/export?format=thermal-ardupilot|
thermal-ardupilot-mavproxy|thermal-px4|thermal-svg`` (:func:`export_thermal_calibration`
on the stored row); the render functions take the thermal record
(``ThermalFit.to_record()``) and the parameters of
:func:`drivers.thermal_convention.thermal_params`.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

from drivers.thermal_convention import ThermalParamError, order_statement, thermal_params
from station.exports import Export, ExportError, outcome_lines, safe_filename

AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")
#: the export route's thermal formats (``format=`` of GET /api/calibrations/{id}/export)
THERMAL_FORMATS = ("thermal-ardupilot", "thermal-ardupilot-mavproxy", "thermal-px4", "thermal-svg")


class NotThermal(ExportError):
    """A thermal format was asked of a calibration that holds no thermal fit."""

    code = "not_thermal"


def _num(value: float) -> str:
    value = float(value)
    if not math.isfinite(value):
        raise ExportError(f"a thermal parameter is not finite ({value!r})")
    if value == 0.0:
        return "0"
    return f"{value:.9g}"  # float32 round-trips in 9 significant digits


def _is_int(name: str) -> bool:
    return name.endswith("_ID") or name.endswith("_ENABLE")


def _comments(firmware: str, record: Mapping[str, Any] | None, notes: Sequence[str]) -> list[str]:
    lines = [f"# station thermal calibration ({firmware})"]
    if record is not None:
        t = record.get("temperature", {})
        lines.append(
            f"# fitted over {t.get('min', float('nan')):.2f} .. {t.get('max', float('nan')):.2f} degC"
        )
        scale = record.get("accelerometer", {}).get("scale_tc_per_c")
        if scale and any(v is not None for v in scale):
            txt = ", ".join("n/a" if v is None else f"{v * 1e6:.1f}" for v in scale)
            lines.append(f"# accel scale over temperature (ppm/degC, not storable): {txt}")
    for n in notes:
        lines.append(f"# {n}")
    words = order_statement(firmware).split()
    line = "# order:"
    for w in words:  # the order statement wrapped at ~88 columns
        if len(line) + len(w) > 88:
            lines.append(line)
            line = "#  "
        line += " " + w
    lines.append(line)
    return lines


def render_thermal_parm(
    params: Mapping[str, float],
    *,
    record: Mapping[str, Any] | None = None,
    mavproxy: bool = False,
    notes: Sequence[str] = (),
) -> str:
    """ArduPilot parameter file of the INS_TCALn_* values (Mission Planner or MAVProxy)."""
    lines = _comments("ardupilot", record, notes)
    for name, value in params.items():
        text = str(int(value)) if _is_int(name) else _num(value)
        lines.append(f"{name:<16} {text}" if mavproxy else f"{name},{text}")
    return "\n".join(lines) + "\n"


def render_thermal_params(
    params: Mapping[str, float],
    *,
    record: Mapping[str, Any] | None = None,
    vehicle: int = 1,
    component: int = 1,
    notes: Sequence[str] = (),
) -> str:
    """QGroundControl ``.params`` of the TC_* values (ID and ENABLE as int32, type 6)."""
    lines = [*_comments("px4", record, notes), "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in params.items():
        is_int = _is_int(name)
        text = str(int(value)) if is_int else _num(value)
        lines.append(f"{vehicle}\t{component}\t{name}\t{text}\t{6 if is_int else 9}")
    return "\n".join(lines) + "\n"


def export_thermal(
    params: Mapping[str, float],
    firmware: str,
    *,
    record: Mapping[str, Any] | None = None,
    serial: str = "device",
) -> Export:
    """An :class:`~station.exports.Export` for the API route."""
    if firmware == "ardupilot":
        return Export(
            render_thermal_parm(params, record=record), "text/plain", f"{serial}-tcal.parm"
        )
    if firmware == "ardupilot-mavproxy":
        return Export(
            render_thermal_parm(params, record=record, mavproxy=True),
            "text/plain",
            f"{serial}-tcal.parm",
        )
    if firmware == "px4":
        return Export(
            render_thermal_params(params, record=record), "text/plain", f"{serial}-tc.params"
        )
    raise ExportError(f"no thermal export for {firmware!r} (ardupilot, ardupilot-mavproxy, px4)")


# --------------------------------------------------------------------- plot
def render_thermal_svg(
    record: Mapping[str, Any], sensor: str = "gyroscope", *, width: int = 720
) -> str:
    """Raw and corrected offset (points) against temperature, three axis panels, the
    fit (line) with its 1-sigma band. ``sensor``: ``accelerometer`` | ``gyroscope``."""
    if sensor not in ("accelerometer", "gyroscope"):
        raise ExportError(f"sensor must be accelerometer or gyroscope, not {sensor!r}")
    plot = record.get(sensor, {}).get("plot")
    if not plot or not plot.get("temp"):
        raise ExportError(f"the record has no {sensor} plot data")
    temp = [float(v) for v in plot["temp"]]
    raw, cor = plot["raw"], plot["corrected"]
    grid, curve, band = plot["grid_temp"], plot["curve"], plot["band"]
    unit = "m/s²" if sensor == "accelerometer" else "rad/s"
    panel_h, pad_l, pad_r, pad_t = 170, 70, 20, 30
    height = pad_t + 3 * (panel_h + 30) + 20
    tmin, tmax = min(temp), max(temp)
    tspan = (tmax - tmin) or 1.0
    step = max(1, len(temp) // 1500)  # keep the file small: at most ~1500 points per series
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
        f'<text x="{pad_l}" y="18" font-size="13">{html.escape(sensor)} offset over temperature '
        f"(raw: light, corrected: dark, fit ±1σ)</text>",
    ]
    for a in range(3):
        y0 = pad_t + a * (panel_h + 30)
        vals = [raw[i][a] for i in range(0, len(temp), step)] + [
            cor[i][a] for i in range(0, len(temp), step)
        ]
        vals += [curve[i][a] + s * band[i][a] for i in range(len(grid)) for s in (-1, 1)]
        lo, hi = min(vals), max(vals)
        span = (hi - lo) or 1.0

        def px(tv: float) -> float:
            return pad_l + (tv - tmin) / tspan * (width - pad_l - pad_r)

        def py(v: float, lo: float = lo, span: float = span, y0: float = y0) -> float:
            return y0 + panel_h - (v - lo) / span * panel_h

        colour = AXIS_COLOURS[a]
        out.append(
            f'<rect x="{pad_l}" y="{y0}" width="{width - pad_l - pad_r}" height="{panel_h}" '
            'fill="none" stroke="#999"/>'
        )
        out.append(f'<text x="6" y="{y0 + 14}">{"xyz"[a]} ({unit})</text>')
        out.append(
            f'<text x="6" y="{y0 + 28}">{hi:.3g}</text><text x="6" y="{y0 + panel_h}">{lo:.3g}</text>'
        )
        upper = [f"{px(grid[i]):.1f},{py(curve[i][a] + band[i][a]):.1f}" for i in range(len(grid))]
        lower = [
            f"{px(grid[i]):.1f},{py(curve[i][a] - band[i][a]):.1f}"
            for i in reversed(range(len(grid)))
        ]
        out.append(
            f'<polygon points="{" ".join(upper + lower)}" fill="{colour}" fill-opacity="0.2"/>'
        )
        for series, opacity in ((raw, 0.25), (cor, 0.8)):
            dots = "".join(
                f'<circle cx="{px(temp[i]):.1f}" cy="{py(series[i][a]):.1f}" r="1.2"/>'
                for i in range(0, len(temp), step)
            )
            out.append(f'<g fill="{colour}" fill-opacity="{opacity}">{dots}</g>')
        line = " ".join(f"{px(grid[i]):.1f},{py(curve[i][a]):.1f}" for i in range(len(grid)))
        out.append(f'<polyline points="{line}" fill="none" stroke="{colour}" stroke-width="1.5"/>')
    yb = height - 6
    out.append(f'<text x="{pad_l}" y="{yb}">{tmin:.1f} °C</text>')
    out.append(f'<text x="{width - pad_r - 50}" y="{yb}">{tmax:.1f} °C</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------- the route
def export_thermal_calibration(
    stored: Mapping[str, Any], fmt: str, *, sensor: str = "gyroscope", imu: int | None = None
) -> Export:
    """A stored calibration row (``Store.get_calibration`` with ``record``) in a thermal
    format. The parameters are the record's own when they carry that firmware's names
    (what the session wrote), else derived from its thermal fit for IMU ``imu`` (1-based;
    default the record's own instance; PX4 needs the record's sensor ids). Raises
    :class:`NotThermal` (``not_thermal``) for a record without a thermal fit and
    :class:`ExportError` for what cannot be made."""
    if fmt not in THERMAL_FORMATS:
        raise ExportError(
            f"unknown thermal format {fmt!r}", hint=f"one of {', '.join(THERMAL_FORMATS)}"
        )
    record = stored.get("record")
    thermal = record.get("thermal") if isinstance(record, Mapping) else None
    if not isinstance(thermal, Mapping) or thermal.get("schema") != "station.thermal/1":
        raise NotThermal(
            f"calibration {stored.get('id')} holds no thermal fit (schema station.thermal/1)",
            hint="thermal formats are for records of a thermal session (plan thermal-chamber or "
            "thermal-selfheat); use format=json|ardupilot|px4|imutk for this one",
        )
    base = safe_filename(f"{stored.get('serial') or 'calibration'}-{stored.get('id', '')}")
    outcome = stored.get("outcome")
    notes = outcome_lines(
        {k: stored.get(k) for k in ("id", "serial", "created_at", "session", "product", "outcome", "pass")}
    ) if outcome is not None else []  # fmt: skip
    if fmt == "thermal-svg":
        return Export(
            render_thermal_svg(thermal, sensor), "image/svg+xml", f"{base}-{sensor}-thermal.svg", outcome
        )  # fmt: skip
    firmware = "px4" if fmt == "thermal-px4" else "ardupilot"
    params = _params_for(record, thermal, firmware, imu)
    if firmware == "px4":
        body = render_thermal_params(params, record=thermal, notes=notes)
        return Export(body, "text/plain; charset=utf-8", f"{base}-tc.params", outcome)
    body = render_thermal_parm(
        params, record=thermal, mavproxy=fmt.endswith("mavproxy"), notes=notes
    )
    return Export(body, "text/plain; charset=utf-8", f"{base}-tcal.parm", outcome)


def _params_for(
    record: Mapping[str, Any], thermal: Mapping[str, Any], firmware: str, imu: int | None
) -> dict[str, float]:
    sensor = record.get("sensor") or {}
    instance = int(sensor.get("instance") or 0) if imu is None else imu - 1
    own = record.get("params") or {}
    prefix = "INS_TCAL" if firmware == "ardupilot" else "TC_"
    mine = {k: float(v) for k, v in own.items() if str(k).startswith(prefix)}
    if mine and imu is None:
        return mine
    ids = None
    if firmware == "px4":
        ids = {"accel": sensor.get("accel_id") or 0, "gyro": sensor.get("gyro_id") or 0}
    try:
        return thermal_params(thermal, firmware, instance, ids)
    except ThermalParamError as exc:
        raise ExportError(
            f"no {firmware} thermal parameters: {exc.message}", hint=exc.hint
        ) from None
