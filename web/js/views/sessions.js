// The sessions this station knows (GET /api/sessions): resume a live one after
// a reload, or look at a recent one again.

import { get } from "../api.js";
import { fill, h, table, when } from "../dom.js";

const LIVE = new Set(["connecting", "warmup", "collecting", "fitting", "review", "writing", "verifying"]);

/** Fill `el` with the live sessions first, then the most recent others. */
export async function loadSessions(el) {
  let list;
  try {
    list = await get("/api/sessions");
  } catch {
    fill(el, h("p", { class: "muted" }, "—"));
    return;
  }
  if (!Array.isArray(list) || !list.length) {
    fill(el, h("p", { class: "muted" }, "None yet."));
    return;
  }
  list.sort((a, b) => Number(LIVE.has(b.state)) - Number(LIVE.has(a.state)) || String(b.created_at || "").localeCompare(String(a.created_at || "")));
  const rows = list.slice(0, 6).map((s) => {
    const dev = s.device && typeof s.device === "object" ? s.device.unique_id || s.device.string : s.device;
    return {
      cells: [
        h("a", { href: `#session=${encodeURIComponent(s.id)}`, class: "open" }, s.serial || dev || s.id),
        { text: s.state, class: s.state === "done" ? "pass" : s.state === "failed" ? "fail" : "" },
        when(s.created_at),
      ],
      attrs: { "data-session": s.id },
    };
  });
  fill(el, table(["serial / device", "state", "started"], rows));
}
