// The line dashboard (/line): yield by day / product / station, distribution of a
// parameter across units with the product's limits, control chart to catch drift.
// Reads /api/line/* only (GET: no token needed).

import { get } from "./api.js";
import { $, fill, h } from "./dom.js";
import { controlChart, fmt, histogram, yieldBars } from "./line-charts.js";

const DEFAULT_KEY = "accelerometer.scale.s_x";

function params(extra = {}) {
  const q = new URLSearchParams({ days: $("f-days").value || "30" });
  for (const [id, name] of [["f-product", "product"], ["f-station", "station"]]) {
    if ($(id).value) q.set(name, $(id).value);
  }
  for (const [k, v] of Object.entries(extra)) if (v) q.set(k, v);
  return q.toString();
}

function showError(exc) {
  const box = $("line-error");
  box.hidden = !exc;
  box.textContent = exc ? `Could not load: ${exc.message}${exc.hint ? ` — ${exc.hint}` : ""}` : "";
}

function options(select, values, labelOf = (v) => v, keep = true) {
  const current = select.value;
  const first = keep ? [h("option", { value: "" }, "all")] : [];
  fill(select, first, values.map((v) => h("option", { value: v }, labelOf(v))));
  if ([...select.options].some((o) => o.value === current)) select.value = current;
}

function yieldTable(rows, dims) {
  const head = [...dims, "total", "verified+pass", "rolled back", "yield"];
  return h("table", {},
    h("tr", {}, head.map((t) => h("th", {}, t))),
    rows.map((r) => h("tr", {},
      dims.map((d) => h("td", {}, r[d] || "—")),
      h("td", {}, r.total), h("td", {}, r.verified_passed), h("td", {}, r.rolled_back),
      h("td", { class: (r.yield ?? 0) >= 0.95 ? "line-ok" : "line-flag" }, r.yield === null ? "—" : `${(r.yield * 100).toFixed(1)} %`))));
}

async function loadSummary() {
  const s = await get(`/api/line/summary?${params()}`);
  $("line-count").textContent = `${s.count} calibrations`;
  options($("f-product"), [...new Set([...s.products, ...s.spec_products])].filter(Boolean));
  options($("f-station"), s.stations.filter(Boolean));
  const key = $("f-key");
  if (!key.options.length) {
    options(key, s.keys, (k) => s.names[k] || k, false);
    key.value = DEFAULT_KEY;
  }
}

async function loadCharts() {
  const key = $("f-key").value || DEFAULT_KEY;
  const outcome = $("f-outcome").value;
  const [byDay, groups, dist, cc] = await Promise.all([
    get(`/api/line/yield?${params({ by: "day" })}`),
    get(`/api/line/yield?${params({ by: "product,station" })}`),
    get(`/api/line/distribution?${params({ key, outcome })}`),
    get(`/api/line/control?${params({ key, outcome })}`),
  ]);
  fill($("yield-day"), yieldBars(byDay.rows, (r) => r.day), yieldTable(byDay.rows.slice(-7), ["day"]));
  fill($("yield-groups"), yieldTable(groups.rows, ["product", "station"]));
  $("dist-title").textContent = `${dist.name}${dist.unit ? ` (${dist.unit})` : ""}`;
  const spec = dist.spec ? `spec ${dist.spec.product}: ${fmt(dist.spec.low)} … ${fmt(dist.spec.high)}` : "no product limit on this parameter";
  fill($("dist"), histogram(dist),
    h("p", { class: "line-note" }, `n ${dist.count}, mean ${fmt(dist.mean, 6)}, σ ${fmt(dist.std, 3)}, min ${fmt(dist.min, 6)}, max ${fmt(dist.max, 6)} · ${spec}`));
  $("cc-title").textContent = cc.name;
  fill($("cc"), controlChart(cc));
  const flags = [];
  if (cc.out_of_control && cc.out_of_control.length) flags.push(`outside 3σ: ${cc.out_of_control.join(", ")}`);
  if (cc.drift) flags.push(`drift: ${7} days in a row on one side of the mean (from ${cc.drift_at})`);
  const note = $("cc-note");
  note.className = flags.length ? "line-note line-flag" : "line-note";
  note.textContent = flags.length ? flags.join(" · ") : `centre ${fmt(cc.center, 6)}, within-day σ ${fmt(cc.sigma, 3)}: in control`;
}

async function refresh() {
  try {
    await loadSummary();
    await loadCharts();
    showError(null);
  } catch (exc) {
    showError(exc);
  }
}

$("line-filters").addEventListener("change", refresh);
$("line-filters").addEventListener("submit", (ev) => {
  ev.preventDefault();
  refresh();
});
refresh();
setInterval(refresh, 60000);
