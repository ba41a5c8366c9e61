// Units of result values and protocol parameters, read from their keys' suffixes (API_CONTRACT.md: results
// and parameters name their unit as a suffix: _n, _lb, _w, _ml_min, _rad, _deg, _pct, ...).  Not for live or
// recorded channels: those have descriptors with their unit and side (descriptors.js).

/** Unit suffixes; two-token suffixes first so that "_ml_min" wins over "_min". */
const UNITS = [
  ["ml_min", "ml/min"], ["l_min", "l/min"], ["rad_s", "rad/s"], ["deg_s", "deg/s"], ["m_s", "m/s"],
  ["rpm", "rpm"], ["lb", "lb"], ["n", "N"], ["nm", "N·m"], ["w", "W"], ["kg", "kg"], ["pct", "%"],
  ["rad", "rad"], ["deg", "deg"], ["mm", "mm"], ["m", "m"], ["s", "s"], ["hz", "Hz"], ["v", "V"], ["bpm", "bpm"],
];

/** Where the unit suffix sits: at the end of the key, or before one qualifier ("peak_force_lb_max"). */
function findUnit(key) {
  const tokens = key.split("_");
  const lower = tokens.map((t) => t.toLowerCase());
  for (const drop of [0, 1]) {
    const end = tokens.length - drop;
    for (const [suffix, unit] of UNITS) {
      const parts = suffix.split("_");
      const start = end - parts.length;
      if (start < 1) continue; // a unit is never the whole key
      if (parts.every((p, j) => lower[start + j] === p)) return { unit, start, end, tokens };
    }
  }
  return { unit: "", start: tokens.length, end: tokens.length, tokens };
}

/** "asym_sp_pct" -> "%"; "work_rate_w" -> "W"; unknown -> "". */
export function keyUnit(key) {
  return findUnit(key).unit;
}

/** Human label without the unit suffix: "swing_paretic_s" -> "swing paretic". */
export function keyLabel(key) {
  const { start, end, tokens } = findUnit(key);
  const head = tokens.slice(0, start).join(" ");
  const tail = tokens.slice(end).join(" ");
  return tail ? `${head} (${tail})` : head;
}
