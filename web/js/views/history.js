// Past calibrations of one serial, with their export links and certificate.
// The spec verdict (PASS/FAIL) is never shown without the outcome: what reached
// the device (verified, written, rolled back, not written; DESIGN section 7).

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

export const OUTCOMES = {
  verified: { text: "verified on the device", class: "pass" },
  written: { text: "written, not verified", class: "warn-text" },
  rolled_back: { text: "rolled back: not on the device", class: "fail" },
  not_written: { text: "not written to the device", class: "muted" },
};

function outcomeOf(c) {
  return c.outcome || (c.record && c.record.outcome) || null;
}

/** The result cell: verdict and outcome together, e.g. "PASS · not written to the device". */
export function resultCell(p, outcome) {
  const verdict = p === null ? "no verdict" : p ? "PASS" : "FAIL";
  const o = OUTCOMES[outcome] || { text: outcome ? String(outcome) : "outcome unknown", class: "muted" };
  // green only when the spec was met AND the device holds the values
  const cls = p === false ? "fail" : outcome === "verified" && p ? "pass" : o.class === "fail" ? "fail" : "warn-text";
  return { text: `${verdict} · ${o.text}`, class: cls };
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
    const outcome = outcomeOf(c);
    const id = encodeURIComponent(c.id);
    return {
      cells: [
        when(c.created_at),
        resultCell(p, outcome),
        num(acc, 3),
        num(gyr, 3),
        h(
          "span",
          {},
          EXPORTS.map(([fmt, label]) => h("a", { href: `/api/calibrations/${id}/export?format=${fmt}`, download: "", "data-format": fmt }, label)),
          h("a", { href: `/api/calibrations/${id}/report`, target: "_blank", rel: "noopener", "data-format": "report" }, "certificate"),
          h("a", { href: `/api/calibrations/${id}/report?format=pdf`, download: "", "data-format": "pdf" }, "PDF"),
        ),
      ],
      attrs: { "data-calibration": c.id, "data-outcome": outcome || "" },
    };
  });
  fill(el, table(["when", "result · on the device", "accel RMS", "gyro RMS", "export"], rows));
}
