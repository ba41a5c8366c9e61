// Stations: the configured station instances (GET /stations), their state and the session using them ("in use by
// #N (user)", with a link to its live page), each with its own Stop, its connection check and, once latched by a
// fault, an e-stop or its Stop, a clinician's re-arm.  An admin adds, edits, enables, disables and deletes them.

import { api, get, post } from "../api.js";
import { auth, can } from "../auth.js";
import { connectionCheck } from "../connection_check.js";
import { h, replace, toast } from "../dom.js";
import { confirmDialog, field, setFieldError, showErrors } from "../ui.js";

const STATE_TEXT = { ready: "ready", in_use: "in use", latched: "latched", offline: "offline" };
const STATE_CLASS = { ready: "pass", in_use: "state-paused", latched: "fail", offline: "state-aborted" };
const DRIVERS = ["sim", "lsl", "ftms", "hrs", "sciencemode"];
const ADVANCED = ["streams", "actuators", "limits", "options"];

const isAdmin = () => auth.user?.role === "admin";

export async function render(main) {
  const presets = await get("/presets");
  const kinds = [...new Set(presets.map((p) => p.station))].sort();
  const body = h("tbody");
  const check = connectionCheck(null, { id: "station-check" });
  const formHost = h("div", { id: "station-form-host" });
  const addBtn = isAdmin() ? h("button", { type: "button", class: "btn btn-primary", id: "station-add", onclick: () => edit(null) }, "Add station") : null;
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Stations"), addBtn),
    h("div", { class: "card" },
      h("p", { class: "muted" }, "One session runs on a station at a time. A station's Stop makes its devices safe and ends its "
        + "session; after a Stop, an emergency stop or a device fault the station stays latched until a clinician re-arms it."),
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "stations-table" },
        h("thead", {}, h("tr", {}, ["Station", "Kind", "Devices", "State", "Session", "Reason", ""].map((t) => h("th", { scope: "col" }, t)))), body))),
    formHost, check);

  function sessionCell(s) {
    const holder = s.holder;
    if (holder) {
      return [`in use by `, h("a", { href: `#/sessions/${holder.session_id}/live` }, `#${holder.session_id}`),
        holder.username ? ` (${holder.username})` : "", holder.state === "paused" ? " · paused" : ""];
    }
    return s.session_id ? `in use by #${s.session_id}` : "–";
  }

  function actions(s) {
    const out = [h("button", { type: "button", class: "btn", id: `check-${s.name}`, "aria-label": `Connection check of ${s.name}`,
      onclick: () => { check.check(s.name); check.scrollIntoView({ block: "nearest" }); } }, "Check")];
    if (s.state === "in_use") {
      out.push(h("button", { type: "button", class: "btn btn-danger", id: `stop-${s.name}`, "aria-label": `Stop station ${s.name}`,
        onclick: () => stop(s) }, "Stop…"));
    }
    if (s.latched && can.rearm()) {
      out.push(h("button", { type: "button", class: "btn btn-primary", id: `rearm-${s.name}`,
        "aria-label": `Re-arm station ${s.name}`, onclick: () => rearm(s) }, "Re-arm…"));
    }
    if (isAdmin()) {
      out.push(h("button", { type: "button", class: "btn", id: `edit-${s.name}`, "aria-label": `Edit station ${s.name}`, onclick: () => edit(s) }, "Edit"),
        h("button", { type: "button", class: "btn", id: `${s.enabled ? "disable" : "enable"}-${s.name}`,
          "aria-label": `${s.enabled ? "Disable" : "Enable"} station ${s.name}`, onclick: () => toggle(s) }, s.enabled ? "Disable" : "Enable"),
        h("button", { type: "button", class: "btn", id: `delete-${s.name}`, "aria-label": `Delete station ${s.name}`, onclick: () => remove(s) }, "Delete"));
    }
    return h("div", { class: "btn-row" }, out);
  }

  async function load() {
    const rows = await get("/stations");
    window.dispatchEvent(new CustomEvent("rehabloop:sessions-changed")); // the header's running indicator
    replace(body, rows.map((s) => h("tr", { dataset: { station: s.name, state: s.state } },
      h("td", {}, h("strong", {}, s.name), s.location ? h("div", { class: "muted" }, s.location) : null),
      h("td", {}, s.kind),
      h("td", {}, s.driver === "sim" ? `simulated${s.preset ? ` (${s.preset})` : ""}` : `${s.driver}${s.source_id ? ` · ${s.source_id}` : ""}`),
      h("td", {}, h("span", { class: `badge ${STATE_CLASS[s.state] || ""}`, id: `station-state-${s.name}` }, STATE_TEXT[s.state] || s.state)),
      h("td", { id: `station-session-${s.name}` }, sessionCell(s)),
      h("td", {}, s.latch_reason || (s.enabled ? "–" : "disabled")),
      h("td", {}, actions(s)))));
    if (checked && rows.some((r) => r.name === checked)) check.check(checked);
  }
  let checked = null; // the station whose connection check is shown
  const showCheck = check.check;
  check.check = (name) => { checked = name; return showCheck(name); };

  async function stop(s) {
    const ok = await confirmDialog({ title: `Stop station ${s.name}?`, okLabel: "Stop station",
      text: `Its devices go to their safe state now and session #${s.session_id} ends. The station stays latched until re-armed.` });
    if (!ok) return;
    try {
      const out = await post(`/stations/${encodeURIComponent(s.name)}/stop`);
      toast(`Station ${s.name} stopped (${out.stopped_sessions.length} session${out.stopped_sessions.length === 1 ? "" : "s"}).`);
      load(); // latched at once
      await untilEnded(out.stopped_sessions);
    } catch (err) {
      toast(`Stop failed: ${err.message}`, 6000);
    }
    load();
  }

  /** Wait (at most 30 s) until the stopped sessions report an ended state: their devices are safe at once, the
   * session process says "aborted" when its loop has ended. */
  async function untilEnded(ids) {
    const deadline = Date.now() + 30000;
    while (ids.length && Date.now() < deadline) {
      const states = await Promise.all(ids.map((sid) => get(`/sessions/${sid}`).then((x) => x.state).catch(() => "aborted")));
      if (states.every((st) => !["running", "paused"].includes(st))) return;
      await new Promise((r) => setTimeout(r, 1000));
    }
  }

  async function rearm(s) {
    const ok = await confirmDialog({ title: `Re-arm station ${s.name}?`, okLabel: "Re-arm", danger: false,
      text: `It was latched by: ${s.latch_reason}. Re-arm only when the patient is safe and the cause is understood.` });
    if (!ok) return;
    try {
      await post(`/stations/${encodeURIComponent(s.name)}/rearm`);
      toast(`Station ${s.name} re-armed.`);
    } catch (err) {
      toast(`Re-arm failed: ${err.message}`, 6000);
    }
    load();
  }

  async function toggle(s) {
    try {
      await post(`/stations/${encodeURIComponent(s.name)}/${s.enabled ? "disable" : "enable"}`);
      toast(`Station ${s.name} ${s.enabled ? "disabled" : "enabled"}.`);
    } catch (err) {
      toast(`Not changed: ${err.message}`, 6000);
    }
    load();
  }

  async function remove(s) {
    const ok = await confirmDialog({ title: `Delete station ${s.name}?`, okLabel: "Delete",
      text: "Its sessions keep its name; no new session can run on it." });
    if (!ok) return;
    try {
      await api("DELETE", `/stations/${encodeURIComponent(s.name)}`);
      toast(`Station ${s.name} deleted.`);
    } catch (err) {
      toast(`Not deleted: ${err.message}`, 6000);
    }
    load();
  }

  function edit(s) {
    const fields = {};
    const name = h("input", { type: "text", name: "name", value: s ? s.name : "", autocomplete: "off", disabled: Boolean(s) });
    fields.name = field({ id: "st-name", label: "Name", control: name, required: true, hint: "Shown to people, e.g. Lokomat 1" });
    const kind = h("select", { name: "kind" }, kinds.map((k) => h("option", { value: k, selected: s ? s.kind === k : false }, k)));
    fields.kind = field({ id: "st-kind", label: "Kind", control: kind, required: true });
    const driver = h("select", { name: "driver" }, [...new Set([...DRIVERS, s?.driver].filter(Boolean))].map((d) =>
      h("option", { value: d, selected: (s ? s.driver : "sim") === d }, d === "sim" ? "sim (simulated devices)" : d)));
    fields.driver = field({ id: "st-driver", label: "Driver", control: driver, required: true });
    fields.location = field({ id: "st-location", label: "Location", control: h("input", { type: "text", name: "location", value: s ? s.location : "" }) });
    const preset = h("select", { name: "preset" });
    fields.preset = field({ id: "st-preset", label: "Virtual patient (sim)", control: preset, hint: "Used when a session names none" });
    fields.source_id = field({ id: "st-source", label: "Device source id (real drivers)", control: h("input", { type: "text", name: "source_id", value: s ? s.source_id : "" }) });
    const enabled = h("input", { type: "checkbox", name: "enabled", id: "st-enabled", checked: s ? s.enabled : true });
    for (const key of ADVANCED) {
      fields[key] = field({ id: `st-${key}`, label: key === "options" ? "Driver options (JSON object)" : `${key[0].toUpperCase()}${key.slice(1)} (JSON list)`,
        control: h("textarea", { name: key, rows: "3", spellcheck: "false" }) });
      fields[key].input.value = JSON.stringify(s ? s[key] : key === "options" ? {} : [], null, 1);
    }
    function presets_() {
      replace(preset, h("option", { value: "" }, "the protocol's first"),
        presets.filter((p) => p.station === kind.value).map((p) => h("option", { value: p.id, selected: s?.preset === p.id }, p.title || p.id)));
      preset.disabled = driver.value !== "sim";
    }
    kind.addEventListener("change", presets_);
    driver.addEventListener("change", presets_);
    presets_();
    const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "st-error" });
    const save = h("button", { type: "submit", class: "btn btn-primary", id: "st-save" }, s ? "Save" : "Add station");
    const form = h("form", { class: "form card", novalidate: true, id: "station-form" },
      h("h2", {}, s ? `Edit station ${s.name}` : "Add a station"), formError,
      h("div", { class: "form-grid" }, fields.name.wrap, fields.kind.wrap, fields.driver.wrap, fields.location.wrap,
        fields.preset.wrap, fields.source_id.wrap),
      h("label", { for: "st-enabled" }, enabled, " Enabled"),
      h("details", {}, h("summary", {}, "Bindings, limits and driver options"),
        h("div", { class: "form-grid" }, ADVANCED.map((k) => fields[k].wrap))),
      h("div", { class: "form-actions" }, save,
        h("button", { type: "button", class: "btn", onclick: () => formHost.replaceChildren() }, "Cancel")));
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      for (const f of Object.values(fields)) setFieldError(f, "");
      const data = { name: s ? s.name : name.value.trim(), kind: kind.value, driver: driver.value,
        location: fields.location.input.value, enabled: enabled.checked,
        preset: driver.value === "sim" && preset.value ? preset.value : null, source_id: fields.source_id.input.value.trim() };
      for (const key of ADVANCED) {
        try {
          data[key] = JSON.parse(fields[key].input.value || (key === "options" ? "{}" : "[]"));
        } catch {
          setFieldError(fields[key], "Not valid JSON.");
          fields[key].input.focus();
          return;
        }
      }
      save.disabled = true;
      try {
        if (s) await api("PUT", `/stations/${encodeURIComponent(s.name)}`, data);
        else await post("/stations", data);
        toast(`Station ${data.name} saved.`);
        formHost.replaceChildren();
        load();
      } catch (err) {
        // a binding's or a limit's problem ("limits.0.high") goes next to its JSON box, with where in it
        const mapped = {};
        for (const [key, msg] of Object.entries(err.fields || {})) {
          const top = key.split(".")[0];
          if (fields[top] && top !== key) mapped[top] = `${mapped[top] ? `${mapped[top]}; ` : ""}${key}: ${msg}`;
          else mapped[key] = msg;
        }
        err.fields = mapped;
        showErrors(err, fields, formError);
      } finally {
        save.disabled = false;
      }
    });
    formHost.replaceChildren(form);
    (s ? kind : name).focus();
  }

  await load();
}
