// Alarms of one session: priority colour and symbol (IEC 60601-1-8: high red, medium yellow, low cyan), newest
// first within a priority, acknowledgement per alarm.  An unacknowledged high alarm also shows a flashing banner.
//
// Alarms come from live frames (`alarms`, each frame carries those raised since the previous one) and, after a page
// load or a reconnection, from the session's events (kind "alarm"/"estop"), so none is missed during a drop.
// Acknowledgement is recorded on the server (POST /sessions/{id}/alarms/ack: an audited "alarm_ack" session event,
// seen by every screen through the events) and kept in this browser too (sessionStorage) for an instant redraw.

import { post } from "./api.js";
import { fmtClock, fmtDateTime, h, replace } from "./dom.js";
import { banner, unbanner } from "./ui.js";

const RANK = { high: 0, medium: 1, low: 2 };
const LABEL = { high: "HIGH", medium: "MEDIUM", low: "LOW" };

export class AlarmPanel {
  constructor(host, sessionId) {
    this.host = host;
    this.sessionId = sessionId;
    this.key = `rehabloop.acked.${sessionId}`;
    this.acked = new Set(JSON.parse(sessionStorage.getItem(this.key) || "[]"));
    this.alarms = new Map();
    this.list = h("ul", { class: "alarm-list", id: "alarm-list", "aria-label": "Alarms" });
    this.empty = h("p", { class: "empty", id: "alarms-empty" }, "No alarms.");
    replace(host, this.empty, this.list);
  }

  static id(a) {
    return `${a.code || a.kind || "alarm"}@${a.t_s === null || a.t_s === undefined ? a.at : Number(a.t_s).toFixed(3)}`;
  }

  add(alarm) {
    const level = RANK[alarm.level] === undefined ? "high" : alarm.level;
    const a = { ...alarm, level, id: AlarmPanel.id(alarm) };
    if (this.alarms.has(a.id)) return;
    this.alarms.set(a.id, a);
    this.render();
  }

  /** From GET /sessions/{id}/events */
  addEvents(events) {
    for (const e of events) {
      if (e.kind === "alarm") this.add({ t_s: e.t_s, at: e.at, level: e.data?.level || "high", code: e.data?.code || "alarm", message: e.message });
      else if (e.kind === "estop") this.add({ t_s: e.t_s, at: e.at, level: "high", code: "estop", message: `${e.message}${e.username ? ` (by ${e.username})` : ""}` });
    }
    for (const e of events) {
      if (e.kind === "alarm_ack" && e.data?.code) this.acked.add(AlarmPanel.id({ code: e.data.code, t_s: e.data.t_s, at: e.at }));
    }
    this.render();
  }

  ack(id) {
    this.acked.add(id);
    sessionStorage.setItem(this.key, JSON.stringify(Array.from(this.acked)));
    this.render();
    this.record(id);
  }

  ackAll() {
    const fresh = Array.from(this.alarms.keys()).filter((id) => !this.acked.has(id));
    for (const id of fresh) this.acked.add(id);
    sessionStorage.setItem(this.key, JSON.stringify(Array.from(this.acked)));
    this.render();
    for (const id of fresh) this.record(id);
  }

  /** Record the acknowledgement on the server (who and when); a failure leaves the local mark and says so. */
  record(id) {
    const a = this.alarms.get(id);
    if (!a) return;
    post(`/sessions/${this.sessionId}/alarms/ack`, { code: String(a.code || "alarm").slice(0, 64),
      t_s: typeof a.t_s === "number" ? a.t_s : null })
      .catch((err) => console.warn(`alarm acknowledgement not recorded: ${err.message}`));
  }

  get unacked() {
    return Array.from(this.alarms.values()).filter((a) => !this.acked.has(a.id));
  }

  render() {
    const all = Array.from(this.alarms.values()).sort((a, b) => {
      const ua = this.acked.has(a.id) ? 1 : 0;
      const ub = this.acked.has(b.id) ? 1 : 0;
      return ua - ub || RANK[a.level] - RANK[b.level] || (b.t_s ?? 0) - (a.t_s ?? 0);
    });
    this.empty.hidden = all.length > 0;
    replace(this.list, all.map((a) => {
      const acked = this.acked.has(a.id);
      return h("li", { class: `alarm alarm-${a.level} ${acked ? "acked" : "unacked"}`, dataset: { alarm: a.id, level: a.level } },
        h("span", { class: "lvl" }, LABEL[a.level]),
        h("span", { class: "msg" }, a.message, h("span", { class: "when" },
          `${a.t_s === null || a.t_s === undefined ? fmtDateTime(a.at, { seconds: true })
            : `session time ${a.t_s < 60 ? `${a.t_s.toFixed(1)} s` : fmtClock(a.t_s)}`}`
          + ` · ${a.code}${acked ? " · acknowledged" : ""}`)),
        acked ? h("span") : h("button", { type: "button", class: "btn btn-small", onclick: () => this.ack(a.id),
          "aria-label": `Acknowledge ${LABEL[a.level].toLowerCase()} alarm: ${a.message}` }, "Acknowledge"));
    }));
    const top = this.unacked.sort((a, b) => RANK[a.level] - RANK[b.level])[0];
    if (top && top.level !== "low") {
      banner("alarm", top.level === "high" ? "alarm-high" : "alarm-medium",
        `${LABEL[top.level]} ALARM: ${top.message}${this.unacked.length > 1 ? ` (+${this.unacked.length - 1} more)` : ""}`,
        { label: "Acknowledge", onclick: () => this.ack(top.id) });
    } else unbanner("alarm");
  }

  destroy() {
    unbanner("alarm");
  }
}
