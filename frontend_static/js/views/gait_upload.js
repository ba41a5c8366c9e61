// Gait analysis of a recorded trial: upload a C3D, an OpenSim TRC or a marker CSV (t_s and <MARKER>_x/_y/_z in mm;
// RehabLoop's own export too), choose the paretic side, optionally map lab marker names; the server finds heel
// strikes and toe-offs (foot-marker speeds, validated against force plates), the swing times and step lengths per
// cycle, and Asym_SP / Asym_SL (NDT eqs. 12-13).  The page shows the markers found and the mapping used, the
// events over the heel and toe heights, the per-cycle indices, the warnings, and exports the events (C3D, CSV).

import { API, ApiError, cookie, get, post } from "../api.js";
import { LEFT, RIGHT } from "../descriptors.js";
import { fmtNum, h, replace } from "../dom.js";
import { uplotAvailable } from "../charts.js";
import { field, showErrors } from "../ui.js";

const STANDARD = ["LHEE", "RHEE", "LTOE", "RTOE", "LMT1", "RMT1", "LMT2", "RMT2", "LMT5", "RMT5", "LASI", "RASI",
  "LPSI", "RPSI", "SACR", "LHJC", "RHJC", "LGTR", "RGTR"];

/** "lab name = LHEE" lines (or a JSON object) -> {lab: standard}; throws a message for a bad line. */
export function parseMapping(text) {
  const t = text.trim();
  if (!t) return null;
  if (t.startsWith("{")) {
    try { return JSON.parse(t); } catch (e) { throw new Error(`not JSON: ${e.message}`); }
  }
  const out = {};
  for (const [i, raw] of t.split(/\n/).entries()) {
    const line = raw.trim();
    if (!line) continue;
    const m = line.match(/^(.+?)\s*(?:=|->|→|:)\s*([A-Za-z0-9]+)$/);
    if (!m) throw new Error(`line ${i + 1}: write "lab name = LHEE"`);
    out[m[1].trim()] = m[2].toUpperCase();
  }
  return out;
}

export async function render(main) {
  const patients = await get("/patients").catch(() => []);
  const fields = {};
  fields.file = field({ id: "ga-file", label: "Marker trial", required: true,
    hint: "C3D, OpenSim TRC, or CSV with t_s and LHEE_x … RTOE_z columns in mm (RehabLoop's export works as is)",
    control: h("input", { name: "file", type: "file", accept: ".c3d,.trc,.csv,.txt,text/csv" }) });
  const side = h("select", { name: "paretic_side" },
    h("option", { value: "left" }, "left"), h("option", { value: "right" }, "right"));
  fields.paretic_side = field({ id: "ga-side", label: "Paretic side", control: side, required: true });
  const who = h("select", { name: "patient_id" }, h("option", { value: "" }, "not linked to a patient"),
    ...patients.map((p) => h("option", { value: String(p.id) }, p.code)));
  fields.patient_id = field({ id: "ga-patient", label: "Patient (optional, audited)", control: who });
  who.addEventListener("change", () => {
    const p = patients.find((x) => String(x.id) === who.value);
    if (p && p.paretic_side) side.value = p.paretic_side;
  });
  const mapText = h("textarea", { name: "marker_map", rows: "3", spellcheck: "false",
    placeholder: "L.Heel = LHEE\nR.Heel = RHEE" });
  fields.marker_map = field({ id: "ga-map", label: "Marker names (only if yours are not recognised)", control: mapText,
    hint: `one "lab name = standard name" per line; standard names: ${STANDARD.join(", ")}` });
  const method = h("select", { name: "method" },
    h("option", { value: "foot_speed" }, "foot-marker speeds (validated against force plates)"),
    h("option", { value: "zeni" }, "Zeni et al. 2008 (for comparison)"));
  fields.method = field({ id: "ga-method", label: "Event detector", control: method });
  const gapLimit = h("input", { name: "gap_fill_limit_s", type: "number", min: "0", max: "0.5", step: "0.01",
    value: "0.1", inputmode: "decimal" });
  fields.gap_fill_limit_s = field({ id: "ga-gap", label: "Fill marker gaps up to", unit: "s", control: gapLimit,
    hint: "longer gaps stay gaps: no event is reported inside them (0 to 0.5 s)" });
  const advanced = h("details", { class: "advanced", id: "ga-advanced" }, h("summary", {}, "Marker names and detector"),
    fields.marker_map.wrap, fields.method.wrap, fields.gap_fill_limit_s.wrap);
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "ga-error" });
  const out = h("div", { id: "ga-result", "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "btn btn-primary", id: "ga-submit" }, "Analyse");
  const form = h("form", { class: "card", id: "ga-form", novalidate: true },
    fields.file.wrap, fields.paretic_side.wrap, fields.patient_id.wrap, advanced, formError, submit);

  function formData() {
    const file = fields.file.input.files[0];
    if (!file) throw new ApiError(422, [{ loc: ["body", "file"], msg: "choose a C3D, TRC or CSV file" }]);
    let mapping;
    try {
      mapping = parseMapping(mapText.value);
    } catch (e) {
      advanced.open = true;
      throw new ApiError(422, [{ loc: ["body", "marker_map"], msg: e.message }]);
    }
    const data = new FormData();
    data.append("file", file, file.name);
    data.append("paretic_side", side.value);
    data.append("method", method.value);
    if (gapLimit.value !== "") data.append("gap_fill_limit_s", gapLimit.value);
    if (mapping) data.append("marker_map", JSON.stringify(mapping));
    if (who.value) data.append("patient_id", who.value);
    return { data, file };
  }

  async function download(format, button) {
    let fd;
    try {
      fd = formData();
    } catch (err) {
      showErrors(err, fields, formError);
      return;
    }
    fd.data.append("format", format);
    button.disabled = true;
    try {
      const res = await fetch(`${API}/gait/export`, { method: "POST", body: fd.data, credentials: "same-origin",
        headers: { "X-CSRF-Token": cookie("rehabloop_csrf") } });
      if (!res.ok) {
        const body = await res.json().catch(() => null);
        throw new ApiError(res.status, body && body.detail !== undefined ? body.detail : res.statusText);
      }
      const blob = await res.blob();
      const name = (res.headers.get("content-disposition") || "").match(/filename="([^"]+)"/);
      const a = h("a", { href: URL.createObjectURL(blob), download: name ? name[1] : `events.${format}` });
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 10_000);
    } catch (err) {
      showErrors(err, fields, formError);
    } finally {
      button.disabled = false;
    }
  }

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    let fd;
    try {
      fd = formData();
    } catch (err) {
      showErrors(err, fields, formError);
      return;
    }
    submit.disabled = true;
    replace(out, h("p", { class: "muted" }, "Analysing…"));
    try {
      const res = await post("/gait/analyze", fd.data);
      showErrors({ fields: {}, message: "" }, fields, formError);
      formError.hidden = true;
      replace(out, resultView(res, fd.file.name, download));
    } catch (err) {
      replace(out);
      if (err.fields && (err.fields.marker_map || err.fields.gap_fill_limit_s)) advanced.open = true;
      showErrors(err, fields, formError);
    } finally {
      submit.disabled = false;
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Gait analysis of a recorded trial")), form, out);
}

function summaryRow(label, s) {
  return h("tr", {}, h("th", { scope: "row" }, label), h("td", {}, fmtNum(s.mean, 1)), h("td", {}, fmtNum(s.sd, 1)),
    h("td", {}, String(s.n)));
}

function table(id, caption, head, rows) {
  return h("div", { class: "table-wrap" }, h("table", { class: "data", id },
    h("caption", {}, caption),
    h("thead", {}, h("tr", {}, head.map((t) => h("th", { scope: "col" }, t)))),
    h("tbody", {}, rows)));
}

function markersView(res) {
  const mm = res.marker_mapping || { mapping: {}, unmapped: [], conflicts: [], user_mapped: [] };
  const gaps = res.missing_frames || {};
  const missingText = (std) => {
    const g = gaps[std];
    if (!g || !g.missing) return "none";
    const left = g.missing - g.filled;
    return `${g.missing} (${g.filled} filled${left ? `, ${left} left as gaps` : ""})`;
  };
  const rows = Object.entries(mm.mapping).map(([lab, std]) => h("tr", {},
    h("td", {}, lab), h("td", {}, std), h("td", {}, mm.user_mapped.includes(lab) ? "your mapping" : "automatic"),
    h("td", {}, missingText(std))));
  const unused = mm.unmapped.length ? h("p", { class: "muted", id: "ga-unmapped" },
    `Not used (${mm.unmapped.length}): ${mm.unmapped.slice(0, 40).join(", ")}${mm.unmapped.length > 40 ? " …" : ""}`) : null;
  return h("section", { class: "card", id: "ga-markers" },
    h("h3", {}, `Markers found: ${(res.markers_found || []).length} · convention: ${mm.convention || "?"}`),
    table("ga-mapping", "Mapping used (lab name → standard name) and missing frames",
      ["Lab name", "Standard", "How", "Missing frames"], rows),
    unused,
    mm.conflicts.length ? h("p", { class: "muted" }, `Also matched, not used: ${mm.conflicts.join("; ")}`) : null);
}

const EVENT_KEYS = [["left_hs", LEFT, []], ["right_hs", RIGHT, []], ["left_to", LEFT, [6, 4]], ["right_to", RIGHT, [6, 4]]];

/** Heel and toe heights with the detected events as vertical lines (HS solid, TO dashed; left blue, right orange). */
function eventsChart(host, res) {
  const tr = res.trajectories || {};
  const names = ["LHEE", "LTOE", "RHEE", "RTOE"].filter((n) => tr[n]);
  if (!tr.t_s || !names.length) return;
  if (!uplotAvailable()) {
    host.append(h("p", { class: "form-error" }, "The chart library (uPlot) is not installed on this server."));
    return;
  }
  const drawEvents = (u) => {
    const { ctx } = u;
    ctx.save();
    for (const [key, color, dash] of EVENT_KEYS) {
      ctx.strokeStyle = color;
      ctx.lineWidth = 2;
      ctx.setLineDash(dash);
      for (const t of res.events[key] || []) {
        const x = u.valToPos(t, "x", true);
        ctx.beginPath();
        ctx.moveTo(x, u.bbox.top);
        ctx.lineTo(x, u.bbox.top + u.bbox.height);
        ctx.stroke();
      }
    }
    ctx.restore();
  };
  const width = () => Math.max(320, Math.floor(host.getBoundingClientRect().width || 640));
  const opts = {
    width: width(), height: 280,
    series: [{ label: "t (s)" }, ...names.map((n) => ({
      label: `${n} height (mm)`, stroke: n[0] === "L" ? LEFT : RIGHT, width: 2, dash: n.endsWith("TOE") ? [4, 3] : undefined,
    }))],
    axes: [{ label: "time in the file (s)" }, { label: "height (mm)", size: 60 }],
    hooks: { draw: [drawEvents] },
  };
  const plot = new window.uPlot(opts, [tr.t_s, ...names.map((n) => tr[n])], host);
  new ResizeObserver(() => plot.setSize({ width: width(), height: 280 })).observe(host);
  window.__rehabloop = window.__rehabloop || {};
  window.__rehabloop.gaitEventsPlot = plot;
}

function resultView(res, name, download) {
  const ev = res.events;
  const counts = ["left_hs", "right_hs", "left_to", "right_to"].map((k) => `${k.replace("_", " ")} ${ev[k].length}`);
  const warnings = (res.warnings || []).length ? h("ul", { class: "warnings", id: "ga-warnings", role: "status" },
    res.warnings.map((w) => h("li", {}, w))) : null;
  const ti = res.trial_indices;
  const chartHost = h("div", { class: "chart", id: "ga-chart", role: "img",
    "aria-label": "heel and toe heights over time with heel strikes (solid lines) and toe-offs (dashed)" });
  const details = (res.event_details || []).map((d) => h("tr", {}, h("td", {}, d.side), h("td", {}, d.kind === "hs" ? "heel strike" : "toe-off"),
    h("td", {}, fmtNum(d.t_s, 3)), h("td", {}, fmtNum(d.confidence, 2)), h("td", {}, d.marker),
    h("td", {}, d.gap_filled ? "gap-filled" : "")));
  const cmp = res.annotation_comparison ? table("ga-annotations", "Events annotated in the file vs detected",
    ["Event", "annotated", "matched (±100 ms)", "mean difference (ms)", "largest (ms)"],
    Object.entries(res.annotation_comparison).map(([k, c]) => h("tr", {}, h("td", {}, k.replace("_", " ")),
      h("td", {}, String(c.annotated)), h("td", {}, String(c.matched)), h("td", {}, fmtNum(c.mean_diff_ms, 1)),
      h("td", {}, fmtNum(c.max_abs_diff_ms, 1))))) : null;
  const exportC3d = h("button", { type: "button", class: "btn", id: "ga-export-c3d" }, "Events into the C3D");
  const exportCsv = h("button", { type: "button", class: "btn", id: "ga-export-csv" }, "Events and indices as CSV");
  exportC3d.addEventListener("click", () => download("c3d", exportC3d));
  exportCsv.addEventListener("click", () => download("csv", exportCsv));
  const section = h("section", { class: "card", id: "ga-summary" },
    h("h2", {}, `${name}: ${res.cycles.length} gait cycles (paretic ${res.paretic_side})`),
    h("p", { class: "muted" }, `Events: ${counts.join(" · ")} · ${res.method_description || res.method || ""}`),
    h("p", { class: "muted", id: "ga-timebase" }, `Times are the file's own (${res.time_base ? res.time_base.source : ""}); ` +
      `gaps up to ${fmtNum(res.gap_fill_limit_s, 2)} s are filled.`),
    warnings,
    chartHost,
    h("div", { class: "table-wrap" }, h("table", { class: "data", id: "ga-indices" },
      h("caption", {}, "Asymmetry indices, mean (SD) over complete cycles, % (NDT eqs. 12-13)"),
      h("thead", {}, h("tr", {}, ["Index", "Mean", "SD", "n"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, summaryRow("Swing time Asym_SP", res.summary.asym_sp_pct),
        summaryRow("Step length Asym_SL", res.summary.asym_sl_pct)))),
    ti ? h("p", { id: "ga-trial-indices" }, `From every swing and step of the trial: Asym_SP ${fmtNum(ti.asym_sp_pct, 1)} % ` +
      `(swings: paretic ${ti.n.swings_paretic}, non-paretic ${ti.n.swings_non_paretic}), Asym_SL ${fmtNum(ti.asym_sl_pct, 1)} % ` +
      `(steps: paretic ${ti.n.steps_paretic}, non-paretic ${ti.n.steps_non_paretic})`) : null,
    table("ga-cycles", "Per cycle", ["#", "start (s)", "end (s)", "swing paretic (s)", "swing non-paretic (s)",
      "Asym_SP (%)", "Asym_SL (%)"], res.cycles.map((c) => h("tr", {}, h("td", {}, String(c.index + 1)),
      h("td", {}, fmtNum(c.t_start_s, 2)), h("td", {}, fmtNum(c.t_end_s, 2)),
      h("td", {}, fmtNum(c.swing_paretic_s, 3)), h("td", {}, fmtNum(c.swing_non_paretic_s, 3)),
      h("td", {}, fmtNum(c.asym_sp_pct, 1)), h("td", {}, fmtNum(c.asym_sl_pct, 1))))),
    details.length ? h("details", { id: "ga-events" }, h("summary", {}, `Events with confidence (${details.length})`),
      table("ga-event-table", "Detected events", ["Side", "Event", "t (s)", "confidence", "marker", ""], details)) : null,
    cmp,
    h("div", { class: "actions" }, exportC3d, " ", exportCsv));
  const wrap = h("div", {}, section, markersView(res));
  requestAnimationFrame(() => eventsChart(chartHost, res));
  return wrap;
}
