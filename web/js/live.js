// Live updates of one session: server-sent events on /api/sessions/{id}/events,
// with a polling fallback on GET /api/sessions/{id} (docs/contracts.md section 6).
//
// Events are GET and need no token. While the event stream works, a slow poll
// still refreshes the whole snapshot now and then, so an event dropped by the
// station (slow clients drop oldest) never leaves the page wrong for long.

import { get } from "./api.js";

export const EVENT_TYPES = [
  "snapshot", "state", "prompt", "progress", "live", "warmup_restart", "pose_accepted",
  "pose_rejected", "review", "write", "rollback", "verify", "error",
  // a lost device waited for; no pose or warm-up for a while (issues 10, 11)
  "reconnecting", "reconnected", "reconnect_refused", "stuck", "warmup_stuck",
];

const TERMINAL = new Set(["done", "failed", "cancelled"]);
const FAST_POLL_MS = 500;
const SLOW_POLL_MS = 3000;
const SSE_RETRY_MS = 8000;

export class LiveSession {
  /**
   * @param {string} id session id
   * @param {{onEvent: (type: string, data: object) => void,
   *          onSnapshot: (snap: object) => void,
   *          onLink: (mode: "live"|"polling"|"offline"|"ended") => void,
   *          onPollError?: (err: Error) => void}} handlers
   */
  constructor(id, handlers) {
    this.id = id;
    this.h = handlers;
    this.source = null;
    this.pollTimer = null;
    this.retryTimer = null;
    this.mode = "offline";
    this.closed = false;
    this.lastState = null;
    this.failures = 0;
    this.polling = false; // a snapshot request is on its way
  }

  start() {
    this.openStream();
    this.schedulePoll(0);
  }

  stop() {
    this.closed = true;
    if (this.source) this.source.close();
    this.source = null;
    clearTimeout(this.pollTimer);
    clearTimeout(this.retryTimer);
  }

  setMode(mode) {
    if (mode !== this.mode) {
      this.mode = mode;
      this.h.onLink(mode);
    }
  }

  openStream() {
    if (this.closed || typeof EventSource === "undefined") {
      this.setMode("polling");
      return;
    }
    const src = new EventSource(`/api/sessions/${encodeURIComponent(this.id)}/events`);
    this.source = src;
    const deliver = (type) => (ev) => {
      // EventSource fires its own data-less "error" on a broken connection: that
      // is not the station's `error` event (it would invent an error with no text)
      if (typeof ev.data !== "string" || !ev.data) return;
      let data = {};
      try {
        data = JSON.parse(ev.data);
      } catch {
        return; // not ours to show
      }
      this.failures = 0;
      this.setMode("live");
      if (type === "state" && data.to) this.lastState = data.to;
      if (type === "snapshot" && data.state) this.lastState = data.state;
      this.h.onEvent(type, data);
    };
    for (const type of EVENT_TYPES) src.addEventListener(type, deliver(type));
    src.onmessage = (ev) => {
      // an unnamed event: take its type from the data
      try {
        const data = JSON.parse(ev.data);
        if (data && data.type) deliver(data.type)(ev);
      } catch {
        /* ignore */
      }
    };
    src.onopen = () => this.setMode("live");
    src.onerror = () => {
      if (TERMINAL.has(this.lastState)) {
        // the station ends the stream of a finished session: fetch the last word once
        src.close();
        this.source = null;
        this.schedulePoll(0);
        return;
      }
      this.failures += 1;
      // until the stream is back, the snapshot poll keeps the page current
      this.setMode("polling");
      this.schedulePoll(0);
      if (src.readyState === EventSource.CLOSED || this.failures >= 3) {
        // the stream is gone (or the server ended it): poll, and try the stream again later
        src.close();
        this.source = null;
        this.setMode("polling");
        this.schedulePoll(0);
        if (!TERMINAL.has(this.lastState)) {
          clearTimeout(this.retryTimer);
          this.retryTimer = setTimeout(() => this.openStream(), SSE_RETRY_MS);
        }
      }
    };
  }

  schedulePoll(delay) {
    clearTimeout(this.pollTimer);
    if (this.closed) return;
    this.pollTimer = setTimeout(() => this.poll(), delay);
  }

  async poll() {
    if (this.closed) return;
    if (this.polling) {
      this.schedulePoll(100); // one request at a time: answers then come in order
      return;
    }
    this.polling = true;
    try {
      const snap = await get(`/api/sessions/${encodeURIComponent(this.id)}`);
      if (this.closed) return;
      this.lastState = snap.state;
      this.h.onSnapshot(snap);
      if (TERMINAL.has(snap.state)) {
        // nothing more will happen: stop the stream too
        if (this.source) this.source.close();
        this.source = null;
        clearTimeout(this.retryTimer);
        this.setMode("ended");
        return;
      }
    } catch (err) {
      if (this.h.onPollError) this.h.onPollError(err);
      this.setMode("offline"); // an event arriving puts it back to live
    } finally {
      this.polling = false;
    }
    this.schedulePoll(this.mode === "live" ? SLOW_POLL_MS : FAST_POLL_MS);
  }

  /** Ask for a fresh snapshot soon (after a state change, a button press). */
  refresh() {
    this.schedulePoll(50);
  }
}
