// Write and verify: each parameter written and read back, the rollback made
// on failure, the verification on the device, then this serial's history.

import { $, fill, h, num, table } from "../dom.js";

/** Writes of the session: the snapshot's list, completed by live `write` events. */
function writesOf(state) {
  const snap = state.snap || {};
  const list = (snap.write && snap.write.writes) || [];
  const seen = new Set(list.map((w) => w.name));
  return [...list, ...state.writeEvents.filter((w) => !seen.has(w.name))];
}

/**
 * Parameters put back after a failed write: the snapshot's `write.rollback` (all a
 * reloaded page has), completed by live `rollback` events the snapshot did not have yet.
 */
function rollbacksOf(state) {
  const write = (state.snap && state.snap.write) || {};
  const list = Array.isArray(write.rollback) ? write.rollback : [];
  const seen = new Set(list.map((r) => r.name));
  return [...list, ...state.rollbackEvents.filter((r) => !seen.has(r.name))];
}

function rollbackItem(r) {
  const failed = r.ok === false;
  return h(
    "li",
    { class: failed ? "bad" : "ok", "data-rollback": r.name, title: r.message || null },
    failed ? `${r.name}: NOT restored to ${num(r.value, 6)}${r.message ? ` (${r.message})` : ""}` : `${r.name} = ${num(r.value, 6)}`,
  );
}

export function renderWrite(state) {
  const snap = state.snap || {};
  const verdict = $("write-verdict");
  const verify = snap.verify;
  const write = snap.write;
  const texts = {
    writing: ["Writing the parameters…", ""],
    verifying: ["Checking the device with its new calibration…", ""],
    done: !verify
      ? ["Done", "pass"] // e.g. a session known only from the records: claim no more
      : verify.unverified
        ? ["Written, not verified", "warn"]
        : verify.ok === false
          ? ["Written, but the check on the device failed", "fail"]
          : ["Done: calibration written and verified", "pass"],
    failed: ["Writing failed: see what happened above", "fail"],
  };
  const [text, cls] = texts[snap.state] || [snap.state || "", ""];
  verdict.textContent = text;
  verdict.className = `verdict ${cls}`;
  $("new-button").hidden = !["done", "failed", "cancelled"].includes(snap.state);

  const writes = writesOf(state);
  const okCount = writes.filter((w) => w.ok).length;
  // over every parameter of every IMU, not only those written so far
  const total = Math.max(Number((write && write.total) ?? state.writeTotal ?? 0) || 0, writes.length);
  const allOk = okCount === total && writes.every((w) => w.ok);
  fill(
    $("writes-table"),
    writes.length || total ? h("p", { class: allOk ? "pass-line" : snap.state === "writing" ? "" : "fail-line", id: "writes-count" }, `${okCount} of ${total} written and read back OK`) : null,
    writes.length
      ? table(
          ["parameter", "old", "new", "read back", ""],
          writes.map((w) => ({
            cells: [w.name, num(w.old, 6), num(w.new, 6), num(w.read_back, 6), { text: w.ok ? "OK" : "FAILED", class: w.ok ? "pass" : "fail" }],
            attrs: { "data-write": w.name },
          })),
        )
      : h("p", { class: "muted" }, snap.state === "writing" ? "Waiting for the first write…" : "No parameter was written."),
  );

  const rb = $("rollback-note");
  const rollbacks = rollbacksOf(state);
  if ((write && write.rolled_back) || rollbacks.length) {
    rb.hidden = false;
    const okCount = rollbacks.filter((r) => r.ok !== false).length;
    const failed = rollbacks.filter((r) => r.ok === false).map((r) => r.name);
    // rolled_back false at the end with every value back: saving them failed
    const unsure = failed.length > 0 || (snap.state === "failed" && write && write.rolled_back === false);
    const parts = [
      "Rollback: the station put the old values back",
      rollbacks.length ? ` on ${okCount} parameter${okCount === 1 ? "" : "s"}` : "",
      write && write.reason ? ` because ${write.reason}` : "",
      unsure ? "." : ". The device is as it was before this write.",
    ];
    if (failed.length) parts.push(` Could NOT restore: ${failed.join(", ")} — set them by hand or run the calibration again.`);
    else if (unsure) parts.push(" Keeping them on the device failed: check its parameters by hand.");
    fill(rb, h("p", {}, parts.join("")), rollbacks.length ? h("ul", { class: "rollback-list", "aria-label": "parameters put back" }, rollbacks.map(rollbackItem)) : null);
    rb.className = `rollback${unsure ? " bad" : ""}`;
  } else rb.hidden = true;

  const box = $("verify-box");
  if (verify) {
    const imus = Array.isArray(verify.imus) ? verify.imus : [];
    const reboot = verify.reboot;
    const devChecks = Array.isArray(verify.device_checks) ? verify.device_checks : [];
    fill(
      box,
      h(
        "p",
        { class: `big ${verify.unverified ? "warn-text" : verify.ok ? "ok" : "bad"}` },
        verify.unverified ? "Written, not verified" : verify.ok ? "Verified on the device" : "Verification failed",
      ),
      verify.unverified ? h("p", { class: "warn-line" }, verify.unverified) : null,
      verify.message && verify.message !== verify.unverified ? h("p", {}, verify.message) : null,
      reboot
        ? h("p", { class: reboot.ok ? "pass-line" : "fail-line", id: "verify-reboot" }, `Reboot: ${reboot.ok ? "came back" : "FAILED"}${reboot.wall_s !== undefined && reboot.wall_s !== null ? ` in ${num(reboot.wall_s, 2)} s` : ""}${reboot.message ? ` — ${reboot.message}` : ""}`)
        : null,
      imus.length > 1
        ? table(
            ["IMU", "|a| − g (m/s²)", "|ω| at rest (rad/s)", ""],
            imus.map((v) => [v.label || `IMU ${v.instance}`, num(v.accel_norm_error, 3), num(v.gyro_norm, 3), { text: v.ok === false ? "FAIL" : "OK", class: v.ok === false ? "fail" : "pass" }]),
          )
        : table(["measured", "value"], [
            ["|a| − g (m/s²)", num(verify.accel_norm_error, 3)],
            ["|ω| at rest (rad/s)", num(verify.gyro_norm, 3)],
          ]),
      devChecks.length
        ? [
            h("h2", {}, "The device's own checks"),
            table(
              ["check", "", ""],
              devChecks.map((c) => ({ cells: [c.name, c.message || "", { text: c.pass ? "PASS" : "FAIL", class: c.pass ? "pass" : "fail" }], attrs: { "data-device-check": c.name } })),
            ),
          ]
        : null,
    );
  } else {
    fill(box, h("p", { class: "muted" }, snap.state === "failed" ? "Not verified: nothing new is on the device." : "Waiting for the write to finish…"));
  }
}
