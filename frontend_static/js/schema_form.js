// A form generated from a protocol's JSON Schema (pydantic's model_json_schema): numbers with units and bounds,
// booleans, choices (enum / Literal), optional values (anyOf with null), number lists and nested objects.
// Bounds are shown as hints and the browser does not block the form: the server validates and its field-level
// messages (422) are shown next to the fields.

import { keyUnit as unitOf } from "./units.js";
import { fmtNum, h } from "./dom.js";
import { field } from "./ui.js";

function deref(schema, root) {
  if (schema && schema.$ref) {
    const name = schema.$ref.split("/").pop();
    return { ...(root.$defs?.[name] || {}), ...schema, $ref: undefined };
  }
  return schema || {};
}

/** The non-null alternative of an Optional field and whether null is allowed. */
function unwrap(schema, root) {
  const s = deref(schema, root);
  const alts = s.anyOf || s.oneOf;
  if (alts) {
    const nonNull = alts.filter((a) => a.type !== "null");
    const nullable = nonNull.length < alts.length;
    if (nonNull.length === 1) return { s: { ...deref(nonNull[0], root), ...s, anyOf: undefined, oneOf: undefined }, nullable };
    const consts = nonNull.map((a) => deref(a, root)).filter((a) => a.const !== undefined);
    if (consts.length === nonNull.length) return { s: { ...s, enum: consts.map((a) => a.const) }, nullable };
  }
  return { s, nullable: false };
}

function unitFrom(name, s) {
  const u = unitOf(name);
  if (u) return u;
  const m = (s.description || "").match(/\(([^()]{1,12})\)\s*$/);
  return m ? m[1] : "";
}

function labelFrom(name, s) {
  const d = (s.description || "").replace(/\s*\([^()]{1,12}\)\s*$/, "").trim();
  const text = d || s.title || name.replace(/_/g, " ");
  return text.charAt(0).toUpperCase() + text.slice(1);
}

function boundsHint(s, unit) {
  const lo = s.minimum ?? s.exclusiveMinimum;
  const hi = s.maximum ?? s.exclusiveMaximum;
  const u = unit ? ` ${unit}` : "";
  const parts = [];
  if (lo !== undefined && hi !== undefined) parts.push(`${s.exclusiveMinimum !== undefined ? "above " : ""}${fmtNum(lo, 3).replace(/\.?0+$/, "")}`
    + ` to ${fmtNum(hi, 3).replace(/\.?0+$/, "")}${u}${s.exclusiveMaximum !== undefined ? " (exclusive)" : ""}`);
  else if (lo !== undefined) parts.push(`${s.exclusiveMinimum !== undefined ? "above" : "at least"} ${lo}${u}`);
  else if (hi !== undefined) parts.push(`${s.exclusiveMaximum !== undefined ? "below" : "at most"} ${hi}${u}`);
  if (s.default !== undefined && s.default !== null && typeof s.default !== "object") parts.push(`default ${s.default}${u}`);
  return parts.join("; ");
}

/**
 * Build the fields of `schema` into `host`.  Returns {fields: {"params.x": field}, values(): object}.
 * `prefix` is the error-location prefix ("params").
 */
/**
 * `basic`: the top-level settings a clinician sets for every session (a protocol's `basicParams` hook); the others
 * go into a folded "Advanced settings" section (opened by itself when one of them has an error).  Without a list
 * every setting is shown.
 */
export function schemaForm(host, schema, { prefix = "params", idPrefix = "param", initial = {}, basic = null } = {}) {
  const fields = {};
  const getters = [];
  // optional nested objects (`x: Model | None = None`, e.g. vo2_control's custom_model): their fields are pre-filled
  // with the inner defaults, so sending them untouched would turn "no model" into a half-filled model and the server
  // would ask for its required fields.  Such a group is sent only once one of its fields was changed.
  const optionalGroups = [];

  const basicSet = Array.isArray(basic) ? new Set(basic) : null;
  let advanced = null;
  let advancedGrid = null;
  let advancedCount = null;

  function build(container, objSchema, path, init) {
    const props = objSchema.properties || {};
    const required = new Set(objSchema.required || []);
    const grid = h("div", { class: "form-grid" });
    container.appendChild(grid);
    for (const [name, raw] of Object.entries(props)) {
      // top level: a setting outside the protocol's basic list goes into the folded advanced section
      const folded = basicSet && !path.length && !basicSet.has(name) && !required.has(name);
      if (folded && !advanced) {
        advancedCount = h("span", { class: "muted" });
        advancedGrid = h("div", { class: "advanced-body" });
        advanced = h("details", { class: "advanced-settings", id: `${idPrefix}-advanced` },
          h("summary", {}, "Advanced settings ", advancedCount), advancedGrid);
      }
      const target = folded ? advancedGrid : container;
      const targetGrid = folded ? (advancedGrid.lastElementChild?.classList.contains("form-grid") ? advancedGrid.lastElementChild
        : advancedGrid.appendChild(h("div", { class: "form-grid" }))) : grid;
      const { s, nullable } = unwrap(raw, schema);
      const key = [...path, name];
      const id = `${idPrefix}-${key.join("-")}`;
      const start = init?.[name] !== undefined ? init[name] : s.default;
      if (s.type === "object" && s.properties) {
        const optional = (nullable || !required.has(name)) && (start === undefined || start === null);
        const fs = h("fieldset", { class: "group", dataset: optional ? { optional: "true" } : {} },
          h("legend", {}, labelFrom(name, s), optional ? h("span", { class: "muted" }, " (optional: sent only if you change it)") : null));
        target.appendChild(fs);
        const first = getters.length;
        build(fs, s, key, start || {});
        if (optional) optionalGroups.push({ first, last: getters.length });
        continue;
      }
      const unit = unitFrom(name, s);
      let control;
      let read;
      if (s.enum) {
        control = h("select", { name },
          nullable || !required.has(name) ? h("option", { value: "" }, s.default === undefined ? "– choose –" : `default (${s.default})`) : null,
          s.enum.map((v) => h("option", { value: String(v), selected: start === v }, String(v))));
        read = () => (control.value === "" ? undefined : s.enum.find((v) => String(v) === control.value));
      } else if (s.type === "boolean") {
        control = h("select", { name },
          h("option", { value: "true", selected: start === true }, "yes"),
          h("option", { value: "false", selected: start === false }, "no"));
        read = () => control.value === "true";
      } else if (s.type === "number" || s.type === "integer") {
        control = h("input", { name, type: "text", inputmode: s.type === "integer" ? "numeric" : "decimal",
          value: start === undefined || start === null ? "" : String(start), autocomplete: "off" });
        read = () => {
          const t = control.value.trim();
          if (t === "") return nullable && s.default === undefined ? null : undefined;
          const n = Number(t.replace(",", "."));
          return Number.isFinite(n) ? n : t; // a non-number goes to the server, which says why it is wrong
        };
      } else if (s.type === "array") {
        control = h("input", { name, type: "text", value: Array.isArray(start) ? start.join(", ") : "", autocomplete: "off" });
        read = () => {
          const t = control.value.trim();
          if (t === "") return undefined;
          return t.split(/[,;\s]+/).filter(Boolean).map((x) => (Number.isFinite(Number(x)) ? Number(x) : x));
        };
      } else {
        control = h("input", { name, type: "text", value: start ?? "", autocomplete: "off" });
        read = () => (control.value === "" ? (nullable ? null : undefined) : control.value);
      }
      const f = field({ id, label: labelFrom(name, s), unit, control, required: required.has(name),
        hint: [boundsHint(s, unit), s.type === "array" ? "comma-separated" : ""].filter(Boolean).join("; ") });
      targetGrid.appendChild(f.wrap);
      if (folded) f.advanced = true;
      fields[[prefix, ...key].join(".")] = f;
      getters.push([key, read]);
    }
  }

  build(host, deref(schema, schema), [], initial);
  if (advanced) {
    advancedCount.textContent = `(${advanced.querySelectorAll(".field").length})`;
    host.appendChild(advanced);
  }
  const initialValues = getters.map(([, read]) => JSON.stringify(read()));
  if (!Object.keys(fields).length) host.appendChild(h("p", { class: "muted" }, "This protocol has no settings."));

  return {
    fields,
    advanced,
    /** Open the advanced section when a setting in it has an error (after the server's 422). */
    revealErrors() {
      const bad = advanced && advanced.querySelector(".field.invalid");
      if (!bad) return;
      advanced.open = true;
      const first = host.querySelector(".field.invalid input, .field.invalid select");
      if (first && !first.closest(".field.invalid")?.contains(document.activeElement)) first.focus();
    },
    values() {
      const out = {};
      const now = getters.map(([, read]) => read());
      const skip = new Set();
      for (const g of optionalGroups) {
        let touched = false;
        for (let i = g.first; i < g.last; i += 1) touched = touched || JSON.stringify(now[i]) !== initialValues[i];
        if (!touched) for (let i = g.first; i < g.last; i += 1) skip.add(i);
      }
      for (const [i, [key]] of getters.entries()) {
        const v = now[i];
        if (v === undefined || skip.has(i)) continue;
        let o = out;
        for (const k of key.slice(0, -1)) o = o[k] || (o[k] = {});
        o[key[key.length - 1]] = v;
      }
      return out;
    },
  };
}
