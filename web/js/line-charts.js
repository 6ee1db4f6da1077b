// Small SVG charts of the line dashboard (no library): bars, histogram with spec
// limits, control chart. Text goes in as textContent, never as HTML.

const NS = "http://www.w3.org/2000/svg";
const W = 640;
const H = 240;
const PAD = { l: 56, r: 14, t: 12, b: 34 };

function el(tag, attrs = {}, text) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (text !== undefined) node.textContent = String(text);
  return node;
}

function frame() {
  return el("svg", { viewBox: `0 0 ${W} ${H}`, role: "img" });
}

export function fmt(v, digits = 4) {
  if (v === null || v === undefined || Number.isNaN(v)) return "—";
  return Number(v).toPrecision(digits).replace(/\.?0+(e|$)/, "$1");
}

function scale(lo, hi, a, b) {
  const span = hi - lo || 1;
  return (v) => a + ((v - lo) / span) * (b - a);
}

function axisY(svg, lo, hi, y, label) {
  for (let i = 0; i <= 4; i += 1) {
    const v = lo + ((hi - lo) * i) / 4;
    const py = y(v);
    svg.append(el("line", { x1: PAD.l, x2: W - PAD.r, y1: py, y2: py, stroke: "#3a4656", "stroke-width": 0.5 }));
    svg.append(el("text", { x: PAD.l - 4, y: py + 4, "text-anchor": "end", "font-size": 10, fill: "#a9b4c2" }, fmt(v, 3)));
  }
  if (label) svg.append(el("text", { x: 4, y: PAD.t + 8, "font-size": 10, fill: "#a9b4c2" }, label));
}

/** Bars of yield (0..1) per label, with the count under each. */
export function yieldBars(rows, labelOf) {
  const svg = frame();
  const n = Math.max(rows.length, 1);
  const y = scale(0, 1, H - PAD.b, PAD.t);
  axisY(svg, 0, 1, y, "yield");
  const bw = (W - PAD.l - PAD.r) / n;
  rows.forEach((r, i) => {
    const x = PAD.l + i * bw;
    const v = r.yield ?? 0;
    svg.append(el("rect", { x: x + bw * 0.15, y: y(v), width: bw * 0.7, height: H - PAD.b - y(v),
      fill: v >= 0.95 ? "#3ddc84" : v >= 0.8 ? "#ffc233" : "#ff5c5c" }, undefined));
    const t = el("title", {}, `${labelOf(r)}: ${(v * 100).toFixed(1)} % of ${r.total}`);
    svg.lastChild.append(t);
    if (n <= 40) {
      svg.append(el("text", { x: x + bw / 2, y: H - PAD.b + 12, "text-anchor": "middle", "font-size": 9, fill: "#a9b4c2" },
        labelOf(r).slice(-5)));
    }
  });
  return svg;
}

/** Histogram of a distribution answer, with the spec's low/high lines. */
export function histogram(d) {
  const svg = frame();
  const bins = d.bins || [];
  if (!bins.length) return svg;
  let lo = bins[0].low;
  let hi = bins[bins.length - 1].high;
  const spec = d.spec || {};
  if (spec.low !== null && spec.low !== undefined) lo = Math.min(lo, spec.low);
  if (spec.high !== null && spec.high !== undefined) hi = Math.max(hi, spec.high);
  const pad = (hi - lo) * 0.03 || 1e-9;
  lo -= pad;
  hi += pad;
  const x = scale(lo, hi, PAD.l, W - PAD.r);
  const top = Math.max(...bins.map((b) => b.count), 1);
  const y = scale(0, top, H - PAD.b, PAD.t);
  axisY(svg, 0, top, y, "units");
  for (const b of bins) {
    svg.append(el("rect", { x: x(b.low), y: y(b.count), width: Math.max(x(b.high) - x(b.low) - 1, 1),
      height: H - PAD.b - y(b.count), fill: "#4fb3ff" }));
  }
  for (const [v, name] of [[spec.low, "low"], [spec.high, "high"]]) {
    if (v === null || v === undefined) continue;
    svg.append(el("line", { x1: x(v), x2: x(v), y1: PAD.t, y2: H - PAD.b, stroke: "#ff5c5c", "stroke-width": 2,
      "data-limit": name }));
    svg.append(el("text", { x: x(v), y: H - PAD.b + 24, "text-anchor": "middle", "font-size": 10, fill: "#ff5c5c" },
      `${name} ${fmt(v)}`));
  }
  for (const t of [bins[0].low, bins[bins.length - 1].high]) {
    svg.append(el("text", { x: x(t), y: H - PAD.b + 12, "text-anchor": "middle", "font-size": 9, fill: "#a9b4c2" }, fmt(t)));
  }
  return svg;
}

/** x̄ chart: subgroup means, centre line, per-point 3σ limits, flagged points. */
export function controlChart(cc) {
  const svg = frame();
  const pts = cc.points || [];
  if (!pts.length) return svg;
  const vals = pts.flatMap((p) => [p.mean, p.ucl, p.lcl]).filter((v) => v !== null && v !== undefined);
  let lo = Math.min(...vals);
  let hi = Math.max(...vals);
  const pad = (hi - lo) * 0.08 || Math.abs(hi) * 1e-3 || 1e-9;
  lo -= pad;
  hi += pad;
  const y = scale(lo, hi, H - PAD.b, PAD.t);
  const x = (i) => PAD.l + ((i + 0.5) * (W - PAD.l - PAD.r)) / pts.length;
  axisY(svg, lo, hi, y);
  const path = (key) => pts.map((p, i) => (p[key] === null ? "" : `${i ? "L" : "M"}${x(i)},${y(p[key])}`)).join("");
  if (cc.sigma !== null) {
    svg.append(el("path", { d: path("ucl"), fill: "none", stroke: "#ff5c5c", "stroke-dasharray": "4 3" }));
    svg.append(el("path", { d: path("lcl"), fill: "none", stroke: "#ff5c5c", "stroke-dasharray": "4 3" }));
  }
  svg.append(el("line", { x1: PAD.l, x2: W - PAD.r, y1: y(cc.center), y2: y(cc.center), stroke: "#3ddc84" }));
  svg.append(el("path", { d: path("mean"), fill: "none", stroke: "#4fb3ff", "stroke-width": 1.5 }));
  pts.forEach((p, i) => {
    const dot = el("circle", { cx: x(i), cy: y(p.mean), r: p.out ? 4.5 : 2.5, fill: p.out ? "#ff5c5c" : "#4fb3ff" });
    dot.append(el("title", {}, `${p.group}: mean ${fmt(p.mean, 6)} (n ${p.n})`));
    svg.append(dot);
  });
  svg.append(el("text", { x: PAD.l, y: H - 6, "font-size": 9, fill: "#a9b4c2" }, pts[0].group));
  svg.append(el("text", { x: W - PAD.r, y: H - 6, "text-anchor": "end", "font-size": 9, fill: "#a9b4c2" }, pts[pts.length - 1].group));
  return svg;
}
