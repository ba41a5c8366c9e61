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

/**
 * Live charts for every channel a session streams.  `setChannels(descriptors)` (the live socket's first message)
 * says what each channel is: the charts group by stream and unit and colour by side from it.  `addFrame(frame)`
 * appends the frame's new points; the charts redraw on the next animation frame only (several frames between two
 * paints are drawn once).
 */
export class LiveCharts {
  constructor(host, { windowS = 10, heightPx = 210, channels = null } = {}) {
    this.host = host;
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
          if (g.dt && spacing > Math.max(GAP_S, 4 * g.dt)) {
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
    const box = h("div", { class: "chart-host", dataset: { group: meta.id } });
    const card = h("section", { class: "card chart-card", "aria-label": `Live chart ${meta.title} (${meta.unit || "no unit"})` },
      h("h3", {}, `${meta.title}`, h("span", { class: "muted" }, meta.unit ? ` (${meta.unit})` : "")), box);
    this.host.appendChild(card);
    const g = { ...meta, box, card, keys: [], cols: [], t: [], plot: null, dirty: false, rebuild: true,
      frameSeq: -1, base: 0 };
    this.groups.set(meta.id, g);
    return g;
  }

  _trim(g) {
    const n = g.t.length;
    if (!n) return;
    const cutoff = g.t[n - 1] - this.windowS;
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
    return {
      width: widthOf(g.box), height: this.heightPx,
      scales: { x: { time: false } },
      legend: { live: true },
      cursor: { drag: { x: false, y: false } },
      series: [{ label: "t (s)", value: (u, v) => (v === null ? "–" : v.toFixed(2)) },
        ...g.keys.map((key, i) => {
          const desc = this.channels.get(key);
          const st = seriesStyle(desc, i);
          return { label: labelOf(desc), stroke: st.stroke, width: 2, dash: st.dash || undefined,
            points: { show: false }, value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(3)) };
        })],
      axes: [{ ...AXIS, label: "session time (s)" }, { ...AXIS, label: g.unit || "", size: 64 }],
    };
  }

  destroy() {
    cancelAnimationFrame(this.raf);
    this.resize.disconnect();
    for (const g of this.groups.values()) if (g.plot) g.plot.destroy();
    this.groups.clear();
  }
}

/** A static line chart: x (seconds or, with time=true, Unix seconds) and named columns. */
export function staticChart(host, { x, columns, xLabel = "t (s)", yLabel = "", time = false, heightPx = 260,
  points = false }) {
  if (!uplotAvailable()) return missing(host);
  const opts = {
    width: widthOf(host), height: heightPx,
    scales: { x: { time } },
    cursor: { drag: { x: true, y: false } },
    series: [{ label: xLabel }, ...columns.map((c, i) => {
      const st = c.style || seriesStyle(c.channel || null, i); // c.channel: the column's descriptor, if a channel
      return { label: c.label, stroke: st.stroke, width: 2, dash: st.dash || undefined,
        points: { show: points, size: 8, fill: st.stroke } };
    })],
    axes: [{ ...AXIS, label: xLabel }, { ...AXIS, label: yLabel, size: 64 }],
  };
  const plot = new window.uPlot(opts, [x, ...columns.map((c) => c.values)], host);
  const ro = new ResizeObserver(() => plot.setSize({ width: widthOf(host), height: heightPx }));
  ro.observe(host);
  return plot;
}
