// FES trike (thesis ch. 3): fes_identification (PRBS on the motor throttle, ARX order table as Table 3.1) and
// fes_cadence (RST cadence control, anti-windup, throttle 0-5 V, crank-angle stimulation).  Results per
// backend/domain/protocols/fes_identification.py and fes_cadence.py (their Results models).
//
// Live panel: the cadence against its reference, the motor voltage against its 0-5 V range (saturation shaded), the
// stimulation current of each muscle against the crank angle (the last turn, in 5° bins) and the rider's torque;
// for fes_cadence in its "throttle" reference mode, the clinician's set point (POST /sessions/{id}/setpoint, the
// declaration and the current value from the live frames' `live.setpoints`).

import { get, post } from "../api.js";
import { staticChart, uplotAvailable } from "../charts.js";
import { LEFT, RIGHT } from "../descriptors.js";
import { fmtClock, fmtNum, h, replace } from "../dom.js";
import { registerProtocol } from "./registry.js";

const U_MAX_V = 5;
const MUSCLES = ["quadriceps", "hamstrings", "gluteals"];
const SIDES = ["left", "right"];
const MUSCLE_COLOUR = { quadriceps: "#007a5a", hamstrings: "#a0508a", gluteals: "#7a4f00" };
const BIN_DEG = 5;
const N_BINS = 360 / BIN_DEG;
/** live windows (s of session time) of the cadence, voltage and torque charts */
const WINDOW_S = 60;
const AXIS = { stroke: "#1a1f24", font: "14px system-ui, sans-serif", labelFont: "600 14px system-ui, sans-serif",
  grid: { stroke: "#d5dbe1", width: 1 }, ticks: { stroke: "#a9b3bd", width: 1 } };

const key = (c) => `${c.stream}.${c.name}`;
const num = (x, d = 2) => (typeof x === "number" ? fmtNum(x, d) : "–");

function poly(p) {
  return Array.isArray(p) ? `[${p.map((x) => fmtNum(x, 4)).join(", ")}]` : "–";
}

function widthOf(el) {
  return Math.max(280, Math.floor(el.getBoundingClientRect().width || el.parentElement?.clientWidth || 600));
}

/** The controller stream of each protocol: its reference, cadence and throttle terms (5 Hz). */
function ctrlStream(protocolId) {
  return protocolId === "fes_identification" ? "ctrl_throttle" : "ctrl_cadence";
}

// ------------------------------------------------------------------------------------------------ live

/** A small live uPlot chart over the last `windowS` s: `push(t, [v1, v2...])` appends, drawn on the next frame. */
class RollingChart {
  constructor(host, { series, yLabel, range = null, band = null, windowS = WINDOW_S, heightPx = 190 }) {
    this.host = host;
    this.windowS = windowS;
    this.t = [];
    this.cols = series.map(() => []);
    this.ok = uplotAvailable();
    if (!this.ok) return;
    const opts = {
      width: widthOf(host), height: heightPx,
      scales: { x: { time: false }, ...(range ? { y: { range } } : {}) },
      legend: { live: true }, cursor: { drag: { x: false, y: false } },
      series: [{ label: "t (s)", value: (u, v) => (v === null ? "–" : v.toFixed(1)) },
        ...series.map((s) => ({ label: s.label, stroke: s.stroke, width: 2, dash: s.dash || undefined,
          value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(2)) }))],
      axes: [{ ...AXIS, label: "session time (s)" }, { ...AXIS, label: yLabel, size: 60 }],
      hooks: band ? { drawClear: [(u) => shade(u, band)] } : {},
    };
    this.plot = new window.uPlot(opts, [[], ...series.map(() => [])], host);
    this.ro = new ResizeObserver(() => this.plot.setSize({ width: widthOf(host), height: heightPx }));
    this.ro.observe(host);
  }

  push(t, values) {
    if (!this.ok || !Number.isFinite(t)) return;
    if (this.t.length && t <= this.t[this.t.length - 1]) return;
    this.t.push(t);
    values.forEach((v, i) => this.cols[i].push(v === undefined ? null : v));
    const cut = t - this.windowS;
    let n = 0;
    while (n < this.t.length && this.t[n] < cut) n += 1;
    if (n) {
      this.t.splice(0, n);
      for (const c of this.cols) c.splice(0, n);
    }
    this.dirty = true;
  }

  draw() {
    if (!this.ok || !this.dirty) return;
    this.dirty = false;
    this.plot.setData([this.t.slice(), ...this.cols.map((c) => c.slice())]);
  }

  destroy() {
    if (this.ro) this.ro.disconnect();
    if (this.plot) this.plot.destroy();
  }
}

/** Shade a {lo, hi} band of the y axis (the throttle's saturation at 5 V). */
function shade(u, band) {
  const { ctx } = u;
  const y0 = u.valToPos(band.hi, "y", true);
  const y1 = u.valToPos(band.lo, "y", true);
  ctx.save();
  ctx.fillStyle = band.fill || "rgba(184, 78, 0, 0.14)";
  ctx.fillRect(u.bbox.left, Math.min(y0, y1), u.bbox.width, Math.abs(y1 - y0));
  ctx.restore();
}

/** Stimulation current per muscle against crank angle: the newest current seen in each 5° bin (last turn). */
class AngleChart {
  constructor(host) {
    this.host = host;
    this.x = Array.from({ length: N_BINS }, (_, i) => (i + 0.5) * BIN_DEG);
    this.keys = SIDES.flatMap((s) => MUSCLES.map((m) => `stim.${m}_${s}_ma`));
    this.cols = this.keys.map(() => new Array(N_BINS).fill(null));
    this.ok = uplotAvailable();
    if (!this.ok) return;
    const opts = {
      width: widthOf(host), height: 220,
      scales: { x: { time: false, range: [0, 360] }, y: { range: (u, lo, hi) => [0, Math.max(10, hi * 1.1)] } },
      legend: { live: true }, cursor: { drag: { x: false, y: false } },
      series: [{ label: "crank angle (°)", value: (u, v) => (v === null ? "–" : v.toFixed(0)) },
        ...this.keys.map((k) => {
          const [m, s] = k.slice(5).split("_");
          return { label: `${m} ${s}`, stroke: MUSCLE_COLOUR[m], width: 2, dash: s === "right" ? [8, 4] : undefined,
            value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(1)) };
        })],
      axes: [{ ...AXIS, label: "crank angle (°)", splits: () => [0, 90, 180, 270, 360] },
        { ...AXIS, label: "mA", size: 60 }],
      hooks: { draw: [(u) => this._cursor(u)] },
    };
    this.plot = new window.uPlot(opts, [this.x, ...this.cols], host);
    this.ro = new ResizeObserver(() => this.plot.setSize({ width: widthOf(host), height: 220 }));
    this.ro.observe(host);
    this.angle = null;
  }

  /** a vertical line at the crank's angle now */
  _cursor(u) {
    if (this.angle === null) return;
    const x = u.valToPos(this.angle, "x", true);
    const { ctx } = u;
    ctx.save();
    ctx.strokeStyle = "#1a1f24";
    ctx.setLineDash([3, 3]);
    ctx.beginPath();
    ctx.moveTo(x, u.bbox.top);
    ctx.lineTo(x, u.bbox.top + u.bbox.height);
    ctx.stroke();
    ctx.restore();
  }

  /** frame series: crank angle and stimulation currents (both at the encoder's rate), paired by time */
  add(frame) {
    const crank = frame.series?.["crank.crank_angle_deg"];
    if (!crank || !crank[0].length) return;
    const [ct, ca] = crank;
    const angleAt = (t) => {
      let lo = 0;
      let hi = ct.length - 1;
      while (lo < hi) {
        const mid = (lo + hi) >> 1;
        if (ct[mid] < t) lo = mid + 1;
        else hi = mid;
      }
      if (lo > 0 && Math.abs(ct[lo - 1] - t) < Math.abs(ct[lo] - t)) lo -= 1;
      return Math.abs(ct[lo] - t) < 0.05 ? ca[lo] : null;
    };
    this.keys.forEach((k, i) => {
      const s = frame.series?.[k];
      if (!s) return;
      const [ts, vs] = s;
      for (let j = 0; j < ts.length; j += 1) {
        const a = angleAt(ts[j]);
        if (a === null || a === undefined || vs[j] === null) continue;
        const b = Math.min(N_BINS - 1, Math.max(0, Math.floor((((a % 360) + 360) % 360) / BIN_DEG)));
        this.cols[i][b] = vs[j];
      }
    });
    const a = ca[ca.length - 1];
    this.angle = typeof a === "number" ? a : null;
    this.dirty = true;
  }

  draw() {
    if (!this.ok || !this.dirty) return;
    this.dirty = false;
    this.plot.setData([this.x, ...this.cols.map((c) => c.slice())]);
  }

  destroy() {
    if (this.ro) this.ro.disconnect();
    if (this.plot) this.plot.destroy();
  }
}

/** The clinician's live set points (fes_cadence's throttle): one row per declaration in `live.setpoints`. */
class SetpointControl {
  constructor(host, sessionId) {
    this.host = host;
    this.sessionId = sessionId;
    this.rows = new Map();
    this.history = h("ul", { class: "events-list", id: "fes-setpoint-history", "aria-label": "Set point changes" });
    this.forms = h("div");
    this.card = h("section", { class: "card", id: "fes-setpoints", hidden: true, "aria-labelledby": "fes-sp-h" },
      h("h3", { id: "fes-sp-h" }, "Clinician's throttle"), this.forms, h("h4", {}, "Changes"), this.history);
    host.append(this.card);
    this.historyBusy = false;
  }

  /** Who changed a set point, when (the session events the loop recorded: the audit trail of the throttle). */
  async refreshHistory() {
    if (this.historyBusy) return;
    this.historyBusy = true;
    try {
      const evs = (await get(`/sessions/${this.sessionId}/events`))
        .filter((e) => e.kind === "command" && e.message.startsWith("setpoint "));
      replace(this.history, evs.slice(-5).reverse().map((e) => h("li", {}, e.message,
        h("span", { class: "muted" }, ` · t = ${fmtClock(e.t_s)} · ${e.username || "system"}`))));
    } catch { /* the next change tries again */ } finally {
      this.historyBusy = false;
    }
  }

  update(list, state) {
    if (!Array.isArray(list) || !list.length) return;
    this.card.hidden = false;
    const active = state === "running" || state === "paused";
    for (const sp of list) {
      let row = this.rows.get(sp.name);
      if (!row) row = this._row(sp);
      row.current.textContent = `${fmtNum(sp.value, 1)} ${sp.unit}`;
      row.current.dataset.value = String(sp.value);
      if (row.lastValue !== sp.value) { // applied by the loop (from this page or another): who did it
        if (row.lastValue !== undefined) setTimeout(() => this.refreshHistory(), 300);
        row.lastValue = sp.value;
      }
      row.button.disabled = !active || row.busy;
      row.input.disabled = !active;
    }
  }

  _row(sp) {
    const id = `sp-${sp.name}`;
    const input = h("input", { type: "number", id, name: sp.name, min: String(sp.low), max: String(sp.high), step: "0.5",
      value: String(sp.value), inputmode: "decimal", "aria-describedby": `${id}-hint ${id}-error` });
    const slider = h("input", { type: "range", id: `${id}-range`, min: String(sp.low), max: String(sp.high), step: "0.5",
      value: String(sp.value), "aria-label": `${sp.title} (${sp.unit}), slider` });
    slider.addEventListener("input", () => { input.value = slider.value; });
    input.addEventListener("input", () => { slider.value = input.value; });
    const button = h("button", { type: "submit", class: "btn btn-primary", id: `${id}-set` }, "Set");
    const current = h("strong", { id: `${id}-current`, "aria-live": "polite" }, "–");
    const error = h("p", { class: "field-error", id: `${id}-error`, role: "alert", hidden: true });
    const field = h("div", { class: "field" },
      h("label", { for: id }, sp.title, h("span", { class: "unit" }, ` (${sp.unit})`)),
      h("div", { class: "row" }, input, slider, button),
      h("span", { class: "hint", id: `${id}-hint` }, `${fmtNum(sp.low, 0)}–${fmtNum(sp.high, 0)} ${sp.unit}; applied at the next control step`),
      error);
    const row = { input, slider, button, current, error, field, busy: false };
    const form = h("form", { class: "setpoint-form", dataset: { setpoint: sp.name }, novalidate: true }, field,
      h("p", {}, "Now: ", current));
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const value = Number(input.value);
      error.textContent = "";
      error.hidden = true;
      field.classList.remove("invalid");
      if (input.value.trim() === "" || !Number.isFinite(value)) {
        error.textContent = "Enter a number.";
        error.hidden = false;
        field.classList.add("invalid");
        return;
      }
      row.busy = true;
      button.disabled = true;
      try {
        await post(`/sessions/${this.sessionId}/setpoint`, { name: sp.name, value });
      } catch (err) {
        error.textContent = err.fields?.value || err.fields?.name || err.message;
        error.hidden = false;
        field.classList.add("invalid");
      } finally {
        row.busy = false;
        button.disabled = false;
      }
    });
    this.forms.append(form);
    this.rows.set(sp.name, row);
    return row;
  }
}

/** The live panel of both FES protocols (ctx: {session, protocol, patient}). */
function live(host, ctx) {
  const cadenceRun = ctx.session.protocol === "fes_cadence";
  const ctrl = ctrlStream(ctx.session.protocol);
  const setpoints = cadenceRun ? new SetpointControl(host, ctx.session.id) : null;
  const boxes = {
    cadence: h("div", { class: "chart-host", id: "fes-cadence-chart" }),
    voltage: h("div", { class: "chart-host", id: "fes-voltage-chart" }),
    stim: h("div", { class: "chart-host", id: "fes-stim-chart" }),
    torque: h("div", { class: "chart-host", id: "fes-torque-chart" }),
  };
  const satNote = h("span", { class: "badge", id: "fes-saturated", hidden: true }, "saturated");
  const nowCadence = h("strong", { id: "fes-cadence-now" }, "–");
  const nowRef = h("strong", { id: "fes-reference-now" }, "–");
  const nowVolt = h("strong", { id: "fes-voltage-now" }, "–");
  const card = (id, title, box, ...extra) => h("section", { class: "card chart-card", id, "aria-label": title },
    h("div", { class: "chart-head" }, h("h3", {}, title), ...extra), box);
  host.append(h("div", { class: "card", id: "fes-now" }, h("div", { class: "grid-2" },
    h("div", {}, h("div", { class: "countdown-label" }, "cadence (rpm)"), nowCadence),
    cadenceRun ? h("div", {}, h("div", { class: "countdown-label" }, "reference (rpm)"), nowRef) : null,
    h("div", {}, h("div", { class: "countdown-label" }, "motor throttle (V)"), nowVolt, " ", satNote))),
  card("fes-cadence-card", cadenceRun ? "Cadence against its reference" : "Cadence", boxes.cadence),
  card("fes-voltage-card", "Motor throttle (0–5 V; shaded: saturation)", boxes.voltage),
  card("fes-stim-card", "Stimulation per muscle against crank angle (last turn)", boxes.stim),
  card("fes-torque-card", "Rider's torque at the crank", boxes.torque));
  const charts = {
    cadence: new RollingChart(boxes.cadence, { yLabel: "rpm", series: [
      { label: "cadence", stroke: "#1a1f24" },
      ...(cadenceRun ? [{ label: "reference", stroke: "#007a5a", dash: [8, 4] }] : [])] }),
    voltage: new RollingChart(boxes.voltage, { yLabel: "V", range: [0, U_MAX_V + 0.5],
      band: { lo: U_MAX_V, hi: U_MAX_V + 0.5 }, series: [{ label: "throttle", stroke: "#b84e00" }] }),
    stim: new AngleChart(boxes.stim),
    torque: new RollingChart(boxes.torque, { yLabel: "N m", series: [{ label: "rider torque", stroke: LEFT }] }),
  };
  let raf = 0;
  const refs = [];
  let heldRef = null;
  const drawAll = () => {
    raf = 0;
    for (const c of Object.values(charts)) c.draw();
  };
  const last = (s) => (s && s[0].length ? s[1][s[1].length - 1] : undefined);
  const api = {
    charts,
    onFrame(f) {
      const s = f.series || {};
      // the encoder's cadence (50 Hz, a few points per frame) against the controller's reference, held between
      // its 5 Hz steps (the RST's zero-order hold)
      const rs = s[`${ctrl}.reference_rpm`];
      if (rs) rs[0].forEach((t, i) => refs.push([t, rs[1][i]]));
      if (s["crank.cadence_rpm"]) {
        const [ts, vs] = s["crank.cadence_rpm"];
        const step = Math.max(1, Math.floor(ts.length / 10));
        for (let i = 0; i < ts.length; i += step) {
          while (refs.length && refs[0][0] <= ts[i] + 1e-9) heldRef = refs.shift()[1];
          charts.cadence.push(ts[i], [vs[i], cadenceRun ? heldRef : null]);
        }
      }
      const us = s[`${ctrl}.throttle_v`];
      if (us) us[0].forEach((t, i) => charts.voltage.push(t, [us[1][i]]));
      const tq = s["crank.rider_torque_nm"];
      if (tq) {
        const step = Math.max(1, Math.floor(tq[0].length / 10));
        for (let i = 0; i < tq[0].length; i += step) charts.torque.push(tq[0][i], [tq[1][i]]);
      }
      charts.stim.add(f);
      const v = f.values || {};
      const y = v[`${ctrl}.cadence_rpm`] ?? v["crank.cadence_rpm"];
      if (y !== undefined) nowCadence.textContent = num(y, 1);
      const r = v[`${ctrl}.reference_rpm`] ?? f.live?.display?.target;
      if (r !== undefined) nowRef.textContent = num(r, 1);
      const u = v[`${ctrl}.throttle_v`];
      if (u !== undefined) {
        nowVolt.textContent = num(u, 2);
        satNote.hidden = !(v[`${ctrl}.saturated`] > 0.5 || (typeof u === "number" && u >= U_MAX_V - 1e-6));
      }
      if (setpoints) setpoints.update(f.live?.setpoints, f.state);
      if (!raf) raf = requestAnimationFrame(drawAll);
    },
    destroy() {
      cancelAnimationFrame(raf);
      for (const c of Object.values(charts)) c.destroy();
    },
  };
  window.__rehabloop.fesLive = api;
  return api;
}

// ------------------------------------------------------------------------------------------------ results

const kvTable = (id, rows) => h("table", { class: "data kv", id }, h("tbody", {},
  rows.filter(Boolean).map(([k, v]) => h("tr", {}, h("th", { scope: "row" }, k), h("td", {}, v)))));

const table = (id, caption, cols, rows) => h("div", { class: "table-wrap" }, h("table", { class: "data", id },
  h("caption", {}, caption),
  h("thead", {}, h("tr", {}, cols.map(([label, , numeric]) => h("th", { scope: "col", class: numeric ? "num" : "" }, label)))),
  h("tbody", {}, rows.map((r) => h("tr", { dataset: r.__data || {} }, cols.map(([, get, numeric]) => {
    const v = get(r);
    return h(numeric ? "td" : "th", numeric ? { class: "num" } : { scope: "row" }, v);
  }))))));

function allOther(host, r, shown) {
  const rest = Object.fromEntries(Object.entries(r).filter(([k]) => !shown.includes(k)));
  host.append(h("details", { id: "fes-details" }, h("summary", {}, "All other result values"),
    h("pre", { class: "json" }, JSON.stringify(rest, null, 2))));
}

/** fes_identification: the ARX order table (thesis Table 3.1) beside the thesis's fits, the chosen model. */
function identificationResults(host, r) {
  if (!Array.isArray(r.order_table)) return false;
  const sel = r.selected?.name;
  if (r.identification_error) host.append(h("p", { class: "form-error", role: "alert" }, r.identification_error));
  if (r.order_table.length) {
    host.append(h("h3", {}, "ARX orders and fits (thesis Table 3.1)"),
      table("fes-order-table", `Validation fit (%) of each ARX model, here and in the thesis; chosen: ${sel || "none"}`, [
        ["Model", (m) => (m.name === sel ? h("strong", {}, `${m.name} (chosen)`) : m.name)],
        ["na", (m) => String(m.na), true], ["nb", (m) => String(m.nb1), true], ["k", (m) => String(m.k), true],
        ["Fit here (%)", (m) => num(m.fit_pct, 1), true],
        ["Fit, thesis (%)", (m) => num(m.thesis_fit_pct, 1), true],
        ["A", (m) => h("code", {}, poly(m.A)), true], ["B", (m) => h("code", {}, poly(m.B)), true],
      ], r.order_table.map((m) => ({ ...m, __data: { model: m.name, selected: m.name === sel ? "1" : "0" } }))));
  }
  if (r.selected) {
    const m = r.selected;
    const cmp = r.compared_with_eq_3_1 || {};
    const th = r.thesis_eq_3_1 || {};
    host.append(h("h3", {}, "Chosen model against eq. 3.1"), table("fes-model-vs-eq31",
      `${m.name}: A(q⁻¹) y = q^-${m.k} B(q⁻¹) u, ${m.units}; ${r.choice_rule || ""}`, [
        ["", (x) => x.what], ["Here", (x) => x.here, true], ["Thesis eq. 3.1", (x) => x.thesis, true]],
      [{ what: "a1", here: num(cmp.a1 ?? m.A?.[1], 4), thesis: num(th.a1, 4) },
        { what: "b (mrad/s per V)", here: num(cmp.b ?? m.B?.[0], 1), thesis: num(th.b, 1) },
        { what: "static gain (mrad/s per V)", here: num(m.static_gain_mrad_s_per_v, 1), thesis: num(th.static_gain_mrad_s_per_v, 1) },
        { what: "fit (%)", here: num(m.fit_pct, 1), thesis: num(cmp.thesis_fit_pct, 1) },
        { what: "time constant (s)", here: num(m.time_constant_s, 3), thesis: "–" },
        { what: "rise time 10-90 % (s)", here: num(m.rise_time_s, 1), thesis: "≈ 2 (to 90 %)" }]),
    kvTable("fes-ident-summary", [
      ["Samples identified", `${r.n_samples}${r.gaps ? ` (PRBS broken ${r.gaps} time(s) by pauses: the longest unbroken run)` : ""}`],
      r.prbs ? ["PRBS", `${num(r.prbs.low_v, 1)}–${num(r.prbs.high_v, 1)} V, holds ${num(r.prbs.min_hold_s, 1)}–${num(r.prbs.max_hold_s, 1)} s`] : null,
      ["Operating point", `${num(m.u0_v, 2)} V, ${num(m.y0_mrad_s, 0)} mrad/s`],
      ["Stored on the patient", r.patient_updates ? "yes (fes_cadence_model)" : "no"]]));
  }
  allOther(host, r, ["order_table"]);
  return true;
}

/** The throttle's recorded voltage over the session (0-5 V, saturation shaded) with the active-phase trend. */
async function voltagePlot(wrap, sessionId, trend) {
  const ch = "ctrl_cadence.throttle_v";
  const res = await fetch(`/api/v1/sessions/${sessionId}/samples.csv?channels=${encodeURIComponent(ch)}`, { credentials: "same-origin" });
  if (!res.ok) return replace(wrap, h("p", { class: "form-error" }, `Could not load the motor voltage (HTTP ${res.status}).`));
  const x = [];
  const y = [];
  for (const line of (await res.text()).split("\n").slice(1)) {
    const [t, v] = line.split(",");
    if (t === undefined || v === undefined || v === "") continue;
    x.push(Number(t));
    y.push(Number(v));
  }
  replace(wrap);
  if (!x.length) return replace(wrap, h("p", { class: "empty" }, "No motor voltage was recorded."));
  const step = Math.max(1, Math.ceil(x.length / 4000));
  const pick = (a) => a.filter((_, i) => i % step === 0);
  wrap.dataset.points = String(x.length);
  window.__rehabloop.fesVoltagePlot = staticChart(wrap, { x: pick(x), xLabel: "session time (s)", yLabel: "V", columns: [
    { label: "motor throttle (V)", values: pick(y), style: { stroke: RIGHT } },
    { label: "limit 5 V", values: pick(x).map(() => U_MAX_V), style: { stroke: "#8a1c1c", dash: [4, 4] } }] });
  wrap.dataset.trend = trend === null || trend === undefined ? "" : String(trend);
}

/** fes_cadence: tracking per segment, each step, saturation and recovery, pushes, voltage trend, dose, design. */
function cadenceResults(host, r, ctx) {
  if (!Array.isArray(r.segments)) return false;
  const d = r.design || {};
  host.append(kvTable("fes-design", [
    ["Model", r.model ? `${r.model.source}: A = ${poly(r.model.A)}, B = ${poly(r.model.B)}, k = ${r.model.k}` : "–"],
    ["R", h("code", {}, poly(d.R))], ["S", h("code", {}, poly(d.S))], ["T", h("code", {}, poly(d.T))],
    ["Vector margin", h("span", {}, `${num(d.vector_margin, 3)} (published: ${num(r.published_vector_margin, 2)}; `,
      h("span", { class: "muted", id: "fes-vm-note" }, r.vector_margin_note || ""), ")")]]));
  host.append(h("h3", {}, "Tracking RMSE per reference segment"), r.segments.length
    ? table("fes-segments", "Cadence tracking error per segment of constant (or sine/ramp) reference", [
      ["Phase", (s) => s.phase], ["From (s)", (s) => num(s.t0_s, 1), true], ["To (s)", (s) => num(s.t1_s, 1), true],
      ["Reference (rpm)", (s) => num(s.reference_rpm, 1), true], ["RMSE (rpm)", (s) => num(s.rmse_rpm, 2), true]], r.segments)
    : h("p", { class: "empty" }, "No controlled phase was recorded."));
  if (Array.isArray(r.steps) && r.steps.length) {
    host.append(h("h3", {}, "Steps: rise time (10-90 %) and overshoot"), table("fes-steps",
      "Each step of the reference (square wave or the clinician's throttle); designed rise time 2 s", [
        ["At (s)", (s) => num(s.t_s, 1)], ["From (rpm)", (s) => num(s.from_rpm, 1), true], ["To (rpm)", (s) => num(s.to_rpm, 1), true],
        ["Rise time (s)", (s) => num(s.rise_time_s, 2), true], ["Overshoot (%)", (s) => num(s.overshoot_pct, 1), true]], r.steps));
  }
  const sat = r.saturation;
  if (sat) {
    host.append(...[h("h3", {}, "Saturation and recovery (anti-windup)"),
      h("p", { id: "fes-saturation-summary" }, `At a throttle limit for ${num(sat.time_s, 1)} s`
        + ` (${num(100 * (sat.fraction || 0), 1)} % of the controlled time); recovery: until the cadence is back within 1 rpm.`),
      sat.episodes?.length ? table("fes-saturation", "Saturation episodes", [
        ["From (s)", (e) => num(e.t0_s, 1)], ["To (s)", (e) => num(e.t1_s, 1), true], ["At (V)", (e) => num(e.at_v, 2), true],
        ["Recovery (s)", (e) => (e.recovery_s === null ? "not back in the record" : num(e.recovery_s, 2)), true]], sat.episodes) : null]
      .filter(Boolean));
  }
  if (Array.isArray(r.disturbances) && r.disturbances.length) {
    host.append(h("h3", {}, "Pushes at the crank (disturbance rejection)"), table("fes-disturbances", "Each push the simulator applied", [
      ["At (s)", (e) => num(e.t_s, 1)], ["Torque (N m)", (e) => num(e.torque_nm, 1), true],
      ["Peak deviation (rpm)", (e) => num(e.peak_deviation_rpm, 2), true], ["Recovery (s)", (e) => num(e.recovery_s, 2), true]], r.disturbances));
  }
  const wrap = h("div", { class: "chart-host", id: "fes-voltage-trend", role: "img",
    "aria-label": "The motor throttle voltage over the session, with its 5 V limit" });
  const trend = r.voltage_trend_active_v_per_min;
  host.append(h("h3", {}, "Motor voltage (the fatigue indicator)"),
    h("p", { id: "fes-trend" }, trend === null || trend === undefined ? "No active phase: no voltage trend."
      : `Trend over the active phase: ${trend > 0 ? "+" : ""}${fmtNum(trend, 3)} V/min (it rises as the rider's muscles fatigue).`),
    wrap);
  if (ctx?.session?.id) voltagePlot(wrap, ctx.session.id, trend).catch((e) => replace(wrap, h("p", { class: "form-error" }, String(e))));
  const torque = Object.entries(r.rider_torque_nm_by_phase || {});
  if (torque.length) {
    host.append(h("h3", {}, "Rider's torque per phase"), table("fes-torque", "Mean torque the rider applied at the crank", [
      ["Phase", (x) => x[0]], ["Mean torque (N m)", (x) => num(x[1], 2), true]], torque));
  }
  const dose = Object.entries(r.stimulation_dose || {});
  if (dose.length) {
    host.append(h("h3", {}, "Stimulation dose per muscle"), table("fes-dose", "Charge delivered, time stimulated and mean current", [
      ["Muscle", ([k]) => h("span", { class: `side-${k.endsWith("left") ? "left" : "right"}` }, k.replace("_", " "))],
      ["Charge (µC)", ([, v]) => num(v.charge_uc, 1), true], ["Time on (s)", ([, v]) => num(v.on_time_s, 1), true],
      ["Mean current when on (mA)", ([, v]) => num(v.mean_current_ma_when_on, 1), true]], dose));
  }
  allOther(host, r, ["segments", "steps", "saturation", "disturbances", "rider_torque_nm_by_phase", "stimulation_dose"]);
  return true;
}

const liveHints = (protocolId) => ({
  livePriority: (d) => (d.stream === ctrlStream(protocolId) && d.unit === "rpm" ? -1 : null),
});

registerProtocol("fes_identification", {
  ...liveHints("fes_identification"),
  basicParams: ["rest_s", "prbs_s", "max_cadence_rpm"],
  live,
  results: identificationResults,
  defaultChannels: (channels) => channels.filter((c) => c.stream === "ctrl_throttle" && c.name === "cadence_mrad_s").map(key),
  trend(r) {
    const out = [];
    if (typeof r.selected?.fit_pct === "number") out.push({ metric: "fit_pct", label: "cadence model fit", unit: "%", value: r.selected.fit_pct });
    if (typeof r.selected?.static_gain_mrad_s_per_v === "number") {
      out.push({ metric: "gain", label: "cadence model gain", unit: "mrad/s per V", value: r.selected.static_gain_mrad_s_per_v });
    }
    return out;
  },
});

registerProtocol("fes_cadence", {
  ...liveHints("fes_cadence"),
  basicParams: ["session", "model", "reference", "level_rpm", "track_s", "active_s", "max_current_ma"],
  live,
  results: cadenceResults,
  defaultChannels: (channels) => channels.filter((c) => c.stream === "ctrl_cadence" && c.unit === "rpm").map(key),
  trend(r) {
    const out = [];
    const rm = (r.segments || []).map((s) => s.rmse_rpm).filter((x) => typeof x === "number");
    if (rm.length) out.push({ metric: "rmse_rpm", label: "cadence RMSE (mean of segments)", unit: "rpm", value: rm.reduce((a, b) => a + b, 0) / rm.length });
    if (typeof r.voltage_trend_active_v_per_min === "number") {
      out.push({ metric: "voltage_trend", label: "motor voltage trend (active)", unit: "V/min", value: r.voltage_trend_active_v_per_min });
    }
    return out;
  },
});
