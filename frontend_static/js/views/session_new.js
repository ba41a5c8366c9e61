// New session: patient, protocol, station (with its connection check), virtual patient (simulation), clock, seed,
// and the protocol's own settings generated from its JSON Schema.  Creating does not start it: the live page has the Start button, so the patient
// display can be opened and the patient prepared first.

import { api, get, post } from "../api.js";
import { can } from "../auth.js";
import { connectionCheck } from "../connection_check.js";
import { fmtClock, fmtDateTime, h, navigate, replace } from "../dom.js";
import { schemaForm } from "../schema_form.js";
import { field, setFieldError, showErrors } from "../ui.js";
import { protocolHooks } from "../protocols/index.js";
import { preStartChecks, presetFromHistory } from "../checklist.js";

export async function render(main, _params, query) {
  const [patients, protocols, presets, stations] = await Promise.all([get("/patients"), get("/protocols"), get("/presets"),
    get("/stations").catch(() => [])]);
  const fields = {};
  const patientSel = h("select", { name: "patient_id" },
    h("option", { value: "" }, "– choose a patient –"),
    patients.map((p) => h("option", { value: String(p.id), selected: String(p.id) === query.get("patient") }, p.code)));
  fields.patient_id = field({ id: "ns-patient", label: "Patient", control: patientSel, required: true });
  const protoSel = h("select", { name: "protocol" },
    protocols.map((p) => h("option", { value: p.id, selected: p.id === query.get("protocol") }, p.title)));
  fields.protocol = field({ id: "ns-protocol", label: "Protocol", control: protoSel, required: true });
  // the station: "" is the default station of the protocol's kind (the server picks it: POST /sessions without one)
  const stationSel = h("select", { name: "station" });
  fields.station = field({ id: "ns-station", label: "Station", control: stationSel,
    hint: "Where the session runs; one session per station at a time" });
  const check = connectionCheck(null, { id: "ns-check", title: "Connection check" });
  const presetSel = h("select", { name: "preset" });
  fields.preset = field({ id: "ns-preset", label: "Virtual patient (simulated devices)", control: presetSel,
    hint: "Which simulated patient and station the session runs against" });
  const clockRow = h("div", { class: "radio-row", role: "radiogroup", "aria-labelledby": "ns-clock-label" },
    h("label", {}, h("input", { type: "radio", name: "clock", value: "realtime", checked: true, id: "ns-clock-realtime" }), "Real time"),
    h("label", {}, h("input", { type: "radio", name: "clock", value: "fast", id: "ns-clock-fast" }), "Fast simulation (as fast as the computer allows)"));
  const clockErr = h("div", { class: "field-error", hidden: true, id: "ns-clock-error" });
  const clockWrap = h("div", { class: "field" }, h("span", { id: "ns-clock-label", class: "field-label" }, h("strong", {}, "Clock")), clockRow, clockErr);
  fields.clock = { wrap: clockWrap, input: clockRow.querySelector("input"), error: clockErr };
  fields.seed = field({ id: "ns-seed", label: "Random seed", hint: "Optional: the same seed gives the same simulated patient and noise",
    control: h("input", { name: "seed", type: "text", inputmode: "numeric", autocomplete: "off" }) });
  const desc = h("p", { class: "muted", id: "ns-desc" });
  const phases = h("ol", { class: "timeline", id: "ns-phases", "aria-label": "Phases of this protocol" });
  const paramsHost = h("div", { id: "ns-params" });
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "ns-error" });
  // the pre-start checklist: the record and the choices, read before the session is created (checklist.js)
  const checklist = h("ul", { class: "checklist", id: "ns-checklist", "aria-live": "polite" });
  let history = [];
  const patientOf = () => patients.find((x) => String(x.id) === patientSel.value) || null;
  function showChecks() {
    const items = preStartChecks({ protocol: protocol()?.id, patient: patientOf(), preset: presetSel.value || null, presets,
      history, params: form ? form.values() : {} });
    replace(checklist, items.length ? items.map((c) => h("li", { class: `check-${c.level}`, dataset: { check: c.id } },
      h("span", { class: "sr-only" }, c.level === "warn" ? "Warning: " : "OK: "), c.text))
      : h("li", { class: "check-ok" }, "Nothing to check for this protocol."));
  }
  async function loadHistory() {
    history = patientSel.value ? await get(`/sessions?patient_id=${patientSel.value}&limit=50`).catch(() => []) : [];
    const offered = Array.from(presetSel.options).map((o) => ({ id: o.value }));
    const mine = presetFromHistory(history, offered);
    if (mine && !presetSel.disabled) presetSel.value = mine;
    showRepeat();
    loadTemplates();
    showChecks();
  }
  // templates of this patient (issue 18, found 13): a protocol's settings saved under a name, applied here
  let templates = [];
  const templatesHost = h("div", { id: "ns-templates", class: "row" });
  const tplError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "ns-templates-error" });
  const tplName = field({ id: "ns-template-name", label: "Template name", hint: "e.g. Week 2: longer B phase",
    control: h("input", { name: "template_name", type: "text", maxlength: "48", autocomplete: "off" }) });
  async function loadTemplates() {
    templates = patientSel.value ? await get(`/patients/${patientSel.value}/templates`).catch(() => []) : [];
    showTemplates();
  }
  function applyParams(params) {
    const p = protocol();
    paramsHost.replaceChildren();
    form = schemaForm(paramsHost, p.params_schema, { prefix: "params", initial: params,
      basic: protocolHooks(p.id).basicParams || null });
    showChecks();
  }
  function showTemplates() {
    const p = protocol();
    const mine = templates.filter((t) => t.protocol === p.id);
    if (!patientSel.value) return templatesHost.replaceChildren();
    const pick = h("select", { name: "template" },
      mine.map((t) => h("option", { value: t.name }, `${t.name} (${t.saved_by || "?"}, ${fmtDateTime(t.saved_at)})`)));
    const pickField = field({ id: "ns-template", label: "Templates of this patient", control: pick });
    const chosen = () => mine.find((t) => t.name === pick.value);
    const parts = [];
    if (mine.length) {
      parts.push(pickField.wrap, h("button", { type: "button", class: "btn", id: "ns-template-apply", onclick: () => {
        const t = chosen();
        if (!t) return;
        applyParams(t.params);
        tplError.hidden = true;
        replace(templatesHost.querySelector("#ns-template-note"), `Settings of the template "${t.name}".`);
      } }, "Apply template"));
      if (can.editPatients()) parts.push(h("button", { type: "button", class: "btn", id: "ns-template-delete", onclick: async (ev) => {
        const t = chosen();
        if (!t) return;
        if (ev.currentTarget.dataset.armed !== t.name) { // a second click deletes
          ev.currentTarget.dataset.armed = t.name;
          ev.currentTarget.textContent = `Delete "${t.name}": click again`;
          return;
        }
        await api("DELETE", `/patients/${patientSel.value}/templates?protocol=${encodeURIComponent(t.protocol)}&name=${encodeURIComponent(t.name)}`);
        loadTemplates();
      } }, "Delete"));
    } else parts.push(h("p", { class: "muted" }, "No templates of this protocol for this patient."));
    parts.push(h("p", { class: "muted", id: "ns-template-note", "aria-live": "polite" }));
    if (can.editPatients()) parts.push(h("div", { class: "row" }, tplName.wrap,
      h("button", { type: "button", class: "btn", id: "ns-template-save", onclick: async () => {
        try {
          const t = await post(`/patients/${patientSel.value}/templates`,
            { name: tplName.input.value.trim(), protocol: p.id, params: form.values() });
          tplName.input.value = "";
          setFieldError(tplName, "");
          tplError.hidden = true;
          await loadTemplates();
          replace(templatesHost.querySelector("#ns-template-note"), `Saved as "${t.name}".`);
        } catch (err) {
          showErrors(err, { name: tplName, ...form.fields }, tplError);
          form.revealErrors();
        }
      } }, "Save settings as template")));
    return replace(templatesHost, parts);
  }
  // "repeat last session's settings": this patient's latest session of the protocol that ran (issue 18)
  const repeatHost = h("div", { id: "ns-repeat", class: "row" });
  function showRepeat() {
    const p = protocol();
    const last = history.find((x) => x.protocol === p.id && x.started_at && x.params);
    if (!last) return repeatHost.replaceChildren();
    return replace(repeatHost, h("button", { type: "button", class: "btn", id: "ns-repeat-last", onclick: () => {
      paramsHost.replaceChildren();
      form = schemaForm(paramsHost, p.params_schema, { prefix: "params", initial: last.params,
        basic: protocolHooks(p.id).basicParams || null });
      if (last.preset && Array.from(presetSel.options).some((o) => o.value === last.preset)) presetSel.value = last.preset;
      repeatHost.replaceChildren(h("p", { class: "muted", id: "ns-repeated" }, `The settings of session #${last.id} (${last.state}).`));
      showChecks();
    } }, `Use the settings of the last session (#${last.id}, ${fmtDateTime(last.started_at)})`));
  }
  const submit = h("button", { type: "submit", class: "btn btn-primary btn-big", id: "ns-create" }, "Create session");
  let form = null;

  function protocol() {
    return protocols.find((p) => p.id === protoSel.value) || protocols[0];
  }

  function showProtocol() {
    const p = protocol();
    desc.textContent = p ? p.description : "";
    const defaultKind = presets.find((x) => x.protocols.includes(p.id))?.station;
    const fit = stations.filter((st) => st.enabled && (st.protocols || []).includes(p.id));
    const byDefault = fit.find((st) => st.kind === defaultKind && st.name === defaultKind)
      || fit.find((st) => st.kind === defaultKind) || null;
    replace(stationSel, h("option", { value: "" }, byDefault ? `${byDefault.name} (default)` : "default station"),
      fit.filter((st) => st !== byDefault).map((st) => h("option", { value: st.name },
        `${st.name} (${st.kind}${st.driver === "sim" ? ", simulated" : `, ${st.driver}`}${st.state === "ready" ? "" : `, ${st.state.replace("_", " ")}`})`)));
    showStation();
    replace(phases, (p.phases || []).map((ph) => h("li", { style: { flexGrow: String(Math.max(1, Math.min(6, (ph.duration_s || 60) / 30))) } },
      h("span", { class: "ph-title" }, ph.title),
      h("span", { class: "ph-dur" }, ph.duration_s ? fmtClock(ph.duration_s) : "until advanced"))));
    paramsHost.replaceChildren();
    form = schemaForm(paramsHost, p.params_schema, { prefix: "params", basic: protocolHooks(p.id).basicParams || null });
    showRepeat();
    showTemplates();
    if (history.length) {
      const mine = presetFromHistory(history, Array.from(presetSel.options).map((o) => ({ id: o.value })));
      if (mine && !presetSel.disabled) presetSel.value = mine;
    }
    showChecks();
  }
  /** The station chosen, or (default) the default station of the chosen virtual patient's kind. */
  function station() {
    if (stationSel.value) return stations.find((st) => st.name === stationSel.value) || null;
    const p = protocol();
    const kind = (presets.find((x) => x.id === presetSel.value) || presets.find((x) => x.protocols.includes(p.id)))?.station;
    return stations.find((st) => st.enabled && st.kind === kind && st.name === kind)
      || stations.find((st) => st.enabled && st.kind === kind) || null;
  }

  function showStation() {
    const p = protocol();
    const chosen = stationSel.value ? station() : null;
    // a chosen station: the virtual patients of its kind (a simulated one), none for a real one; the default
    // station: every virtual patient of the protocol (the server runs it on the default station of its kind)
    const offered = presets.filter((x) => x.protocols.includes(p.id) && (!chosen || x.station === chosen.kind));
    const real = chosen && chosen.driver !== "sim";
    replace(presetSel, real ? [] : offered.map((x) => h("option", { value: x.id, selected: chosen?.preset === x.id }, `${x.title}`)));
    if (real || !offered.length) presetSel.appendChild(h("option", { value: "" }, "none (real devices)"));
    presetSel.disabled = Boolean(real);
    const st = station();
    check.check(st ? st.name : null);
  }
  protoSel.addEventListener("change", showProtocol);
  stationSel.addEventListener("change", showStation);
  presetSel.addEventListener("change", () => { if (!stationSel.value) { const st = station(); check.check(st ? st.name : null); } showChecks(); });
  patientSel.addEventListener("change", loadHistory);
  paramsHost.addEventListener("change", showChecks);

  const el = h("form", { class: "form card", novalidate: true, id: "session-form" },
    formError,
    h("div", { class: "form-grid" }, fields.patient_id.wrap, fields.protocol.wrap),
    desc,
    h("h2", {}, "Phases"), phases,
    h("fieldset", { class: "group" }, h("legend", {}, "Station"), h("div", { class: "form-grid" }, fields.station.wrap), check),
    h("fieldset", { class: "group" }, h("legend", {}, "Simulation"),
      h("div", { class: "form-grid" }, fields.preset.wrap, fields.seed.wrap), clockWrap),
    h("fieldset", { class: "group" }, h("legend", {}, "Protocol settings"), repeatHost, tplError, templatesHost, paramsHost),
    h("section", { class: "group", "aria-labelledby": "ns-checklist-h" }, h("h2", { id: "ns-checklist-h" }, "Before you start"), checklist),
    h("div", { class: "form-actions" }, submit, h("a", { class: "btn", href: query.get("patient") ? `#/patients/${query.get("patient")}` : "#/sessions" }, "Cancel")));

  el.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const all = { ...fields, ...form.fields };
    if (!patientSel.value) {
      for (const f of Object.values(all)) setFieldError(f, "");
      setFieldError(fields.patient_id, "Choose the patient.");
      patientSel.focus();
      return;
    }
    const seedText = fields.seed.input.value.trim();
    const body = { patient_id: Number(patientSel.value), protocol: protoSel.value, params: form.values(),
      clock: el.querySelector("input[name=clock]:checked").value, preset: presetSel.value || null,
      ...(stationSel.value ? { station: stationSel.value } : {}),
      seed: seedText === "" ? null : Number.isFinite(Number(seedText)) ? Number(seedText) : seedText };
    submit.disabled = true;
    try {
      const s = await post("/sessions", body);
      navigate(`#/sessions/${s.id}/live`);
    } catch (err) {
      showErrors(err, all, formError);
      form.revealErrors();
    } finally {
      submit.disabled = false;
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, "New session")), el);
  showProtocol();
  loadHistory();
  (patientSel.value ? protoSel : patientSel).focus();
}
