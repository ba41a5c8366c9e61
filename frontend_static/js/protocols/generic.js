// The generic results renderer: any results JSON as readable tables (arrays of records become tables, objects
// become definition lists, numbers get their unit from the key's suffix).

import { keyLabel as labelOf, keyUnit as unitOf } from "../units.js";
import { fmtNum, h } from "../dom.js";

const SKIP = new Set(["session_id", "protocol", "state"]);

export function keyLabel(key) {
  const unit = unitOf(key);
  const label = labelOf(key);
  return `${label.charAt(0).toUpperCase()}${label.slice(1)}${unit ? ` (${unit})` : ""}`;
}

export function valueText(v) {
  if (v === null || v === undefined) return "–";
  if (typeof v === "boolean") return v ? "yes" : "no";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : fmtNum(v, Math.abs(v) >= 100 ? 1 : 3);
  if (Array.isArray(v)) return v.map(valueText).join(", ");
  return String(v);
}

function isRecordArray(v) {
  return Array.isArray(v) && v.length > 0 && v.every((x) => x && typeof x === "object" && !Array.isArray(x));
}

export function recordTable(rows, { caption = "", columns = null } = {}) {
  const cols = columns || Array.from(rows.reduce((s, r) => { Object.keys(r).forEach((k) => s.add(k)); return s; }, new Set()));
  return h("div", { class: "table-wrap" }, h("table", { class: "data" },
    caption ? h("caption", { class: "sr-only" }, caption) : null,
    h("thead", {}, h("tr", {}, cols.map((c) => h("th", { scope: "col", class: typeof rows[0][c] === "number" ? "num" : "" }, keyLabel(c))))),
    h("tbody", {}, rows.map((r) => h("tr", {}, cols.map((c) => {
      const v = r[c];
      if (typeof v === "boolean" && (c === "pass" || c.endsWith("_ok"))) {
        return h("td", {}, h("span", { class: `badge ${v ? "pass" : "fail"}` }, v ? "pass" : "fail"));
      }
      return h("td", { class: typeof v === "number" ? "num" : "" }, v && typeof v === "object" && !Array.isArray(v) ? renderTree(v) : valueText(v));
    }))))));
}

/** Nested JSON -> definition lists and tables. */
export function renderTree(obj, depth = 0) {
  if (obj === null || typeof obj !== "object") return h("span", {}, valueText(obj));
  if (isRecordArray(obj)) return recordTable(obj);
  if (Array.isArray(obj)) return h("span", { class: "mono" }, valueText(obj));
  const entries = Object.entries(obj).filter(([k]) => depth > 0 || !SKIP.has(k));
  return h("dl", {}, entries.map(([k, v]) => [
    h("dt", {}, keyLabel(k)),
    h("dd", {}, v && typeof v === "object" ? renderTree(v, depth + 1) : valueText(v)),
  ]));
}
