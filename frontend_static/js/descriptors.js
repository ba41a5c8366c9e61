// Channel descriptors: what each live channel is, as its producer declared it (backend/domain/devices/base.py
// ChannelSpec: unit, side, role, part, axis; and the stream's rate).  The live socket sends them once, as its
// first message `{"type": "channels", "channels": [...]}` (docs/frontend.md, "Live messages"); the results page
// gets the recorded channels' units from GET /sessions/{id}/channels.  Nothing here reads a channel's name.

/** Okabe-Ito derived colours on white; left/right fixed (same as css/app.css and backend/api/scene.py). */
export const LEFT = "#0072b2";
export const RIGHT = "#b84e00";
const PALETTE = ["#007a5a", "#a0508a", "#1a1f24", "#7a4f00", "#005a8c", "#8a1c1c", "#4a5561", "#3d6b00"];

/** The key of a descriptor in frames' `values` and `series`: "stream.name". */
export function keyOf(desc) {
  return desc.key || `${desc.stream}.${desc.name}`;
}

/** Descriptors by key.  A key without a descriptor (none received yet) gets a bare one: no unit, no side. */
export class ChannelBook {
  constructor(list = []) {
    this.byKey = new Map();
    this.set(list);
  }

  set(list) {
    this.byKey.clear();
    for (const d of list || []) {
      this.byKey.set(keyOf(d), { side: null, role: "measured", part: null, axis: null, ...d, key: keyOf(d) });
    }
  }

  get(key) {
    const d = this.byKey.get(key);
    if (d) return d;
    const i = key.indexOf(".");
    // the key's stream and channel only (to show it); nothing about what it is
    return { key, stream: i < 0 ? "" : key.slice(0, i), name: i < 0 ? key : key.slice(i + 1), unit: "",
      side: null, role: "measured", part: null, axis: null, rate_hz: null };
  }

  get size() {
    return this.byKey.size;
  }
}

/** A readable label: the channel's name with spaces (the unit is shown apart, from the descriptor). */
export function labelOf(desc) {
  return String(desc.name || "").replace(/_/g, " ");
}

/** "left force lb (lb) · load_cells" */
export function channelTitle(desc) {
  return `${labelOf(desc)}${desc.unit ? ` (${desc.unit})` : ""}${desc.stream ? ` · ${desc.stream}` : ""}`;
}

/** Stroke style for the i-th series of a chart: left/right by the declared side, others from the palette. */
export function seriesStyle(desc, i) {
  const side = desc ? desc.side : null;
  if (side === "left") return { stroke: LEFT, dash: null, side };
  if (side === "right") return { stroke: RIGHT, dash: [10, 5], side };
  return { stroke: PALETTE[i % PALETTE.length], dash: i >= PALETTE.length ? [4, 4] : null, side: null };
}

/** Chart group of a channel: one chart per stream and unit; marker coordinates split per axis. */
export function groupOf(desc) {
  const axis = desc.role === "marker" && desc.axis ? desc.axis : null;
  const id = `${desc.stream}|${desc.unit}${axis ? `|${axis}` : ""}`;
  const title = `${desc.stream}${axis ? ` · ${axis} axis` : ""}`;
  return { id, title, unit: desc.unit || "" };
}
