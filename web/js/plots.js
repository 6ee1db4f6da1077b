// Plots of the review step, drawn on canvas: grouped bars (per pose, per
// motion) on a linear or log axis, and log-log lines (Allan deviation).

import { COLORS, font, prepare } from "./canvas.js";

const PAD = { l: 58, r: 12, t: 26, b: 30 };

function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const p = 10 ** Math.floor(Math.log10(raw));
  const m = raw / p;
  return (m < 1.5 ? 1 : m < 3 ? 2 : m < 7 ? 5 : 10) * p;
}

export function fmtTick(v) {
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e4 || a < 1e-3) return v.toExponential(0).replace("e+", "e");
  return String(Number(v.toPrecision(3)));
}

function frame(ctx, w, h, title) {
  font(ctx, 14, "bold");
  ctx.fillStyle = COLORS.text;
  ctx.textAlign = "left";
  ctx.fillText(title, PAD.l, 16);
  ctx.strokeStyle = COLORS.line;
  ctx.lineWidth = 1;
  ctx.strokeRect(PAD.l, PAD.t, w - PAD.l - PAD.r, h - PAD.t - PAD.b);
}

function legend(ctx, w, series) {
  font(ctx, 12, "bold");
  ctx.textAlign = "right";
  let x = w - PAD.r;
  for (let i = series.length - 1; i >= 0; i -= 1) {
    const s = series[i];
    ctx.fillStyle = s.color;
    ctx.fillText(s.name, x, 16);
    x -= ctx.measureText(s.name).width + 16;
  }
}

function empty(ctx, w, h, text) {
  font(ctx, 14);
  ctx.fillStyle = COLORS.muted;
  ctx.textAlign = "center";
  ctx.fillText(text, w / 2, h / 2 + 6);
}

/** y axis mapping, linear or log10, with its ticks. */
function yAxis(values, log, top, bottom) {
  const finite = values.filter((v) => Number.isFinite(v) && (!log || v > 0));
  if (!finite.length) return null;
  if (log) {
    let lo = Math.floor(Math.log10(Math.min(...finite)));
    let hi = Math.ceil(Math.log10(Math.max(...finite)));
    if (hi === lo) hi += 1;
    if (hi - lo > 8) lo = hi - 8;
    const y = (v) => bottom - ((Math.log10(Math.max(v, 10 ** lo)) - lo) / (hi - lo)) * (bottom - top);
    const ticks = [];
    for (let e = lo; e <= hi; e += 1) ticks.push(10 ** e);
    return { y, ticks, base: bottom };
  }
  const lo = Math.min(0, ...finite);
  let hi = Math.max(0, ...finite);
  if (hi === lo) hi = lo + 1;
  const step = niceStep(hi - lo, 4);
  const a = Math.floor(lo / step) * step;
  const b = Math.ceil(hi / step) * step;
  const y = (v) => bottom - ((v - a) / (b - a)) * (bottom - top);
  const ticks = [];
  for (let v = a; v <= b + step / 2; v += step) ticks.push(v);
  return { y, ticks, base: y(0) };
}

function yTicks(ctx, w, ax, unit) {
  font(ctx, 11);
  ctx.textAlign = "right";
  for (const v of ax.ticks) {
    const yy = ax.y(v);
    ctx.strokeStyle = COLORS.grid;
    ctx.beginPath();
    ctx.moveTo(PAD.l, yy);
    ctx.lineTo(w - PAD.r, yy);
    ctx.stroke();
    ctx.fillStyle = COLORS.muted;
    ctx.fillText(fmtTick(v), PAD.l - 4, yy + 4);
  }
  if (unit) {
    ctx.save();
    ctx.translate(12, (PAD.t + ax.base) / 2 + 20);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText(unit, 0, 0);
    ctx.restore();
  }
}

/**
 * Grouped bars. `series`: [{name, color, values: number[]}], all the same length
 * (one group per x). Log axis when `log` (non-positive values are left out).
 */
export function drawBars(canvas, { title, series, unit = "", log = false, xlabel = "", emptyText = "no data in the record" }) {
  const { ctx, w, h } = prepare(canvas);
  frame(ctx, w, h, title);
  const n = Math.max(0, ...series.map((s) => s.values.length));
  const all = series.flatMap((s) => s.values);
  const ax = n ? yAxis(all, log, PAD.t + 4, h - PAD.b) : null;
  if (!ax) {
    empty(ctx, w, h, emptyText);
    return;
  }
  yTicks(ctx, w, ax, unit);
  legend(ctx, w, series);
  const gw = (w - PAD.l - PAD.r) / n;
  const bw = Math.max(1, Math.min(18, (gw * 0.8) / series.length));
  series.forEach((s, k) => {
    ctx.fillStyle = s.color;
    s.values.forEach((v, i) => {
      if (!Number.isFinite(v) || (log && v <= 0)) return;
      const x = PAD.l + i * gw + gw / 2 - (bw * series.length) / 2 + k * bw;
      const y0 = log ? h - PAD.b : ax.base;
      const y1 = ax.y(v);
      ctx.fillRect(x, Math.min(y0, y1), bw - 1, Math.abs(y0 - y1));
    });
  });
  // x labels: every k-th group number so they never overlap
  font(ctx, 11);
  ctx.fillStyle = COLORS.muted;
  ctx.textAlign = "center";
  const every = Math.ceil(n / Math.max(1, Math.floor((w - PAD.l - PAD.r) / 26)));
  for (let i = 0; i < n; i += every) ctx.fillText(String(i + 1), PAD.l + i * gw + gw / 2, h - PAD.b + 14);
  if (xlabel) ctx.fillText(xlabel, (PAD.l + w - PAD.r) / 2, h - 3);
}

/** Log-log lines: `x` shared, `series`: [{name, color, values}]. */
export function drawLogLog(canvas, { title, x, series, unit = "", xlabel = "", emptyText = "no Allan deviation in the record" }) {
  const { ctx, w, h } = prepare(canvas);
  frame(ctx, w, h, title);
  const xs = (x || []).filter((v) => v > 0);
  const ax = xs.length ? yAxis(series.flatMap((s) => s.values), true, PAD.t + 4, h - PAD.b) : null;
  if (!ax || xs.length < 2) {
    empty(ctx, w, h, emptyText);
    return;
  }
  yTicks(ctx, w, ax, unit);
  legend(ctx, w, series);
  const lo = Math.floor(Math.log10(Math.min(...xs)));
  let hi = Math.ceil(Math.log10(Math.max(...xs)));
  if (hi === lo) hi += 1;
  const xp = (v) => PAD.l + ((Math.log10(v) - lo) / (hi - lo)) * (w - PAD.l - PAD.r);
  font(ctx, 11);
  ctx.textAlign = "center";
  for (let e = lo; e <= hi; e += 1) {
    const xx = xp(10 ** e);
    ctx.strokeStyle = COLORS.grid;
    ctx.beginPath();
    ctx.moveTo(xx, PAD.t);
    ctx.lineTo(xx, h - PAD.b);
    ctx.stroke();
    ctx.fillStyle = COLORS.muted;
    ctx.fillText(fmtTick(10 ** e), xx, h - PAD.b + 14);
  }
  if (xlabel) ctx.fillText(xlabel, (PAD.l + w - PAD.r) / 2, h - 3);
  ctx.save();
  ctx.beginPath();
  ctx.rect(PAD.l, PAD.t, w - PAD.l - PAD.r, h - PAD.t - PAD.b);
  ctx.clip();
  for (const s of series) {
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    let started = false;
    s.values.forEach((v, i) => {
      const xv = x[i];
      if (!(v > 0) || !(xv > 0)) return;
      const px = xp(xv);
      const py = ax.y(v);
      if (started) ctx.lineTo(px, py);
      else ctx.moveTo(px, py);
      started = true;
    });
    ctx.stroke();
  }
  ctx.restore();
}
