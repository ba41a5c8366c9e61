// The live WebSocket of one session, reconnecting after a network drop.
//
// Status: "connecting" -> "open" -> ("closed" -> "connecting" -> "open")* -> "stopped".  Backoff 0.25 s doubling to
// 4 s (with jitter).  The server sends a heartbeat every 5 s when no frame is due, so 12 s of silence means the
// connection is dead even if the browser has not noticed (a cable pulled out): it is closed and opened again.
// Close code 4401 (not allowed, or the credential ended: logout, password change, deactivation, display link
// expired; the server's reason says which) and 4404 (no such session) stop the retries.
//
// Authentication: with `token` (the patient display's display token) it is sent as `?token=`.  Without, the
// dashboard asks a single-use ticket (`POST /api/v1/ws-ticket`, valid 30 s) right before each connection and sends
// `?ticket=`: the login token never appears in a URL.
//
// Messages (docs/frontend.md, "Live messages"): `channels` first (the channel descriptors, once the run has
// started), then `frame`s and `heartbeat`s.

import { post } from "./api.js";

const SILENCE_MS = 12_000;

async function askTicket() {
  const out = await post("/ws-ticket", {}, { allow401: true });
  return out.ticket;
}

export class LiveSocket {
  constructor(sessionId, { token = null, ticket = askTicket, onFrame, onChannels, onStatus }) {
    this.sessionId = sessionId;
    this.token = token;
    this.askTicket = ticket;
    this.onFrame = onFrame;
    // the session's channel descriptors: the server's first message on every connection (and on a reconnection)
    this.onChannels = onChannels || (() => {});
    this.onStatus = onStatus || (() => {});
    this.ws = null;
    this.stopped = false;
    this.attempt = 0;
    this.opens = 0;
    this.lastMessageMs = 0;
    this.retryTimer = 0;
    this.watchTimer = setInterval(() => this._watch(), 1000);
  }

  url(ticket = null) {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let q = "";
    if (this.token) q = `?token=${encodeURIComponent(this.token)}`;
    else if (ticket) q = `?ticket=${encodeURIComponent(ticket)}`;
    return `${proto}//${location.host}/api/v1/ws/sessions/${this.sessionId}${q}`;
  }

  async connect() {
    if (this.stopped) return;
    this.onStatus("connecting", { attempt: this.attempt });
    let ticket = null;
    if (!this.token && this.askTicket) {
      try {
        ticket = await this.askTicket();
      } catch (err) {
        if (err && err.status === 401) {
          this.stopped = true;
          this.onStatus("unauthorized", { code: 4401, reason: "session ended" });
        } else this._retry();
        return;
      }
      if (this.stopped) return;
    }
    let ws;
    try {
      ws = new WebSocket(this.url(ticket));
    } catch (err) {
      this._retry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.opens += 1;
      this.lastMessageMs = Date.now();
      this.onStatus("open", { reconnected: this.opens > 1 });
    };
    ws.onmessage = (ev) => {
      this.lastMessageMs = Date.now();
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (msg.type === "frame") this.onFrame(msg);
      else if (msg.type === "channels") this.onChannels(msg.channels || []);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (ev.code === 4401 || ev.code === 4404) {
        this.stopped = true;
        this.onStatus(ev.code === 4401 ? "unauthorized" : "not_found", { code: ev.code, reason: ev.reason || "" });
        return;
      }
      if (this.stopped) return;
      this.onStatus("closed", { code: ev.code });
      this._retry();
    };
    ws.onerror = () => { /* onclose follows */ };
  }

  _retry() {
    if (this.stopped) return;
    this.attempt += 1;
    const base = Math.min(4000, 250 * 2 ** (this.attempt - 1));
    clearTimeout(this.retryTimer);
    this.retryTimer = setTimeout(() => this.connect(), base * (0.8 + 0.4 * Math.random()));
  }

  _watch() {
    if (this.ws && this.ws.readyState === WebSocket.OPEN && Date.now() - this.lastMessageMs > SILENCE_MS) {
      const ws = this.ws;
      this.ws = null;
      ws.onclose = null;
      try { ws.close(); } catch { /* already closing */ }
      this.onStatus("closed", { code: 0, silent: true });
      this._retry();
    }
  }

  get connected() {
    return Boolean(this.ws && this.ws.readyState === WebSocket.OPEN);
  }

  /** Stop for good (page left, session ended). */
  stop() {
    this.stopped = true;
    clearTimeout(this.retryTimer);
    clearInterval(this.watchTimer);
    if (this.ws) {
      const ws = this.ws;
      this.ws = null;
      try { ws.close(1000); } catch { /* closing */ }
    }
    this.onStatus("stopped", {});
  }
}
