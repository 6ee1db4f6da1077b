// The bench operator's page: one calibration session at a time, driven by the
// station's HTTP API and its events. The session id lives in the URL
// (#session=…) so a reload, or a second screen, picks the session up again.

import { ApiError, get, getOptional, post, setTokenPrompt } from "./api.js";
import { $, fill, h } from "./dom.js";
import { LiveSession } from "./live.js";
import { coverageTarget, deviceChip, renderCollect, renderWarmup } from "./views/collect.js";
import { loadHistory } from "./views/history.js";
import { planTable, renderReview } from "./views/review.js";
import { loadSessions } from "./views/sessions.js";
import { loadStartForm, readStartForm, rememberChoices } from "./views/start.js";
import { renderThermalProgress, renderThermalReview } from "./views/thermal.js";
import { renderWrite } from "./views/write.js";

const STEP_OF = {
  connecting: "start",
  warmup: "warmup",
  collecting: "collect",
  fitting: "review",
  review: "review",
  writing: "write",
  verifying: "write",
  done: "done",
  reconnecting: "collect",
};
const VIEW_OF = {
  connecting: "connecting",
  warmup: "warmup",
  collecting: "collect",
  fitting: "review",
  review: "review",
  writing: "write",
  verifying: "write",
  done: "write",
  reconnecting: "collect",
};
const STEPS = ["start", "warmup", "collect", "review", "write", "done"];
const ERROR_TITLES = {
  device_disconnected: "Device disconnected",
  device_timeout: "The device stopped answering",
  device_not_found: "Device not found",
  write_refused: "The device refused a write",
  write_mismatch: "The device did not keep a written value",
  calibration_error: "The fit failed",
  fit_failed: "The fit failed",
  not_enough_poses: "Not enough poses for a fit",
  too_few_poses: "The fit failed: not enough poses",
  not_still: "The fit failed: the device was not still",
  no_motion: "The fit failed: no motion between poses",
  invalid_input: "The fit failed: unusable samples",
  internal_error: "The station hit an internal error",
  interrupted: "The station restarted during this session",
};
const NEXT_STEP = {
  device_disconnected: "Check the cable and power, then start a new calibration. The recording so far is kept by the station.",
  device_timeout: "Check the connection and that the device is powered, then start again.",
  device_not_found: "Check the device string or the port, then start again.",
  write_refused: "The old values were put back. Check that the device accepts parameter writes (armed? write-protected?) and try writing again with a new calibration.",
  write_mismatch: "The old values were put back. The device may clamp this parameter: check its valid range.",
};
const FIT_CODES = /fit|calibration|pose|static|still|motion|converge|degenerate|interval/;

// what belongs to one session: reset whenever the page attaches to another
function sessionState(id = null) {
  return {
    sessionId: id,
    snap: null,
    result: null,
    resultFor: null,
    messages: [],
    warmupRestarts: 0,
    warmupRestartText: "",
    writeEvents: [],
    rollbackEvents: [],
    rejection: null, // the last pose refused: {title, text, sawZero}, shown over the hold ring
    lastActiveView: null,
    reviewDrawn: null,
    showResults: false,
    request: null, // last failed button request: {title, message, hint}
    resumedKept: null, // poses kept when this session was resumed after a station restart
    offlineFit: false, // state.result came from "fit what was collected"
    busy: false, // a banner action is running
  };
}

const state = {
  ...sessionState(),
  live: null,
};

// ------------------------------------------------------------------ helpers
function message(text, kind = "") {
  if (!text) return;
  const last = state.messages[state.messages.length - 1];
  if (last && last.text === text) return;
  state.messages.push({ text, kind, at: Date.now() });
  if (state.messages.length > 100) state.messages.shift();
}

let frame = 0;
function invalidate() {
  if (!frame) frame = requestAnimationFrame(() => {
    frame = 0;
    render();
  });
}

function dialog(id) {
  const d = $(id);
  return new Promise((resolve) => {
    d.returnValue = "";
    d.addEventListener("close", () => resolve(d.returnValue === "ok"), { once: true });
    d.showModal();
  });
}

// Enter in the token field means "use it" (a form's implicit submit would pick Cancel)
$("token-input").addEventListener("keydown", (ev) => {
  if (ev.key === "Enter") {
    ev.preventDefault();
    $("token-dialog").close("ok");
  }
});

setTokenPrompt(async () => {
  $("token-input").value = "";
  const ok = await dialog("token-dialog");
  const value = $("token-input").value.trim();
  return ok && value ? value : null;
});

function requestFailed(title, exc) {
  state.request = { title, message: exc.message, hint: exc.hint || "" };
  invalidate();
}

// ------------------------------------------------------------ session wiring
function attach(id) {
  if (state.live) state.live.stop();
  Object.assign(state, sessionState(id));
  if (location.hash !== `#session=${id}`) history.replaceState(null, "", `#session=${encodeURIComponent(id)}`);
  state.live = new LiveSession(id, {
    onEvent,
    onSnapshot: (snap) => setSnapshot(snap),
    onLink: (mode) => {
      const el = $("link-state");
      el.textContent = { live: "live", polling: "polling", ended: "ended" }[mode] || "offline";
      el.className = `link-state ${mode}`;
    },
    onPollError: (exc) => {
      if (exc instanceof ApiError && exc.code === "network") {
        state.request = { title: "No answer from the station", message: exc.message, hint: exc.hint, network: true };
        invalidate();
      }
      if (exc instanceof ApiError && exc.status === 404) {
        state.request = { title: "This session is not known to the station", message: "it may have been started before the station restarted", hint: "start a new calibration" };
        state.live.stop();
        invalidate();
      }
    },
  });
  state.live.start();
  invalidate();
}

function detach() {
  if (state.live) state.live.stop();
  loadSessions($("sessions-list"));
  state.live = null;
  state.sessionId = null;
  state.snap = null;
  state.request = null;
  history.replaceState(null, "", location.pathname);
  $("link-state").textContent = "";
  invalidate();
}

/** True when `snap` is an older picture of the session than `than` (by its last state change). */
function isOlder(snap, than) {
  const a = Date.parse(snap.updated_at);
  const b = Date.parse(than.updated_at);
  return Number.isFinite(a) && Number.isFinite(b) && a < b;
}

function setSnapshot(snap) {
  if (!snap || (state.sessionId && snap.id && snap.id !== state.sessionId)) return;
  const before = state.snap;
  // a poll and the event stream's snapshot can cross under load: an older
  // picture (e.g. from before the device was identified) must not replace a newer one
  if (before && before.id === snap.id && isOlder(snap, before)) return;
  const had = before ? (before.poses || []).length : 0;
  if (before && (snap.poses || []).length > had && state.live && state.live.mode !== "live") {
    message(`Pose ${(snap.poses || []).length} accepted.`, "ok"); // polling: no events to say it
  }
  for (const w of snap.warnings || []) {
    if (!state.messages.some((m) => m.text === w)) message(w, "warn");
  }
  if (state.rejection && (snap.poses || []).length > had) state.rejection = null; // a pose came since
  state.snap = snap;
  if (snap.warmup && snap.warmup.resumed && state.resumedKept === null && !["connecting", "warmup"].includes(snap.state)) {
    // the poses the session came back with (later snapshots have more); counted once the
    // replay of the recording is over (it accepts the kept poses again one by one in "warmup")
    const told = snap.progress && snap.progress.resumed_poses; // the station's own count
    state.resumedKept = Number.isInteger(told) ? told : (snap.poses || []).length;
    message(`Resumed after a station restart: ${state.resumedKept} pose${state.resumedKept === 1 ? "" : "s"} kept.`, "ok");
  }
  if (state.request && state.request.network) state.request = null; // back in touch
  if (snap.write && Array.isArray(snap.write.writes)) state.writeEvents = [];
  noteState(snap.state);
  maybeFetchResult();
  invalidate();
}

function noteState(s) {
  const v = VIEW_OF[s];
  if (v && v !== "connecting") state.lastActiveView = v;
}

// Events are handled one after the other: a handler may wait for the station
// (leaving "connecting" fetches who the device is before the next step shows).
let eventChain = Promise.resolve();
function onEvent(type, data) {
  const sid = state.sessionId;
  eventChain = eventChain
    .then(() => (sid === state.sessionId ? handleEvent(type, data) : null))
    .catch((exc) => console.warn("event", type, exc));
}

async function identify() {
  const snap = state.snap;
  if (snap && snap.device && snap.device.unique_id) return;
  try {
    const fresh = await get(`/api/sessions/${encodeURIComponent(state.sessionId)}`);
    if (fresh && fresh.device && state.snap) state.snap.device = fresh.device;
  } catch {
    /* the poll will bring it */
  }
}

async function handleEvent(type, data) {
  if (type === "state" && data.from === "connecting") await identify();
  const snap = state.snap || (state.snap = { id: state.sessionId });
  switch (type) {
    case "snapshot":
      setSnapshot(data);
      return;
    case "state":
      snap.state = data.to;
      if (data.to !== "collecting") state.rejection = null;
      noteState(data.to);
      // the driver's words for a lost device are for the log; the banner says what to do
      if (data.reason && data.to !== "reconnecting") message(data.reason, data.to === "failed" ? "bad" : "");
      state.live.refresh(); // the full picture of the new state
      render(); // every step is shown, even one that a burst of events ends at once
      return;
    case "prompt":
      snap.prompt = strip(data); // text, target, kind ("reconnect"), notice
      break;
    case "reconnecting":
      snap.reconnect = strip(data);
      message("The device was disconnected: plug it back in, the session will continue.", "warn");
      break;
    case "reconnected":
      snap.reconnect = strip(data);
      message(`The device is back: the session continues (${(snap.poses || []).length} poses kept).`, "ok");
      break;
    case "reconnect_refused":
      snap.reconnect = { ...(snap.reconnect || {}), refused: data.text, last_error: data.text };
      message(data.text, "bad");
      break;
    case "stuck":
    case "warmup_stuck":
      snap.prompt = { ...(snap.prompt || {}), notice: strip(data) };
      message(data.text, "warn");
      break;
    case "progress":
      snap.progress = { ...(snap.progress || {}), ...strip(data) };
      noteHold(data.hold);
      break;
    case "live":
      snap.live = strip(data);
      break;
    case "warmup_restart":
      state.warmupRestarts += 1;
      state.warmupRestartText = data.text || "The device moved: warm-up started again.";
      message(state.warmupRestartText, "warn");
      $("warmup-restart").classList.remove("flash");
      void $("warmup-restart").offsetWidth; // restart the CSS animation
      $("warmup-restart").classList.add("flash");
      break;
    case "pose_accepted": {
      const poses = snap.poses || (snap.poses = []);
      if (!poses.some((p) => p.index === data.index)) poses.push({ index: data.index, gravity: data.gravity, t: data.t });
      message(data.text || `Pose ${(data.index ?? poses.length - 1) + 1} accepted.`, "ok");
      state.rejection = null;
      break;
    }
    case "pose_rejected": {
      const tooClose = data.reason === "too_close";
      const text = data.text || (tooClose ? "Turn the device further from every earlier pose." : "The device moved before the pose was held long enough: hold it still.");
      message(text, "warn");
      state.rejection = { title: tooClose ? "Too close to an earlier pose" : "Moved too early", text, sawZero: false };
      break;
    }
    case "review":
      snap.review = strip(data);
      maybeFetchResult();
      break;
    case "write":
      state.writeEvents = state.writeEvents.filter((w) => w.name !== data.name).concat([strip(data)]);
      if (data.total !== undefined) state.writeTotal = data.total;
      if (data.ok === false) message(`Write of ${data.name} failed.`, "bad");
      break;
    case "rollback":
      state.rollbackEvents.push(strip(data));
      message(`Rolled back ${data.name} to ${data.value}${data.ok === false ? ` — FAILED${data.message ? `: ${data.message}` : ""}` : ""}.`, data.ok === false ? "bad" : "warn");
      break;
    case "verify":
      snap.verify = strip(data);
      break;
    case "error":
      if (!data.code && !data.message) return;
      snap.error = strip(data);
      message(data.message, "bad");
      break;
    default:
      return;
  }
  invalidate();
}

/**
 * The refused-pose notice stays while the operator stays at that pose: it goes
 * once the hold ring has been empty and starts filling again (a new still pose).
 * Only `progress` events count: a slow snapshot poll could carry a stale hold.
 */
function noteHold(hold) {
  const rej = state.rejection;
  if (!rej || hold === undefined || hold === null) return;
  if (!(Number(hold) > 0)) rej.sawZero = true;
  else if (rej.sawZero) state.rejection = null;
}

/** An event's data without its envelope fields. */
function strip(data) {
  const { type, session, seq, time, ...rest } = data || {};
  return rest;
}

async function maybeFetchResult() {
  const snap = state.snap;
  if (!snap || state.resultFor === `${snap.id}|${snap.state}`) return;
  const wanted = ["review", "writing", "verifying", "done", "failed"].includes(snap.state);
  if (!wanted || state.result) return;
  state.resultFor = `${snap.id}|${snap.state}`;
  try {
    const result = await getOptional(`/api/sessions/${encodeURIComponent(snap.id)}/result`);
    if (result && state.sessionId === snap.id) {
      state.result = result;
      state.reviewDrawn = null;
      invalidate();
    }
  } catch (exc) {
    state.resultFor = null;
    requestFailed("Could not load the result", exc);
  }
}

// ------------------------------------------------------------------- render
function currentView() {
  const snap = state.snap;
  if (!state.sessionId) return "start";
  if (!snap || !snap.state) return "connecting";
  if (state.showResults && (state.result || snap.review)) return "review";
  if (snap.state === "failed") {
    if (snap.write || state.writeEvents.length) return "write";
    if (state.result || snap.review) return "review";
    return state.lastActiveView || ((snap.poses || []).length ? "collect" : "start");
  }
  if (snap.state === "cancelled") return "start";
  // a lost device: stay on the step it was lost in (warm-up or poses), under the banner
  if (snap.state === "reconnecting") return VIEW_OF[(snap.reconnect && snap.reconnect.from) || ""] || state.lastActiveView || "collect";
  return VIEW_OF[snap.state] || "connecting";
}

function renderSteps(view) {
  const snap = state.snap;
  const s = snap && snap.state;
  let step = s ? STEP_OF[s] || view : "start";
  if (s === "reconnecting") step = view === "warmup" ? "warmup" : STEP_OF[(snap.reconnect && snap.reconnect.from) || ""] || "collect";
  if (s === "failed" || s === "cancelled") step = view === "collect" ? "collect" : view === "write" ? "write" : view;
  const at = STEPS.indexOf(step);
  document.querySelectorAll("#steps li").forEach((li, i) => {
    li.className = i < at ? "done" : i === at ? (s === "failed" ? "failed" : "current") : "";
    if (i === at) li.setAttribute("aria-current", "step");
    else li.removeAttribute("aria-current");
  });
}

function renderBanner() {
  const snap = state.snap || {};
  const banner = $("banner");
  let title = "";
  let msg = "";
  let hint = "";
  let warn = false;
  const actions = [];
  const interrupted = snap.state === "failed" && snap.error && snap.error.code === "interrupted";
  if (snap.state === "reconnecting") {
    const rc = snap.reconnect || {};
    const n = (snap.poses || []).length;
    title = "Plug the device back in: the session will continue";
    msg = `${n} pose${n === 1 ? "" : "s"} kept. Waiting for the same device${rc.timeout_s ? ` (up to ${Math.round(rc.timeout_s)} s)` : ""}.`;
    // only a different device is worth saying: driver errors while it is away are for the log
    hint = rc.refused || (rc.last_error && /different device/.test(rc.last_error) ? rc.last_error : "");
    warn = true;
  } else if (snap.state === "cancelled") {
    title = "Calibration cancelled.";
    // the station marks a discarded session error.code "discarded" (SessionManager.discard)
    msg = snap.error && ["discarded", "interrupted"].includes(snap.error.code) ? "Discarded: nothing was written to the device; the station keeps the recording." : "Nothing was written to the device.";
    warn = true;
    actions.push(h("button", { type: "button", class: "primary", id: "banner-restart" }, "Start again"));
  } else if (interrupted && !state.offlineFit) {
    const n = (snap.poses || []).length;
    title = ERROR_TITLES.interrupted;
    msg = `The device was not reachable when the station came back. ${n ? `${n} pose${n === 1 ? " was" : "s were"} collected before.` : ""}`;
    hint = "Fit what was collected (nothing is written to the device), or discard the session.";
    // a fit or discard that failed says why here (too few poses to fit, …)
    if (state.request) hint = `${state.request.title}: ${state.request.message}${state.request.hint ? ` — ${state.request.hint}` : ""}`;
    actions.push(h("button", { type: "button", class: "primary", id: "banner-fit", disabled: state.busy ? "" : null }, "Fit what was collected"));
    actions.push(h("button", { type: "button", class: "danger-outline", id: "banner-discard", disabled: state.busy ? "" : null }, "Discard"));
    actions.push(h("button", { type: "button", class: "secondary", id: "banner-restart" }, "Start again"));
  } else if (interrupted && state.offlineFit) {
    title = "Fitted from what was collected";
    msg = "This calibration was not written to the device (outcome: not written). It is kept in this device's history.";
    warn = true;
    actions.push(h("button", { type: "button", class: "primary", id: "banner-restart" }, "Start again"));
  } else if (snap.state === "failed" || snap.error) {
    const err = snap.error || {};
    const code = err.code || "";
    title = ERROR_TITLES[code] || (FIT_CODES.test(code) ? "The fit failed" : "The calibration stopped");
    msg = err.message || "the station gave no reason";
    hint = err.hint || NEXT_STEP[code] || (FIT_CODES.test(code) ? "Collect more, better spread poses and keep the device still in each; start a new calibration." : "Start a new calibration.");
    actions.push(h("button", { type: "button", class: "primary", id: "banner-restart" }, "Start again"));
    if (state.result || snap.review) actions.push(h("button", { type: "button", class: "secondary", id: "banner-results" }, "Show results"));
  } else if (state.request) {
    title = state.request.title;
    msg = state.request.message;
    hint = state.request.hint;
    warn = true;
    actions.push(h("button", { type: "button", class: "secondary", id: "banner-dismiss" }, "Dismiss"));
  }
  banner.hidden = !title;
  document.body.classList.toggle("has-banner", Boolean(title));
  banner.classList.toggle("warn", warn);
  $("banner-title").textContent = title;
  $("banner-message").textContent = msg;
  $("banner-hint").textContent = hint;
  fill($("banner-actions"), actions);
}

function render() {
  const view = currentView();
  for (const el of document.querySelectorAll(".view")) el.hidden = el.dataset.view !== view;
  if (view !== state.shownView) {
    // keyboard users land in the new step (a hidden element cannot keep focus)
    state.shownView = view;
    if (!document.querySelector("dialog[open]")) {
      if (view === "start") $("serial").focus();
      else $(`view-${view}`).focus({ preventScroll: true });
    }
  }
  renderSteps(view);
  renderBanner();
  const snap = state.snap;
  const chip = $("device-chip");
  chip.hidden = !(snap && snap.device);
  if (snap && snap.device) {
    chip.textContent = deviceChip(snap);
    chip.title = `${snap.device.name || ""} ${snap.device.firmware || ""} ${snap.device.string || ""}`.trim();
  }
  if (view === "connecting") $("connecting-device").textContent = (snap && snap.device && snap.device.string) || state.pendingDevice || "";
  if (view === "warmup") renderWarmup(state);
  if (view === "collect") {
    renderCollect(state);
    renderThermalProgress(state);
  }
  if (view === "review") {
    renderThermalReview(state);
    renderReview(state);
    $("back-button").hidden = !state.showResults || ["fitting", "review"].includes(snap && snap.state);
  }
  const ended = ["done", "failed", "cancelled"].includes(snap && snap.state);
  $("finish-button").hidden = ended;
  $("cancel-button").hidden = ended;
  $("view-collect").classList.toggle("ended", ended);
  if (view === "write") {
    renderWrite(state);
    const serial = snap && snap.serial;
    const key = `${serial}|${snap && snap.state}`;
    $("view-results-button").hidden = !(state.result || (snap && snap.review)) || snap.state === "failed";
    $("history-serial-done").textContent = serial || "this device";
    if (state.historyKey !== key && ["done", "failed"].includes(snap && snap.state)) {
      state.historyKey = key;
      loadHistory($("history-done"), serial || (snap.device && snap.device.unique_id) || "");
    }
  }
}

// ------------------------------------------------------------------ actions
async function startSession(ev) {
  ev.preventDefault();
  const { body, error } = readStartForm();
  const out = $("start-error");
  if (error) {
    out.textContent = error;
    return;
  }
  out.textContent = "";
  // a new start replaces an ended session on screen (its banner would mislead)
  if (state.sessionId && ["done", "failed", "cancelled"].includes(state.snap && state.snap.state)) detach();
  const button = $("start-button");
  button.disabled = true;
  state.pendingDevice = body.device;
  try {
    const snap = await post("/api/sessions", body);
    rememberChoices({ device: body.device, plan: body.plan || "", operator: body.operator });
    attach(snap.id);
    setSnapshot(snap);
  } catch (exc) {
    fill(out, `Could not start: ${exc.message}`, exc.hint ? h("span", { class: "hint" }, exc.hint) : null);
  } finally {
    button.disabled = false;
  }
}

async function act(path, body, title) {
  try {
    const snap = await post(`/api/sessions/${encodeURIComponent(state.sessionId)}/${path}`, body);
    if (snap && snap.id === state.sessionId && snap.state) setSnapshot(snap);
    state.request = null;
    state.live.refresh();
  } catch (exc) {
    requestFailed(title, exc);
  }
}

/** What a fit now would lack against the plan: fewer poses, coverage below its target. */
export function finishLacks(snap, coverageTarget) {
  const progress = snap.progress || {};
  const done = Number(progress.poses_done ?? (snap.poses || []).length) || 0;
  const needed = Number(progress.poses_needed) || 0;
  const lacks = [];
  if (needed && done < needed) lacks.push(`${needed - done} pose${needed - done === 1 ? "" : "s"} fewer than the plan's ${needed}: the parameters will be less certain.`);
  const score = snap.coverage && Number(snap.coverage.score);
  if (coverageTarget && Number.isFinite(score) && score < coverageTarget) {
    lacks.push(`Coverage ${Math.round(score * 100)} %, below its target of ${Math.round(coverageTarget * 100)} %: some directions are poorly measured.`);
  }
  return { done, needed, lacks };
}

async function finishNow() {
  if (!state.snap || state.snap.state !== "collecting") return;
  const { done, needed, lacks } = finishLacks(state.snap, coverageTarget(state.snap));
  $("finish-text").textContent = `Stop collecting and fit with the ${done} pose${done === 1 ? "" : "s"} so far${needed ? ` (the plan asks for ${needed})` : ""}?`;
  fill($("finish-lacks"), lacks.length ? lacks.map((t) => h("li", {}, t)) : h("li", { class: "ok-text" }, "Nothing is missing: the plan's poses are in."));
  if (!(await dialog("finish-dialog"))) return;
  if (!state.snap || state.snap.state !== "collecting") return;
  try {
    const snap = await post(`/api/sessions/${encodeURIComponent(state.sessionId)}/finish`, {});
    if (snap && snap.id === state.sessionId && snap.state) setSnapshot(snap);
    state.request = null;
    message("Finishing: fitting with the poses so far.", "");
    state.live.refresh();
  } catch (exc) {
    if (exc instanceof ApiError && exc.code === "too_few_poses") {
      // below the fit's minimum the station keeps collecting: say so, and how many more
      state.request = { title: "Not enough poses to fit yet: keep collecting", message: exc.message, hint: exc.hint || "The session goes on: hold the next pose." };
      message(exc.message, "warn");
      invalidate();
    } else requestFailed("Could not finish now", exc);
  }
}

async function cancelSession() {
  const s = state.snap && state.snap.state;
  if (!state.sessionId || ["done", "failed", "cancelled"].includes(s)) return;
  if (await dialog("cancel-dialog")) await act("cancel", {}, "Could not cancel");
}

async function writeToDevice() {
  const snap = state.snap;
  if (!snap || snap.state !== "review") return;
  const review = snap.review || {};
  const n = Array.isArray(review.params) ? review.params.length : Object.keys((state.result && state.result.params) || {}).length;
  const d = snap.device || {};
  $("confirm-text").textContent = `Write ${n} parameter${n === 1 ? "" : "s"} to ${d.name || d.unique_id || d.string || "the device"}${snap.serial ? ` (serial ${snap.serial})` : ""}? Each value is read back; on any mismatch the old values are put back.${review.pass === false ? " WARNING: some checks failed." : ""}`;
  fill($("confirm-list"), planTable(review, state.result));
  const rebootField = $("confirm-noreboot-field");
  rebootField.hidden = !review.reboot_required;
  $("confirm-noreboot").checked = false;
  if (review.reboot_required) $("confirm-text").textContent += " The device is then rebooted and checked again (its own pre-arm verdict).";
  // a failed review is written only when the operator says so, naming what failed
  const failed = review.pass === false;
  const failedNames = (review.checks || []).filter((c) => c.pass === false).map((c) => c.label || c.name);
  $("confirm-force-field").hidden = !failed;
  $("confirm-force").checked = false;
  $("confirm-force-checks").textContent = failedNames.join(", ");
  $("confirm-yes").disabled = failed;
  const ok = await dialog("confirm-dialog");
  $("confirm-yes").disabled = false;
  if (ok) {
    state.showResults = false;
    const reboot = !(review.reboot_required && $("confirm-noreboot").checked);
    const force = failed && $("confirm-force").checked;
    await act("write", { confirm: true, force, reboot }, "Could not write");
  }
}

/** An interrupted session: fit its recording offline (nothing written) and show the record. */
async function fitCollected() {
  if (state.busy) return;
  const sid = state.sessionId;
  state.busy = true;
  message("Fitting what was collected…", "");
  invalidate();
  try {
    const record = await post(`/api/sessions/${encodeURIComponent(sid)}/fit`, {});
    if (sid !== state.sessionId) return;
    state.result = record;
    state.resultFor = `${sid}|fitted`;
    state.offlineFit = true;
    state.showResults = true;
    state.reviewDrawn = null;
    state.request = null;
    message("Fitted from the recording: not written to the device.", "ok");
  } catch (exc) {
    requestFailed("Could not fit what was collected", exc);
  } finally {
    state.busy = false;
    invalidate();
  }
}

async function discardSession() {
  if (state.busy) return;
  state.busy = true;
  invalidate();
  try {
    await act("discard", {}, "Could not discard");
  } finally {
    state.busy = false;
    invalidate();
  }
}

function newCalibration() {
  const serial = $("serial");
  detach();
  serial.value = "";
  loadStartForm().catch(() => {});
  setTimeout(() => serial.focus(), 0);
}

function startAgain() {
  const snap = state.snap || {};
  const dev = snap.device && (snap.device.profile || snap.device.string);
  detach();
  if (dev) {
    const sel = $("device-select");
    if ([...sel.options].some((o) => o.value === dev)) {
      sel.value = dev;
      $("device-text").value = "";
    } else $("device-text").value = snap.device.string || dev;
  }
  $("serial").value = snap.serial || "";
  setTimeout(() => $("serial").focus(), 0);
}

// ------------------------------------------------------------------ startup
function onKey(ev) {
  const tag = (ev.target && ev.target.tagName) || "";
  if (document.querySelector("dialog[open]") || ["INPUT", "SELECT", "TEXTAREA"].includes(tag)) return;
  if (ev.ctrlKey || ev.altKey || ev.metaKey) return;
  const view = currentView();
  const k = ev.key.toLowerCase();
  if (k === "f" && view === "collect") finishNow();
  else if (ev.key === "Escape" && ["collect", "warmup", "connecting"].includes(view)) cancelSession();
  else if (k === "w" && view === "review") writeToDevice();
  else if (k === "n" && state.snap && ["done", "failed", "cancelled"].includes(state.snap.state)) newCalibration();
  else return;
  ev.preventDefault();
}

let historyTimer = 0;
function init() {
  $("start-form").addEventListener("submit", startSession);
  $("finish-button").addEventListener("click", finishNow);
  $("cancel-button").addEventListener("click", cancelSession);
  $("write-button").addEventListener("click", writeToDevice);
  $("confirm-force").addEventListener("change", () => {
    $("confirm-yes").disabled = !$("confirm-force").checked;
  });
  $("discard-button").addEventListener("click", cancelSession);
  $("new-button").addEventListener("click", newCalibration);
  $("back-button").addEventListener("click", () => {
    state.showResults = false;
    invalidate();
  });
  $("view-results-button").addEventListener("click", () => {
    state.showResults = true;
    state.reviewDrawn = null;
    invalidate();
  });
  $("banner").addEventListener("click", (ev) => {
    const id = ev.target && ev.target.id;
    if (id === "banner-restart") startAgain();
    if (id === "banner-results") {
      state.showResults = true;
      state.reviewDrawn = null;
    }
    if (id === "banner-dismiss") state.request = null;
    if (id === "banner-fit") fitCollected();
    if (id === "banner-discard") discardSession();
    invalidate();
  });
  $("serial").addEventListener("input", () => {
    clearTimeout(historyTimer);
    const serial = $("serial").value.trim();
    historyTimer = setTimeout(() => {
      $("history-serial-start").textContent = serial;
      loadHistory($("history-start"), serial);
    }, 400);
  });
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", () => {
    state.reviewDrawn = null;
    invalidate();
  });
  window.addEventListener("hashchange", resumeFromHash);
  loadStartForm().catch((exc) => {
    $("start-error").textContent = `The station does not answer: ${exc.message}`;
  });
  resumeFromHash();
  if (!state.sessionId) loadSessions($("sessions-list"));
  invalidate();
}

function resumeFromHash() {
  const m = /#session=([^&]+)/.exec(location.hash);
  const id = m ? decodeURIComponent(m[1]) : null;
  if (id && id !== state.sessionId) attach(id);
}

// for the browser tests and for debugging at the bench
window.stationPage = { state, get };

init();
