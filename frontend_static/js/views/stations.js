// Stations: device mode, latch state and the session using it ("in use by #N (user)", with a link to its live
// page); a clinician re-arms a station latched by a fault or an e-stop once the patient and the device are safe.

import { get, post } from "../api.js";
import { can } from "../auth.js";
import { h, replace, toast } from "../dom.js";
import { runningSessions, startedBy } from "../running.js";
import { confirmDialog } from "../ui.js";

export async function render(main) {
  const body = h("tbody");
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Stations")),
    h("div", { class: "card" },
      h("p", { class: "muted" }, "After an emergency stop or a device fault a station stays latched: no session can start on it "
        + "until a clinician re-arms it."),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "stations-table" },
        h("thead", {}, h("tr", {}, ["Station", "Devices", "State", "Session", "Reason", ""].map((t) => h("th", { scope: "col" }, t)))), body))));

  async function load() {
    const [rows, running] = await Promise.all([get("/stations"), runningSessions().catch(() => [])]);
    const users = new Map(await Promise.all(running.filter((r) => r.station).map(async (r) =>
      [r.id, await startedBy(r.id).catch(() => null)])));
    replace(body, rows.map((s) => {
      // the API's own holder when it reports one (contract: state "in_use", session_id), else the running sessions
      const holder = running.find((r) => (s.session_id ? r.id === s.session_id : r.station === s.name)) || null;
      const inUse = Boolean(holder) || s.state === "in_use";
      const state = s.latched ? "latched" : inUse ? "in use" : "ready";
      const who = holder ? users.get(holder.id) : null;
      return h("tr", { dataset: { station: s.name, state: state.replace(" ", "_") } },
        h("td", {}, h("strong", {}, s.name)), h("td", {}, s.mode === "sim" ? "simulated" : "real"),
        h("td", {}, h("span", { class: `badge ${s.latched ? "fail" : inUse ? "state-paused" : "pass"}` }, state)),
        h("td", { id: `station-session-${s.name}` }, holder
          ? [`in use by `, h("a", { href: `#/sessions/${holder.id}/live` }, `#${holder.id}`), who ? ` (${who})` : "",
            holder.state === "paused" ? " · paused" : ""]
          : s.session_id ? `in use by #${s.session_id}` : "–"),
        h("td", {}, s.latch_reason || "–"),
        h("td", {}, s.latched && can.rearm() ? h("button", { type: "button", class: "btn btn-primary", id: `rearm-${s.name}`,
          "aria-label": `Re-arm station ${s.name}`, onclick: () => rearm(s) }, "Re-arm…") : null));
    }));
  }

  async function rearm(s) {
    const ok = await confirmDialog({ title: `Re-arm station ${s.name}?`, okLabel: "Re-arm", danger: false,
      text: `It was latched by: ${s.latch_reason}. Re-arm only when the patient is safe and the cause is understood.` });
    if (!ok) return;
    try {
      await post(`/stations/${encodeURIComponent(s.name)}/rearm`);
      toast(`Station ${s.name} re-armed.`);
    } catch (err) {
      toast(`Re-arm failed: ${err.message}`, 6000);
    }
    load();
  }
  await load();
}
