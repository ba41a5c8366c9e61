// Channel names carry their unit as a suffix (API_CONTRACT.md: _n, _lb, _w, _ml_min, _rad, _deg, _pct, ...).
// Everything the live and results views need to know about a channel comes from its name "stream.channel".

/** Unit suffixes (API_CONTRACT.md); two-token suffixes first so that "_ml_min" wins over "_min". */
const UNITS = [
  ["ml_min", "ml/min"], ["l_min", "l/min"], ["rad_s", "rad/s"], ["deg_s", "deg/s"], ["m_s", "m/s"],
  ["rpm", "rpm"], ["lb", "lb"], ["n", "N"], ["nm", "N·m"], ["w", "W"], ["kg", "kg"], ["pct", "%"],
  ["rad", "rad"], ["deg", "deg"], ["mm", "mm"], ["m", "m"], ["s", "s"], ["hz", "Hz"], ["v", "V"], ["bpm", "bpm"],
];

/** Okabe-Ito derived colours on white; left/right fixed (same as css/app.css and backend/api/scene.py). */
export const LEFT = "#0072b2";
export const RIGHT = "#b84e00";
const PALETTE = ["#007a5a", "#a0508a", "#1a1f24", "#7a4f00", "#005a8c", "#8a1c1c", "#4a5561", "#3d6b00"];

export function splitKey(key) {
  const i = key.indexOf(".");
  return i < 0 ? ["", key] : [key.slice(0, i), key.slice(i + 1)];
}

/** Where the unit suffix sits: at the end of the name, or before one qualifier ("left_force_lb_tared"). */
function findUnit(name) {
  const tokens = name.split("_");
  const lower = tokens.map((t) => t.toLowerCase());
  for (const drop of [0, 1]) {
    const end = tokens.length - drop;
    for (const [suffix, unit] of UNITS) {
      const parts = suffix.split("_");
      const start = end - parts.length;
      if (start < 1) continue; // a unit is never the whole name
      if (parts.every((p, j) => lower[start + j] === p)) return { unit, start, end, tokens };
    }
  }
  return { unit: "", start: tokens.length, end: tokens.length, tokens };
}

/** "left_force_lb_tared" -> "lb"; "LHEE_z_mm" -> "mm"; "work_rate_w" -> "W"; unknown -> "". */
export function unitOf(name) {
  return findUnit(name).unit;
}

/** Human label without the unit suffix: "left_force_lb_tared" -> "left force (tared)". */
export function labelOf(name) {
  const { start, end, tokens } = findUnit(name);
  const head = tokens.slice(0, start).join(" ");
  const tail = tokens.slice(end).join(" ");
  return tail ? `${head} (${tail})` : head;
}

/** "left"/"right"/null from a channel name: left_/right_ words or Helen Hayes marker prefixes (LHEE, RASI). */
export function sideOf(name) {
  const n = name.toLowerCase();
  if (/(^|[._])(left|l)(_|$)/.test(n)) return "left";
  if (/(^|[._])(right|r)(_|$)/.test(n)) return "right";
  const marker = name.match(/^([LR])[A-Z]{3}_/);
  if (marker) return marker[1] === "L" ? "left" : "right";
  return null;
}

/** Stroke style for the i-th series of a chart: left/right by name, others from the palette, dashed alternately. */
export function seriesStyle(name, i) {
  const side = sideOf(name);
  if (side === "left") return { stroke: LEFT, dash: null, side };
  if (side === "right") return { stroke: RIGHT, dash: [10, 5], side };
  return { stroke: PALETTE[i % PALETTE.length], dash: i >= PALETTE.length ? [4, 4] : null, side: null };
}

export function channelTitle(key) {
  const [stream, name] = splitKey(key);
  const unit = unitOf(name);
  return `${labelOf(name)}${unit ? ` (${unit})` : ""}${stream ? ` · ${stream}` : ""}`;
}
