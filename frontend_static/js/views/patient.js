// A patient: record, session history, and trends across visits (asymmetry indices, work-rate tracking, VO2 models).

import { get } from "../api.js";
import { can } from "../auth.js";
import { staticChart } from "../charts.js";
import { fmtClock, fmtDateTime, fmtNum, h, parseDate } from "../dom.js";
import { protocolHooks, recordTable, renderTree } from "../protocols/index.js";
import { stateBadge } from "../ui.js";

const ENDED = new Set(["completed", "aborted", "faulted", "interrupted"]);
const TREND_SESSIONS = 30;

export function sessionLink(s) {
  return ENDED.has(s.state) ? `#/sessions/${s.id}/results` : `#/sessions/${s.id}/live`;
}

export async function render(main, params) {
  const [p, sessions, protocols] = await Promise.all([
    get(`/patients/${params.id}`), get(`/sessions?patient_id=${params.id}&limit=200`), get("/protocols")]);
  const titles = Object.fromEntries(protocols.map((x) => [x.id, x.title]));
  const rows = [
    ["Paretic side", p.paretic_side ? h("span", { class: `side-${p.paretic_side}` }, p.paretic_side) : "–"],
    ["Body mass", p.body_mass_kg === null ? "–" : `${fmtNum(p.body_mass_kg, 1)} kg`],
    ["Body-weight support", p.body_weight_support_pct === null ? "–" : `${fmtNum(p.body_weight_support_pct, 0)} %`],
    ["Maximal work rate", p.max_work_rate_w === null ? "–" : `${fmtNum(p.max_work_rate_w, 1)} W`],
    ["VO2 peak", p.vo2_peak_ml_min === null ? "–" : `${fmtNum(p.vo2_peak_ml_min, 0)} ml/min`],
    ["Rope force limit", p.rope_force_limit_lb === null ? "–" : `${fmtNum(p.rope_force_limit_lb, 1)} lb`],
    ["Notes", p.notes || "–"],
    ["Updated", fmtDateTime(p.updated_at)],
  ];
  const trendsHost = h("div", { id: "trends" }, h("p", { class: "muted" }, "Loading trends…"));
  main.append(
    h("div", { class: "page-head" }, h("h1", {}, `Patient ${p.code}`),
      h("div", { class: "actions" },
        h("a", { class: "btn btn-primary", href: `#/sessions/new?patient=${p.id}`, id: "new-session" }, "New session"),
        can.editPatients() ? h("a", { class: "btn", href: `#/patients/${p.id}/edit`, id: "edit-patient" }, "Edit") : null)),
    h("div", { class: "grid-2" },
      h("section", { class: "card", "aria-labelledby": "rec-h" }, h("h2", { id: "rec-h" }, "Record"),
        h("table", { class: "data kv" }, h("tbody", {}, rows.map(([k, v]) => h("tr", {}, h("th", { scope: "row" }, k), h("td", {}, v)))))),
      h("section", { class: "card", "aria-labelledby": "models-h" }, h("h2", { id: "models-h" }, "Identified models"),
        Object.keys(p.models || {}).length ? h("div", { class: "json-tree" }, renderTree(p.models))
          : h("p", { class: "empty" }, "No models stored yet (VO2 identification stores them here)."))),
    h("section", { class: "card", "aria-labelledby": "hist-h" }, h("h2", { id: "hist-h" }, "Session history"),
      sessions.length ? h("div", { class: "table-wrap" }, h("table", { class: "data", id: "history-table" },
        h("thead", {}, h("tr", {}, ["Session", "Date", "Protocol", "State", "Clock", "Duration"].map((t) => h("th", { scope: "col" }, t)))),
        h("tbody", {}, sessions.map((s) => h("tr", {},
          h("td", {}, h("a", { href: sessionLink(s) }, `#${s.id}`)),
          h("td", {}, fmtDateTime(s.started_at || s.created_at)),
          h("td", {}, titles[s.protocol] || s.protocol),
          h("td", {}, stateBadge(s.state)),
          h("td", {}, s.clock),
          h("td", {}, s.t_s ? fmtClock(s.t_s) : "–"))))))
        : h("p", { class: "empty" }, "No sessions yet.")),
    h("section", { class: "card", "aria-labelledby": "trend-h" }, h("h2", { id: "trend-h" }, "Trends across visits"), trendsHost));
  await renderTrends(trendsHost, sessions.filter((s) => ENDED.has(s.state)).slice(0, TREND_SESSIONS), titles);
}

async function renderTrends(host, ended, titles) {
  const byProtocol = new Map();
  const results = await Promise.all(ended.map((s) => get(`/sessions/${s.id}/results`).catch(() => null)));
  ended.forEach((s, i) => {
    const trend = protocolHooks(s.protocol).trend;
    if (!trend || !results[i]) return;
    const metrics = trend(results[i], s);
    if (!metrics.length) return;
    if (!byProtocol.has(s.protocol)) byProtocol.set(s.protocol, []);
    byProtocol.get(s.protocol).push({ session: s, when: parseDate(s.started_at || s.created_at), metrics });
  });
  host.replaceChildren();
  if (!byProtocol.size) {
    host.append(h("p", { class: "empty" }, "No finished sessions with tracked results yet."));
    return;
  }
  for (const [protocol, visits] of byProtocol) {
    visits.sort((a, b) => a.when - b.when);
    const names = [];
    const meta = {};
    for (const v of visits) for (const m of v.metrics) if (!meta[m.metric]) { meta[m.metric] = m; names.push(m.metric); }
    const rows = visits.map((v) => {
      const r = { session: `#${v.session.id}`, date: fmtDateTime(v.session.started_at || v.session.created_at) };
      for (const n of names) {
        const m = v.metrics.find((x) => x.metric === n);
        r[`${meta[n].label}${meta[n].unit ? ` (${meta[n].unit})` : ""}`] = m ? Number(fmtNum(m.value, 2)) : null;
      }
      return r;
    });
    const chartHost = h("div", { class: "trend-chart" });
    host.append(h("h3", {}, titles[protocol] || protocol), recordTable(rows, { caption: `Trends of ${protocol}` }), chartHost);
    if (visits.length >= 2) {
      const units = new Set(names.map((n) => meta[n].unit));
      staticChart(chartHost, { x: visits.map((v) => v.when.getTime() / 1000), time: true, xLabel: "visit",
        yLabel: units.size === 1 ? Array.from(units)[0] : "", points: true,
        columns: names.map((n) => ({ label: meta[n].label, name: meta[n].label,
          values: visits.map((v) => v.metrics.find((x) => x.metric === n)?.value ?? null) })) });
    }
  }
}
