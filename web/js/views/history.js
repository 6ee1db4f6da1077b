// Past calibrations of one serial, with their export links.

import { get } from "../api.js";
import { fill, h, num, table, when } from "../dom.js";

export const EXPORTS = [
  ["json", "JSON"],
  ["ardupilot", ".parm"],
  ["px4", ".params"],
  ["imutk", ".calib"],
];

function listOf(body) {
  if (Array.isArray(body)) return body;
  return (body && (body.calibrations || body.items || body.results)) || [];
}

function passOf(c) {
  if (c.pass !== undefined) return c.pass;
  if (c.passed !== undefined) return c.passed;
  if (c.review && c.review.pass !== undefined) return c.review.pass;
  return null;
}

/** Fill `el` with the calibrations of `serial` (newest first). */
export async function loadHistory(el, serial) {
  if (!serial) {
    fill(el, h("p", { class: "muted" }, "Enter a serial number to see its history."));
    return;
  }
  let items;
  try {
    items = listOf(await get(`/api/calibrations?serial=${encodeURIComponent(serial)}`));
  } catch (exc) {
    fill(el, h("p", { class: "form-error" }, `Could not load the history: ${exc.message}`));
    return;
  }
  if (!items.length) {
    fill(el, h("p", { class: "muted" }, `No calibration of ${serial} yet.`));
    return;
  }
  items.sort((a, b) => String(b.created_at || "").localeCompare(String(a.created_at || "")));
  const rows = items.slice(0, 12).map((c) => {
    const rec = c.record || {};
    const sum = c.summary || {};
    const acc = rec.accelerometer ? rec.accelerometer.residual_rms : sum.accel_residual_rms ?? c.accel_residual_rms;
    const gyr = rec.gyroscope ? rec.gyroscope.residual_rms : sum.gyro_residual_rms ?? c.gyro_residual_rms;
    const p = passOf(c);
    const id = encodeURIComponent(c.id);
    return {
      cells: [
        when(c.created_at),
        { text: p === null ? "—" : p ? "PASS" : "FAIL", class: p === null ? "" : p ? "pass" : "fail" },
        num(acc, 3),
        num(gyr, 3),
        h(
          "span",
          {},
          EXPORTS.map(([fmt, label]) => h("a", { href: `/api/calibrations/${id}/export?format=${fmt}`, download: "", "data-format": fmt }, label)),
        ),
      ],
      attrs: { "data-calibration": c.id },
    };
  });
  fill(el, table(["when", "result", "accel RMS", "gyro RMS", "export"], rows));
}
