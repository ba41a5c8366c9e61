// Recent sessions of every patient.

import { get } from "../api.js";
import { fmtClock, fmtDateTime, h } from "../dom.js";
import { stateBadge } from "../ui.js";
import { sessionLink } from "./patient.js";

export async function render(main) {
  const [sessions, patients, protocols] = await Promise.all([get("/sessions?limit=100"), get("/patients"), get("/protocols")]);
  const codes = Object.fromEntries(patients.map((p) => [p.id, p.code]));
  const titles = Object.fromEntries(protocols.map((x) => [x.id, x.title]));
  main.append(
    h("div", { class: "page-head" }, h("h1", {}, "Sessions"),
      h("div", { class: "actions" }, h("a", { class: "btn btn-primary", href: "#/sessions/new", id: "new-session" }, "New session"))),
    h("div", { class: "card" }, sessions.length ? h("div", { class: "table-wrap" }, h("table", { class: "data", id: "sessions-table" },
      h("thead", {}, h("tr", {}, ["Session", "Patient", "Date", "Protocol", "State", "Clock", "Duration"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, sessions.map((s) => h("tr", {},
        h("td", {}, h("a", { href: sessionLink(s) }, `#${s.id}`)),
        h("td", {}, h("a", { href: `#/patients/${s.patient_id}` }, codes[s.patient_id] || `#${s.patient_id}`)),
        h("td", {}, fmtDateTime(s.started_at || s.created_at)),
        h("td", {}, titles[s.protocol] || s.protocol),
        h("td", {}, stateBadge(s.state)),
        h("td", {}, s.clock),
        h("td", {}, s.t_s ? fmtClock(s.t_s) : "–"))))))
      : h("p", { class: "empty" }, "No sessions yet.")));
}
