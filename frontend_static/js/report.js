// The session report's outcome: what a clinician reads first (issue 18, found 4).  A protocol's `summary` hook
// gives the outcome (the paper's or thesis's table where there is one); the comparison with the previous visit
// uses the protocol's `trend` metrics (the same numbers the patient page tracks across visits); cardiopulmonary
// outcomes (VO2 peak, RER at peak) are computed from the recorded breaths where a session has them.

import { API, get } from "./api.js";
import { fmtDateTime, fmtNum, h } from "./dom.js";

/** A two-column table of outcome rows [[label, value-or-node, id?], ...]. */
export function outcomeRows(rows, id = "outcome-table") {
  return h("table", { class: "data kv outcome", id }, h("tbody", {}, rows.filter(Boolean).map(([k, v, rid]) =>
    h("tr", rid ? { dataset: { outcome: rid } } : {}, h("th", { scope: "row" }, k), h("td", {}, v)))));
}

/**
 * The "mode" of a session: sessions of one protocol that are not comparable are kept apart (an A-B-A visit
 * guided by the therapist, by the trainer, or both guides in one visit).
 */
export function sessionMode(session, hooks) {
  return hooks.mode ? hooks.mode(session) || "" : "";
}

/**
 * The previous comparable visit: the latest *completed* session of the same patient, protocol and mode that
 * started before this one.  Aborted or faulted sessions are not compared with (their numbers cover part of a run).
 */
export async function previousVisit(session, hooks) {
  const list = await get(`/sessions?patient_id=${session.patient_id}&protocol=${encodeURIComponent(session.protocol)}&state=completed&limit=50`);
  const mode = sessionMode(session, hooks);
  const when = (s) => s.started_at || s.created_at || "";
  const mine = when(session);
  const prev = list.filter((s) => s.id !== session.id && s.protocol === session.protocol && s.state === "completed"
    && sessionMode(s, hooks) === mode && (when(s) < mine || (when(s) === mine && s.id < session.id)))
    .sort((a, b) => (when(b) > when(a) ? 1 : when(b) < when(a) ? -1 : b.id - a.id));
  if (!prev.length) return null;
  const results = await get(`/sessions/${prev[0].id}/results`).catch(() => null);
  return results ? { session: prev[0], results } : null;
}

/** This visit against the previous one, metric by metric (the protocol's trend metrics). */
export function comparisonTable(now, prev, prevSession) {
  const byMetric = new Map(prev.map((m) => [m.metric, m]));
  const rows = now.filter((m) => byMetric.has(m.metric));
  if (!rows.length) return h("p", { class: "empty" }, "The previous visit has none of these outcomes.");
  const unit = (m) => (m.unit ? ` ${m.unit}` : "");
  return h("div", { class: "table-wrap" }, h("table", { class: "data", id: "previous-visit-table" },
    h("caption", { class: "sr-only" }, "This visit against the previous one"),
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Outcome"), h("th", { scope: "col", class: "num" }, "This visit"),
      h("th", { scope: "col", class: "num" }, `Previous: #${prevSession.id}, ${fmtDateTime(prevSession.started_at || prevSession.created_at)}`),
      h("th", { scope: "col", class: "num" }, "Change"))),
    h("tbody", {}, rows.map((m) => {
      const p = byMetric.get(m.metric);
      const d = m.value - p.value;
      return h("tr", { dataset: { metric: m.metric } }, h("th", { scope: "row" }, m.label),
        h("td", { class: "num" }, `${fmtNum(m.value, 1)}${unit(m)}`), h("td", { class: "num" }, `${fmtNum(p.value, 1)}${unit(p)}`),
        h("td", { class: "num" }, `${d > 0 ? "+" : d < 0 ? "−" : "±"}${fmtNum(Math.abs(d), 1)}${unit(m)}`));
    }))));
}

/**
 * VO2 peak and the RER at the peak from breath-by-breath VO2 and VCO2: the highest mean VO2 over any 20 s window
 * (time-based rolling average, as the 20 s averages of thesis ch. 5; ATS/ACCP 2003 recommend 20-30 s averages
 * for the peak), and VCO2/VO2 over that same window.  Returns null when the session has no breaths.
 */
export function vo2Peak(t, vo2, vco2, windowS = 20) {
  let best = null;
  let lo = 0;
  let s1 = 0;
  let s2 = 0;
  let n = 0;
  for (let hi = 0; hi < t.length; hi += 1) {
    if (!Number.isFinite(vo2[hi])) continue;
    s1 += vo2[hi];
    s2 += Number.isFinite(vco2[hi]) ? vco2[hi] : NaN;
    n += 1;
    while (t[hi] - t[lo] > windowS) {
      if (Number.isFinite(vo2[lo])) { s1 -= vo2[lo]; s2 -= Number.isFinite(vco2[lo]) ? vco2[lo] : NaN; n -= 1; }
      lo += 1;
    }
    if (t[hi] - t[0] >= windowS && n >= 3 && (best === null || s1 / n > best.vo2)) {
      best = { vo2: s1 / n, rer: Number.isFinite(s2) ? s2 / s1 : null, t_end_s: t[hi], n };
    }
  }
  return best;
}

/** The cardiopulmonary outcomes of a session with a breath stream (VO2 peak, RER at peak), or null. */
export async function cardiopulmonary(sessionId, channels) {
  const vo2 = channels.find((c) => c.stream === "breath" && c.name === "vo2_ml_min");
  const vco2 = channels.find((c) => c.stream === "breath" && c.name === "vco2_ml_min");
  if (!vo2) return null;
  const keys = [vo2, vco2].filter(Boolean).map((c) => `${c.stream}.${c.name}`);
  const res = await fetch(`${API}/sessions/${sessionId}/samples.csv?channels=${encodeURIComponent(keys.join(","))}`, { credentials: "same-origin" });
  if (!res.ok) return null;
  const lines = (await res.text()).trim().split(/\r?\n/).slice(1);
  const t = [];
  const a = [];
  const b = [];
  for (const line of lines) {
    const p = line.split(",");
    if (p[1] === undefined || p[1] === "") continue;
    t.push(Number(p[0]));
    a.push(Number(p[1]));
    b.push(p[2] === undefined || p[2] === "" ? NaN : Number(p[2]));
  }
  return vo2Peak(t, a, b);
}
