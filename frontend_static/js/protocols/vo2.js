// VO2 identification and control (thesis ch. 5): ARX model fits, the selected model, the RST controller and its
// vector margin, and tracking RMSE.  Results per API_CONTRACT.md.

import { staticChart } from "../charts.js";
import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";
import { recordTable } from "./generic.js";
import { outcomeRows } from "../report.js";

function poly(p) {
  return Array.isArray(p) ? `[${p.map((x) => fmtNum(x, 4)).join(", ")}]` : "–";
}

const VO2_STREAMS = new Set(["vo2_loop", "breath"]);
const key = (c) => `${c.stream}.${c.name}`;

/** Live: the 20 s VO2 average against its reference and ideal response first, over the whole session. */
const liveHints = {
  live: livePanel,
  livePriority: (d) => (d.stream === "vo2_loop" && d.unit === "ml/min" ? -2 : d.stream === "breath" && d.unit === "ml/min" ? -1 : null),
  liveWindowS: (d) => (VO2_STREAMS.has(d.stream) ? Infinity : null),
};

/**
 * Live key variables of a VO2 session: the newest 20 s VO2 average against its reference and the ideal response
 * (thesis Fig. 5.10), the breath-by-breath value, the work-rate target the controller sets, the heart rate against
 * its ceiling.  The chart of the whole session is the first live chart (liveHints).
 */
function livePanel(host) {
  const cell = (id, label) => {
    const v = h("strong", { class: "countdown", id }, "–");
    return [v, h("div", {}, h("div", { class: "countdown-label" }, label), v)];
  };
  const [avg, avgEl] = cell("vo2-avg", "VO2, 20 s average (ml/min)");
  const [ref, refEl] = cell("vo2-ref", "reference (ml/min)");
  const [ideal, idealEl] = cell("vo2-ideal", "ideal response (ml/min)");
  const [target, targetEl] = cell("vo2-target-w", "work-rate target (W)");
  const [hr, hrEl] = cell("vo2-hr", "heart rate (1/min)");
  host.append(h("section", { class: "card", "aria-label": "VO2 key variables", id: "vo2-live" }, h("h3", {}, "Oxygen uptake"),
    h("div", { class: "key-vars" }, avgEl, refEl, idealEl, targetEl, hrEl)));
  const n = (x, d = 0) => (typeof x === "number" ? fmtNum(x, d) : "–");
  return {
    onFrame(f) {
      const v = f.live?.vo2;
      if (!v) return;
      avg.textContent = n(v.average_ml_min);
      ref.textContent = n(v.reference_ml_min);
      ideal.textContent = n(v.ideal_ml_min);
      target.textContent = n(v.target_w, 1);
      hr.textContent = typeof v.hr_bpm === "number" ? `${n(v.hr_bpm)}${typeof v.hr_ceiling_bpm === "number" ? ` / ${n(v.hr_ceiling_bpm)}` : ""}` : "–";
    },
    destroy() {},
  };
}

/** Recorded VO2 (20 s average) with its reference and ideal response (thesis Fig. 5.10), when recorded. */
function vo2VsReference(channels) {
  const loop = channels.filter((c) => c.stream === "vo2_loop" && c.unit === "ml/min");
  const out = [...loop.filter((c) => c.role === "estimate"), ...loop.filter((c) => c.role === "reference")];
  return (out.length ? out : channels.filter((c) => c.unit === "ml/min")).map(key);
}

/**
 * The selected ARX model's simulated output against the measured 20 s VO2 (thesis eq. 2.8 with y-hat fed back,
 * as backend/domain/design/arx.py simulate_arx): deviations from the operating point (eqs. 2.1-2.2), zero initial
 * state, over the whole record; the validation part starts at `split_index`.
 */
export function arxSimulate(A, B, k, du) {
  const b = [...new Array(k).fill(0), ...B];
  const y = [];
  for (let t = 0; t < du.length; t += 1) {
    let v = 0;
    for (let j = 0; j < b.length; j += 1) if (t - j >= 0) v += b[j] * du[t - j];
    for (let i = 1; i < A.length; i += 1) if (t - i >= 0) v -= A[i] * y[t - i];
    y.push(v / A[0]);
  }
  return y;
}

function modelFitPlot(host, r) {
  const d = r.data;
  const m = r.selected;
  if (!d || !m || !Array.isArray(d.u_w) || !Array.isArray(d.y_ml_min) || !Array.isArray(m.A) || !Array.isArray(m.B)) return;
  const op = r.operating_point || {};
  const u0 = typeof op.u0_w === "number" ? op.u0_w : d.u_w.reduce((a, b) => a + b, 0) / d.u_w.length;
  const y0 = typeof op.y0_ml_min === "number" ? op.y0_ml_min : d.y_ml_min.reduce((a, b) => a + b, 0) / d.y_ml_min.length;
  const yHat = arxSimulate(m.A, m.B, m.k, d.u_w.map((u) => u - u0)).map((v) => v + y0);
  const ts = d.sample_time_s || r.averaging_period_s || 20;
  const x = d.y_ml_min.map((_, i) => (d.t0_s || 0) + i * ts);
  const wrap = h("div", { class: "chart-host", id: "vo2-model-fit", role: "img",
    "aria-label": "Measured VO2 and the selected ARX model's simulated VO2 over the identification record" });
  host.append(h("h3", {}, `Model against measurement: ${m.name || "selected model"}, validation fit ${fmtNum(m.fit_pct, 1)} %`), wrap,
    h("p", { class: "muted" }, `20 s averages; the model is simulated from the work rate alone (eq. 2.8)`
      + `${typeof r.split_index === "number" ? `; samples from ${fmtNum(x[r.split_index] ?? 0, 0)} s were not used to estimate it` : ""}.`));
  window.__rehabloop.vo2ModelPlot = staticChart(wrap, { x, xLabel: "session time (s)", yLabel: "ml/min", points: true, columns: [
    { label: "measured VO2 (ml/min)", values: d.y_ml_min },
    { label: "model VO2 (ml/min)", values: yHat, style: { stroke: "#b84e00", dash: [8, 4] } }] });
}

/** "x (95 % interval lo-hi) unit"; a lower bound at or below 0 (a positive quantity the record does not pin down)
 * is said so, not printed as a negative time or gain. */
function withInterval(x, ci, digits, unit) {
  if (typeof x !== "number") return "–";
  const v = `${fmtNum(x, digits)} ${unit}`;
  if (!Array.isArray(ci) || typeof ci[0] !== "number" || typeof ci[1] !== "number") return v;
  if (ci[0] <= 0) return `${v} (95 % interval up to ${fmtNum(ci[1], digits)} ${unit}; the record does not bound it from below)`;
  return `${v} (95 % interval ${fmtNum(ci[0], digits)}-${fmtNum(ci[1], digits)} ${unit})`;
}

/**
 * The model the controller is designed on (issue 15: the unbiased one, with its gain and time constant and their
 * confidence intervals), as outcome rows: the continuous-time kinetics fitted on the breaths (phase I + delay +
 * phase II) or the Box-Jenkins fallback, and whether hyperventilation episodes were found and taken as a measured
 * input (the excess CO2 output).  Exported for the browser test.
 */
export function designModelRows(dm) {
  if (!dm || typeof dm !== "object") return [["Model for the controller", "none identified (the control session falls back to thesis eq. 5.2)", "design_model"]];
  const kinetics = dm.method === "ct_kinetics";
  const rows = [
    ["Model for the controller", kinetics ? "oxygen-uptake kinetics fitted on the breaths (phase I, delay, phase II)" : (dm.name || dm.method || "–"), "design_model"],
    ["Static gain", withInterval(dm.static_gain_ml_min_per_w, dm.gain_ci, 2, "ml/min per W"), "design_gain"],
    ["Time constant", withInterval(dm.time_constant_s, dm.time_constant_ci_s, 0, "s"), "design_tau"],
  ];
  if (typeof dm.delay_s === "number") rows.push(["Transport delay", `${fmtNum(dm.delay_s, 1)} s`]);
  const md = dm.continuous?.measured_disturbance;
  if (md && md.used) {
    const w = md.without_regressor || {};
    const g = Array.isArray(md.gain_ml_min_per_ml_min) ? md.gain_ml_min_per_ml_min[0] : null;
    rows.push(["Hyperventilation", `episodes found and taken into account: the excess CO2 output is a measured input of the model`
      + `${typeof g === "number" ? ` (${fmtNum(g, 2)} ml/min of VO2 per ml/min of excess CO2)` : ""}`
      + `${typeof w.static_gain_ml_min_per_w === "number" ? `; without it the gain would read ${fmtNum(w.static_gain_ml_min_per_w, 2)} ml/min per W` : ""}`, "hyperventilation"]);
  } else if (md) {
    rows.push(["Hyperventilation", "no episodes found in the gas exchange", "hyperventilation"]);
  }
  return rows;
}

registerProtocol("vo2_identification", {
  ...liveHints,
  basicParams: ["prbs_s", "max_work_rate_w", "vo2_peak_ml_min", "hr_ceiling_bpm"],
  defaultChannels: vo2VsReference,
  cardiopulmonary: true,
  /** Outcome: the model the controller will be designed on (issue 15), then Table 5.2's ARX selection (thesis eq. 2.8). */
  summary(host, r) {
    if (!r.models) return false;
    const m = r.selected || {};
    host.append(outcomeRows([
      ...designModelRows(r.design_model),
      ["ARX selection (thesis Table 5.2)", m.name || (m.A ? `ARX na=${m.A.length - 1}, nb=${m.B.length}, k=${m.k}` : "–"), "selected"],
      ["ARX validation fit", `${fmtNum(m.fit_pct, 1)} %`, "fit_pct"],
      ["ARX static gain (least squares)", typeof m.static_gain_ml_min_per_w === "number" ? `${fmtNum(m.static_gain_ml_min_per_w, 2)} ml/min per W` : "–"],
      ["Models compared", String(r.models.length)],
    ], "vo2-ident-summary"));
    return true;
  },
  results(host, r) {
    if (!r.models) return false;
    modelFitPlot(host, r);
    host.append(h("h3", {}, "ARX models (fit %)"), recordTable(r.models.map((m) => ({ na: m.na, nb1: m.nb1, k: m.k, fit_pct: m.fit_pct }))));
    if (r.selected) host.append(h("p", {}, "Selected: A = ", h("code", {}, poly(r.selected.A)), ", B = ", h("code", {}, poly(r.selected.B)), `, k = ${r.selected.k}`));
    return false;
  },
  trend(r) {
    const best = Array.isArray(r.models) ? Math.max(...r.models.map((m) => m.fit_pct)) : null;
    return Number.isFinite(best) ? [{ metric: "best_fit_pct", label: "best ARX fit", unit: "%", value: best }] : [];
  },
});

/** Which model the RST was designed on, with its gain (and interval when identified). Exported for the browser test. */
export function designedOnText(dm) {
  const src = dm.source || dm.name || dm.method || "–";
  const g = typeof dm.static_gain_ml_min_per_w === "number" ? withInterval(dm.static_gain_ml_min_per_w, dm.gain_ci, 2, "ml/min per W") : null;
  const tau = typeof dm.time_constant_s === "number" ? withInterval(dm.time_constant_s, dm.time_constant_ci_s, 0, "s") : null;
  return [src, g ? `static gain ${g}` : null, tau ? `time constant ${tau}` : null].filter(Boolean).join("; ");
}

/** The closed loop's 10-90 % rise time, measured against designed, and without the hyperventilation episodes when
 * the model has them as a measured input (vo2_control_results.disturbance_corrected_rise). Exported for the test. */
export function riseTimeText(rt) {
  const s = (x) => (typeof x === "number" ? `${fmtNum(x, 0)} s` : "–");
  // one reading: the fitted step response first (analysis/step_response_fit.py), the first crossings beside it;
  // results stored before the fit have only the first crossings
  const one = (m) => {
    if (!("measured_fit" in m)) return `measured ${s(m.measured)}`;
    let fit = "–";
    if (typeof m.measured_fit === "number") {
      fit = `${s(m.measured_fit)} (fitted step response${m.fit?.beyond_window ? ", its 90 % after the step's end" : ""})`;
    } else if (m.fit && typeof m.fit.final_value === "number") {
      fit = `90 % not reached (the fitted response levels off at ${fmtNum(100 * m.fit.final_value, 0)} %)`;
    }
    return `${fit}; first crossings ${s(m.measured)}`;
  };
  const dc = rt.disturbance_corrected;
  const hasDc = dc && (typeof dc.measured === "number" || typeof dc.measured_fit === "number");
  if (!("measured_fit" in rt)) {
    return `measured ${s(rt.measured)}`
      + (hasDc ? ` (${s(dc.measured)} without the hyperventilation episodes, estimated from the excess CO2)` : "")
      + `, designed ${s(rt.designed)}`;
  }
  return one(rt)
    + (hasDc ? `. Without the hyperventilation episodes (estimated from the excess CO2): ${one(dc)}` : "")
    + `. Designed ${s(rt.designed)}`;
}

/** The arming rule's check over the model's confidence region (vo2_design.uncertainty_check), in words. */
export function uncertaintyText(u) {
  if (!u.checked) return `not checked: ${u.reason || "no parameter covariance"}`;
  const band = Array.isArray(u.rise_time_band_s) ? ` (band ${fmtNum(u.rise_time_band_s[0], 0)}-${fmtNum(u.rise_time_band_s[1], 0)} s)` : "";
  const range = Array.isArray(u.rise_time_range_s) ? `rise time ${fmtNum(u.rise_time_range_s[0], 0)}-${fmtNum(u.rise_time_range_s[1], 0)} s${band}` : "";
  return u.passed ? `passed: stable over the ${fmtNum(100 * (u.level || 0.95), 0)} % region, ${range}`
    : `failed: ${u.reason || [u.n_unstable ? `${u.n_unstable} unstable` : null, range].filter(Boolean).join(", ")}`;
}

registerProtocol("vo2_control", {
  ...liveHints,
  basicParams: ["active_s", "square_period_s", "reference_low_fraction", "reference_high_fraction", "design_model",
    "max_work_rate_w", "vo2_peak_ml_min", "hr_ceiling_bpm"],
  defaultChannels: vo2VsReference,
  cardiopulmonary: true,
  /** Outcome: VO2 tracking against the reference and the ideal response (thesis 5.3), the controller's margin. */
  summary(host, r) {
    if (!r.controller && !r.tracking) return false;
    const t = r.tracking || {};
    const rt = r.rise_time_s || {};
    host.append(outcomeRows([
      ["VO2 tracking RMSE", `${fmtNum(t.rmse_ml_min, 1)} ml/min (against the ideal response ${fmtNum(t.rmse_vs_ideal_ml_min, 1)} ml/min)`, "rmse_ml_min"],
      ["Mean error", `${fmtNum(t.mean_error_ml_min, 1)} ml/min over ${t.n ?? "–"} 20 s averages`],
      r.reference?.levels_ml_min ? ["Reference levels", `${r.reference.levels_ml_min.map((x) => fmtNum(x, 0)).join(" / ")} ml/min`
        + (r.reference.levels_work_rate_w ? ` (about ${r.reference.levels_work_rate_w.map((x) => fmtNum(x, 0)).join(" / ")} W)` : "")] : null,
      ["Rise time 10-90 %", riseTimeText(rt), "rise_time"],
      ["Vector margin", fmtNum(r.vector_margin, 2), "vector_margin"],
      r.design_model ? ["Designed on", designedOnText(r.design_model), "designed_on"] : null,
      r.arming?.uncertainty ? ["Check over the model's uncertainty", uncertaintyText(r.arming.uncertainty), "uncertainty_check"] : null,
      r.saturation ? ["Work rate at its limits", `${fmtNum(100 * (r.saturation.fraction_of_active_periods || 0), 0)} % of the active periods`] : null,
    ], "vo2-control-summary"));
    return true;
  },
  results(host, r) {
    if (!r.controller) return false;
    host.append(h("h3", {}, "RST controller"));
    host.append(h("table", { class: "data kv" }, h("tbody", {},
      h("tr", {}, h("th", { scope: "row" }, "R"), h("td", {}, h("code", {}, poly(r.controller.R)))),
      h("tr", {}, h("th", { scope: "row" }, "S"), h("td", {}, h("code", {}, poly(r.controller.S)))),
      h("tr", {}, h("th", { scope: "row" }, "T"), h("td", {}, h("code", {}, poly(r.controller.T)))),
      h("tr", {}, h("th", { scope: "row" }, "Vector margin"), h("td", {}, fmtNum(r.vector_margin, 2))),
      r.tracking ? h("tr", {}, h("th", { scope: "row" }, "Tracking RMSE"), h("td", {}, `${fmtNum(r.tracking.rmse_ml_min, 1)} ml/min (vs ideal ${fmtNum(r.tracking.rmse_vs_ideal_ml_min, 1)} ml/min)`)) : null)));
    return false;
  },
  trend(r) {
    const out = [];
    if (typeof r.tracking?.rmse_ml_min === "number") out.push({ metric: "rmse_ml_min", label: "VO2 tracking RMSE", unit: "ml/min", value: r.tracking.rmse_ml_min });
    if (typeof r.vector_margin === "number") out.push({ metric: "vector_margin", label: "vector margin", unit: "", value: r.vector_margin });
    return out;
  },
});
