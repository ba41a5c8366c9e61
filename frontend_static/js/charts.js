// uPlot charts: live ones fed by WebSocket frames (drawn at most once per animation frame, newest data only), and
// static ones for recorded samples and trends.  uPlot is the global from /static/vendor/uplot (no build step).

import { ChannelBook, groupOf, labelOf, seriesStyle } from "./descriptors.js";
import { h } from "./dom.js";
import { latency } from "./metrics.js";

const AXIS = { stroke: "#1a1f24", font: "14px system-ui, sans-serif", labelFont: "600 14px system-ui, sans-serif",
  grid: { stroke: "#d5dbe1", width: 1 }, ticks: { stroke: "#a9b3bd", width: 1 } };

/** a pause between two samples longer than this is drawn as a gap */
const GAP_S = 0.25;

export function uplotAvailable() {
  return typeof window.uPlot === "function";
}

function missing(host) {
  host.appendChild(h("p", { class: "form-error", role: "alert" },
    "The chart library (uPlot) is not installed on this server: run `make setup`."));
}

function widthOf(el) {
  return Math.max(280, Math.floor(el.getBoundingClientRect().width || el.parentElement?.clientWidth || 600));
}

/** Roles of the channels a clinician reads first: what the session is trying to do and how close it gets. */
const ROLE_RANK = { reference: 0, estimate: 1, force: 2, tared_force: 2, joint_angle: 2, measured: 2, command: 3,
  flag: 4, status: 5, marker: 6 };

/** Shortest and longest live window (s) a channel gets from its stream's rate. */
const MIN_WINDOW_S = 10;
const MAX_WINDOW_S = 1800;
/** A live chart holds at least this many samples of its stream (a 20 s VO2 average: 60 samples = 20 min). */
const WINDOW_SAMPLES = 60;

/** Choices of the per-chart window selector (s; Infinity = the whole session). */
export const WINDOW_CHOICES = [10, 30, 120, 600, 1800, Infinity];

/** The live window of a channel: `WINDOW_SAMPLES` of its stream (from the descriptor's rate), within bounds. */
export function windowForRate(rateHz, fallbackS = MIN_WINDOW_S) {
  if (!(rateHz > 0)) return fallbackS;
  return Math.min(MAX_WINDOW_S, Math.max(MIN_WINDOW_S, WINDOW_SAMPLES / rateHz));
}

/**
 * Where a channel goes on the live page: rank (lower first) from its role, or the protocol's own `livePriority`
 * hook (a number, or null to keep the role's); markers and bookkeeping values go to the collapsed raw section.
 */
export function rankOf(desc, hints = {}) {
  const p = hints.livePriority ? hints.livePriority(desc) : null;
  if (typeof p === "number") return p;
  return ROLE_RANK[desc.role] ?? 2;
}

/** Units as the SI writes them (a device may declare "khz"). */
export function unitText(unit) {
  const u = String(unit || "");
  const fixed = { khz: "kHz", hz: "Hz", mhz: "MHz", kn: "kN" };
  return fixed[u.toLowerCase()] || u;
}

/**
 * Live charts for every channel a session streams.  `setChannels(descriptors)` (the live socket's first message)
 * says what each channel is: the charts group by stream and unit and colour by side from it, and are ordered by
 * the channels' roles (a chart with a reference or an estimate first, measurements, then commands, flags as 0/1
 * step charts; markers and status values into `rawHost`, a collapsed section).  Each chart keeps its own time
 * window: `hints.liveWindowS(desc)` (the protocol's), else WINDOW_SAMPLES of its stream's rate, at least
 * `windowS`.  `addFrame(frame)` appends the frame's new points; the charts redraw on the next animation frame
 * only (several frames between two paints are drawn once).
 */
export class LiveCharts {
  constructor(host, { windowS = 10, heightPx = 210, channels = null, rawHost = null, hints = {} } = {}) {
    this.host = host;
    this.rawHost = rawHost;
    this.hints = hints;
    this.onRaw = null; // called with the number of raw charts when one is added
    this.channels = channels || new ChannelBook();
    this.windowS = windowS;
    this.heightPx = heightPx;
    this.groups = new Map();
    this.raf = 0;
    this.seq = 0;
    this.pendingWallMs = null; // wall time of the newest sample not drawn yet (latency measurement)
    this.ok = uplotAvailable();
    if (!this.ok) missing(host);
    this.resize = new ResizeObserver(() => {
      for (const g of this.groups.values()) if (g.plot) g.plot.setSize({ width: widthOf(g.box), height: this.heightPx });
    });
    this.resize.observe(host);
  }

  /** The descriptors of one chart group (every channel of its stream and unit). */
  _members(meta) {
    const out = [];
    for (const d of this.channels.byKey.values()) if (groupOf(d).id === meta.id) out.push(d);
    return out;
  }

  /** The live window (s) of a group: the protocol's hint, else from its stream's rate. */
  _windowOf(members) {
    let w = 0;
    for (const d of members) {
      const hint = this.hints.liveWindowS ? this.hints.liveWindowS(d) : null;
      w = Math.max(w, typeof hint === "number" ? hint : windowForRate(d.rate_hz, this.windowS));
    }
    return Math.max(this.windowS, w || this.windowS);
  }

  /** The session's channel descriptors (a new list rebuilds the charts: units or sides may have changed). */
  setChannels(list) {
    const sig = JSON.stringify(list);
    if (sig === this.channelsSig) return; // a reconnection sends the same descriptors again: keep the history
    this.channelsSig = sig;
    this.channels.set(list);
    for (const g of this.groups.values()) {
      if (g.plot) g.plot.destroy();
      g.card.remove();
    }
    this.groups.clear();
  }

  addFrame(frame) {
    if (!this.ok || !frame.series) return;
    this.seq += 1;
    for (const [key, [ts, vs]] of Object.entries(frame.series)) {
      if (!ts.length) continue;
      const meta = groupOf(this.channels.get(key));
      const g = this.groups.get(meta.id) || this._newGroup(meta);
      if (g.frameSeq !== this.seq) {
        // first channel of this group in this frame: append the stream's time stamps (shared by its channels)
        g.frameSeq = this.seq;
        const last = g.t.length ? g.t[g.t.length - 1] : null;
        if (ts.length > 1) g.dt = g.dt ? 0.9 * g.dt + 0.1 * ((ts[ts.length - 1] - ts[0]) / (ts.length - 1)) : (ts[ts.length - 1] - ts[0]) / (ts.length - 1);
        if (last !== null) {
          const spacing = ts[0] - last;
          const dt = g.rateHz > 0 ? Math.max(g.dt || 0, 1 / g.rateHz) : g.dt;
          if (dt && spacing > Math.max(GAP_S, 4 * dt)) {
            // no samples for a while (protocol paused, dropout): a null point breaks the line instead of bridging it
            g.t.push((last + ts[0]) / 2);
            for (const c of g.cols) c.push(null);
          } else if (ts.length === 1) g.dt = g.dt ? 0.9 * g.dt + 0.1 * spacing : spacing; // slow streams
        }
        g.base = g.t.length;
        for (const t of ts) g.t.push(t);
        for (const c of g.cols) for (let i = 0; i < ts.length; i += 1) c.push(null);
      }
      let col = g.keys.indexOf(key);
      if (col < 0) {
        g.keys.push(key);
        g.cols.push(new Array(g.t.length).fill(null));
        col = g.keys.length - 1;
        g.rebuild = true;
      }
      const c = g.cols[col];
      for (let i = 0; i < vs.length && g.base + i < c.length; i += 1) c[g.base + i] = vs[i];
      g.dirty = true;
    }
    for (const g of this.groups.values()) this._trim(g);
    if (frame.sample_wall_time_s) this.pendingWallMs = frame.sample_wall_time_s * 1000;
    this._schedule();
  }

  _newGroup(meta) {
    const members = this._members(meta);
    const known = members.length ? members : [{ role: "measured", rate_hz: null }];
    const rank = Math.min(...known.map((d) => rankOf(d, this.hints)));
    const flag = known.every((d) => d.role === "flag");
    const raw = Boolean(this.rawHost) && rank >= ROLE_RANK.status;
    const windowS = this._windowOf(known);
    const band = this.hints.liveBand ? known.map((d) => this.hints.liveBand(d)).find(Boolean) || null : null;
    const rateHz = Math.max(0, ...known.map((d) => d.rate_hz || 0));
    const unit = unitText(meta.unit);
    const box = h("div", { class: "chart-host", dataset: { group: meta.id } });
    const same = (w) => w === windowS || Math.abs(w - windowS) < 1e-6;
    const choices = WINDOW_CHOICES.some(same) ? WINDOW_CHOICES
      : [...WINDOW_CHOICES, windowS].sort((x, y) => x - y);
    const sel = h("select", { class: "window-select", "aria-label": `Time window of the ${meta.title} chart` },
      choices.map((w) => h("option", { value: String(w), selected: same(w) }, windowText(w))));
    const card = h("section", { class: "card chart-card", dataset: { group: meta.id, rank: String(rank), window: String(windowS) },
      "aria-label": `Live chart ${meta.title} (${unit || "no unit"})` },
    h("div", { class: "chart-head" }, h("h3", {}, `${meta.title}`, h("span", { class: "muted" }, unit ? ` (${unit})` : "")),
      sel), box);
    const target = raw ? this.rawHost : this.host;
    // ordered by rank; equal ranks keep the order they first streamed in
    const after = Array.from(target.children).find((c) => Number(c.dataset.rank) > rank);
    target.insertBefore(card, after || null);
    const g = { ...meta, unit, box, card, keys: [], cols: [], t: [], plot: null, dirty: false, rebuild: true,
      frameSeq: -1, base: 0, rank, flag, raw, windowS, band, rateHz };
    sel.addEventListener("change", () => {
      g.windowS = Number(sel.value);
      card.dataset.window = sel.value;
    });
    this.groups.set(meta.id, g);
    if (raw && this.onRaw) this.onRaw(this.rawHost.children.length);
    return g;
  }

  _trim(g) {
    const n = g.t.length;
    if (!n) return;
    if (!Number.isFinite(g.windowS)) return;
    const cutoff = g.t[n - 1] - g.windowS;
    if (g.t[0] >= cutoff - 0.5) return; // trim in steps of 0.5 s, not on every frame
    let lo = 0;
    let hi = n - 1;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (g.t[mid] < cutoff) lo = mid + 1;
      else hi = mid;
    }
    g.t.splice(0, lo);
    for (const c of g.cols) c.splice(0, lo);
  }

  _schedule() {
    if (!this.raf) this.raf = requestAnimationFrame(() => this.draw());
  }

  draw() {
    this.raf = 0;
    let drew = false;
    for (const g of this.groups.values()) {
      if (!g.dirty) continue;
      g.dirty = false;
      const data = [g.t.slice(), ...g.cols.map((c) => c.slice())];
      if (g.rebuild || !g.plot) {
        g.rebuild = false;
        if (g.plot) g.plot.destroy();
        g.plot = new window.uPlot(this._opts(g), data, g.box);
      } else {
        g.plot.setData(data);
      }
      drew = true;
    }
    if (drew && this.pendingWallMs !== null) {
      // uPlot repaints in a microtask after setData: measure when that has run (still before the paint)
      const wallMs = this.pendingWallMs;
      this.pendingWallMs = null;
      queueMicrotask(() => queueMicrotask(() => latency.record("dashboard", wallMs)));
    }
  }

  _opts(g) {
    // a sample a second or fewer (a 20 s VO2 average, one per gait cycle): show the points, a lone one has no line
    const slow = g.rateHz > 0 && g.rateHz <= 1;
    const stepped = g.flag && window.uPlot.paths && window.uPlot.paths.stepped ? window.uPlot.paths.stepped({ align: 1 }) : undefined;
    const band = g.band;
    return {
      width: widthOf(g.box), height: this.heightPx,
      scales: { x: { time: false }, ...(g.flag ? { y: { range: [-0.1, 1.1] } } : {}) },
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      series: [{ label: "t (s)", value: (u, v) => (v === null ? "–" : v.toFixed(2)) },
        ...g.keys.map((key, i) => {
          const desc = this.channels.get(key);
          const st = seriesStyle(desc, i);
          return { label: seriesLabel(desc), stroke: st.stroke, width: 2, dash: st.dash || undefined, paths: stepped,
            points: { show: slow, size: 7, fill: st.stroke },
            value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(3)) };
        })],
      axes: [{ ...AXIS, label: "session time (s)" },
        { ...AXIS, label: g.unit || "", size: 64,
          ...(g.flag ? { splits: () => [0, 1], values: (u, vals) => vals.map((x) => (x ? "on" : "off")) } : {}) }],
      hooks: band ? { drawClear: [(u) => drawBand(u, band)] } : {},
    };
  }

  destroy() {
    cancelAnimationFrame(this.raf);
    this.resize.disconnect();
    for (const g of this.groups.values()) if (g.plot) g.plot.destroy();
    this.groups.clear();
  }
}

function windowText(w) {
  if (w === Infinity) return "whole session";
  if (w >= 60) return `${Math.round((w / 60) * 10) / 10} min`;
  return `${Math.round(w)} s`;
}

/** A series label: the channel's name without a trailing unit word ("left motor rate khz" -> "left motor rate"). */
export function seriesLabel(desc) {
  const label = labelOf(desc);
  const unit = String(desc.unit || "").toLowerCase();
  const words = label.split(" ");
  return words.length > 1 && unit && words[words.length - 1].toLowerCase() === unit ? words.slice(0, -1).join(" ") : label;
}

/** A shaded target band {lo, hi} behind the series (e.g. the asymmetry a gait session aims at). */
function drawBand(u, band) {
  const { ctx } = u;
  const y0 = u.valToPos(band.hi, "y", true);
  const y1 = u.valToPos(band.lo, "y", true);
  ctx.save();
  ctx.fillStyle = "rgba(0, 122, 90, 0.14)";
  ctx.fillRect(u.bbox.left, Math.min(y0, y1), u.bbox.width, Math.abs(y1 - y0));
  ctx.restore();
}

/** Event markers on a chart: a dashed vertical line at each mark's time and its label at the top. */
function drawMarks(u, marks) {
  const { ctx } = u;
  const dpr = window.devicePixelRatio || 1;
  ctx.save();
  ctx.strokeStyle = "#6b4f00";
  ctx.fillStyle = "#1a1f24";
  ctx.lineWidth = 2 * dpr;
  ctx.setLineDash([6 * dpr, 4 * dpr]);
  ctx.font = `${12 * dpr}px system-ui, sans-serif`;
  for (const m of marks) {
    const x = u.valToPos(m.t, "x", true);
    if (!(x >= u.bbox.left && x <= u.bbox.left + u.bbox.width)) continue;
    ctx.beginPath();
    ctx.moveTo(x, u.bbox.top);
    ctx.lineTo(x, u.bbox.top + u.bbox.height);
    ctx.stroke();
    ctx.fillText(`◆ ${m.label}`, x + 4 * dpr, u.bbox.top + 14 * dpr);
  }
  ctx.restore();
}

/** A static line chart: x (seconds or, with time=true, Unix seconds) and named columns. */
export function staticChart(host, { x, columns, xLabel = "t (s)", yLabel = "", time = false, heightPx = 260,
  points = false, xTicks = null, xPad = 0, marks = [] }) {
  if (!uplotAvailable()) return missing(host);
  const opts = {
    width: widthOf(host), height: heightPx,
    // xPad: a fraction of the x span left free at both ends (a visit's date label is not cut at the edge)
    scales: { x: xPad ? { time, range: (u, lo, hi) => [lo - xPad * (hi - lo || 1), hi + xPad * (hi - lo || 1)] } : { time } },
    cursor: { drag: { x: true, y: false } },
    series: [{ label: xLabel }, ...columns.map((c, i) => {
      const st = c.style || seriesStyle(c.channel || null, i); // c.channel: the column's descriptor, if a channel
      return { label: c.label, stroke: st.stroke, width: 2, dash: st.dash || undefined,
        points: { show: points, size: 8, fill: st.stroke } };
    })],
    // xTicks {splits(u) -> x values, values(u, splits) -> labels}: e.g. the visits of a trend, labelled by date
    axes: [{ ...AXIS, label: xLabel, ...(xTicks || {}) }, { ...AXIS, label: yLabel, size: 64 }],
    // marks [{t, label}]: the clinician's event markers, dashed vertical lines with their words
    hooks: marks.length ? { draw: [(u) => drawMarks(u, marks)] } : {},
  };
  const plot = new window.uPlot(opts, [x, ...columns.map((c) => c.values)], host);
  const ro = new ResizeObserver(() => plot.setSize({ width: widthOf(host), height: heightPx }));
  ro.observe(host);
  return plot;
}
