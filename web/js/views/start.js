// Start step: device picker (profiles + discovered ports + free text), DUT
// serial (autofocus; a barcode scanner types it and presses Enter), plan.

import { ApiError, get, getOptional } from "../api.js";
import { $, fill, h } from "../dom.js";

const SCHEMES = ["sim:", "mavlink:", "can:", "serial:"];
const LAST_KEY = "station.last";

/** Turn whatever /api/devices answers into [{value, label, description, group}]. */
export function normaliseDevices(body) {
  const out = [];
  const add = (item, group) => {
    if (item === null || item === undefined) return;
    if (typeof item === "string") {
      out.push({ value: item, label: item, description: "", group });
      return;
    }
    const isProfile = group === "Configured devices";
    // a profile is named by its NAME (the station then applies its limits and plan)
    let value = (isProfile && item.name) || item.device || item.string || item.url || item.port || item.path || item.name;
    if (!value) return;
    if (!isProfile && !SCHEMES.some((s) => String(value).startsWith(s)) && String(value).startsWith("/dev/")) {
      value = `serial:${value}`;
    }
    const name = item.name || item.label || value;
    const desc = item.description || item.desc || "";
    const shown = isProfile ? item.device || "" : value !== name ? value : "";
    out.push({ value: String(value), label: shown ? `${name} — ${shown}` : String(name), description: desc, group });
  };
  if (Array.isArray(body)) {
    body.forEach((d) => add(d, d && d.kind === "port" ? "Discovered ports" : "Devices"));
    return out;
  }
  if (body && typeof body === "object") {
    for (const key of ["profiles", "configured"]) (body[key] || []).forEach((d) => add(d, "Configured devices"));
    for (const key of ["ports", "discovered"]) (body[key] || []).forEach((d) => add(d, "Discovered ports"));
    (body.devices || []).forEach((d) => add(d, "Devices"));
  }
  return out;
}

export function normalisePlans(body) {
  const list = Array.isArray(body) ? body : (body && (body.plans || body.items)) || [];
  return list
    .map((p) => (typeof p === "string" ? { name: p, description: "" } : p))
    .filter((p) => p && p.name);
}

export function lastChoices() {
  try {
    return JSON.parse(localStorage.getItem(LAST_KEY) || "{}");
  } catch {
    return {};
  }
}

export function rememberChoices(choice) {
  try {
    localStorage.setItem(LAST_KEY, JSON.stringify(choice));
  } catch {
    /* private mode */
  }
}

/** Load the device and plan lists into the form. */
export async function loadStartForm() {
  const select = $("device-select");
  const planSelect = $("plan-select");
  const last = lastChoices();
  let devices = [];
  try {
    devices = normaliseDevices(await get("/api/devices"));
  } catch (exc) {
    $("start-error").textContent = `Could not list devices: ${exc.message}. Type a device string instead.`;
  }
  const groups = new Map();
  for (const d of devices) {
    if (!groups.has(d.group)) groups.set(d.group, []);
    groups.get(d.group).push(d);
  }
  fill(
    select,
    [...groups.entries()].map(([g, items]) =>
      h("optgroup", { label: g }, items.map((d) => h("option", { value: d.value, title: d.description }, d.label))),
    ),
    h("option", { value: "" }, "Other — type a device string →"),
  );
  select.dataset.descriptions = JSON.stringify(Object.fromEntries(devices.map((d) => [d.value, d.description])));
  const sim = devices.find((d) => d.value === "sim" || d.value === "sim:");
  if (last.device && devices.some((d) => d.value === last.device)) select.value = last.device;
  else if (last.device) {
    select.value = "";
    $("device-text").value = last.device;
  }
  else if (sim) select.value = sim.value; // first use: the embedded simulated device
  if (!devices.length) select.value = "";
  showDescription();
  if (!select.dataset.wired) {
    select.dataset.wired = "1";
    select.addEventListener("change", showDescription);
    $("device-text").addEventListener("input", showDescription);
  }

  let plans = [];
  try {
    plans = normalisePlans(await getOptional("/api/plans"));
  } catch (exc) {
    if (!(exc instanceof ApiError)) throw exc;
  }
  if (!plans.length) plans = [{ name: "", description: "the station's default plan" }];
  fill(
    planSelect,
    plans.map((p) =>
      h("option", { value: p.name, title: p.description || "" }, p.name ? `${p.name}${p.poses ? ` — ${p.poses} poses` : ""}` : "Default"),
    ),
  );
  if (last.plan && plans.some((p) => p.name === last.plan)) planSelect.value = last.plan;
  else if (plans.some((p) => p.name === "default")) planSelect.value = "default";
  if (last.operator) $("operator").value = last.operator;
}

function showDescription() {
  const select = $("device-select");
  let map = {};
  try {
    map = JSON.parse(select.dataset.descriptions || "{}");
  } catch {
    /* keep empty */
  }
  const typed = $("device-text").value.trim();
  $("device-description").textContent = typed
    ? `The typed device string is used: ${typed}`
    : select.value
      ? map[select.value] || ""
      : "Type the device string, e.g. sim:?seed=1 or mavlink:tcp:127.0.0.1:5760";
  $("device-text-field").classList.toggle("wanted", !select.value);
}

/** The request body of POST /api/sessions from the form (or an error text). */
export function readStartForm() {
  const typed = $("device-text").value.trim();
  const device = typed || $("device-select").value;
  if (!device) return { error: "Choose a device or type a device string." };
  const serial = $("serial").value.trim();
  const operator = $("operator").value.trim();
  const plan = $("plan-select").value;
  const body = { device, serial, operator };
  if (plan) body.plan = plan;
  return { body };
}
