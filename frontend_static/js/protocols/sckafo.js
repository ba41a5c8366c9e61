// sckafo_walk (SCKAFO paper; backend/domain/protocols/sckafo_walk.py, sckafo_results.py): the stance-control
// knee-ankle-foot orthosis.  Live: the knee angle against its reference first (eq. 1, tracked in swing), the
// detected part of the gait cycle (Tables 1-2) per leg with the lock that follows from it (Fig. 9: locked in
// stance).  Results: the three controllers side by side (knee RMSE, per swing part), phase detection accuracy and
// latency, lock timing against the true heel strike and toe off, cadence and stride times.

import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";
import { outcomeRows } from "../report.js";

/** Table 2: the right leg's period in each part 1-8 of the cycle (the left leg's part i is the right's i + 4). */
export const PERIODS = ["loading response", "mid stance", "mid stance", "terminal stance", "pre-swing",
  "initial swing", "mid swing", "terminal swing"];
const CONTROLLERS = { i_alpha_pd: "I^α(PD)", pi_lambda: "PI^λ", pid: "integer PID" };

/** The part in a leg's own cycle (sckafo_gait.own_part): right = the part, left = part + 4 (mod 8). */
export function ownPart(part, leg) {
  if (!part) return 0;
  return leg === "right" ? part : ((part + 3) % 8) + 1;
}

/** A leg's period and lock in detected part `part` (Fig. 9: own parts 1-5 stance, locked; 6-8 swing, tracked). */
export function legState(part, leg) {
  const own = ownPart(Math.round(part || 0), leg);
  if (!own) return { own, period: "standing", stance: true };
  return { own, period: PERIODS[own - 1], stance: own <= 5 };
}

const deg = (x, d = 2) => (typeof x === "number" ? `${fmtNum(x, d)}°` : "–");
const ms = (x) => (typeof x === "number" ? `${fmtNum(x, 0)} ms` : "–");

function summary(host, r) {
  if (!r.controllers && !r.phase_detection) return false;
  const pd = r.phase_detection || {};
  const lock = r.lock || {};
  const rows = [
    ["Phase detection accuracy", typeof pd.accuracy === "number" ? `${fmtNum(100 * pd.accuracy, 1)} %` : pd.note || "–", "accuracy"],
    ["Detection latency (median)", ms(pd.latency_ms), "latency"],
    ["Lock after the heel strike (median)", ms(lock.lock_after_heel_strike_ms)],
    ["Release after the toe off (median)", ms(lock.release_after_toe_off_ms)],
    ["Locked in a true swing / unlocked in a true stance", `${fmtNum(lock.locked_in_swing_s, 3)} s / ${fmtNum(lock.unlocked_in_stance_s, 3)} s`, "lock_safety"],
    r.alarms && r.alarms.length ? ["Alarms", r.alarms.join(", ")] : null,
  ];
  host.append(outcomeRows(rows, "sckafo-summary"));
  const walks = Object.entries(r.controllers || {});
  if (walks.length) {
    host.append(h("div", { class: "table-wrap" }, h("table", { class: "data", id: "sckafo-controllers" },
      h("caption", {}, "The controllers side by side (knee tracking while the lock is released, both legs)"),
      h("thead", {}, h("tr", {}, ["Controller", "Knee RMSE", "Initial swing", "Mid swing", "Terminal swing", "Largest |V|",
        "Cadence (steps/min)", "Stride (s)"].map((c, i) => h("th", { scope: "col", class: i ? "num" : "" }, c)))),
      h("tbody", {}, walks.map(([kind, c]) => {
        const part = (name) => (c.by_part || []).find((p) => p.part === name);
        const g = (r.gait || {})[kind] || (r.gait || {})[c.phase] || {};
        return h("tr", { dataset: { controller: kind } }, h("th", { scope: "row" }, CONTROLLERS[kind] || kind),
          h("td", { class: "num" }, deg(c.knee_rmse_deg)),
          ...["initial_swing", "mid_swing", "terminal_swing"].map((n) => h("td", { class: "num" }, deg(part(n)?.rmse_deg))),
          h("td", { class: "num" }, typeof c.max_abs_v === "number" ? `${fmtNum(c.max_abs_v, 2)} V` : "–"),
          h("td", { class: "num" }, fmtNum(g.cadence_steps_min, 1)),
          h("td", { class: "num" }, typeof g.stride_s_mean === "number" ? `${fmtNum(g.stride_s_mean, 2)} ± ${fmtNum(g.stride_s_sd, 2)}` : "–"));
      })))));
  }
  return true;
}

function results(host, r) {
  const paper = r.paper_simulation || {};
  const kinds = Object.keys(paper).filter((k) => k !== "paper_mse");
  if (kinds.length) {
    host.append(h("h3", {}, "Figs. 13-14 set-up: the controllers on the motor model over a whole cycle (no lock)"),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "sckafo-paper" },
        h("thead", {}, h("tr", {}, ["Controller", "MSE here (rad²)", "RMSE here", "Paper's MSE (unit not stated)"].map((c, i) =>
          h("th", { scope: "col", class: i ? "num" : "" }, c)))),
        h("tbody", {}, kinds.map((k) => h("tr", {}, h("th", { scope: "row" }, CONTROLLERS[k] || k),
          h("td", { class: "num" }, fmtNum(paper[k].mse_rad2, 6)), h("td", { class: "num" }, deg(paper[k].rmse_deg, 3)),
          h("td", { class: "num" }, fmtNum(paper.paper_mse?.[k], 4))))))));
  }
  return false;
}

function trend(r) {
  const out = [];
  for (const [kind, c] of Object.entries(r.controllers || {})) {
    if (typeof c.knee_rmse_deg === "number") out.push({ metric: `rmse_${kind}`, label: `knee RMSE ${CONTROLLERS[kind] || kind}`, unit: "deg", value: c.knee_rmse_deg });
  }
  if (typeof r.phase_detection?.accuracy === "number") out.push({ metric: "detection_accuracy", label: "phase detection accuracy", unit: "%", value: 100 * r.phase_detection.accuracy });
  return out;
}

/** Live: each leg's detected period and its lock (large), the sensor fault if any. */
function live(host) {
  const legBox = (leg) => {
    const period = h("strong", { class: "countdown sckafo-period", id: `sckafo-period-${leg}` }, "–");
    const lock = h("span", { class: "badge", id: `sckafo-lock-${leg}` }, "–");
    return { period, lock, el: h("div", { class: `sckafo-leg side-${leg}` }, h("div", { class: "countdown-label" }, `${leg} leg`), period, h("div", {}, lock)) };
  };
  const L = legBox("left");
  const R = legBox("right");
  const part = h("span", { id: "sckafo-part" }, "–");
  const fault = h("p", { class: "form-error", id: "sckafo-fault", role: "alert", hidden: true },
    "Foot-sensor fault: both knees are locked.");
  host.append(h("section", { class: "card", "aria-label": "Gait phase and knee lock", id: "sckafo-live" },
    h("h3", {}, "Gait phase (Tables 1-2) and knee lock (Fig. 9) · part ", part, " of 8"),
    fault, h("div", { class: "grid-2" }, L.el, R.el)));
  return {
    onFrame(f) {
      const d = f.live?.display;
      if (!d || typeof d.part !== "number") return;
      part.textContent = d.part ? String(Math.round(d.part)) : "–";
      for (const [leg, box] of [["left", L], ["right", R]]) {
        const s = legState(d.part, leg);
        box.period.textContent = s.period;
        box.lock.textContent = s.stance ? "locked (stance)" : "free (swing: tracking)";
        box.lock.className = `badge ${s.stance ? "state-paused" : "state-running"}`;
      }
      fault.hidden = !d.fault;
    },
    destroy() {},
  };
}

registerProtocol("sckafo_walk", {
  basicParams: ["walk_s", "rest_s", "include_pid", "toe_off_deg", "peak_deg", "extended_deg"],

  summary, results, trend, live,
  // the knee angle against its reference first, then the detected part; the motor voltages after them
  livePriority: (d) => (d.unit === "deg" && d.part === "knee" ? -2 : d.stream === "gait" && d.name === "part" ? -1 : null),
  defaultChannels: (channels) => channels.filter((c) => c.part === "knee" && c.unit === "deg" && c.side === "right")
    .map((c) => `${c.stream}.${c.name}`),
});
