// Lokomat work-rate protocols (thesis ch. 4): max_effort, set (step exercise test), iet (incremental exercise test).
// Results keys per API_CONTRACT.md: max_work_rate_w, passive_model {type, order, fit_pct},
// tracking {rmse_w, within_10pct_fraction}.  The live panel shows target vs estimate when the frame's
// live.display carries them (the same object the patient display draws).

import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";


function summary(host, r) {
  const rows = [];
  if (r.max_work_rate_w !== undefined) rows.push(["Maximal work rate", `${fmtNum(r.max_work_rate_w, 1)} W`]);
  if (r.passive_model) rows.push(["Passive force model", `${r.passive_model.type} order ${r.passive_model.order}, fit ${fmtNum(r.passive_model.fit_pct, 1)} %`]);
  if (r.tracking) {
    if (r.tracking.rmse_w !== undefined) rows.push(["Tracking RMSE", `${fmtNum(r.tracking.rmse_w, 2)} W`]);
    if (r.tracking.within_10pct_fraction !== undefined) rows.push(["Time within ±10 % of target", `${fmtNum(100 * r.tracking.within_10pct_fraction, 1)} %`]);
  }
  if (!rows.length) return false;
  host.append(h("table", { class: "data kv", id: "work-rate-summary" }, h("tbody", {}, rows.map(([k, v]) => h("tr", {}, h("th", { scope: "row" }, k), h("td", {}, v))))));
  return false; // the generic tree below still shows everything else
}

function trend(r) {
  const out = [];
  if (typeof r.max_work_rate_w === "number") out.push({ metric: "max_work_rate_w", label: "max work rate", unit: "W", value: r.max_work_rate_w });
  if (typeof r.tracking?.rmse_w === "number") out.push({ metric: "rmse_w", label: "tracking RMSE", unit: "W", value: r.tracking.rmse_w });
  if (typeof r.tracking?.within_10pct_fraction === "number") out.push({ metric: "within_10pct", label: "within ±10 %", unit: "%", value: 100 * r.tracking.within_10pct_fraction });
  return out;
}

/** Clinician's live panel: target and estimate as numbers, from frame.live.display. */
function live(host) {
  const target = h("strong", { class: "countdown", id: "wr-target" }, "–");
  const est = h("strong", { class: "countdown", id: "wr-estimate" }, "–");
  host.append(h("section", { class: "card", "aria-label": "Work rate target and estimate" },
    h("h3", {}, "Work rate"),
    h("div", { class: "grid-2" }, h("div", {}, h("div", { class: "countdown-label" }, "target (W)"), target),
      h("div", {}, h("div", { class: "countdown-label" }, "estimate (W)"), est))));
  return {
    onFrame(f) {
      const d = f.live?.display;
      if (!d) return;
      target.textContent = d.target === null || d.target === undefined ? "–" : fmtNum(d.target, 1);
      est.textContent = d.estimate === null || d.estimate === undefined ? "–" : fmtNum(d.estimate, 1);
    },
    destroy() {},
  };
}

const key = (c) => `${c.stream}.${c.name}`;

/** The stream with a work-rate reference (W) among the recorded channels: the work-rate estimator's. */
function estimateStream(channels) {
  const ref = channels.find((c) => c.role === "reference" && c.unit === "W");
  return ref ? ref.stream : null;
}

/**
 * SET/IET: the target against the estimate the tracking is scored on (results.tracking.estimate: "corrected"),
 * thesis Figs. 4.7-4.9.
 */
function targetVsEstimate(channels) {
  const stream = estimateStream(channels);
  if (!stream) return [];
  const mine = channels.filter((c) => c.stream === stream && c.unit === "W");
  const est = mine.find((c) => c.role === "estimate" && c.name === "corrected_w") || mine.find((c) => c.role === "estimate");
  return [...mine.filter((c) => c.role === "reference"), est].filter(Boolean).map(key);
}

/**
 * Max effort: the work-rate estimate of the bouts only.  Its "target" is the 500 W ceiling of an all-out bout (no
 * set point), which flattened the estimate to the bottom of the plot.
 */
function effortOnly(channels) {
  const stream = estimateStream(channels);
  const mine = channels.filter((c) => c.stream === stream && c.unit === "W" && c.role === "estimate");
  const est = mine.find((c) => c.name === "corrected_w") || mine[0];
  return est ? [key(est)] : [];
}

/** Live: the estimator's stream (target and estimate) before the station's raw streams. */
function livePriority(desc) {
  return desc.stream === "work_rate_estimate" && desc.unit === "W" ? -1 : null;
}

for (const id of ["max_effort", "set", "iet"]) {
  registerProtocol(id, { results: summary, trend, live, livePriority,
    defaultChannels: id === "max_effort" ? effortOnly : targetVsEstimate });
}

