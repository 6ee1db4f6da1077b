// Warm-up and pose collection: the device now beside the pose to reach, the
// hold-still ring, the accepted poses on the sphere, plain messages.

import { COLORS } from "../canvas.js";
import { $, fill, h, num, pct } from "../dom.js";
import { drawDevice } from "../orientation.js";
import { drawCoverage, drawHold } from "../sphere.js";
import { angleDeg, unit } from "../vec.js";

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
  const live = snap.live || {};
  const st = $("warmup-still");
  st.textContent = live.still === undefined || live.still === null ? "" : live.still ? "The device is still." : "The device is moving: put it down and let go.";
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

  const promptEl = $("prompt-text");
  promptEl.textContent = prompt.text || (snap.state === "collecting" ? "Hold the device in any new orientation" : "—");
  promptEl.classList.toggle("long", promptEl.textContent.length > 70);
  $("poses-done").textContent = String(Math.max(Number(progress.poses_done) || 0, (snap.poses || []).length));
  $("poses-needed").textContent = String(progress.poses_needed ?? "?");

  const off = angleDeg(gravity, target);
  const near = off !== null && off < 10;
  drawDevice($("cv-now"), gravity, { label: "waiting for samples", glow: near ? COLORS.ok : null });
  drawDevice($("cv-target"), target, { label: "any new orientation", glow: COLORS.target });
  drawHold($("cv-hold"), progress.hold, still);
  // a refused pose is said where the operator looks while holding, not only in the list
  const rejection = snap.state === "collecting" ? state.rejection : null;
  const notice = $("pose-notice");
  notice.hidden = !rejection;
  if (rejection && notice.dataset.text !== rejection.title + rejection.text) {
    notice.dataset.text = rejection.title + rejection.text;
    fill(notice, h("strong", {}, rejection.title), h("span", {}, rejection.text));
  }

  $("angle-to-go").textContent = off === null ? "—" : `${Math.round(off)}°`;
  $("angle-to-go").className = `v ${near ? "still" : ""}`;
  $("accel-norm").textContent = live.accel_norm === undefined ? "—" : `${num(live.accel_norm, 4)} m/s²`;
  const st = $("still-state");
  st.textContent = live.still === undefined ? "—" : still ? "still" : "moving";
  st.className = `v ${live.still === undefined ? "" : still ? "still" : "moving"}`;

  const cov = snap.coverage;
  // the score needs as many distinct poses as the model has parameters (9) to mean anything
  const posesIn = (snap.poses || []).length;
  $("coverage-score").textContent =
    cov && cov.score !== undefined
      ? posesIn < 9
        ? `coverage: ${9 - posesIn} more poses before it can be scored`
        : `coverage ${pct(cov.score)}`
      : "";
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
