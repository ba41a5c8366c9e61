// aba_gait (NDT paper, A-B-A protocol 3-6-3 min, eqs. 12-13): asymmetry of swing time (SP) and step length (SL)
// per phase, and rope force tracking.  Results per API_CONTRACT.md.

import { staticChart } from "../charts.js";
import { fmtNum, h } from "../dom.js";
import { registerProtocol } from "./registry.js";

const INDEX_TITLES = { asym_sp_pct: "Asymmetry of the swing phases Asym_SP (%)",
  asym_sl_pct: "Asymmetry of the step lengths Asym_SL (%)" };

/** NDT Table II: mean (SD) per guide and phase, improved cells in bold (|mean| below the guide's A1). */
function tableII(t) {
  const blocks = [];
  for (const [index, block] of Object.entries(t)) {
    const rows = [...block.rows, block.mean_row];
    const guides = Object.keys(rows[0]).filter((k) => k !== "subject");
    const head = h("tr", {}, h("th", { scope: "col" }, "Subject"),
      ...guides.flatMap((g) => PHASES.map((p) => h("th", { scope: "col", class: "num" },
        `${p === "A2" ? "A'" : p.slice(0, 1)}${g === "therapist" ? "th" : "mot"}`))));
    const cell = (c) => {
      const txt = c && c.mean !== null && c.mean !== undefined
        ? `${fmtNum(c.mean, 0)} (${c.sd === null || c.sd === undefined ? "–" : fmtNum(c.sd, 0)})` : "–";
      return h("td", { class: `num${c && c.improved ? " improved" : ""}` }, c && c.improved ? h("strong", {}, txt) : txt);
    };
    blocks.push(h("div", { class: "table-wrap" }, h("table", { class: "data table-ii", dataset: { index } },
      h("caption", {}, `${INDEX_TITLES[index] || index}: mean (SD); bold = improved on the guide's A`),
      h("thead", {}, head),
      h("tbody", {}, rows.map((r) => h("tr", {}, h("th", { scope: "row" }, r.subject),
        ...guides.flatMap((g) => PHASES.map((p) => cell(r[g] && r[g][p])))))))));
  }
  return h("section", { id: "table-ii" }, h("h3", {}, "Table II layout (NDT paper)"), ...blocks);
}

/** Fig. 8: the indices of every gait cycle in order, A1 / B / A2 (and both guides of a visit). */
function fig8(host, cycles) {
  const x = cycles.map((_, i) => i + 1);
  const wrap = h("div", { id: "fig8", class: "chart-host", role: "img",
    "aria-label": "Asymmetry per gait cycle: swing time and step length, in cycle order across the phases" });
  host.append(h("h3", {}, "Asymmetry per gait cycle (Fig. 8)"), wrap,
    h("p", { class: "muted" }, phaseRuns(cycles)));
  staticChart(wrap, { x, xLabel: "gait cycle", yLabel: "%", points: true, columns: [
    { label: "Asym_SP (%)", name: "asym_sp_pct", values: cycles.map((c) => c.asym_sp_pct) },
    { label: "Asym_SL (%)", name: "asym_sl_pct", values: cycles.map((c) => c.asym_sl_pct) }] });
}

function phaseRuns(cycles) {
  const runs = [];
  cycles.forEach((c, i) => {
    const key = `${c.guide} ${c.phase}`;
    if (!runs.length || runs[runs.length - 1].key !== key) runs.push({ key, from: i + 1, to: i + 1 });
    else runs[runs.length - 1].to = i + 1;
  });
  return "Cycles " + runs.map((r) => `${r.from}-${r.to}: ${r.key}`).join(" · ");
}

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
    if (r.table_ii) host.append(tableII(r.table_ii));
    if (Array.isArray(r.cycles) && r.cycles.length) fig8(host, r.cycles);
    // the rest (profile, force loop design, per-guide detail) folded away; the per-cycle list is in the plot and CSV
    const rest = Object.fromEntries(Object.entries(r).filter(([k]) => !["cycles", "table_ii", "phases"].includes(k)));
    host.append(h("details", { id: "gait-details" }, h("summary", {}, "All other result values"),
      h("pre", { class: "json" }, JSON.stringify(rest, null, 2))));
    return true;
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
  // live: the asymmetry of each detected cycle first, with a +-10 % band around symmetry (0 %), then the rope
  // forces against their reference; the motor commands after them
  livePriority: (d) => (d.stream === "gait_cycles" && d.unit === "%" ? -2 : d.stream === "force_ref" ? -1 : null),
  liveBand: (d) => (d.stream === "gait_cycles" && d.unit === "%" ? { lo: -10, hi: 10 } : null),
  liveWindowS: (d) => (d.stream === "gait_cycles" ? 600 : null),
  defaultChannels(channels) {
    // live: force reference vs measured per side, and the asymmetry of each detected cycle
    return channels.filter((c) => (c.stream === "force_ref") || (c.stream === "gait_cycles" && /^asym_/.test(c.name)))
      .map((c) => `${c.stream}.${c.name}`);
  },
});
