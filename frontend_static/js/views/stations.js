// Stations: device mode and latch state; a clinician re-arms a station latched by a fault or an e-stop once the
// patient and the device are safe.

import { get, post } from "../api.js";
import { can } from "../auth.js";
import { h, replace, toast } from "../dom.js";
import { confirmDialog } from "../ui.js";

export async function render(main) {
  const body = h("tbody");
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Stations")),
    h("div", { class: "card" },
      h("p", { class: "muted" }, "After an emergency stop or a device fault a station stays latched: no session can start on it "
        + "until a clinician re-arms it."),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "stations-table" },
        h("thead", {}, h("tr", {}, ["Station", "Devices", "State", "Reason", ""].map((t) => h("th", { scope: "col" }, t)))), body))));

  async function load() {
    const rows = await get("/stations");
    replace(body, rows.map((s) => h("tr", { dataset: { station: s.name } },
      h("td", {}, h("strong", {}, s.name)), h("td", {}, s.mode === "sim" ? "simulated" : "real"),
      h("td", {}, h("span", { class: `badge ${s.latched ? "fail" : "pass"}` }, s.latched ? "latched" : "ready")),
      h("td", {}, s.latch_reason || "–"),
      h("td", {}, s.latched && can.rearm() ? h("button", { type: "button", class: "btn btn-primary", id: `rearm-${s.name}`,
        "aria-label": `Re-arm station ${s.name}`, onclick: () => rearm(s) }, "Re-arm…") : null))));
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
