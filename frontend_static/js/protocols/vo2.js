// VO2 identification and control (thesis ch. 5): ARX model fits, the selected model, the RST controller and its
// vector margin, and tracking RMSE.  Results per API_CONTRACT.md.

import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";
import { recordTable } from "./generic.js";

function poly(p) {
  return Array.isArray(p) ? `[${p.map((x) => fmtNum(x, 4)).join(", ")}]` : "–";
}

registerProtocol("vo2_identification", {
  results(host, r) {
    if (!r.models) return false;
    host.append(h("h3", {}, "ARX models (fit %)"), recordTable(r.models.map((m) => ({ na: m.na, nb1: m.nb1, k: m.k, fit_pct: m.fit_pct }))));
    if (r.selected) host.append(h("p", {}, "Selected: A = ", h("code", {}, poly(r.selected.A)), ", B = ", h("code", {}, poly(r.selected.B)), `, k = ${r.selected.k}`));
    return false;
  },
  trend(r) {
    const best = Array.isArray(r.models) ? Math.max(...r.models.map((m) => m.fit_pct)) : null;
    return Number.isFinite(best) ? [{ metric: "best_fit_pct", label: "best ARX fit", unit: "%", value: best }] : [];
  },
});

registerProtocol("vo2_control", {
  results(host, r) {
    if (!r.controller) return false;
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
