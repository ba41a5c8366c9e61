// Users (admin only): list, create, deactivate (their logins end at once) and activate again.

import { api, get, post } from "../api.js";
import { auth, can } from "../auth.js";
import { h, replace, toast } from "../dom.js";
import { confirmDialog, field, showErrors } from "../ui.js";

export async function render(main) {
  if (!can.manageUsers()) {
    main.append(h("h1", {}, "Users"), h("p", { class: "form-error", role: "alert" }, "Only an administrator manages users."));
    return;
  }
  const body = h("tbody");
  const fields = {
    username: field({ id: "nu-username", label: "Username", required: true, hint: "3–64 characters: letters, digits, _ . @ -",
      control: h("input", { name: "username", autocomplete: "off", autocapitalize: "none" }) }),
    password: field({ id: "nu-password", label: "Initial password", required: true, hint: "At least 10 characters",
      control: h("input", { name: "password", type: "password", autocomplete: "new-password" }) }),
    role: field({ id: "nu-role", label: "Role", required: true, control: h("select", { name: "role" },
      h("option", { value: "clinician" }, "clinician: patients, sessions, re-arm"),
      h("option", { value: "researcher" }, "researcher: read patients, run sessions, design"),
      h("option", { value: "admin" }, "admin: everything, users")) }),
  };
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1" });
  const form = h("form", { class: "form", novalidate: true, id: "user-form" }, formError,
    h("div", { class: "form-grid" }, fields.username.wrap, fields.password.wrap, fields.role.wrap),
    h("div", { class: "form-actions" }, h("button", { type: "submit", class: "btn btn-primary" }, "Create user")));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try {
      await post("/users", { username: fields.username.input.value.trim(), password: fields.password.input.value,
        role: fields.role.input.value });
      toast("User created.");
      form.reset();
      showErrors({ fields: {} }, fields, formError);
      formError.hidden = true;
      load();
    } catch (err) {
      if (err.status === 409) err.fields = { username: err.message };
      showErrors(err, fields, formError);
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Users")),
    h("section", { class: "card" }, h("h2", {}, "Accounts"), h("div", { class: "table-wrap" }, h("table", { class: "data", id: "users-table" },
      h("thead", {}, h("tr", {}, ["Username", "Role", "Active", "Account"].map((t) => h("th", { scope: "col" }, t)))), body))),
    h("section", { class: "card" }, h("h2", {}, "New user"), form));
  async function setActive(u, active) {
    if (!active) {
      const ok = await confirmDialog({ title: `Deactivate ${u.username}?`, okLabel: "Deactivate",
        text: "Their logins end now (open pages and live views too) and they cannot log in until an administrator activates the account again." });
      if (!ok) return;
    }
    try {
      await api("PATCH", `/users/${u.id}`, { active });
      toast(`${u.username} ${active ? "activated" : "deactivated"}.`);
    } catch (err) {
      toast(err.message);
    }
    load();
  }
  async function load() {
    const users = await get("/users");
    replace(body, users.map((u) => h("tr", { dataset: { user: u.username } }, h("td", {}, u.username), h("td", {}, u.role),
      h("td", {}, u.active ? "yes" : "no"),
      h("td", {}, u.id === auth.user?.id ? h("span", { class: "muted" }, "you") : h("button", { type: "button", class: `btn btn-small${u.active ? " btn-danger" : ""}`,
        id: `user-active-${u.id}`, onclick: () => setActive(u, !u.active) }, u.active ? "Deactivate" : "Activate")))));
  }
  await load();
}
