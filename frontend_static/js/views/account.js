// The logged-in person's account: change one's own password (POST /users/me/password; the current password is
// asked again).  Every login of the person ends with it, this one too: the login page says so.

import { post } from "../api.js";
import { auth, forget } from "../auth.js";
import { h } from "../dom.js";
import { field, setFieldError, showErrors } from "../ui.js";

export async function render(main) {
  const fields = {
    current_password: field({ id: "pw-current", label: "Current password", required: true,
      control: h("input", { name: "current_password", type: "password", autocomplete: "current-password" }) }),
    new_password: field({ id: "pw-new", label: "New password", required: true, hint: "At least 10 characters",
      control: h("input", { name: "new_password", type: "password", autocomplete: "new-password" }) }),
    repeat: field({ id: "pw-repeat", label: "New password again", required: true,
      control: h("input", { name: "repeat", type: "password", autocomplete: "new-password" }) }),
  };
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "pw-error" });
  const form = h("form", { class: "form card", novalidate: true, id: "password-form" }, formError,
    fields.current_password.wrap, fields.new_password.wrap, fields.repeat.wrap,
    h("p", { class: "muted" }, "Changing the password logs you out everywhere: log in again with the new one."),
    h("div", { class: "form-actions" }, h("button", { type: "submit", class: "btn btn-primary", id: "pw-save" }, "Change password")));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    for (const f of Object.values(fields)) setFieldError(f, "");
    if (fields.new_password.input.value !== fields.repeat.input.value) {
      setFieldError(fields.repeat, "The two new passwords differ.");
      fields.repeat.input.focus();
      return;
    }
    try {
      await post("/users/me/password", { current_password: fields.current_password.input.value,
        new_password: fields.new_password.input.value });
      forget("Your password was changed: log in with the new one.");
      sessionStorage.removeItem("rehabloop.after"); // not back to this form
    } catch (err) {
      showErrors(err, fields, formError);
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, `Account: ${auth.user?.username || ""}`)), form);
  fields.current_password.input.focus();
}
