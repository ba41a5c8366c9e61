// Shared UI pieces: the confirmation dialog, status banners, field errors on forms.

import { $, clear, h } from "./dom.js";

/**
 * Ask before something that cannot be undone.  Resolves to null (cancelled) or {ok: true, form values}.
 * Cancel is the default button (Enter on an untouched dialog cancels; Escape cancels).
 */
export function confirmDialog({ title, text, okLabel = "Confirm", extra = null, danger = true }) {
  const dlg = $("#confirm-dialog");
  $("#confirm-title").textContent = title;
  $("#confirm-text").textContent = text;
  const box = clear($("#confirm-extra"));
  if (extra) box.appendChild(extra);
  const ok = $("#confirm-ok");
  ok.textContent = okLabel;
  ok.className = danger ? "btn btn-danger-solid" : "btn btn-primary";
  dlg.classList.toggle("danger", danger);
  dlg.returnValue = "cancel";
  return new Promise((resolve) => {
    const done = () => {
      dlg.removeEventListener("close", done);
      if (dlg.returnValue !== "ok") return resolve(null);
      const values = {};
      for (const el of box.querySelectorAll("input, select, textarea")) values[el.name] = el.value;
      resolve({ ok: true, values });
    };
    dlg.addEventListener("close", done);
    dlg.showModal();
    $("#confirm-cancel").focus();
  });
}

// ------------------------------------------------------------------ banners
const banners = new Map();

/** Show or update a banner by key: kind in stale | bad | info | ok | alarm-high | alarm-medium. */
export function banner(key, kind, text, action = null) {
  const host = $("#banners");
  let el = banners.get(key);
  if (!el) {
    el = h("div", { class: "banner", dataset: { banner: key } });
    banners.set(key, el);
    host.appendChild(el);
  }
  el.className = `banner banner-${kind}`;
  clear(el);
  el.appendChild(h("span", { class: "symbol", "aria-hidden": "true" }));
  el.appendChild(h("span", { class: "banner-text" }, text));
  if (action) el.appendChild(h("button", { type: "button", class: "btn btn-small", onclick: action.onclick }, action.label));
  return el;
}

export function bannerText(key, text) {
  const el = banners.get(key);
  if (el) el.querySelector(".banner-text").textContent = text;
  else return false;
  return true;
}

export function unbanner(key) {
  const el = banners.get(key);
  if (el) {
    el.remove();
    banners.delete(key);
  }
}

export function clearBanners(prefix = "") {
  for (const key of Array.from(banners.keys())) if (key.startsWith(prefix)) unbanner(key);
}

// ------------------------------------------------------------------ forms
/** A labelled field: returns {wrap, input, error}.  `control` is an input/select/textarea element. */
export function field({ id, label, unit = "", hint = "", control, required = false }) {
  control.id = id;
  const hintId = `${id}-hint`;
  const errId = `${id}-error`;
  const describedBy = [hint ? hintId : null, errId].filter(Boolean).join(" ");
  control.setAttribute("aria-describedby", describedBy);
  if (required) control.required = true;
  const error = h("div", { class: "field-error", id: errId, hidden: true, role: "alert" });
  const wrap = h("div", { class: "field", dataset: { field: id } },
    h("label", { for: id }, label, unit ? h("span", { class: "unit" }, ` (${unit})`) : null,
      required ? h("span", { "aria-hidden": "true" }, " *") : null),
    control,
    hint ? h("div", { class: "hint", id: hintId }, hint) : null,
    error);
  return { wrap, input: control, error };
}

export function setFieldError(f, message) {
  f.wrap.classList.toggle("invalid", Boolean(message));
  f.input.setAttribute("aria-invalid", message ? "true" : "false");
  f.error.hidden = !message;
  f.error.textContent = message || "";
}

/**
 * Put an ApiError's field messages next to the fields (fields: {"params.tare_s": fieldObj, ...}); what no field
 * takes goes to the form's error box.  Focuses the first invalid field.
 */
/** A character class of a pattern (`A-Za-z0-9_.@-`) in words: "letters, digits, _ . @ -". */
function classWords(cls) {
  const parts = [];
  let rest = cls;
  if (/A-Z/.test(rest) || /a-z/.test(rest)) parts.push(/A-Z/.test(rest) && /a-z/.test(rest) ? "letters" : /A-Z/.test(rest) ? "capital letters" : "small letters");
  rest = rest.replace(/A-Z|a-z/g, "");
  if (/0-9/.test(rest)) parts.push("digits");
  rest = rest.replace(/0-9/g, "").replace(/\\/g, "");
  const chars = Array.from(new Set(rest.split(""))).filter((c) => c.trim());
  if (chars.length) parts.push(chars.join(" "));
  return parts.join(", ");
}

/**
 * The server's validation message (pydantic) in a clinician's words: never a regular expression (issue 18, found
 * 13).  A simple pattern `^[...]+$` is described by its characters; other patterns by "the expected form".
 */
export function humanMessage(msg) {
  const m = String(msg || "");
  const pat = m.match(/should match pattern '(.*)'/);
  if (pat) {
    const cls = pat[1].match(/^\^\[([^\]]+)\][+*]\$$/);
    return cls ? `Use only ${classWords(cls[1])} (no spaces).` : "This is not in the expected form.";
  }
  const rules = [
    [/^Field required$/, () => "This field is required."],
    [/valid number|valid integer|unable to parse/, () => "Enter a number."],
    [/greater than or equal to (\S+)/, (x) => `Must be at least ${x[1]}.`],
    [/greater than (\S+)/, (x) => `Must be above ${x[1]}.`],
    [/less than or equal to (\S+)/, (x) => `Must be at most ${x[1]}.`],
    [/less than (\S+)/, (x) => `Must be below ${x[1]}.`],
    [/at least (\d+) characters?/, (x) => `Use at least ${x[1]} characters.`],
    [/at most (\d+) characters?/, (x) => `Use at most ${x[1]} characters.`],
  ];
  for (const [re, say] of rules) {
    const x = m.match(re);
    if (x) return say(x);
  }
  return m.replace(/^Value error, /, "");
}

export function showErrors(err, fields, formError) {
  for (const f of Object.values(fields)) setFieldError(f, "");
  const rest = [];
  const entries = Object.entries(err.fields || {});
  for (const [key, raw] of entries) {
    const msg = humanMessage(raw);
    const f = fields[key] || fields[key.split(".").slice(-1)[0]];
    if (f) setFieldError(f, msg);
    else rest.push(`${key === "_" ? "" : `${key}: `}${msg}`);
  }
  const first = Object.values(fields).find((f) => f.wrap.classList.contains("invalid")); // first in form order
  if (!entries.length) rest.push(err.message);
  formError.hidden = rest.length === 0;
  formError.textContent = rest.length ? `Not saved: ${rest.join("; ")}` : "";
  if (first) first.input.focus();
  else if (rest.length) formError.focus();
}

export function stateBadge(state, big = false) {
  return h("span", { class: `badge state-${state}${big ? " badge-big" : ""}`, dataset: { state } }, state || "–");
}
