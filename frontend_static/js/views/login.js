// Login page.

import { login } from "../auth.js";
import { h } from "../dom.js";
import { field, setFieldError } from "../ui.js";

export async function render(main) {
  const reason = sessionStorage.getItem("rehabloop.logoutReason");
  sessionStorage.removeItem("rehabloop.logoutReason");
  const user = field({ id: "login-username", label: "Username", required: true,
    control: h("input", { name: "username", autocomplete: "username", autocapitalize: "none", spellcheck: "false" }) });
  const pass = field({ id: "login-password", label: "Password", required: true,
    control: h("input", { name: "password", type: "password", autocomplete: "current-password" }) });
  const error = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "login-error" });
  const submit = h("button", { type: "submit", class: "btn btn-primary btn-big", id: "login-submit" }, "Log in");
  const form = h("form", { class: "form", novalidate: true, "aria-labelledby": "login-title" },
    error, user.wrap, pass.wrap, h("div", { class: "form-actions" }, submit));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    setFieldError(user, user.input.value.trim() ? "" : "Enter your username.");
    setFieldError(pass, pass.input.value ? "" : "Enter your password.");
    if (!user.input.value.trim() || !pass.input.value) return;
    submit.disabled = true;
    error.hidden = true;
    try {
      await login(user.input.value.trim(), pass.input.value);
      const after = sessionStorage.getItem("rehabloop.after");
      const whose = sessionStorage.getItem("rehabloop.afterUser");
      sessionStorage.removeItem("rehabloop.after");
      sessionStorage.removeItem("rehabloop.afterUser");
      // back to the page the login was lost on, for the same person only (issue 18, found 15)
      const same = !whose || whose === user.input.value.trim();
      location.hash = `#${after && same && !after.startsWith("/login") ? after : "/patients"}`;
    } catch (err) {
      error.hidden = false;
      error.textContent = err.status === 401 ? "Wrong username or password." : err.message;
      pass.input.value = "";
      pass.input.focus();
    } finally {
      submit.disabled = false;
    }
  });
  main.appendChild(h("div", { class: "login-wrap" },
    h("div", { class: "card" },
      h("h1", { id: "login-title" }, "Log in to RehabLoop"),
      reason ? h("p", { class: "banner-info", style: { padding: ".6rem .8rem", borderRadius: "6px" }, role: "status" }, reason) : null,
      form)));
  user.input.focus();
}
