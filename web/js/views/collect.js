// Warm-up and pose collection: the device now beside the pose to reach, the
// hold-still ring, the accepted poses on the sphere, plain messages.

import { COLORS } from "../canvas.js";
import { getOptional } from "../api.js";
import { $, fill, h, num, pct } from "../dom.js";
import { drawDevice } from "../orientation.js";
import { drawCoverage, drawHold } from "../sphere.js";
import { angleDeg, unit } from "../vec.js";

// ------------------------------------------------------------------ notices
/** The headline of a notice by its reason (the station's text says the cause and the way out). */
export const NOTICE_TITLES = {
  wrong_orientation: "Wrong orientation: turn until the tile lights",
  too_close: "Too close to an earlier pose",
  not_still: "The device does not stay still",
  warmup_restarts: "The warm-up keeps restarting",
};

function showNotice(el, notice) {
  el.hidden = !notice;
  if (!notice) return;
  const key = `${notice.title}|${notice.text}`;
  if (el.dataset.text === key) return;
  el.dataset.text = key;
  el.dataset.reason = notice.reason || "";
  fill(el, h("strong", {}, notice.title), h("span", {}, notice.text || ""));
}

// ------------------------------------------------------------ plan targets
let plansCache = null;
let plansAsked = false;
/** The plans as /api/plans lists them, fetched once (for each plan's coverage target). */
function plans() {
  if (!plansAsked) {
    plansAsked = true;
    getOptional("/api/plans")
      .then((p) => {
        plansCache = Array.isArray(p) ? p : (p && p.plans) || [];
      })
      .catch(() => {
        plansAsked = false;
      });
  }
  return plansCache || [];
}

/** The coverage the session's plan asks for (0..1), or null when it states none. */
export function coverageTarget(snap) {
  const cov = (snap && snap.coverage) || {};
  if (Number.isFinite(Number(cov.target)) && cov.target !== null) return Number(cov.target);
  const plan = plans().find((p) => p && p.name === (snap && snap.plan));
  const t = plan ? Number(plan.min_coverage) : NaN;
  return Number.isFinite(t) && t > 0 ? t : null;
}

/** "about 40 s left" from the pace so far (device seconds). */
export function etaText(progress) {
  const r = progress && Number(progress.remaining_s);
  if (!progress || progress.remaining_s === undefined || progress.remaining_s === null || !Number.isFinite(r)) return "";
  if (r <= 0) return "last pose";
  const left = r >= 90 ? `about ${Math.round(r / 60)} min left` : `about ${Math.max(5, Math.round(r / 5) * 5)} s left`;
  const per = Number(progress.per_pose_s);
  return Number.isFinite(per) && per > 0 ? `${left} · ${Math.round(per)} s per pose` : left;
}

export function renderWarmup(state) {
  const snap = state.snap || {};
  const f = (snap.progress && snap.progress.warmup) || 0;
  $("warmup-fill").style.width = pct(f).replace(" ", "");
  $("warmup-bar").setAttribute("aria-valuenow", String(Math.round(f * 100)));
  $("warmup-pct").textContent = pct(f);
  const restart = $("warmup-restart");
  if (state.warmupRestarts > 0) {
    restart.hidden = false;
    restart.textContent = `${state.warmupRestartText || "The device moved: warm-up started again."} (restart ${state.warmupRestarts})`;
  } else restart.hidden = true;
  fill($("warmup-device"), deviceLine(snap));
  const wn = (snap.prompt && snap.prompt.notice) || null;
  showNotice($("warmup-notice"), wn && wn.reason === "warmup_restarts" ? { ...wn, title: NOTICE_TITLES.warmup_restarts } : null);
  const live = snap.live || {};
  const st = $("warmup-still");
  st.textContent =
    snap.state === "reconnecting"
      ? "Waiting for the device to be plugged back in…"
      : live.still === undefined || live.still === null
        ? ""
        : live.still
          ? "The device is still."
          : "The device is moving: put it down and let go.";
  st.className = `lead ${live.still ? "ok-text" : "warn-text"}`;
}

/** The top bar's short form: "SIM-1 · sim · DUT-1". */
export function deviceChip(snap) {
  const d = (snap && snap.device) || {};
  // a short id reads best; long ones (hardware UIDs) give way to the device's name
  const who = (d.unique_id && d.unique_id.length <= 16 ? d.unique_id : d.name || d.unique_id) || d.string || "device";
  return [who, d.kind, snap && snap.serial ? `serial ${snap.serial}` : null].filter(Boolean).join(" · ");
}

/** "Identified: SIM-1 (sim, firmware 1.0)" from snapshot.device. */
export function deviceLine(snap) {
  const d = snap && snap.device;
  if (!d || (!d.unique_id && !d.kind && !d.name)) return h("span", {}, "Identifying the device…");
  const bits = [d.kind, d.firmware ? `firmware ${d.firmware}` : null].filter(Boolean).join(", ");
  return h(
    "span",
    {},
    "Identified: ",
    h("b", {}, d.name || d.unique_id || d.kind),
    d.unique_id && d.name ? ` · id ${d.unique_id}` : "",
    bits ? ` · ${bits}` : "",
    snap.serial ? ` · serial ${snap.serial}` : "",
  );
}

/** The plan's named poses as tiles (done / current / to do), with their tolerance. */
function renderTiles(snap, away) {
  const tiles = Array.isArray(snap.tiles) ? snap.tiles : Array.isArray(snap.prompt && snap.prompt.tiles) ? snap.prompt.tiles : [];
  const box = $("tiles");
  box.hidden = !tiles.length;
  $("view-collect").classList.toggle("has-tiles", tiles.length > 0);
  if (!tiles.length) return;
  const notice = snap.prompt && snap.prompt.notice;
  const wrong = !away && notice && notice.reason === "wrong_orientation";
  const key = JSON.stringify([tiles.map((t) => [t.id, t.state]), wrong]);
  if (box.dataset.key === key) return;
  box.dataset.key = key;
  const tol = tiles.find((t) => t.state === "current") || tiles[0];
  const done = tiles.filter((t) => t.state === "done").length;
  fill(
    box,
    h("div", { class: "tiles-head" }, `${done} of ${tiles.length} tiles done`, tol && tol.tolerance_deg !== undefined ? h("span", { class: "muted" }, ` · each within ±${num(tol.tolerance_deg, 2)}°`) : null),
    wrong ? h("div", { class: "tiles-wrong", role: "status" }, "Wrong orientation: turn until the tile lights") : null,
    h(
      "ul",
      { class: "tile-grid" },
      tiles.map((t) =>
        h(
          "li",
          { class: `tile ${t.state || "todo"}${wrong && t.state === "current" ? " wrong" : ""}`, "data-tile": t.id, title: `${t.name}: ${t.state === "done" ? "done" : t.state === "current" ? "now" : "to do"}, within ±${t.tolerance_deg}°` },
          h("span", { class: "tile-mark", "aria-hidden": "true" }, t.state === "done" ? "✓" : t.state === "current" ? "▶" : ""),
          h("span", { class: "tile-name" }, t.name || t.id),
        ),
      ),
    ),
  );
}

/** Samples received, and any lost / dropped / malformed (shown in colour: they matter). */
function streamLine(stats) {
  if (!stats || stats.samples === undefined) return null;
  const bad = ["lost_samples", "dropped_samples", "malformed"].filter((k) => Number(stats[k]) > 0);
  const text = [`${stats.samples} samples`, ...bad.map((k) => `${stats[k]} ${k.replace("_samples", "").replace("_", " ")}`)].join(" · ");
  return h("span", { class: bad.length ? "warn-text" : "", title: "stream statistics" }, text);
}

export function renderCollect(state) {
  const snap = state.snap || {};
  const live = snap.live || {};
  const prompt = snap.prompt || {};
  const progress = snap.progress || {};
  const target = unit(prompt.target);
  const gravity = unit(live.gravity);
  const still = Boolean(live.still);

  // a lost device: no pose prompt (it would be stale), no target, no hold
  const away = snap.state === "reconnecting";
  const promptEl = $("prompt-text");
  promptEl.textContent = away
    ? "Device disconnected: plug it back in"
    : prompt.text || (snap.state === "collecting" ? "Hold the device in any new orientation" : "—");
  promptEl.classList.toggle("long", promptEl.textContent.length > 70);
  promptEl.classList.toggle("away", away);
  // one count everywhere: the station's poses_done (a plan's targets covered)
  const done = progress.poses_done ?? (snap.poses || []).length;
  $("poses-done").textContent = String(done);
  $("poses-needed").textContent = String(progress.poses_needed ?? "?");
  $("eta").textContent = away ? "paused" : snap.state === "collecting" ? etaText(progress) : "";
  const rn = $("resume-note");
  rn.hidden = state.resumedKept === null || state.resumedKept === undefined;
  if (!rn.hidden) rn.textContent = `Resumed after a station restart: ${state.resumedKept} pose${state.resumedKept === 1 ? "" : "s"} kept`;

  const shownTarget = away ? null : target;
  const off = angleDeg(gravity, shownTarget);
  const near = off !== null && off < 10;
  drawDevice($("cv-now"), away ? null : gravity, { label: away ? "device disconnected" : "waiting for samples", glow: near ? COLORS.ok : null });
  drawDevice($("cv-target"), shownTarget, { label: away ? "paused" : "any new orientation", glow: COLORS.target });
  drawHold($("cv-hold"), away ? 0 : progress.hold, away ? false : still);
  // a refused pose, else the station's notice (no pose for a while: cause and way out),
  // said where the operator looks while holding, not only in the list
  const rejection = snap.state === "collecting" ? state.rejection : null;
  const pn = snap.state === "collecting" ? prompt.notice : null;
  showNotice(
    $("pose-notice"),
    rejection || (pn && pn.reason !== "warmup_restarts" ? { ...pn, title: NOTICE_TITLES[pn.reason] || "No pose for a while" } : null),
  );

  $("angle-to-go").textContent = off === null ? "—" : `${Math.round(off)}°`;
  $("angle-to-go").className = `v ${near ? "still" : ""}`;
  $("accel-norm").textContent = live.accel_norm === undefined ? "—" : `${num(live.accel_norm, 4)} m/s²`;
  const st = $("still-state");
  st.textContent = live.still === undefined ? "—" : still ? "still" : "moving";
  st.className = `v ${live.still === undefined ? "" : still ? "still" : "moving"}`;

  const cov = snap.coverage;
  // the score needs as many distinct poses as the model has parameters (9) to mean anything
  const posesIn = (snap.poses || []).length;
  const covTarget = coverageTarget(snap);
  const aim = covTarget ? ` (target ${pct(covTarget)})` : "";
  $("coverage-score").textContent =
    cov && cov.score !== undefined
      ? posesIn < 9
        ? `coverage: shown from 9 poses on${aim}`
        : `coverage ${pct(cov.score)}${aim}`
      : "";
  renderTiles(snap, away);
  drawCoverage($("cv-sphere"), { poses: snap.poses || [], target, live: gravity });
  const g = Array.isArray(live.gravity) ? live.gravity : null;
  fill(
    $("gravity-vec"),
    h("span", { title: "measured gravity direction, body frame" }, "gravity"),
    ...["x", "y", "z"].map((a, i) => h("span", { class: a }, `${a} ${g ? num(g[i], 3) : "—"}`)),
    live.t_device !== undefined && live.t_device !== null ? h("span", {}, `t ${num(live.t_device, 5)} s`) : null,
    streamLine(snap.stats),
  );

  const msgs = state.messages.slice(-30).reverse();
  fill($("messages"), msgs.length ? msgs.map((m) => h("li", { class: m.kind }, m.text)) : h("li", {}, "Messages from the station appear here."));
  $("finish-button").disabled = snap.state !== "collecting";
}
