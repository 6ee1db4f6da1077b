// Review step: every parameter ± 1σ, pass/fail checks, the plots, what will be
// written (old → new) and the full vs stored model residuals.

import { COLORS } from "../canvas.js";
import { $, bySigma, fill, h, num, table } from "../dom.js";
import { drawBars, drawLogLog } from "../plots.js";

const NAMES = {
  accelerometer: { misalignment: ["a_yz", "a_zy", "a_zx"] },
  gyroscope: { misalignment: ["g_yz", "g_zy", "g_xz", "g_zx", "g_xy", "g_yx"] },
};
const AXES = ["x", "y", "z"];
const RAD2DEG = 180 / Math.PI;

/** Radians shown in degrees (3 significant digits), "—" when absent. */
function deg(rad) {
  return rad === null || rad === undefined ? "—" : num(Number(rad) * RAD2DEG, 3);
}

/** One spelling of units on the page. */
export function unitText(u) {
  if (!u) return "";
  return String(u).replace("m/s^2", "m/s²").replace(/^deg$/, "°").replace("deg/s", "°/s");
}

/** Human names of the station's checks (profile limit keys); {label, unit, angle}. */
const CHECK_NAMES = {
  accel_residual_rms_max: ["Accelerometer fit residual (RMS)", "m/s²"],
  gyro_residual_rms_max: ["Gyroscope fit residual (RMS)", "°", true],
  accel_scale_max_dev: ["Accelerometer scale error, largest axis", ""],
  accel_offset_max: ["Accelerometer offset, largest axis", "m/s²"],
  gyro_offset_max: ["Gyroscope offset, largest axis", "rad/s"],
  quality_errors: ["Data quality errors", ""],
  verify_accel_norm_max: ["|a| − g after writing", "m/s²"],
  verify_gyro_max: ["|ω| at rest after writing", "rad/s"],
};

/** {imu, label, unit, value, limit} of a check, in words and in the page's units. */
export function describeCheck(c) {
  let name = String(c.name || "");
  let imu = "";
  const m = /^(IMU [^:]+|[^:]+?): (.+)$/.exec(name);
  if (m && (c.imu !== undefined || /^IMU /.test(m[1]))) {
    imu = m[1];
    name = m[2];
  }
  const known = CHECK_NAMES[name];
  let label = c.label || (known ? known[0] : name.startsWith("range:") ? `${name.slice(6)} within its documented range` : name.replace(/_/g, " "));
  let unit = unitText(c.unit || (known ? known[1] : ""));
  let value = Number(c.value);
  let limit = c.limit === null || c.limit === undefined ? null : Number(c.limit);
  if (known && known[2]) {
    value *= RAD2DEG; // angles in degrees, as in the plots
    if (limit !== null) limit *= RAD2DEG;
  }
  if (name.startsWith("range:")) unit = "";
  if (imu && !c.label) label = `${imu}: ${label}`;
  const lo = c.min ?? c.lower ?? c.low;
  const hi = c.max ?? c.upper ?? c.high;
  const limitText =
    lo !== undefined && hi !== undefined && lo !== null && hi !== null
      ? `${num(lo, 3)} … ${num(hi, 3)}`
      : limit === null
        ? "—"
        : name === "quality_errors"
          ? `${num(limit, 3)} allowed`
          : name.startsWith("range:")
            ? `bound ${num(limit, 4)}`
            : `≤ ${num(limit, 3)}`;
  return { imu, label, unit, value, limit, limitText };
}

function sensorRows(record, sensor, title) {
  const s = record && record[sensor];
  if (!s) return [];
  const std = s.std || {};
  const held = s.held || {}; // group → name → {value, why, by}: fitted it was not (σ null)
  const units = unitText((record.units && record.units[sensor]) || "raw");
  const rows = [{ group: `${title} (bias in ${units})` }];
  const part = (key, names) => {
    (s[key] || []).forEach((v, i) => {
      const mark = held[key] && held[key][names[i]];
      const sd = std[key] ? std[key][i] : null;
      const f = bySigma(v, mark ? null : sd, 6); // the value to the digit of its σ
      const sdCell = mark
        ? { text: "held", class: "std held", title: `held at ${num(mark.value, 6)}, not measured: ${mark.why}` }
        : { text: f.std === "—" ? "—" : `± ${f.std}`, class: "std" };
      rows.push({
        cells: [`${key} ${names[i]}`, f.value, sdCell],
        attrs: { "data-param": `${sensor}.${key}.${names[i]}`, ...(mark ? { "data-held": mark.by || "held" } : {}) },
      });
    });
  };
  part("misalignment", NAMES[sensor].misalignment);
  part("scale", AXES.map((a) => `s_${a}`));
  part("bias", AXES.map((a) => `b_${a}`));
  if (s.residual_rms !== undefined) {
    const acc = sensor === "accelerometer";
    rows.push({ cells: [`residual RMS (${acc ? "m/s²" : "°"})`, num(acc ? s.residual_rms : Number(s.residual_rms) * RAD2DEG, 3), ""] });
  }
  return rows;
}

function checkRows(review) {
  // failed checks first: they are what the operator must read
  const checks = [...((review && review.checks) || [])].sort((a, b) => Number(a.pass) - Number(b.pass));
  return checks.map((c) => {
    const d = describeCheck(c);
    // a parameter the fit held has no measured value to show: say so, with the reason
    const valueCell = c.held && (c.value === null || c.value === undefined)
      ? { text: "held", class: "held", title: c.message || "" }
      : `${num(d.value, 3)}${d.unit ? ` ${d.unit}` : ""}`;
    return {
      cells: [{ text: d.label, title: c.name }, valueCell, `${d.limitText}${d.unit && d.limit !== null ? ` ${d.unit}` : ""}`, { text: c.pass ? "PASS" : "FAIL", class: c.pass ? "pass" : "fail" }],
      attrs: { "data-check": c.name },
    };
  });
}

function drawPlots(record, fitting) {
  const poses = (record && record.poses) || [];
  const emptyText = fitting ? "fitting…" : "no data in the record";
  drawBars($("pl-accel"), {
    emptyText,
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
    emptyText,
    title: "Gyro residual per motion",
    unit: "°",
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
      emptyText: fitting ? "fitting…" : "no Allan deviation in the record",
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
  } else if (record) {
    // fitted offline from what an ended session collected: nothing goes to the device
    verdict.textContent = "Fitted from what was collected: not written to the device";
    verdict.className = "verdict";
  }
  $("write-button").disabled = snap.state !== "review";
  $("write-button").hidden = ["failed", "cancelled"].includes(snap.state); // nothing can be written any more
  $("discard-button").hidden = snap.state !== "review" && snap.state !== "fitting";

  const fitting = snap.state === "fitting" || (!record && !review && snap.state !== "failed");
  const key = `${state.sessionId}|${Boolean(record)}|${fitting}|${JSON.stringify(review || null).length}|${JSON.stringify(snap.imus || []).length}`;
  if (state.reviewDrawn === key) return; // tables and plots change only with new data
  state.reviewDrawn = key;

  const rows = [...sensorRows(record, "accelerometer", "Accelerometer"), ...sensorRows(record, "gyroscope", "Gyroscope")];
  const extra = [];
  const poseCount = (snap.progress && snap.progress.poses_done) ?? (snap.poses || []).length;
  $("review-sub").textContent = record
    ? `${poseCount ? `${poseCount} poses · ` : ""}${record.samples ?? "?"} samples at ${num(record.rate_hz, 4)} Hz · g = ${num(record.gravity, 6)} m/s²${profileName(review) ? ` · limits of profile ${profileName(review)}` : ""}`
    : "";
  // the engine's quality remarks worth the operator's attention (info ones are not)
  const flags = ((record && record.quality && record.quality.flags) || []).filter((f) => f.severity && f.severity !== "info");
  for (const f of flags) extra.push(h("p", { class: f.severity === "error" ? "fail-line" : "warn-line" }, `${f.severity}: ${f.message}`));
  fill($("params-table"), rows.length ? table(["parameter", "value", "1σ"], rows) : h("p", { class: "muted" }, "Waiting for the result…"));

  // the IMUs' agreement is a check like the others: it counts in "k of n pass"
  const agreementChecks = ((review && review.agreement) || []).filter((c) => !((review && review.checks) || []).some((o) => o.name === c.name));
  const all = [...((review && review.checks) || []), ...agreementChecks];
  const checks = checkRows({ checks: all });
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
  // how the written values were obtained (station/stored_projection.py): the full fit's
  // offsets and scales ("projection") or a fit of the stored model alone ("refit")
  const how = (review && review.stored_values) || {};
  const method = how.accelerometer && how.accelerometer !== "full" ? ` (${how.accelerometer})` : "";
  fill(
    $("models-table"),
    review
      ? table(["", "full model", `written${method}`], [
          ["accel RMS (m/s²)", num(full.accel_residual_rms, 3), num(stored.accel_residual_rms, 3)],
          ["gyro RMS (°)", deg(full.gyro_residual_rms), deg(stored.gyro_residual_rms)],
        ])
      : h("p", { class: "muted" }, "—"),
  );

  fill($("writes-plan"), planTable(review, record));
  renderImus(snap, review);
  drawPlots(record, fitting);
}

/** Several IMUs: each one's result side by side, and how well they agree after calibration. */
function renderImus(snap, review) {
  const imus = Array.isArray(snap.imus) ? snap.imus : [];
  const card = $("imus-card");
  card.hidden = imus.length < 2;
  if (card.hidden) return;
  const reviews = new Map(((review && review.imus) || []).map((r) => [r.instance, r]));
  // one row per IMU, the same columns for each: compared at a glance, and short
  const head = ["IMU", "sensor", "poses", "accel scale x · y · z", "accel bias x · y · z (m/s²)", "gyro bias x · y · z (rad/s)", "checks"];
  const trio = (m, sensor, key, digits) => {
    const v = m[sensor] && m[sensor][key];
    return Array.isArray(v) ? v.map((x) => num(x, digits)).join(" · ") : "—";
  };
  const rows = imus.map((m) => {
    const r = reviews.get(m.instance) || m.review;
    const sensor = m.sensor ? [m.sensor.kind, m.sensor.accel_id].filter((x) => x !== null && x !== undefined).join(" · ") : "—";
    return {
      cells: [
        m.label || `IMU ${m.instance}`,
        sensor,
        String(m.poses ?? "—"),
        trio(m, "accelerometer", "scale", 6),
        trio(m, "accelerometer", "bias", 3),
        trio(m, "gyroscope", "bias", 3),
        !r || r.pass === undefined ? "—" : { text: r.pass ? "PASS" : "FAIL", class: r.pass ? "pass" : "fail" },
      ],
      attrs: { "data-imu": m.instance },
    };
  });
  fill($("imus-table"), table(head, rows, { class: "imus" }));
  const agreement = (review && review.agreement) || [];
  fill(
    $("agreement-table"),
    agreement.length
      ? table(
          ["check", "difference", "limit", ""],
          agreement.map((c) => {
            const u = unitText(c.unit || "m/s²");
            return { cells: [c.label || c.name, `${num(c.value, 3)} ${u}`, `≤ ${num(c.limit, 3)} ${u}`, { text: c.pass ? "PASS" : "FAIL", class: c.pass ? "pass" : "fail" }], attrs: { "data-agreement": c.name } };
          }),
        )
      : h("p", { class: "muted" }, review ? "No agreement check for this device." : "—"),
  );
}

/** Old → new of what will be written: review.params, else the record's params. */
export function planTable(review, record) {
  let rows = [];
  if (review && Array.isArray(review.params)) rows = review.params.map((p) => [p.name, num(p.old, 6), num(p.new, 6)]);
  else if (record && record.params) rows = Object.entries(record.params).map(([k, v]) => [k, "—", num(v, 6)]);
  if (!rows.length) return h("p", { class: "muted" }, "Nothing to write.");
  return table(["parameter", "old", "new"], rows.map((cells) => ({ cells, attrs: { "data-write": cells[0] } })));
}

// review.profile is {name, limits} (older stations sent the name alone)
function profileName(review) {
  const p = review && review.profile;
  if (!p) return null;
  return typeof p === "string" ? p : p.name || null;
}
