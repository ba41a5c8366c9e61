// Lokomat work-rate protocols (thesis ch. 4): max_effort, set (step exercise test), iet (incremental exercise test).
// Results keys per API_CONTRACT.md: max_work_rate_w, passive_model {type, order, fit_pct},
// tracking {rmse_w, within_10pct_fraction}.  The live panel shows target vs estimate when the frame's
// live.display carries them (the same object the patient display draws).

import { fmtClock, fmtNum, h } from "../dom.js";
import { outcomeRows } from "../report.js";
import { registerProtocol } from "./registry.js";


const W = (x, d = 1) => (typeof x === "number" ? `${fmtNum(x, d)} W` : "–");

/**
 * The outcome of a work-rate test (thesis ch. 4): max effort's bout table and maximal work rate (the best bout,
 * thesis 4.3.9); the SET's step level and tracking (4.3.10); the IET's peak work rate (best 30 s mean of the
 * displayed estimate), how its active phase ended and the ramp (4.3.11).
 */
function summary(host, r, ctx) {
  const protocol = ctx?.session?.protocol;
  const rows = [];
  if (protocol === "iet") {
    rows.push(["Peak work rate (best 30 s)", h("strong", {}, W(r.peak_work_rate_w, 1)), "peak_work_rate_w"]);
    const end = r.active_end || {};
    rows.push(["End of the ramp", end.reason
      ? `${end.reason}${typeof end.elapsed_s === "number" ? ` after ${fmtClock(end.elapsed_s)}` : ""}${typeof end.target_w === "number" ? ` (target then ${W(end.target_w)})` : ""}`
      : "–", "end_reason"]);
    if (r.ramp) rows.push(["Ramp", `${fmtNum(r.ramp.slope_w_per_min, 1)} W/min, maximum reached after ${fmtClock(r.ramp.ramp_to_max_s)}`]);
  }
  if (protocol === "set" && typeof r.target_w === "number") {
    rows.push(["Step level", `${W(r.target_w)}${typeof r.step_fraction === "number" ? ` (${fmtNum(100 * r.step_fraction, 0)} % of the maximum)` : ""}`, "target_w"]);
  }
  if (r.max_work_rate_w !== undefined) {
    const label = protocol === "max_effort" ? "Maximal work rate (best bout)" : "Maximal work rate used";
    const prev = typeof r.previous_max_work_rate_w === "number" ? `; before: ${W(r.previous_max_work_rate_w)}` : "";
    rows.push([label, protocol === "max_effort" ? h("strong", {}, `${W(r.max_work_rate_w)}${prev}`)
      : `${W(r.max_work_rate_w)}${r.max_work_rate_source ? ` (from the ${r.max_work_rate_source})` : ""}`, "max_work_rate_w"]);
  }
  if (r.tracking) {
    const t = r.tracking;
    if (typeof t.mean_w === "number") rows.push(["Mean estimate against mean target", `${W(t.mean_w)} against ${W(t.mean_target_w)}`]);
    if (t.rmse_w !== undefined) rows.push(["Tracking RMSE", W(t.rmse_w, 2)]);
    if (t.within_10pct_fraction !== undefined) rows.push(["Time within ±10 % of target", `${fmtNum(100 * t.within_10pct_fraction, 1)} %`]);
  }
  if (r.passive_model) rows.push(["Passive force model", `${r.passive_model.type} order ${r.passive_model.order}, fit ${fmtNum(r.passive_model.fit_pct, 1)} %`]);
  if (!rows.length && !Array.isArray(r.bouts)) return false;
  host.append(outcomeRows(rows, "work-rate-summary"));
  if (Array.isArray(r.bouts) && r.bouts.length) {
    const best = Math.max(...r.bouts.map((b) => b.mean_w ?? -Infinity));
    host.append(h("div", { class: "table-wrap" }, h("table", { class: "data", id: "bout-table" },
      h("caption", {}, "Bouts: mean and peak of the displayed estimate (after the settling time)"),
      h("thead", {}, h("tr", {}, ["Bout", "Mean (W)", "Peak (W)", "Thesis estimate mean (W)", "Samples"].map((c, i) =>
        h("th", { scope: "col", class: i ? "num" : "" }, c)))),
      h("tbody", {}, r.bouts.map((b, i) => h("tr", { class: b.mean_w === best ? "best" : "" },
        h("th", { scope: "row" }, `${i + 1}${b.mean_w === best ? " (best)" : ""}`),
        h("td", { class: "num" }, fmtNum(b.mean_w, 1)), h("td", { class: "num" }, fmtNum(b.peak_w, 1)),
        h("td", { class: "num" }, fmtNum(b.thesis_estimate_mean_w, 1)), h("td", { class: "num" }, String(b.n ?? "–"))))))));
  }
  return true;
}

function trend(r, session) {
  const out = [];
  if (typeof r.peak_work_rate_w === "number") out.push({ metric: "peak_work_rate_w", label: "peak work rate", unit: "W", value: r.peak_work_rate_w });
  if (typeof r.max_work_rate_w === "number" && (!session || session.protocol === "max_effort")) out.push({ metric: "max_work_rate_w", label: "max work rate", unit: "W", value: r.max_work_rate_w });
  if (typeof r.tracking?.rmse_w === "number") out.push({ metric: "rmse_w", label: "tracking RMSE", unit: "W", value: r.tracking.rmse_w });
  if (typeof r.tracking?.within_10pct_fraction === "number") out.push({ metric: "within_10pct", label: "within ±10 %", unit: "%", value: 100 * r.tracking.within_10pct_fraction });
  return out;
}

/** Clinician's live panel: target and estimate as numbers, from frame.live.display. */
function live(host) {
  const target = h("strong", { class: "countdown", id: "wr-target" }, "–");
  const est = h("strong", { class: "countdown", id: "wr-estimate" }, "–");
  const band = h("div", { class: "hint", id: "wr-band" }, "");
  host.append(h("section", { class: "card", "aria-label": "Work rate target and estimate", id: "wr-live" },
    h("h3", {}, "Work rate"),
    h("div", { class: "key-vars" }, h("div", {}, h("div", { class: "countdown-label" }, "target (W)"), target),
      h("div", {}, h("div", { class: "countdown-label" }, "estimate shown to the patient (W)"), est, band))));
  return {
    onFrame(f) {
      const d = f.live?.display;
      if (!d) return;
      const has = (x) => x !== null && x !== undefined;
      target.textContent = has(d.target) ? fmtNum(d.target, 1) : "–";
      est.textContent = has(d.estimate) ? fmtNum(d.estimate, 1) : "–";
      const b = Array.isArray(d.band) ? d.band : null;
      band.textContent = b && has(d.estimate)
        ? `${d.estimate < b[0] ? "▲ below" : d.estimate > b[1] ? "▼ above" : "● within"} the band ${fmtNum(b[0], 1)} to ${fmtNum(b[1], 1)} W`
        : has(d.target) ? "" : "no target: maximal effort";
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

/** The settings a clinician sets for every session; the rest are under "Advanced settings". */
const BASIC = {
  max_effort: ["bouts", "bout_s", "recovery_s", "max_work_rate_w"],
  set: ["active_s", "step_fraction", "max_work_rate_w"],
  iet: ["ramp_to_max_s", "max_active_s", "max_work_rate_w"],
};

for (const id of ["max_effort", "set", "iet"]) {
  registerProtocol(id, { summary, trend, live, livePriority, basicParams: BASIC[id],
    defaultChannels: id === "max_effort" ? effortOnly : targetVsEstimate });
}

