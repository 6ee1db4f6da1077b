// Canvas helpers shared by the drawings: sharp on any pixel ratio, theme colours.

export const COLORS = {
  bg: "#161c25",
  panel2: "#1f2733",
  grid: "#2e3947",
  line: "#3a4656",
  text: "#f4f7fb",
  muted: "#a9b4c2",
  accent: "#4fb3ff",
  ok: "#3ddc84",
  warn: "#ffc233",
  bad: "#ff5c5c",
  target: "#ffe066",
  x: "#ff6b6b",
  y: "#5ee07a",
  z: "#5aa9ff",
};

/**
 * Size the canvas backing store to its displayed width (keeping the aspect
 * ratio of its width/height attributes) and return a context in CSS pixels.
 * @returns {{ctx: CanvasRenderingContext2D, w: number, h: number}}
 */
export function prepare(canvas) {
  if (!canvas.dataset.aspect) canvas.dataset.aspect = String(canvas.height / canvas.width);
  const aspect = Number(canvas.dataset.aspect);
  const w = canvas.clientWidth || canvas.width;
  const h = Math.round(w * aspect);
  const dpr = window.devicePixelRatio || 1;
  const bw = Math.round(w * dpr);
  const bh = Math.round(h * dpr);
  if (canvas.width !== bw || canvas.height !== bh) {
    canvas.width = bw;
    canvas.height = bh;
    canvas.style.height = `${h}px`;
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  return { ctx, w, h };
}

export function font(ctx, px, weight = "normal") {
  ctx.font = `${weight} ${px}px "DejaVu Sans", "Liberation Sans", Arial, sans-serif`;
}

/** A short arrow from (x0, y0) to (x1, y1), head of `head` px. */
export function arrow(ctx, x0, y0, x1, y1, color, width = 3, head = 10) {
  const a = Math.atan2(y1 - y0, x1 - x0);
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = width;
  ctx.beginPath();
  ctx.moveTo(x0, y0);
  ctx.lineTo(x1 - Math.cos(a) * head * 0.6, y1 - Math.sin(a) * head * 0.6);
  ctx.stroke();
  ctx.beginPath();
  ctx.moveTo(x1, y1);
  ctx.lineTo(x1 - head * Math.cos(a - 0.45), y1 - head * Math.sin(a - 0.45));
  ctx.lineTo(x1 - head * Math.cos(a + 0.45), y1 - head * Math.sin(a + 0.45));
  ctx.closePath();
  ctx.fill();
}
