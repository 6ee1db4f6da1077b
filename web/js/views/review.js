// Review step: every parameter ± 1σ, pass/fail checks, the plots, what will be
// written (old → new) and the full vs stored model residuals.

import { COLORS } from "../canvas.js";
import { $, fill, h, num, table } from "../dom.js";
import { drawBars, drawLogLog } from "../plots.js";

const NAMES = {
  accelerometer: { misalignment: ["a_yz", "a_zy", "a_zx"] },
  gyroscope: { misalignment: ["g_yz", "g_zy", "g_xz", "g_zx", "g_xy", "g_yx"] },
};
const AXES = ["x", "y", "z"];
const RAD2DEG = 180 / Math.PI;

function sensorRows(record, sensor, title) {
  const s = record && record[sensor];
  if (!s) return [];
  const std = s.std || {};
  const units = (record.units && record.units[sensor]) || "raw";
  const rows = [{ group: `${title} (bias: ${units})` }];
  const part = (key, names) => {
    (s[key] || []).forEach((v, i) => {
      const sd = std[key] ? std[key][i] : null;
      rows.push({
        cells: [`${key} ${names[i]}`, num(v, 6), { text: sd === null || sd === undefined ? "—" : `± ${num(sd, 2)}`, class: "std" }],
        attrs: { "data-param": `${sensor}.${key}.${names[i]}` },
      });
    });
  };
  part("misalignment", NAMES[sensor].misalignment);
  part("scale", AXES.map((a) => `s_${a}`));
  part("bias", AXES.map((a) => `b_${a}`));
  if (s.residual_rms !== undefined) {
    rows.push({ cells: [`residual RMS (${sensor === "accelerometer" ? "m/s²" : "rad"})`, num(s.residual_rms, 3), ""] });
  }
  return rows;
}

function checkRows(review) {
  // failed checks first: they are what the operator must read
  const checks = [...((review && review.checks) || [])].sort((a, b) => Number(a.pass) - Number(b.pass));
  return checks.map((c) => ({
    cells: [c.name, num(c.value, 3), num(c.limit, 3), { text: c.pass ? "PASS" : "FAIL", class: c.pass ? "pass" : "fail" }],
    attrs: { "data-check": c.name },
  }));
}

function drawPlots(record) {
  const poses = (record && record.poses) || [];
  drawBars($("pl-accel"), {
    title: "|a| − g per pose (RMS)",
    unit: "m/s²",
    log: true,
    xlabel: "pose",
    series: [
      { name: "before", color: COLORS.warn, values: poses.map((p) => Number(p.accel_residual_rms_before)) },
      { name: "after", color: COLORS.ok, values: poses.map((p) => Number(p.accel_residual_rms_after)) },
    ],
  });
  const motions = (record && record.motions) || [];
  drawBars($("pl-gyro"), {
    title: "Gyro residual per motion",
    unit: "deg",
    xlabel: "motion",
    series: [{ name: "angle error", color: COLORS.accent, values: motions.map((m) => Number(m.gyro_residual_rad) * RAD2DEG) }],
  });
  const noise = (record && record.noise) || {};
  for (const [id, sensor, title, unit] of [
    ["pl-allan-a", "accelerometer", "Allan deviation, accelerometer", "m/s²"],
    ["pl-allan-g", "gyroscope", "Allan deviation, gyroscope", "rad/s"],
  ]) {
    const allan = (noise[sensor] && noise[sensor].allan) || {};
    const adev = allan.adev || [];
    drawLogLog($(id), {
      title,
      unit,
      xlabel: "τ (s)",
      x: allan.tau_s || [],
      series: AXES.map((a, i) => ({
        name: a,
        color: COLORS[a],
        values: adev.map((row) => (Array.isArray(row) ? Number(row[i]) : Number(row))),
      })),
    });
  }
}

export function renderReview(state) {
  const snap = state.snap || {};
  const review = snap.review;
  const record = state.result;
  const verdict = $("verdict");
  if (snap.state === "fitting" || (!review && !record)) {
    const f = snap.progress && Number(snap.progress.fit);
    verdict.textContent = snap.state === "failed" ? "No result: the fit did not finish" : `Fitting the model…${f > 0 ? ` ${Math.round(f * 100)} %` : ""}`;
    verdict.className = "verdict";
  } else if (review) {
    verdict.textContent = review.pass ? "All checks passed: ready to write" : "Some checks failed";
    verdict.className = `verdict ${review.pass ? "pass" : "fail"}`;
  }
  $("write-button").disabled = snap.state !== "review";
  $("discard-button").hidden = snap.state !== "review" && snap.state !== "fitting";

  const key = `${state.sessionId}|${Boolean(record)}|${JSON.stringify(review || null).length}`;
  if (state.reviewDrawn === key) return; // tables and plots change only with new data
  state.reviewDrawn = key;

  const rows = [...sensorRows(record, "accelerometer", "Accelerometer"), ...sensorRows(record, "gyroscope", "Gyroscope")];
  const extra = [];
  $("review-sub").textContent = record
    ? `${record.samples ?? "?"} samples at ${num(record.rate_hz, 4)} Hz · ${record.static_intervals ?? "?"} still intervals · g = ${num(record.gravity, 6)} m/s²`
    : "";
  // the engine's quality remarks worth the operator's attention (info ones are not)
  const flags = ((record && record.quality && record.quality.flags) || []).filter((f) => f.severity && f.severity !== "info");
  for (const f of flags) extra.push(h("p", { class: f.severity === "error" ? "fail-line" : "warn-line" }, `${f.severity}: ${f.message}`));
  fill($("params-table"), rows.length ? table(["parameter", "value", "1σ"], rows) : h("p", { class: "muted" }, "Waiting for the result…"));

  const checks = checkRows(review);
  const all = (review && review.checks) || [];
  const passed = all.filter((c) => c.pass).length;
  fill(
    $("checks-table"),
    checks.length
      ? [
          h("p", { class: passed === all.length ? "pass-line" : "fail-line" }, `${passed} of ${all.length} checks pass`),
          h("div", { class: "table-wrap checks" }, table(["check", "value", "limit", ""], checks)),
        ]
      : h("p", { class: "muted" }, review ? "No limits in this device's profile." : "—"),
    extra,
  );

  const full = (review && review.full_model) || {};
  const stored = (review && review.stored_model) || {};
  fill(
    $("models-table"),
    review
      ? table(["", "full model", "stored"], [
          ["accel RMS (m/s²)", num(full.accel_residual_rms, 3), num(stored.accel_residual_rms, 3)],
          ["gyro RMS (rad)", num(full.gyro_residual_rms, 3), num(stored.gyro_residual_rms, 3)],
        ])
      : h("p", { class: "muted" }, "—"),
  );

  fill($("writes-plan"), planTable(review, record));
  drawPlots(record);
}

/** Old → new of what will be written: review.params, else the record's params. */
export function planTable(review, record) {
  let rows = [];
  if (review && Array.isArray(review.params)) rows = review.params.map((p) => [p.name, num(p.old, 6), num(p.new, 6)]);
  else if (record && record.params) rows = Object.entries(record.params).map(([k, v]) => [k, "—", num(v, 6)]);
  if (!rows.length) return h("p", { class: "muted" }, "Nothing to write.");
  return table(["parameter", "old", "new"], rows.map((cells) => ({ cells, attrs: { "data-write": cells[0] } })));
}
