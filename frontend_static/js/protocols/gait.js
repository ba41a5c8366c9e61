// aba_gait (NDT paper, A-B-A protocol 3-6-3 min, eqs. 12-13): asymmetry of swing time (SP) and step length (SL)
// per phase, and rope force tracking.  Results per API_CONTRACT.md.

import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";

const PHASES = ["A1", "B", "A2"];

function ms(x) {
  if (!x) return "–";
  return `${fmtNum(x.mean, 2)} ± ${fmtNum(x.sd, 2)} (n = ${x.n})`;
}

registerProtocol("aba_gait", {
  results(host, r) {
    if (!r.phases) return false;
    host.append(
      h("p", {}, `Paretic side: `, h("strong", { class: `side-${r.paretic_side}` }, r.paretic_side || "–"),
        ` · guided by the ${r.guide || "–"}`),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "asymmetry-table" },
        h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Phase"),
          h("th", { scope: "col", class: "num" }, "Swing-time asymmetry SP (%)"),
          h("th", { scope: "col", class: "num" }, "Step-length asymmetry SL (%)"))),
        h("tbody", {}, PHASES.filter((p) => r.phases[p]).map((p) => h("tr", {},
          h("th", { scope: "row" }, p), h("td", { class: "num" }, ms(r.phases[p].asym_sp_pct)),
          h("td", { class: "num" }, ms(r.phases[p].asym_sl_pct))))))),
      r.force_tracking_rmse_lb ? h("p", {}, "Rope force tracking RMSE: ",
        h("span", { class: "side-left" }, `left ${fmtNum(r.force_tracking_rmse_lb.left, 2)} lb`), " · ",
        h("span", { class: "side-right" }, `right ${fmtNum(r.force_tracking_rmse_lb.right, 2)} lb`)) : null);
    return false;
  },
  trend(r) {
    const out = [];
    for (const p of PHASES) {
      const ph = r.phases?.[p];
      if (!ph) continue;
      if (typeof ph.asym_sp_pct?.mean === "number") out.push({ metric: `sp_${p}`, label: `SP ${p}`, unit: "%", value: ph.asym_sp_pct.mean });
      if (typeof ph.asym_sl_pct?.mean === "number") out.push({ metric: `sl_${p}`, label: `SL ${p}`, unit: "%", value: ph.asym_sl_pct.mean });
    }
    return out;
  },
  defaultChannels(channels) {
    return channels.filter((c) => /_force_lb/.test(c.name)).map((c) => `${c.stream}.${c.name}`);
  },
});
