// Results of an ended session, laid out as the printable session report (css/print.css).  Page 1 is what a
// clinician reads: patient, date, protocol, who ran it, the outcome (the protocol's summary: the paper's or
// thesis's table where there is one) with the comparison with the previous visit, the protocol's purpose-built
// plots and its key recorded signals.  Page 2 onwards is the detail: settings used, loop timing, the event log;
// every result value stays on screen in a collapsed section (not printed).  CSV export of chosen channels.

import { API, get, post } from "../api.js";
import { ChannelBook, labelOf } from "../descriptors.js";
import { keyUnit } from "../units.js";
import { staticChart } from "../charts.js";
import { fmtClock, fmtDateTime, fmtNum, h, replace } from "../dom.js";
import { keyLabel, protocolHooks, renderTree, valueText } from "../protocols/index.js";
import { stateBadge } from "../ui.js";
import { cardiopulmonary, comparisonTable, outcomeRows, previousVisit } from "../report.js";

const MAX_PLOT_POINTS = 20_000;

/** The ventilatory threshold's outcome text from the results' block (issue 18, V-slope): VO2, % of this test's
 * peak, work rate and time, method and confidence; or why it was not determined. */
export function ventilatoryThresholdText(vt) {
  if (!vt) return "not determined: needs an incremental test (IET) with breath-by-breath gas exchange";
  if (vt.vo2_ml_min === null || vt.vo2_ml_min === undefined) return `not determined: ${vt.reason || "no breakpoint"}`;
  const parts = [`${fmtNum(vt.vo2_ml_min, 0)} ml/min`];
  if (vt.vo2_pct_peak !== null && vt.vo2_pct_peak !== undefined) parts.push(`${fmtNum(vt.vo2_pct_peak, 0)} % of this test's VO2 peak`);
  if (vt.work_rate_w !== null && vt.work_rate_w !== undefined) parts.push(`at ${fmtNum(vt.work_rate_w, 0)} W`);
  if (vt.t_into_phase_s !== null && vt.t_into_phase_s !== undefined) parts.push(`${fmtClock(vt.t_into_phase_s)} into the ramp`);
  return `${parts.join(", ")} · ${vt.method} · confidence ${vt.confidence}${vt.reason ? ` (${vt.reason})` : ""}`;
}

/**
 * samples.csv -> columns.  Channels of different streams have their own time stamps, so a row holds only some of
 * them: an empty cell becomes `undefined`, which uPlot joins over (it is "no sample of this stream now"), while
 * `null` breaks the line (see breakGaps).
 */
export function parseCsv(text) {
  const lines = text.trim().split(/\r?\n/);
  const header = lines[0].split(",");
  const cols = header.map(() => []);
  for (let i = 1; i < lines.length; i += 1) {
    const parts = lines[i].split(",");
    for (let j = 0; j < header.length; j += 1) {
      const v = parts[j];
      cols[j].push(v === undefined || v === "" ? undefined : Number(v));
    }
  }
  return { header, cols };
}

/**
 * Where a channel has no sample for much longer than its usual spacing (paused protocol, dropout), insert a row
 * with `null` for it, so that the line is broken there instead of drawn straight across.
 */
export function breakGaps(x, ys) {
  const thr = ys.map((y) => {
    const d = [];
    let last = null;
    for (let i = 0; i < x.length && d.length < 2000; i += 1) {
      if (y[i] === undefined || y[i] === null) continue;
      if (last !== null) d.push(x[i] - x[last]);
      last = i;
    }
    d.sort((a, b) => a - b);
    return d.length ? Math.max(0.25, 4 * d[Math.floor(d.length / 2)]) : Infinity;
  });
  const lastT = ys.map(() => null);
  const ox = [];
  const oy = ys.map(() => []);
  for (let i = 0; i < x.length; i += 1) {
    const brk = ys.map((y, s) => y[i] !== undefined && y[i] !== null && lastT[s] !== null && x[i] - lastT[s] > thr[s]);
    if (brk.some(Boolean) && ox.length) {
      ox.push((ox[ox.length - 1] + x[i]) / 2);
      ys.forEach((_, s) => oy[s].push(brk[s] ? null : undefined));
    }
    ox.push(x[i]);
    ys.forEach((y, s) => {
      oy[s].push(y[i]);
      if (y[i] !== undefined && y[i] !== null) lastT[s] = x[i];
    });
  }
  return { x: ox, ys: oy };
}

/** How well a real-time session kept its control deadlines (results.loop_timing, written by the runner). */
function loopTimingCard(lt) {
  const row = (label, value, id) => h("tr", {}, h("th", { scope: "row" }, label), h("td", { class: "num", id }, value));
  const ok = lt.missed_deadlines === 0;
  return h("section", { class: "card", "aria-labelledby": "timing-h", id: "loop-timing" },
    h("h2", { id: "timing-h" }, "Control-loop timing"),
    h("p", { class: ok ? "muted" : "hint" }, ok
      ? "Every control tick ran on time."
      : `${lt.missed_deadlines} of ${lt.ticks} ticks ran more than one period late (${lt.stalls} stalls). ` +
        "The loop caught up after each; samples keep their own time stamps. Check the events for long stalls."),
    h("table", { class: "data kv" }, h("tbody", {},
      row("Control period", `${lt.period_ms} ms`),
      row("Ticks", String(lt.ticks)),
      row("Lateness p50 / p99", `${lt.lateness_p50_ms} / ${lt.lateness_p99_ms} ms`),
      row("Longest lateness", `${lt.lateness_max_ms} ms`, "timing-max"),
      row("Missed deadlines", String(lt.missed_deadlines), "timing-missed"),
      row("Stalls", String(lt.stalls)))));
}

export async function render(main, params) {
  const id = Number(params.id);
  const session = await get(`/sessions/${id}`);
  let results;
  try {
    results = await get(`/sessions/${id}/results`);
  } catch (err) {
    if (err.status !== 409) throw err;
    main.append(h("h1", {}, `Session #${id}`), h("p", { class: "form-error", role: "alert", id: "results-not-ready" },
      `Results are ready when the session has ended (it is ${session.state}). `,
      h("a", { href: `#/sessions/${id}/live` }, "Go to the live session")));
    return;
  }
  const [patient, protocols, events, channels] = await Promise.all([
    get(`/patients/${session.patient_id}`), get("/protocols"), get(`/sessions/${id}/events`), get(`/sessions/${id}/channels`)]);
  const protocol = protocols.find((p) => p.id === session.protocol) || { title: session.protocol, params_schema: {} };
  const hooks = protocolHooks(session.protocol);
  const ctx = { session, protocol, patient, channels };
  const created = events.find((e) => e.kind === "command" && e.message === "created");
  const started = events.find((e) => e.kind === "command" && e.message === "start");
  const runBy = [...new Set([created?.username, started?.username].filter(Boolean))].join(", ") || "–";
  const props = protocol.params_schema?.properties || {};

  const settingsRows = Object.entries(session.params || {}).map(([k, v]) => {
    const unit = keyUnit(k);
    const desc = props[k]?.description?.replace(/\s*\([^()]*\)\s*$/, "");
    return h("tr", {}, h("th", { scope: "row" }, desc ? `${desc[0].toUpperCase()}${desc.slice(1)}` : keyLabel(k)),
      h("td", { class: "mono" }, k), h("td", { class: "num" }, `${valueText(v)}${unit ? ` ${unit}` : ""}`));
  });

  // ---------------------------------------------------------------- page 1: who, when, what came out of it
  main.append(
    h("div", { class: "print-only" }, h("p", { class: "muted" }, `RehabLoop session report · printed ${new Date().toLocaleString()}`)),
    h("div", { class: "page-head" },
      h("h1", { id: "report-title" }, `Session report #${id}: ${protocol.title}`),
      h("div", { class: "actions no-print" },
        h("button", { type: "button", class: "btn", id: "print-report", onclick: () => window.print() }, "Print report"),
        h("a", { class: "btn", href: `#/sessions/${id}/live` }, "Live view"),
        exportMenu(id, channels))),
    h("section", { class: "card", "aria-label": "Session" }, h("div", { class: "report-head", id: "report-head" },
      h("div", {}, h("span", { class: "lbl" }, "Patient code"), h("strong", { id: "report-patient" }, patient.code)),
      h("div", {}, h("span", { class: "lbl" }, "Date"), h("strong", { id: "report-date" }, fmtDateTime(session.started_at || session.created_at))),
      h("div", {}, h("span", { class: "lbl" }, "Protocol"), h("strong", {}, protocol.title)),
      h("div", {}, h("span", { class: "lbl" }, "State"), stateBadge(session.state), session.reason ? h("div", { class: "hint" }, session.reason) : null),
      h("div", {}, h("span", { class: "lbl" }, "Run by"), h("strong", { id: "report-user" }, runBy)),
      h("div", {}, h("span", { class: "lbl" }, "Duration"), h("strong", { id: "report-duration" }, fmtClock(session.t_s)),
        h("div", { class: "hint", id: "report-duration-note" })),
      h("div", {}, h("span", { class: "lbl" }, "Clock"), h("strong", {}, session.clock === "fast" ? "fast simulation" : "real time")),
      h("div", {}, h("span", { class: "lbl" }, "Devices"), h("strong", {}, session.preset ? `simulated: ${session.preset}` : "real")),
      h("div", {}, h("span", { class: "lbl" }, "Seed"), h("strong", {}, String(session.seed))))));

  // the outcome: the protocol's summary (its paper's or thesis's table), else its tracked numbers
  const outcomeHost = h("div", { id: "outcome-body" });
  const compareHost = h("div", { id: "previous-visit" });
  main.append(h("section", { class: "card summary-card", "aria-labelledby": "outcome-h", id: "outcome" },
    h("h2", { id: "outcome-h" }, "Outcome"),
    session.state !== "completed" ? h("p", { class: "hint", id: "outcome-partial" },
      `The session did not complete (${session.state}${session.reason ? `: ${session.reason}` : ""}): these numbers cover only the part that ran.`) : null,
    results.error ? h("p", { class: "form-error" }, results.error) : null,
    outcomeHost, h("h3", {}, "Compared with the previous visit"), compareHost));
  const metrics = hooks.trend ? hooks.trend(results, session) : [];
  const summarised = !session.started_at ? outcomeHost.appendChild(h("p", { class: "empty", id: "never-started" },
    "The session was ended before it started: nothing was recorded.")) && true
    : hooks.summary ? hooks.summary(outcomeHost, results, ctx) : false;
  if (!summarised) {
    if (metrics.length) outcomeHost.append(outcomeRows(metrics.map((m) => [m.label, `${fmtNum(m.value, 2)}${m.unit ? ` ${m.unit}` : ""}`, m.metric])));
    else outcomeHost.append(h("p", { class: "empty" }, "This protocol has no summary yet: see the result values below."));
  }
  if (hooks.cardiopulmonary || results.ventilatory_threshold) {
    cardiopulmonary(id, channels).then((cp) => {
      const host = h("div", { id: "cardiopulmonary" });
      outcomeHost.append(host);
      if (!cp) return host.append(h("p", { class: "muted" }, "No breath-by-breath data: no VO2 peak."));
      host.append(h("h3", {}, "Cardiopulmonary"), outcomeRows([
        ["VO2 peak (highest 20 s mean)", `${fmtNum(cp.vo2, 0)} ml/min${patient.body_mass_kg ? ` (${fmtNum(cp.vo2 / patient.body_mass_kg, 1)} ml/kg/min)` : ""}`, "vo2_peak"],
        ["RER at the peak (VCO2/VO2)", cp.rer === null ? "–" : fmtNum(cp.rer, 2), "rer_peak"],
        ["Ventilatory threshold", ventilatoryThresholdText(results.ventilatory_threshold), "vt"],
      ], "cardiopulmonary-table"));
      return null;
    }).catch(() => {});
  }
  if (!metrics.length) compareHost.append(h("p", { class: "muted" }, "No tracked outcomes to compare."));
  else {
    compareHost.append(h("p", { class: "muted" }, "Looking for the previous visit…"));
    const done = previousVisit(session, hooks).then((prev) => {
      compareHost.replaceChildren(prev
        ? comparisonTable(metrics, hooks.trend(prev.results, prev.session), prev.session)
        : h("p", { class: "empty", id: "no-previous-visit" }, "No earlier completed visit of this protocol to compare with."));
    }).catch((e) => replace(compareHost, h("p", { class: "form-error" }, String(e.message || e))));
    window.__rehabloop.previousVisit = done;
  }

  // key results: the protocol's purpose-built tables and plots, then the key signals
  const resultsHost = h("div", { id: "protocol-results" });
  const keySection = h("section", { class: "card", "aria-labelledby": "results-h", id: "key-results" },
    h("h2", { id: "results-h" }, "Results"), resultsHost);
  main.append(keySection);
  if (hooks.results) hooks.results(resultsHost, results, ctx);
  if (!resultsHost.childNodes.length) keySection.hidden = true;

  // ---------------------------------------------------------------- recorded signals + CSV
  const keys = channels.map((c) => `${c.stream}.${c.name}`);
  const book = new ChannelBook(channels);
  const preferred = new Set(hooks.defaultChannels ? hooks.defaultChannels(channels) : keys.slice(0, 4));
  const picker = h("fieldset", { class: "channel-picker no-print", id: "channel-picker" }, h("legend", { class: "sr-only" }, "Channels"),
    channels.map((c) => {
      const key = `${c.stream}.${c.name}`;
      const cid = `ch-${key.replace(/[^A-Za-z0-9_-]/g, "_")}`;
      return h("label", { class: "check-row", for: cid }, h("input", { type: "checkbox", id: cid, value: key, checked: preferred.has(key) }),
        `${c.stream}.${c.name}`);
    }));
  const chosen = () => Array.from(picker.querySelectorAll("input:checked")).map((i) => i.value);
  const csvLink = h("a", { class: "btn btn-primary", id: "csv-export", download: `session-${id}.csv` }, "Download CSV");
  const plotBtn = h("button", { type: "button", class: "btn", id: "plot-channels" }, "Plot selected");
  const plotHost = h("div", { class: "chart-host", id: "recorded-plot" });
  const updateLink = () => {
    const sel = chosen();
    csvLink.href = `${API}/sessions/${id}/samples.csv${sel.length ? `?channels=${encodeURIComponent(sel.join(","))}` : ""}`;
    csvLink.textContent = sel.length ? `Download CSV (${sel.length} channel${sel.length === 1 ? "" : "s"})` : "Download CSV (all channels)";
  };
  picker.addEventListener("change", updateLink);
  updateLink();

  async function plot() {
    const sel = chosen();
    if (!sel.length) return replace(plotHost, h("p", { class: "empty" }, "Choose channels to plot."));
    replace(plotHost, h("p", { class: "muted" }, "Loading…"));
    const res = await fetch(`${API}/sessions/${id}/samples.csv?channels=${encodeURIComponent(sel.join(","))}`, { credentials: "same-origin" });
    if (!res.ok) return replace(plotHost, h("p", { class: "form-error" }, `Could not load the samples (HTTP ${res.status}).`));
    const { header, cols } = parseCsv(await res.text());
    let { x, ys } = breakGaps(cols[0], cols.slice(1));
    if (x.length > MAX_PLOT_POINTS) { // decimate for the screen; the CSV keeps every sample
      const step = Math.ceil(x.length / MAX_PLOT_POINTS);
      const pick = (a) => a.filter((_, i) => i % step === 0);
      x = pick(x);
      ys = ys.map(pick);
    }
    plotHost.replaceChildren();
    // the recorded channels' units come with them (GET /sessions/{id}/channels), not from their names
    const descs = header.slice(1).map((k) => book.get(k));
    const units = new Set(descs.map((d) => d.unit));
    const marks = events.filter((e) => e.kind === "note" && typeof e.t_s === "number").map((e) => ({ t: e.t_s, label: e.message }));
    plotHost.dataset.marks = String(marks.length);
    window.__rehabloop.resultsPlot = staticChart(plotHost, { x, marks, xLabel: "session time (s)", yLabel: units.size === 1 ? Array.from(units)[0] : "",
      columns: descs.map((d, i) => ({ label: `${d.stream} · ${labelOf(d)}`, channel: d, values: ys[i] })) });
    plotHost.dataset.points = String(x.length);
    // an interrupted session's clock is the last one stored, which can lag its data (found 15: 0:02 for 11 s)
    const lastT = x.length ? x[x.length - 1] : null;
    if (typeof lastT === "number" && lastT > (session.t_s || 0) + 1) {
      main.querySelector("#report-duration").textContent = fmtClock(lastT);
      main.querySelector("#report-duration-note").textContent = `from the recorded data; the session's clock was last stored at ${fmtClock(session.t_s || 0)}`;
    }
  }
  plotBtn.addEventListener("click", plot);

  main.append(h("section", { class: "card", "aria-labelledby": "signals-h", id: "recorded-signals" }, h("h2", { id: "signals-h" }, "Recorded signals"),
    channels.length ? [plotHost, picker, h("div", { class: "row no-print" }, plotBtn, csvLink)]
      : h("p", { class: "empty" }, "Nothing was recorded.")));

  // ---------------------------------------------------------------- page 2 onwards: the detail
  const treeHost = h("div", { class: "json-tree", id: "results-tree" });
  const detail = h("div", { class: "report-detail", id: "report-detail" },
    h("section", { class: "card", "aria-labelledby": "settings-h" }, h("h2", { id: "settings-h" }, "Settings used"),
      settingsRows.length ? h("div", { class: "table-wrap" }, h("table", { class: "data kv", id: "settings-table" }, h("thead", {}, h("tr", {},
        h("th", { scope: "col" }, "Setting"), h("th", { scope: "col" }, "Name"), h("th", { scope: "col", class: "num" }, "Value"))),
      h("tbody", {}, settingsRows))) : h("p", { class: "empty" }, "No settings.")),
    results.loop_timing ? loopTimingCard(results.loop_timing) : null,
    h("section", { class: "card no-print", "aria-labelledby": "raw-h" }, h("h2", { id: "raw-h" }, "All result values"),
      h("details", { id: "results-raw" }, h("summary", {}, "Show every value the analysis computed (for researchers)"), treeHost)));
  main.append(detail);
  // the tree is built when it is opened: the full results of a session run to thousands of rows
  const raw = detail.querySelector("#results-raw");
  raw.addEventListener("toggle", () => { if (raw.open && !treeHost.childNodes.length) treeHost.append(renderTree(results)); });

  // ---------------------------------------------------------------- events (audit)
  detail.append(h("section", { class: "card", "aria-labelledby": "ev-h" }, h("h2", { id: "ev-h" }, "Event log"),
    h("div", { class: "table-wrap" }, h("table", { class: "data", id: "events-table" },
      h("thead", {}, h("tr", {}, ["Time", "Session time", "Kind", "What", "Who"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, events.map((e) => h("tr", {},
        h("td", {}, fmtDateTime(e.at, { seconds: true })), h("td", {}, e.t_s === null ? "–" : fmtClock(e.t_s)),
        h("td", {}, e.kind), h("td", {}, e.message), h("td", {}, e.username || "system"))))))));
  if (channels.length && preferred.size) await plot();
}

// Export menu (issue 20, docs/exports.md): the server's PDF report, C3D (both event conventions) when the session has
// markers or joint angles, BIDS, FHIR; and a metabolic cart's breath-by-breath file aligned with this session.
function exportMenu(id, channels) {
  const base = `${API}/sessions/${id}`;
  const link = (href, text, file, lid) => h("li", {}, h("a", { href, download: file, id: lid }, text));
  const spatial = channels.some((c) => c.role === "marker" || c.role === "joint_angle");
  const out = h("div", { id: "cart-result", role: "status", class: "hint" });
  const file = h("input", { type: "file", id: "cart-file", accept: ".csv,.txt,.tsv,.xlsx", "aria-label": "Cart file" });
  const upload = async () => {
    if (!file.files.length) return;
    const data = new FormData();
    data.append("file", file.files[0]);
    replace(out, "Reading…");
    try {
      const r = await post(`/sessions/${id}/import/cart`, data);
      const sel = r.identification?.selected;
      replace(out, `${r.vendor}: ${r.breaths} breaths, clock offset ${fmtNum(r.alignment.clock_offset_s, 1)} s `
        + `(${r.alignment.method}), work rate → VO2 lag ${fmtNum(r.alignment.work_rate_vo2_lag_s, 1)} s`
        + (sel ? `; identified ${sel.name}, fit ${fmtNum(sel.fit_pct, 1)} %` : r.identification_error ? `; ${r.identification_error}` : ""));
    } catch (err) {
      replace(out, h("span", { class: "form-error", role: "alert" }, err.message));
    }
  };
  return h("details", { class: "export-menu no-print", id: "export-menu" }, h("summary", { class: "btn" }, "Export"),
    h("ul", { class: "menu" },
      link(`${base}/report.pdf`, "PDF report", `session-${id}-report.pdf`, "export-pdf"),
      spatial ? link(`${base}/export/c3d?events=vicon`, "C3D (Vicon events)", `session-${id}.c3d`, "export-c3d") : null,
      spatial ? link(`${base}/export/c3d?events=motion_analysis`, "C3D (Motion Analysis events)", `session-${id}-ma.c3d`, "export-c3d-ma") : null,
      link(`${base}/export/bids`, "BIDS (zip)", `session-${id}-bids.zip`, "export-bids"),
      link(`${base}/export/fhir`, "FHIR Bundle (JSON)", `session-${id}-fhir.json`, "export-fhir")),
    h("div", { class: "cart-import" }, h("label", { for: "cart-file" }, "Metabolic-cart file"), file,
      h("button", { type: "button", class: "btn", id: "cart-upload", onclick: upload }, "Import and align"), out));
}
