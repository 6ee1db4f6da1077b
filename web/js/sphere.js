// Coverage of the sphere of gravity directions (body frame), as two discs:
// the half where +Z reads up and the half where −Z reads up, each an
// equal-area (Lambert azimuthal) projection so that spread-out poses look
// evenly spread. Accepted poses are numbered dots, the target a ring, the
// live direction a cross.

import { COLORS, font, prepare } from "./canvas.js";
import { unit } from "./vec.js";

/** Disc position of direction `u` in the half of sign `s` (+1: z ≥ 0), radius 1 at the equator. */
function discXY(u, s) {
  const r = Math.sqrt(Math.max(0, 1 - s * u[2]));
  const a = Math.atan2(u[1], u[0] * s); // the −Z disc is seen from below: mirror x
  return [r * Math.cos(a), r * Math.sin(a)];
}

/**
 * @param {HTMLCanvasElement} canvas
 * @param {{poses: {gravity: number[]}[], target: number[]|null, live: number[]|null}} data
 */
export function drawCoverage(canvas, { poses, target, live }) {
  const { ctx, w, h } = prepare(canvas);
  const rad = Math.min(w / 4 - 18, h / 2 - 26);
  const discs = [
    { s: 1, cx: w * 0.25, title: "+Z up (top side up)" },
    { s: -1, cx: w * 0.75, title: "−Z up (upside down)" },
  ];
  const cy = h / 2 + 8;
  for (const d of discs) {
    ctx.fillStyle = COLORS.panel2;
    ctx.strokeStyle = COLORS.line;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(d.cx, cy, rad, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    // 45° ring and axis cross
    ctx.strokeStyle = COLORS.grid;
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.arc(d.cx, cy, rad * Math.sqrt(1 - Math.cos(Math.PI / 4)), 0, 2 * Math.PI);
    ctx.moveTo(d.cx - rad, cy);
    ctx.lineTo(d.cx + rad, cy);
    ctx.moveTo(d.cx, cy - rad);
    ctx.lineTo(d.cx, cy + rad);
    ctx.stroke();
    font(ctx, 13, "bold");
    ctx.textAlign = "center";
    ctx.fillStyle = COLORS.muted;
    ctx.fillText(d.title, d.cx, 14);
    ctx.fillStyle = COLORS.x;
    ctx.fillText(d.s > 0 ? "+X" : "−X", d.cx + rad + 12, cy + 4);
    ctx.fillStyle = COLORS.y;
    ctx.fillText("+Y", d.cx, cy - rad - 4);
  }

  const place = (g) => {
    const u = unit(g);
    if (!u) return null;
    const d = u[2] >= 0 ? discs[0] : discs[1];
    const [x, y] = discXY(u, d.s);
    return [d.cx + x * rad, cy - y * rad];
  };

  font(ctx, 11, "bold");
  ctx.textAlign = "center";
  (poses || []).forEach((p, i) => {
    const at = place(p.gravity);
    if (!at) return;
    ctx.beginPath();
    ctx.arc(at[0], at[1], 9, 0, 2 * Math.PI);
    ctx.fillStyle = COLORS.ok;
    ctx.fill();
    ctx.fillStyle = "#04210f";
    ctx.fillText(String((p.index ?? i) + 1), at[0], at[1] + 4);
  });
  const t = place(target);
  if (t) {
    ctx.strokeStyle = COLORS.target;
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.arc(t[0], t[1], 14, 0, 2 * Math.PI);
    ctx.stroke();
  }
  const l = place(live);
  if (l) {
    ctx.strokeStyle = COLORS.text;
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.moveTo(l[0] - 9, l[1]);
    ctx.lineTo(l[0] + 9, l[1]);
    ctx.moveTo(l[0], l[1] - 9);
    ctx.lineTo(l[0], l[1] + 9);
    ctx.stroke();
  }
}

/** The hold-still ring: `fraction` 0..1 of the hold time done. */
export function drawHold(canvas, fraction, still) {
  const { ctx, w, h } = prepare(canvas);
  const f = Math.max(0, Math.min(1, Number(fraction) || 0));
  const r = Math.min(w, h) / 2 - 14;
  const cx = w / 2;
  const cy = h / 2;
  ctx.lineWidth = 18;
  ctx.strokeStyle = COLORS.panel2;
  ctx.beginPath();
  ctx.arc(cx, cy, r, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.strokeStyle = f >= 1 ? COLORS.ok : still ? COLORS.accent : COLORS.warn;
  ctx.lineCap = "round";
  ctx.beginPath();
  ctx.arc(cx, cy, r, -Math.PI / 2, -Math.PI / 2 + f * 2 * Math.PI);
  if (f > 0) ctx.stroke();
  ctx.lineCap = "butt";
  font(ctx, 40, "bold");
  ctx.textAlign = "center";
  ctx.fillStyle = COLORS.text;
  ctx.fillText(`${Math.round(f * 100)}%`, cx, cy + 12);
  font(ctx, 14);
  ctx.fillStyle = COLORS.muted;
  ctx.fillText(still ? "still" : "moving", cx, cy + 36);
}
