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
    const rows = [...block.rows, { ...block.mean_row, subject: "Mean |·|" }];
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
      h("tfoot", {}, h("tr", {}, h("td", { colspan: String(1 + 3 * guides.length), class: "muted table-note" },
        "Mean |·|: the mean of the subjects' absolute means (the paper's Mean row, sign dropped: an asymmetry of "
        + "either sign counts as distance from symmetry)."))),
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

/** The per-phase asymmetry (mean ± SD, n) of every guide of the visit (a two-guide visit has both blocks). */
function phaseTable(r) {
  const blocks = r.by_guide && Object.keys(r.by_guide).length ? Object.entries(r.by_guide).map(([g, b]) => [g, b.phases])
    : [[r.guide, r.phases]];
  const both = blocks.length > 1;
  return h("div", { class: "table-wrap" }, h("table", { class: "data", id: "asymmetry-table" },
    h("thead", {}, h("tr", {}, both ? h("th", { scope: "col" }, "Guide") : null, h("th", { scope: "col" }, "Phase"),
      h("th", { scope: "col", class: "num" }, "Swing-time asymmetry SP (%)"),
      h("th", { scope: "col", class: "num" }, "Step-length asymmetry SL (%)"))),
    h("tbody", {}, blocks.flatMap(([g, phases]) => PHASES.filter((p) => phases && phases[p]).map((p) => h("tr", { dataset: { guide: g } },
      both ? h("td", {}, g) : null,
      h("th", { scope: "row" }, p), h("td", { class: "num" }, ms(phases[p].asym_sp_pct)),
      h("td", { class: "num" }, ms(phases[p].asym_sl_pct))))))));
}

/**
 * Live key variables of an A-B-A trial: where the trial is (A1 / B / A2 of which guide, the phase's progress), the
 * gait cycles analysed so far, and the swing-time asymmetry of the last cycles against its target band (the
 * same number and band the patient sees in B; none is shown to the patient in A).
 */
function livePanel(host, ctx) {
  const phases = ctx?.session?.phases || [];
  const where = h("strong", { class: "countdown", id: "aba-where" }, "–");
  const progress = h("progress", { id: "aba-progress", max: "1", value: "0", "aria-label": "Progress of this phase" });
  const cycles = h("strong", { class: "countdown", id: "aba-cycles" }, "0");
  const asym = h("strong", { class: "countdown", id: "aba-asym" }, "–");
  const band = h("div", { class: "hint", id: "aba-band" }, "");
  host.append(h("section", { class: "card", "aria-label": "A-B-A key variables", id: "aba-live" },
    h("h3", {}, "A-B-A trial"),
    h("div", { class: "key-vars" },
      h("div", {}, h("div", { class: "countdown-label" }, "phase"), where, progress),
      h("div", {}, h("div", { class: "countdown-label" }, "gait cycles analysed"), cycles),
      h("div", {}, h("div", { class: "countdown-label" }, "swing-time asymmetry, last 5 cycles (%)"), asym, band))));
  return {
    onFrame(f) {
      const ph = phases.find((p) => p.name === f.phase);
      const role = ph?.role || f.phase || "–";
      where.textContent = `${role === "A2" ? "A'" : role}${ph?.guide && ph.guide !== "none" ? ` · ${ph.guide}` : ""}`;
      if (f.phase_duration_s) progress.value = String(Math.min(1, (f.phase_elapsed_s || 0) / f.phase_duration_s));
      if (typeof f.live?.cycles === "number") cycles.textContent = String(f.live.cycles);
      const d = f.live?.display;
      if (d && typeof d.asymmetry_pct === "number") {
        const [lo, hi] = Array.isArray(d.asymmetry_band_pct) ? d.asymmetry_band_pct : [-10, 10];
        const inside = d.asymmetry_pct >= lo && d.asymmetry_pct <= hi;
        asym.textContent = fmtNum(d.asymmetry_pct, 1);
        band.textContent = `${inside ? "● inside" : "◆ outside"} the target band ${fmtNum(lo, 0)} to ${fmtNum(hi, 0)} %`;
      }
    },
    destroy() {},
  };
}

const GUIDE_TEXT = { therapist: "the therapist", trainer: "the NDT trainer", both: "the therapist, then the NDT trainer" };

registerProtocol("aba_gait", {
  basicParams: ["guide", "visit", "a1_s", "b_s", "a2_s", "rest_phase_s", "force_limit_lb"],

  /** Outcome: NDT Table II (mean (SD) per guide and phase, improved cells bold) and the rope force tracking. */
  summary(host, r) {
    if (!r.phases) return false;
    host.append(h("p", {}, `Paretic side: `, h("strong", { class: `side-${r.paretic_side}` }, r.paretic_side || "–"),
      ` · B guided by ${GUIDE_TEXT[r.visit === "single" ? r.guide : "both"] || r.guide || "–"}`));
    const any = PHASES.some((p) => r.phases[p] && (r.phases[p].asym_sp_pct?.n || r.phases[p].asym_sl_pct?.n));
    if (!any) {
      host.append(h("p", { class: "empty", id: "no-gait-cycles" }, r.partial
        ? "No gait cycle was analysed: the session ended before a phase had complete strides."
        : "No gait cycle was analysed."));
    } else if (r.table_ii) host.append(tableII(r.table_ii));
    if (r.force_tracking_rmse_lb) host.append(h("p", { id: "force-rmse" }, "Rope force tracking RMSE (trainer B): ",
      h("span", { class: "side-left" }, `left ${fmtNum(r.force_tracking_rmse_lb.left, 2)} lb`), " · ",
      h("span", { class: "side-right" }, `right ${fmtNum(r.force_tracking_rmse_lb.right, 2)} lb`)));
    return true;
  },
  /** Key results: Fig. 8 (asymmetry per cycle) and the per-phase table with the number of cycles. */
  results(host, r) {
    if (!r.phases) return false;
    if (Array.isArray(r.cycles) && r.cycles.length) fig8(host, r.cycles);
    if (PHASES.some((p) => r.phases[p] && (r.phases[p].asym_sp_pct?.n || r.phases[p].asym_sl_pct?.n))) {
      host.append(h("h3", {}, "Asymmetry per phase (mean ± SD, cycles)"), phaseTable(r));
    }
    return false;
  },
  live: livePanel,
  mode: (s) => ((s.params?.visit || "single") === "single" ? s.params?.guide || "trainer" : "both"),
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
