// Create or edit a patient.  Bounds shown here repeat backend/api/schemas/patients.py; the server decides (422).

import { get, patch, post } from "../api.js";
import { can } from "../auth.js";
import { h, navigate } from "../dom.js";
import { field, showErrors } from "../ui.js";

const NUMBERS = [
  ["body_mass_kg", "Body mass", "kg", "15–300 kg", "0.1"],
  ["body_weight_support_pct", "Body-weight support", "%", "0–100 % of body weight", "1"],
  ["max_work_rate_w", "Maximal work rate", "W", "from the max-effort test; above 0, up to 1000 W", "0.1"],
  ["vo2_peak_ml_min", "VO2 peak", "ml/min", "100–8000 ml/min", "1"],
  ["rope_force_limit_lb", "Rope force limit (NDT trainer)", "lb", "above 0, up to 40 lb (load cells read 50 lb)", "0.5"],
];

export async function render(main, params) {
  const editing = Boolean(params.id);
  const p = editing ? await get(`/patients/${params.id}`) : null;
  if (!can.editPatients()) {
    main.append(h("h1", {}, editing ? `Patient ${p.code}` : "New patient"),
      h("p", { class: "form-error", role: "alert" }, "Your role may read patients but not create or edit them."));
    return;
  }
  const fields = {};
  fields.code = field({ id: "pf-code", label: "Patient code", required: true,
    hint: "Pseudonymous: letters, digits, - and _ only, no names (max 32)",
    control: h("input", { name: "code", value: p?.code || "", autocomplete: "off", maxlength: "32" }) });
  const side = h("select", { name: "paretic_side" },
    h("option", { value: "" }, "not set / none"),
    h("option", { value: "left", selected: p?.paretic_side === "left" }, "left"),
    h("option", { value: "right", selected: p?.paretic_side === "right" }, "right"));
  fields.paretic_side = field({ id: "pf-paretic_side", label: "Paretic side", control: side });
  for (const [name, label, unit, hint, step] of NUMBERS) {
    fields[name] = field({ id: `pf-${name}`, label, unit, hint,
      control: h("input", { name, type: "number", inputmode: "decimal", step,
        value: p?.[name] ?? "" }) });
  }
  fields.notes = field({ id: "pf-notes", label: "Notes", hint: "Clinical notes (max 4000 characters); no identifying details",
    control: h("textarea", { name: "notes", maxlength: "4000" }, p?.notes || "") });
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "pf-error" });
  const submit = h("button", { type: "submit", class: "btn btn-primary btn-big", id: "pf-save" }, editing ? "Save changes" : "Create patient");
  const form = h("form", { class: "form card", novalidate: true, id: "patient-form" },
    formError,
    h("div", { class: "form-grid" }, fields.code.wrap, fields.paretic_side.wrap),
    h("fieldset", { class: "group" }, h("legend", {}, "Measurements"),
      h("div", { class: "form-grid" }, NUMBERS.map(([n]) => fields[n].wrap))),
    fields.notes.wrap,
    h("div", { class: "form-actions" }, submit,
      h("a", { class: "btn", href: editing ? `#/patients/${p.id}` : "#/patients" }, "Cancel")));

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const body = { code: fields.code.input.value.trim(), paretic_side: side.value || null,
      notes: fields.notes.input.value };
    for (const [name] of NUMBERS) {
      const raw = fields[name].input.value.trim();
      body[name] = raw === "" ? null : Number(raw);
    }
    submit.disabled = true;
    try {
      const saved = editing ? await patch(`/patients/${p.id}`, body) : await post("/patients", body);
      navigate(`#/patients/${saved.id}`);
    } catch (err) {
      if (err.status === 409) err.fields = { code: err.message };
      showErrors(err, fields, formError);
    } finally {
      submit.disabled = false;
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, editing ? `Edit patient ${p.code}` : "New patient")), form);
  fields.code.input.focus();
}
