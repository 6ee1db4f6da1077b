// The device drawn in 3D on a 2D canvas: a board-shaped box with its body axes,
// turned so that the measured gravity direction points up, seen from a fixed
// camera above the bench. Orthographic projection, back faces culled (a box is
// convex, so no depth sort is needed).

import { COLORS, arrow, font, prepare } from "./canvas.js";
import { apply, bodyToWorld, cross, dot, unit, upAxis } from "./vec.js";

// board half-sizes along body x, y, z (a flat PCB-like block)
const HALF = [1.0, 0.68, 0.2];
const FACES = [
  // [axis, sign, colour]
  [0, 1, "#7a3b3b"], [0, -1, "#4a2a2a"],
  [1, 1, "#3b6e45"], [1, -1, "#27432d"],
  [2, 1, "#3a5f8f"], [2, -1, "#2a3446"],
];

const AZ = (-58 * Math.PI) / 180; // camera heading
// Camera elevation above the bench: at 60° the face that is most "up" (its
// up-component is at least 1/√3) always faces the camera, so the operator
// sees the side that is on top, whichever way the board is tilted.
const EL = (60 * Math.PI) / 180;
const CAM = [Math.cos(EL) * Math.cos(AZ), Math.cos(EL) * Math.sin(AZ), Math.sin(EL)];
const RIGHT = unit([-CAM[1], CAM[0], 0]);
const UPV = cross(CAM, RIGHT); // screen up: (right, up, toward viewer) is right-handed

function faceCorners(axis, sign) {
  const a = (axis + 1) % 3;
  const b = (axis + 2) % 3;
  const out = [];
  for (const [sa, sb] of [[1, 1], [-1, 1], [-1, -1], [1, -1]]) {
    const p = [0, 0, 0];
    p[axis] = sign * HALF[axis];
    p[a] = sa * HALF[a];
    p[b] = sb * HALF[b];
    out.push(p);
  }
  return out;
}

/**
 * Draw the device for gravity reading `gravity` (body frame, any length; null:
 * unknown, drawn faded).
 * @param {HTMLCanvasElement} canvas
 * @param {number[]|null} gravity
 * @param {{label?: string, glow?: string|null}} opts
 */
export function drawDevice(canvas, gravity, opts = {}) {
  const { ctx, w, h } = prepare(canvas);
  const g = unit(gravity);
  const rot = bodyToWorld(g || [0, 0, 1]);
  const scale = Math.min(w, h) * 0.3;
  const cx = w / 2;
  const cy = h * 0.5;
  const project = (pw) => [cx + scale * dot(pw, RIGHT), cy - scale * dot(pw, UPV)];

  // the bench under the device and a gravity arrow beside it
  ctx.fillStyle = "rgba(255,255,255,0.05)";
  ctx.beginPath();
  const floor = [];
  for (let i = 0; i < 48; i += 1) {
    const a = (i / 48) * 2 * Math.PI;
    floor.push(project([1.45 * Math.cos(a), 1.45 * Math.sin(a), -1.2]));
  }
  floor.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.closePath();
  ctx.fill();
  const gx = w - 28;
  arrow(ctx, gx, 30, gx, 86, COLORS.muted, 3, 11);
  font(ctx, 14, "bold");
  ctx.fillStyle = COLORS.muted;
  ctx.textAlign = "center";
  ctx.fillText("g", gx, 22);

  ctx.globalAlpha = g ? 1 : 0.3;
  for (const [axis, sign, colour] of FACES) {
    const normalW = apply(rot, axis === 0 ? [sign, 0, 0] : axis === 1 ? [0, sign, 0] : [0, 0, sign]);
    const facing = dot(normalW, CAM);
    if (facing <= 0) continue;
    const pts = faceCorners(axis, sign).map((p) => project(apply(rot, p)));
    ctx.beginPath();
    pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
    ctx.closePath();
    // light from above: faces turned up are brighter
    ctx.fillStyle = colour;
    ctx.fill();
    ctx.fillStyle = `rgba(255,255,255,${0.05 + 0.25 * Math.max(0, normalW[2])})`;
    ctx.fill();
    ctx.strokeStyle = "rgba(255,255,255,0.55)";
    ctx.lineWidth = 1.5;
    ctx.stroke();
    if (axis === 2 && sign === 1) {
      // the component side: a chip and a dot at the +X end so the top is unmistakable
      const chip = [[0.35, 0.3], [-0.35, 0.3], [-0.35, -0.3], [0.35, -0.3]].map(([x, y]) =>
        project(apply(rot, [x, y, HALF[2]])),
      );
      ctx.beginPath();
      chip.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
      ctx.closePath();
      ctx.fillStyle = "#0b0f14";
      ctx.fill();
      const [px, py] = project(apply(rot, [0.78, 0.45, HALF[2]]));
      ctx.beginPath();
      ctx.arc(px, py, 4, 0, 2 * Math.PI);
      ctx.fillStyle = COLORS.target;
      ctx.fill();
    }
  }

  // body axes: X red, Y green, Z blue, drawn over the box so they always show
  const o = project(apply(rot, [0, 0, 0]));
  const axes = [
    [[1.45, 0, 0], COLORS.x, "X"],
    [[0, 1.15, 0], COLORS.y, "Y"],
    [[0, 0, 0.9], COLORS.z, "Z"],
  ];
  font(ctx, 16, "bold");
  for (const [tip, colour, name] of axes) {
    const tw = apply(rot, tip);
    const [x1, y1] = project(tw);
    ctx.globalAlpha = (g ? 1 : 0.3) * (dot(tw, CAM) < -0.2 ? 0.55 : 1);
    arrow(ctx, o[0], o[1], x1, y1, colour, 3.5, 12);
    const dx = x1 - o[0];
    const dy = y1 - o[1];
    const n = Math.hypot(dx, dy) || 1;
    ctx.fillStyle = colour;
    ctx.fillText(name, x1 + (dx / n) * 12, y1 + (dy / n) * 12 + 5);
  }
  ctx.globalAlpha = 1;

  // caption: which side is up, or why nothing is shown
  font(ctx, 15, "bold");
  ctx.textAlign = "left";
  ctx.fillStyle = opts.glow || COLORS.text;
  const up = upAxis(g);
  ctx.fillText(up ? `${up} up` : opts.label || "no data yet", 10, h - 12);
  if (opts.glow) {
    ctx.strokeStyle = opts.glow;
    ctx.lineWidth = 4;
    ctx.strokeRect(2, 2, w - 4, h - 4);
  }
}
