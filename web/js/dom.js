// DOM building and number formatting. Text always goes in as textContent:
// nothing the station sends is ever parsed as HTML.

export const $ = (id) => document.getElementById(id);

/** h("td", {class: "pass"}, "text", childNode, ...) */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

/** Replace the contents of `el` with `children`. */
export function fill(el, ...children) {
  el.replaceChildren(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
}

/**
 * A table. `head`: column titles; `rows`: arrays of cells, a cell being a
 * value or {text, class}; a row may be {group: "title"} for a group heading.
 */
export function table(head, rows, attrs = {}) {
  const thead = h("thead", {}, h("tr", {}, head.map((t) => h("th", {}, t))));
  const body = h(
    "tbody",
    {},
    rows.map((r) => {
      if (r && r.group !== undefined) return h("tr", { class: "group" }, h("td", { colspan: head.length }, r.group));
      const cells = r.cells || r;
      return h(
        "tr",
        r.attrs || {},
        cells.map((c) => (c && typeof c === "object" && !(c instanceof Node) ? h("td", { class: c.class || null, title: c.title || null }, c.text) : h("td", {}, c))),
      );
    }),
  );
  return h("table", attrs, thead, body);
}

/** A number for people: `digits` significant digits, exponent only when needed. */
export function num(v, digits = 4) {
  if (v === null || v === undefined || v === "") return "—";
  const n = Number(v);
  if (!Number.isFinite(n)) return String(v);
  if (n === 0) return "0";
  const a = Math.abs(n);
  if (a >= 1e6 || a < 1e-4) return n.toExponential(digits - 1);
  return String(Number(n.toPrecision(digits)));
}

/**
 * A value to the digit of its 1σ: "0.99812 ± 0.00031" style; σ with 2 significant
 * digits. Without a usable σ, `fallback` significant digits.
 * @returns {{value: string, std: string}}
 */
export function bySigma(v, sd, fallback = 5) {
  const n = Number(v);
  const s = Number(sd);
  if (v === null || v === undefined || !Number.isFinite(n)) return { value: num(v, fallback), std: "—" };
  if (!(s > 0) || !Number.isFinite(s)) return { value: num(n, fallback), std: "—" };
  const lead = Math.floor(Math.log10(s)); // exponent of σ's first digit
  const step = lead - 1; // keep σ's second digit
  if (Math.abs(n) >= 1e6 || (Math.abs(n) < 1e-4 && s < 1e-4)) {
    // tiny or huge: a common exponent keeps the digits readable
    const e = Math.floor(Math.log10(Math.max(Math.abs(n), s)));
    const d = Math.max(0, e - step);
    return { value: (n / 10 ** e).toFixed(d) + `e${e}`, std: (s / 10 ** e).toFixed(d) + `e${e}` };
  }
  const d = Math.max(0, -step);
  const value = n.toFixed(Math.min(d, 12));
  return { value: value === "-0" || /^-0\.0*$/.test(value) ? value.replace("-", "") : value, std: s.toFixed(Math.min(d, 12)) };
}

export function pct(f) {
  return `${Math.round(Math.max(0, Math.min(1, Number(f) || 0)) * 100)} %`;
}

export function when(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString([], { year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit", minute: "2-digit" });
}
