// The audit log (admins): who did what and when (GET /audit, newest first), filtered by action, target and user,
// in pages of 100 ("Older entries" follows next_before_id).

import { get } from "../api.js";
import { can } from "../auth.js";
import { fmtDateTime, h, replace } from "../dom.js";
import { field } from "../ui.js";

export async function render(main) {
  if (!can.manageUsers()) {
    main.append(h("h1", {}, "Audit log"), h("p", { class: "form-error", role: "alert" }, "Only an administrator reads the audit log."));
    return;
  }
  const users = await get("/users").catch(() => []);
  const fields = {
    action: field({ id: "au-action", label: "Action", hint: "e.g. session_read, user_updated, password_changed",
      control: h("input", { name: "action", autocomplete: "off" }) }),
    target_type: field({ id: "au-target", label: "Target", control: h("select", { name: "target_type" },
      ["", "session", "patient", "user", "station", "audit"].map((t) => h("option", { value: t }, t || "any"))) }),
    user_id: field({ id: "au-user", label: "Who", control: h("select", { name: "user_id" },
      h("option", { value: "" }, "anyone"), users.map((u) => h("option", { value: String(u.id) }, u.username))) }),
  };
  const body = h("tbody");
  const more = h("button", { type: "button", class: "btn", id: "audit-more", hidden: true }, "Older entries");
  const count = h("p", { class: "muted", id: "audit-count", role: "status" });
  let next = null;
  let shown = 0;
  async function load(append) {
    const q = new URLSearchParams({ limit: "100" });
    for (const [k, f] of Object.entries(fields)) if (f.input.value.trim()) q.set(k, f.input.value.trim());
    if (append && next) q.set("before_id", String(next));
    const page = await get(`/audit?${q}`);
    const rows = page.entries.map((e) => h("tr", { dataset: { action: e.action, target: `${e.target_type || ""}:${e.target_id ?? ""}` } },
      h("td", {}, fmtDateTime(e.at, { seconds: true })), h("td", {}, e.username || "system"), h("td", {}, e.action),
      h("td", {}, e.target_type ? `${e.target_type}${e.target_id === null ? "" : ` #${e.target_id}`}` : "–"),
      h("td", {}, e.client || "–"),
      h("td", { class: "mono" }, Object.keys(e.detail || {}).length ? JSON.stringify(e.detail) : "")));
    if (append) body.append(...rows);
    else replace(body, rows);
    shown = (append ? shown : 0) + rows.length;
    next = page.next_before_id;
    more.hidden = !next;
    count.textContent = `${shown} entr${shown === 1 ? "y" : "ies"} shown${next ? "; older ones follow" : ""}.`;
  }
  more.addEventListener("click", () => load(true));
  const form = h("form", { class: "card", id: "audit-filter", onsubmit: (ev) => { ev.preventDefault(); load(false); } },
    h("div", { class: "form-grid" }, fields.action.wrap, fields.target_type.wrap, fields.user_id.wrap),
    h("div", { class: "form-actions" }, h("button", { type: "submit", class: "btn btn-primary", id: "audit-apply" }, "Show")));
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Audit log")), form,
    h("section", { class: "card", "aria-label": "Audit entries" }, count,
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "audit-table" },
        h("thead", {}, h("tr", {}, ["When", "Who", "Action", "Target", "Client", "Detail"].map((t) => h("th", { scope: "col" }, t)))),
        body)), more));
  await load(false);
}
