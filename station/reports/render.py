"""Certificate layouts: printable HTML and PDF (reportlab), same plots in both.

The plots are reportlab graphics drawn on the server: embedded as vector
graphics in the PDF and as inline SVG (``reportlab.graphics.renderSVG``) in the
HTML, so the page needs no script and prints as it shows.
"""

from __future__ import annotations

import html
import io
from collections.abc import Mapping, Sequence
from typing import Any

from reportlab.graphics import renderSVG
from reportlab.graphics.charts.barcharts import VerticalBarChart
from reportlab.graphics.charts.legends import Legend
from reportlab.graphics.charts.lineplots import LinePlot
from reportlab.graphics.shapes import Drawing, String
from reportlab.lib import colors
from reportlab.lib.pagesizes import A4
from reportlab.lib.styles import getSampleStyleSheet
from reportlab.lib.units import mm
from reportlab.platypus import Paragraph, SimpleDocTemplate, Spacer, Table, TableStyle

from station.reports.certificate import fmt

_OK = colors.HexColor("#1b7f3b")
_BAD = colors.HexColor("#b3261e")
_WARN = colors.HexColor("#9a6700")


def _finite(values: Sequence[Any]) -> list[tuple[int, float]]:
    return [(i, float(v)) for i, v in enumerate(values) if isinstance(v, (int, float))]


def residual_plots(plots: Mapping[str, Any], width: float = 170 * mm) -> list[Drawing]:
    """Per-pose accelerometer residual before/after the fit (m/s²) and per-motion
    gyroscope residual (rad), as reportlab drawings (empty list without data)."""
    out: list[Drawing] = []
    before = _finite(plots.get("accel_before") or [])
    after = _finite(plots.get("accel_after") or [])
    if before or after:
        d = Drawing(width, 62 * mm)
        lp = LinePlot()
        lp.x, lp.y, lp.width, lp.height = 14 * mm, 10 * mm, width - 50 * mm, 44 * mm
        lp.data = [s for s in (before, after) if s]
        for i, colour in enumerate((colors.HexColor("#999999"), colors.HexColor("#1f5fbf"))):
            if i < len(lp.data):
                lp.lines[i].strokeColor = colour
                lp.lines[i].strokeWidth = 1.2
        lp.xValueAxis.valueMin = 0
        lp.yValueAxis.valueMin = 0
        lp.xValueAxis.labels.fontSize = lp.yValueAxis.labels.fontSize = 7
        d.add(lp)
        d.add(String(14 * mm, 57 * mm, "Accelerometer residual per pose (m/s^2)", fontSize=9))
        d.add(String(width / 2 - 20 * mm, 2 * mm, "pose", fontSize=7))
        legend = Legend()
        legend.x, legend.y = width - 32 * mm, 50 * mm
        legend.fontSize = 7
        legend.colorNamePairs = [
            (colors.HexColor("#999999"), "before fit"),
            (colors.HexColor("#1f5fbf"), "after fit"),
        ][: len(lp.data)]
        d.add(legend)
        out.append(d)
    gyro = _finite(plots.get("gyro") or [])
    if gyro:
        d = Drawing(width, 55 * mm)
        bc = VerticalBarChart()
        bc.x, bc.y, bc.width, bc.height = 14 * mm, 10 * mm, width - 24 * mm, 37 * mm
        bc.data = [[v for _, v in gyro]]
        bc.bars[0].fillColor = colors.HexColor("#5b8c3a")
        bc.valueAxis.valueMin = 0
        bc.categoryAxis.categoryNames = [str(i) for i, _ in gyro]
        bc.categoryAxis.labels.fontSize = 6 if len(gyro) < 40 else 0.1
        bc.valueAxis.labels.fontSize = 7
        d.add(bc)
        d.add(String(14 * mm, 50 * mm, "Gyroscope residual per motion (rad)", fontSize=9))
        out.append(d)
    return out


def _svg(drawing: Drawing) -> str:
    text = renderSVG.drawToString(drawing)
    return text[text.find("<svg") :] if "<svg" in text else text


def _limit_text(c: Mapping[str, Any]) -> tuple[str, str]:
    return fmt(c.get("low")), fmt(c.get("high"))


# ---------------------------------------------------------------------- HTML
_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:2em auto;max-width:60em;color:#111}
h1{font-size:1.6em;margin:0 0 .2em} h2{font-size:1.15em;margin:1.4em 0 .4em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;width:100%} td,th{padding:.2em .5em;border-bottom:1px solid #e4e4e4;text-align:left}
td.num,th.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#1b7f3b;font-weight:600} .fail{color:#b3261e;font-weight:600}
.outcome{padding:.6em 1em;border-radius:6px;margin:1em 0;font-weight:600}
.outcome.verified{background:#e6f4ea;color:#1b7f3b} .outcome.other{background:#fdecea;color:#b3261e}
dl{display:grid;grid-template-columns:max-content 1fr;gap:.15em 1.2em;margin:0} dt{color:#555} dd{margin:0}
code{font-size:.9em;word-break:break-all} svg{max-width:100%;height:auto}
@media print{body{margin:0;max-width:none} a{color:inherit}}
"""


def render_html(data: Mapping[str, Any]) -> str:
    """A self-contained printable page (no scripts, inline SVG plots)."""
    e = html.escape
    verified = data["verified"]
    passed = data.get("pass")
    verdict = "none" if passed is None else ("PASS" if passed else "FAIL")
    ident = [
        ("Serial", data["serial"] or "—"),
        ("Product", data["product"] or "—"),
        ("Station", data["station"] or "—"),
        ("Operator", data["operator"] or "—"),
        ("Device", f"{data['device']['kind']} {data['device']['unique_id']}".strip() or "—"),
        ("IMU", fmt(data.get("imu"))),
        ("Firmware", data["firmware"] or "—"),
        ("Station software", data["software_version"] or "—"),
        ("Date", data["date"] or "—"),
        ("Session", data.get("session") or "—"),
        ("Recording SHA-256", data["recording"]["sha256"] or "no recording file"),
    ]
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>Calibration certificate {e(data['serial'])} #{data['id']}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>IMU calibration certificate</h1><p>Calibration #{data['id']}</p>",
        f"<div class='outcome {'verified' if verified else 'other'}' data-outcome='{e(data['outcome'])}'>"
        f"Outcome: {e(data['outcome'])} — {e(data['outcome_text'])}. "
        f"Spec verdict: <span data-pass='{e(verdict)}'>{e(verdict)}</span>"
        + (
            ""
            if verified
            else " (the spec verdict alone does not mean the device holds these values)"
        )
        + "</div>",
        "<dl>"
        + "".join(f"<dt>{e(k)}</dt><dd><code>{e(str(v))}</code></dd>" for k, v in ident)
        + "</dl>",
        "<h2>Parameters (± 1σ)</h2><table><tr><th>sensor</th><th>parameter</th>"
        "<th class='num'>value</th><th class='num'>1σ</th></tr>",
    ]
    for p in data["parameters"]:
        parts.append(
            f"<tr data-key='{e(p['key'])}'><td>{e(p['sensor'])}</td><td>{e(p['group'])} {e(p['name'])}</td>"
            f"<td class='num'>{e(fmt(p['value'], 8))}</td><td class='num'>{e(_sigma_text(p))}</td></tr>"
        )
    parts.append("</table>")
    title = (
        "Checks of the product spec"
        if data["check_source"] == "product"
        else "Checks of the review"
    )
    parts.append(
        f"<h2>{e(title)}</h2><table><tr><th>check</th><th class='num'>value</th><th class='num'>low</th>"
        "<th class='num'>high</th><th>unit</th><th>result</th></tr>"
    )
    for c in data["checks"]:
        low, high = _limit_text(c)
        ok = c.get("pass")
        parts.append(
            f"<tr><td>{e(str(c.get('name', '')))}</td><td class='num'>{e(fmt(c.get('value')))}</td>"
            f"<td class='num'>{e(low)}</td><td class='num'>{e(high)}</td><td>{e(str(c.get('unit') or ''))}</td>"
            f"<td class='{'pass' if ok else 'fail'}'>{'pass' if ok else 'FAIL'}</td></tr>"
        )
    if not data["checks"]:
        parts.append("<tr><td colspan='6'>no checks recorded</td></tr>")
    parts.append("</table>")
    drawings = residual_plots(data["plots"])
    if drawings:
        parts.append("<h2>Residuals</h2>")
        parts.extend(f"<figure>{_svg(d)}</figure>" for d in drawings)
    parts.append(
        f"<p style='color:#666;font-size:.85em'>Generated {e(data['generated_at'])} by the calibration "
        f"station {e(data['report_software_version'])}.</p></body></html>"
    )
    return "".join(parts)


# ----------------------------------------------------------------------- PDF
def _pdf_text(value: Any) -> str:
    # the standard PDF fonts (WinAnsi) have ± ² — but no σ
    return html.escape(str(value)).replace("σ", "sigma")


def render_pdf(data: Mapping[str, Any]) -> bytes:
    """The certificate as an A4 PDF (reportlab; text extractable)."""
    buf = io.BytesIO()
    doc = SimpleDocTemplate(
        buf,
        pagesize=A4,
        leftMargin=18 * mm,
        rightMargin=18 * mm,
        topMargin=16 * mm,
        bottomMargin=16 * mm,
        title=f"Calibration certificate {data['serial']} #{data['id']}",
        author="IMU calibration station",
        subject=f"outcome {data['outcome']}",
    )
    styles = getSampleStyleSheet()
    small = styles["BodyText"].clone("small", fontSize=8, leading=10)
    story: list[Any] = [
        Paragraph("IMU calibration certificate", styles["Title"]),
        Paragraph(f"Calibration #{data['id']}", styles["BodyText"]),
    ]
    passed = data.get("pass")
    verdict = "none" if passed is None else ("PASS" if passed else "FAIL")
    colour = _OK if data["verified"] else _BAD
    banner = Table(
        [
            [
                Paragraph(
                    f"<b>Outcome: {_pdf_text(data['outcome'])}</b> - {_pdf_text(data['outcome_text'])}",
                    styles["BodyText"],
                )
            ],
            [Paragraph(f"Spec verdict: <b>{verdict}</b>", styles["BodyText"])],
        ],
        colWidths=[174 * mm],
    )
    banner.setStyle(
        TableStyle(
            [
                ("BOX", (0, 0), (-1, -1), 1.5, colour),
                (
                    "BACKGROUND",
                    (0, 0),
                    (-1, -1),
                    colors.Color(colour.red, colour.green, colour.blue, alpha=0.08),
                ),
            ]
        )
    )
    story += [Spacer(1, 3 * mm), banner, Spacer(1, 3 * mm)]
    ident = [
        ("Serial", data["serial"] or "-"),
        ("Product", data["product"] or "-"),
        ("Station", data["station"] or "-"),
        ("Operator", data["operator"] or "-"),
        ("Device", f"{data['device']['kind']} {data['device']['unique_id']}".strip() or "-"),
        ("IMU", fmt(data.get("imu"))),
        ("Firmware", data["firmware"] or "-"),
        ("Station software", data["software_version"] or "-"),
        ("Date", data["date"] or "-"),
        ("Session", data.get("session") or "-"),
        ("Recording SHA-256", data["recording"]["sha256"] or "no recording file"),
    ]
    t = Table(
        [[Paragraph(f"<b>{k}</b>", small), Paragraph(_pdf_text(v), small)] for k, v in ident],
        colWidths=[36 * mm, 138 * mm],
    )
    t.setStyle(
        TableStyle([("VALIGN", (0, 0), (-1, -1), "TOP"), ("BOTTOMPADDING", (0, 0), (-1, -1), 1)])
    )
    story += [t, Spacer(1, 4 * mm), Paragraph("Parameters (+/- 1 sigma)", styles["Heading2"])]
    rows: list[list[Any]] = [["sensor", "parameter", "value", "1 sigma"]]
    rows += [
        [p["sensor"], f"{p['group']} {p['name']}", fmt(p["value"], 8), _sigma_text(p)]
        for p in data["parameters"]
    ]
    pt = Table(rows, colWidths=[36 * mm, 50 * mm, 44 * mm, 44 * mm], repeatRows=1)
    pt.setStyle(_grid())
    story += [pt, Spacer(1, 4 * mm)]
    title = (
        "Checks of the product spec"
        if data["check_source"] == "product"
        else "Checks of the review"
    )
    story.append(Paragraph(title, styles["Heading2"]))
    crow: list[list[Any]] = [["check", "value", "low", "high", "unit", "result"]]
    style = _grid()
    for i, c in enumerate(data["checks"], start=1):
        low, high = _limit_text(c)
        ok = bool(c.get("pass"))
        crow.append(
            [
                Paragraph(_pdf_text(c.get("name", "")), small),
                fmt(c.get("value")),
                low,
                high,
                str(c.get("unit") or ""),
                "pass" if ok else "FAIL",
            ]
        )
        style.add("TEXTCOLOR", (5, i), (5, i), _OK if ok else _BAD)
    if not data["checks"]:
        crow.append(["no checks recorded", "", "", "", "", ""])
    ct = Table(crow, colWidths=[62 * mm, 26 * mm, 24 * mm, 24 * mm, 18 * mm, 20 * mm], repeatRows=1)
    ct.setStyle(style)
    story += [ct, Spacer(1, 4 * mm)]
    drawings = residual_plots(data["plots"])
    if drawings:
        story.append(Paragraph("Residuals", styles["Heading2"]))
        story += drawings
    story.append(
        Paragraph(
            f"Generated {_pdf_text(data['generated_at'])} by the calibration station "
            f"{_pdf_text(data['report_software_version'])}.",
            small,
        )
    )
    doc.build(story)
    return buf.getvalue()


def _grid() -> TableStyle:
    return TableStyle(
        [
            ("FONTSIZE", (0, 0), (-1, -1), 8),
            ("FONTNAME", (0, 0), (-1, 0), "Helvetica-Bold"),
            ("LINEBELOW", (0, 0), (-1, 0), 0.8, colors.black),
            ("LINEBELOW", (0, 1), (-1, -1), 0.25, colors.HexColor("#cccccc")),
            ("ALIGN", (1, 1), (-3, -1), "RIGHT"),
            ("VALIGN", (0, 0), (-1, -1), "MIDDLE"),
        ]
    )


def _sigma_text(p: Mapping[str, Any]) -> str:
    """The 1σ column: "± σ", or "held (not measured)" for a parameter the fit held."""
    return "held (not measured)" if p.get("held") else "± " + fmt(p["std"], 3)
