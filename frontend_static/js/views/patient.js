// A patient: record, session history, and trends across visits (asymmetry indices, work-rate tracking, VO2 models),
// compared like with like: per protocol and mode, completed sessions plotted, one unit per chart, dates on the axis.

import { get } from "../api.js";
import { can } from "../auth.js";
import { staticChart } from "../charts.js";
import { fmtClock, fmtDateTime, fmtNum, h, parseDate } from "../dom.js";
import { protocolHooks, renderTree } from "../protocols/index.js";
import { sessionMode } from "../report.js";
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
        Object.keys(p.models || {}).length ? modelList(p.models)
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

/**
 * The models stored on the record, one line each (which protocol stored it, when); their coefficients are folded
 * away (a passive force model holds hundreds of numbers), built only when opened.
 */
function modelList(models) {
  return h("ul", { class: "model-list", id: "model-list" }, Object.entries(models).map(([name, m]) => {
    const cur = m && typeof m === "object" && m.current ? m.current : m;
    const what = [cur?.protocol, cur?.session_id ? `session #${cur.session_id}` : null, cur?.stored_at ? fmtDateTime(cur.stored_at) : null]
      .filter(Boolean).join(" · ");
    const body = h("div", { class: "json-tree" });
    const det = h("details", { dataset: { model: name } }, h("summary", {}, `${name.replace(/_/g, " ")}${what ? ` (${what})` : ""}`), body);
    det.addEventListener("toggle", () => { if (det.open && !body.childNodes.length) body.append(renderTree(m)); });
    return h("li", {}, det);
  }));
}

/** A trend group's title: the protocol, and its mode where sessions of one protocol are not comparable. */
const MODE_TEXT = { therapist: "B guided by the therapist", trainer: "B guided by the NDT trainer",
  both: "both guides in one visit" };

/** Date labels of the visits on a trend's x axis (with the time when two visits fall on one day). */
export function visitTickLabels(times) {
  const day = (t) => new Date(t * 1000).toLocaleDateString(undefined, { day: "2-digit", month: "short", year: "numeric" });
  const days = times.map(day);
  const repeated = new Set(days.filter((d, i) => days.indexOf(d) !== i));
  return times.map((t, i) => (repeated.has(days[i])
    ? `${days[i]} ${new Date(t * 1000).toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit" })}` : days[i]));
}

/**
 * Trends across visits (issue 18, found 8): one group per protocol and mode (an A-B-A guided by the therapist is
 * not compared with one guided by the trainer); completed sessions are plotted, others are listed and marked "not
 * completed" (their numbers cover part of a run); one chart per unit; the x axis is the visits' dates.
 */
async function renderTrends(host, ended, titles) {
  const groups = new Map();
  const results = await Promise.all(ended.map((s) => get(`/sessions/${s.id}/results`).catch(() => null)));
  ended.forEach((s, i) => {
    const hooks = protocolHooks(s.protocol);
    if (!hooks.trend) return;
    // a session that did not complete is listed (marked) even without numbers: the visit happened
    const metrics = results[i] ? hooks.trend(results[i], s) : [];
    if (!metrics.length && s.state === "completed") return;
    const mode = sessionMode(s, hooks);
    const key = `${s.protocol}|${mode}`;
    if (!groups.has(key)) groups.set(key, { protocol: s.protocol, mode, visits: [] });
    groups.get(key).visits.push({ session: s, when: parseDate(s.started_at || s.created_at), metrics, completed: s.state === "completed" });
  });
  host.replaceChildren();
  window.__rehabloop.trendCharts = [];
  if (!groups.size) {
    host.append(h("p", { class: "empty" }, "No finished sessions with tracked results yet."));
    return;
  }
  for (const { protocol, mode, visits } of groups.values()) {
    visits.sort((a, b) => a.when - b.when);
    const names = [];
    const meta = {};
    for (const v of visits) for (const m of v.metrics) if (!meta[m.metric]) { meta[m.metric] = m; names.push(m.metric); }
    const title = `${titles[protocol] || protocol}${mode ? ` · ${MODE_TEXT[mode] || mode}` : ""}`;
    const section = h("section", { class: "trend-group", dataset: { protocol, mode } }, h("h3", {}, title));
    host.append(section);
    const rows = h("tbody", {}, visits.map((v) => h("tr", { class: v.completed ? "" : "not-completed", dataset: { session: String(v.session.id) } },
      h("td", {}, h("a", { href: `#/sessions/${v.session.id}/results` }, `#${v.session.id}`)),
      h("td", {}, fmtDateTime(v.session.started_at || v.session.created_at)),
      h("td", {}, v.completed ? "completed" : h("span", { class: "badge state-aborted" }, `not completed: ${v.session.state}`)),
      names.map((n) => {
        const m = v.metrics.find((x) => x.metric === n);
        return h("td", { class: "num" }, m ? fmtNum(m.value, 2) : "–");
      }))));
    section.append(h("div", { class: "table-wrap" }, h("table", { class: "data trend-table" },
      h("caption", { class: "sr-only" }, `Trends of ${title}`),
      h("thead", {}, h("tr", {}, ["Session", "Date", "Completed"].map((t) => h("th", { scope: "col" }, t)),
        names.map((n) => h("th", { scope: "col", class: "num" }, `${meta[n].label}${meta[n].unit ? ` (${meta[n].unit})` : ""}`)))),
      rows)));
    const done = visits.filter((v) => v.completed);
    if (done.length < 2) {
      section.append(h("p", { class: "muted" }, done.length ? "One completed visit: a trend needs two." : "No completed visit yet."));
      continue;
    }
    if (done.length < visits.length) section.append(h("p", { class: "muted" }, "The plots show completed sessions only."));
    const xs = done.map((v) => v.when.getTime() / 1000);
    const labels = visitTickLabels(xs);
    const byUnit = new Map();
    for (const n of names) {
      const u = meta[n].unit || "";
      if (!byUnit.has(u)) byUnit.set(u, []);
      byUnit.get(u).push(n);
    }
    for (const [unit, ns] of byUnit) {
      const chartHost = h("div", { class: "trend-chart", dataset: { unit } });
      section.append(h("h4", {}, `${ns.map((n) => meta[n].label).join(", ")}${unit ? ` (${unit})` : ""}`), chartHost);
      const xTicks = xs.length <= 8
        ? { splits: () => xs, values: (u, splits) => splits.map((t) => labels[xs.indexOf(t)] ?? "") }
        : { values: (u, splits) => visitTickLabels(splits) };
      const plot = staticChart(chartHost, { x: xs, xLabel: "visit date", yLabel: unit, points: true, xTicks, xPad: 0.08,
        columns: ns.map((n) => ({ label: meta[n].label, name: meta[n].label,
          values: done.map((v) => v.metrics.find((x) => x.metric === n)?.value ?? null) })) });
      window.__rehabloop.trendCharts.push({ protocol, mode, unit, labels: ns.map((n) => meta[n].label),
        sessions: done.map((v) => v.session.id), ticks: labels, plot });
    }
  }
}
