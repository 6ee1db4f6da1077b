// Temperature calibration (plans with a [thermal] table): the ramp's progress while
// collecting (temperature now, span, bins, still share, pose rounds) and, in the review,
// each IMU's offset over temperature from the fit's plot arrays (points, fit, ±1σ band).

import { COLORS, font, prepare } from "../canvas.js";
import { $, fill, h, num, pct } from "../dom.js";

const AXIS_COLORS = [COLORS.x, COLORS.y, COLORS.z];

/** The collect view's thermal card; hidden for pose sessions. */
export function renderThermalProgress(state) {
  const snap = state.snap || {};
  const th = (snap.progress || {}).thermal;
  const card = $("thermal-card");
  card.hidden = !th;
  if (!th) return;
  $("thermal-temp").textContent = th.temp_c === null || th.temp_c === undefined ? "—" : `${num(th.temp_c, 4)} °C`;
  $("thermal-rate").textContent = th.rate_c_per_min === null || th.rate_c_per_min === undefined ? "" : `${num(th.rate_c_per_min, 2)} °C/min`;
  const span = Math.min(1, (th.covered_c || 0) / (th.span_needed_c || 1));
  $("thermal-span-fill").style.width = `${Math.round(span * 100)}%`;
  $("thermal-span").textContent = `${num(th.covered_c, 3)} of ${num(th.span_needed_c, 3)} °C`;
  $("thermal-still").textContent = `${pct(th.still_fraction)} still (plan: ≥ ${pct(th.still_fraction_min)})`;
  $("thermal-still").className = th.still_fraction < th.still_fraction_min ? "warn" : "";
  $("thermal-bins-label").textContent = `${th.bins_filled} of ${th.bins_total} bins of ${num(th.bin_c, 3)} °C with ≥ ${num(th.bin_min_s, 3)} s still`;
  fill(
    $("thermal-bins"),
    (th.bins || []).map((b) =>
      h("span", {
        class: `bin${b.filled ? " filled" : b.s > 0 ? " partial" : ""}`,
        title: `${num(b.lo, 4)} °C: ${num(b.s, 3)} s still`,
      }),
    ),
  );
  const rounds = th.pose_rounds || [];
  fill(
    $("thermal-rounds"),
    rounds.map((r) => h("li", { class: r.state }, `${num(r.temp_c, 3)} °C: ${r.faces_done}/${r.faces_total} poses (${r.state})`)),
  );
  $("thermal-ready").textContent = th.ready ? "Span and bins complete: fitting next" : "";
}

/** The review's thermal card: one plot per IMU and sensor, from the result's plot arrays. */
export function renderThermalReview(state) {
  const record = state.result;
  const card = $("thermal-review");
  const imus = record && record.kind === "thermal" ? record.imus || [] : [];
  card.hidden = imus.length === 0;
  if (!imus.length) return;
  const review = (state.snap || {}).review || {};
  $("thermal-order").textContent = (review.thermal && review.thermal.order) || "";
  const key = `${state.sessionId}|${imus.length}`;
  if (card.dataset.drawn === key) return;
  card.dataset.drawn = key;
  const plots = [];
  for (const imu of imus) {
    for (const [sensor, unit] of [["gyroscope", "rad/s"], ["accelerometer", "m/s²"]]) {
      const part = imu.thermal && imu.thermal[sensor];
      if (!part || !part.plot) continue;
      const canvas = h("canvas", { width: 640, height: 220, "aria-label": `${sensor} offset over temperature` });
      const label = `IMU ${(imu.sensor && imu.sensor.instance) + 1} ${sensor} offset (${unit}) over temperature`;
      plots.push(h("figure", {}, h("figcaption", {}, label), canvas));
      requestAnimationFrame(() => drawOffsetPlot(canvas, part.plot));
    }
  }
  fill($("thermal-plots"), plots);
}

/** Raw offsets (light), corrected residuals (dark), fit and ±1σ band; one colour per axis. */
export function drawOffsetPlot(canvas, plot) {
  const { ctx, w, h: ht } = prepare(canvas);
  const temp = plot.temp || [];
  const grid = plot.grid_temp || [];
  if (!temp.length || !grid.length) return;
  const pad = { l: 60, r: 10, t: 10, b: 24 };
  const tmin = Math.min(...grid);
  const tmax = Math.max(...grid);
  // each axis about its own mean, so the three share one scale
  const centre = [0, 1, 2].map((a) => plot.curve.reduce((s, c) => s + c[a], 0) / plot.curve.length);
  let lo = Infinity;
  let hi = -Infinity;
  for (const row of plot.raw) row.forEach((v, a) => { lo = Math.min(lo, v - centre[a]); hi = Math.max(hi, v - centre[a]); });
  const span = hi - lo || 1;
  const px = (t) => pad.l + ((t - tmin) / (tmax - tmin || 1)) * (w - pad.l - pad.r);
  const py = (v) => pad.t + (1 - (v - lo) / span) * (ht - pad.t - pad.b);
  ctx.strokeStyle = COLORS.grid;
  ctx.strokeRect(pad.l, pad.t, w - pad.l - pad.r, ht - pad.t - pad.b);
  const step = Math.max(1, Math.floor(temp.length / 800));
  for (let a = 0; a < 3; a++) {
    ctx.fillStyle = AXIS_COLORS[a];
    ctx.globalAlpha = 0.1;
    ctx.beginPath();
    grid.forEach((t, i) => { const y = py(plot.curve[i][a] + plot.band[i][a] - centre[a]); i ? ctx.lineTo(px(t), y) : ctx.moveTo(px(t), y); });
    for (let i = grid.length - 1; i >= 0; i--) ctx.lineTo(px(grid[i]), py(plot.curve[i][a] - plot.band[i][a] - centre[a]));
    ctx.fill();
    ctx.globalAlpha = 0.35;
    for (let i = 0; i < temp.length; i += step) ctx.fillRect(px(temp[i]) - 1, py(plot.raw[i][a] - centre[a]) - 1, 2, 2);
    ctx.globalAlpha = 1;
    ctx.strokeStyle = AXIS_COLORS[a];
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    grid.forEach((t, i) => { const y = py(plot.curve[i][a] - centre[a]); i ? ctx.lineTo(px(t), y) : ctx.moveTo(px(t), y); });
    ctx.stroke();
  }
  ctx.fillStyle = COLORS.muted;
  font(ctx, 11);
  ctx.fillText(`${num(tmin, 3)} °C`, pad.l, ht - 6);
  ctx.fillText(`${num(tmax, 3)} °C`, w - pad.r - 50, ht - 6);
  ctx.fillText(num(hi, 3), 4, pad.t + 10);
  ctx.fillText(num(lo, 3), 4, ht - pad.b);
}
