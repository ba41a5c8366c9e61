// Gait analysis of a recorded trial: upload a C3D file or a marker CSV (t_s and <MARKER>_x/_y/_z in mm, Helen Hayes
// names), choose the paretic side; the server finds heel strikes and toe-offs (Zeni et al. 2008), the swing times
// and step lengths per cycle, and Asym_SP / Asym_SL (NDT eqs. 12-13).  A trial it cannot analyse gets its reason.

import { get, post } from "../api.js";
import { fmtNum, h, replace } from "../dom.js";
import { field, showErrors } from "../ui.js";

export async function render(main) {
  const patients = await get("/patients").catch(() => []);
  const fields = {};
  fields.file = field({ id: "ga-file", label: "Marker trial", required: true,
    hint: "C3D, or CSV with t_s and LHEE_x … RTOE_z columns in mm",
    control: h("input", { name: "file", type: "file", accept: ".c3d,.csv,text/csv" }) });
  const side = h("select", { name: "paretic_side" },
    h("option", { value: "left" }, "left"), h("option", { value: "right" }, "right"));
  fields.paretic_side = field({ id: "ga-side", label: "Paretic side", control: side, required: true });
  const who = h("select", { name: "patient_id" }, h("option", { value: "" }, "not linked to a patient"),
    ...patients.map((p) => h("option", { value: String(p.id) }, p.code)));
  fields.patient_id = field({ id: "ga-patient", label: "Patient (optional, audited)", control: who });
  who.addEventListener("change", () => {
    const p = patients.find((x) => String(x.id) === who.value);
    if (p && p.paretic_side) side.value = p.paretic_side;
  });
  const formError = h("div", { class: "form-error", role: "alert", hidden: true, tabindex: "-1", id: "ga-error" });
  const out = h("div", { id: "ga-result", "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "btn btn-primary", id: "ga-submit" }, "Analyse");
  const form = h("form", { class: "card", id: "ga-form", novalidate: true },
    fields.file.wrap, fields.paretic_side.wrap, fields.patient_id.wrap, formError, submit);
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const file = fields.file.input.files[0];
    if (!file) {
      showErrors({ fields: { file: "choose a C3D or CSV file" }, message: "" }, fields, formError);
      return;
    }
    const data = new FormData();
    data.append("file", file, file.name);
    data.append("paretic_side", side.value);
    if (who.value) data.append("patient_id", who.value);
    submit.disabled = true;
    replace(out, h("p", { class: "muted" }, "Analysing…"));
    try {
      const res = await post("/gait/analyze", data);
      showErrors({ fields: {}, message: "" }, fields, formError);
      formError.hidden = true;
      replace(out, resultView(res, file.name));
    } catch (err) {
      replace(out);
      showErrors(err, fields, formError);
    } finally {
      submit.disabled = false;
    }
  });
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Gait analysis of a recorded trial")), form, out);
}

function summaryRow(label, s) {
  return h("tr", {}, h("th", { scope: "row" }, label), h("td", {}, fmtNum(s.mean, 1)), h("td", {}, fmtNum(s.sd, 1)),
    h("td", {}, String(s.n)));
}

function resultView(res, name) {
  const ev = res.events;
  const counts = ["left_hs", "right_hs", "left_to", "right_to"].map((k) => `${k.replace("_", " ")} ${ev[k].length}`);
  return h("section", { class: "card", id: "ga-summary" },
    h("h2", {}, `${name}: ${res.cycles.length} gait cycles (paretic ${res.paretic_side})`),
    h("p", { class: "muted" }, `Events: ${counts.join(" · ")}`),
    h("div", { class: "table-wrap" }, h("table", { class: "data" },
      h("caption", {}, "Asymmetry indices, mean (SD) over cycles, % (NDT eqs. 12-13)"),
      h("thead", {}, h("tr", {}, ["Index", "Mean", "SD", "n"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, summaryRow("Swing time Asym_SP", res.summary.asym_sp_pct),
        summaryRow("Step length Asym_SL", res.summary.asym_sl_pct)))),
    h("div", { class: "table-wrap" }, h("table", { class: "data", id: "ga-cycles" },
      h("caption", {}, "Per cycle"),
      h("thead", {}, h("tr", {}, ["#", "start (s)", "end (s)", "swing paretic (s)", "swing non-paretic (s)",
        "Asym_SP (%)", "Asym_SL (%)"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", {}, res.cycles.map((c) => h("tr", {}, h("td", {}, String(c.index + 1)),
        h("td", {}, fmtNum(c.t_start_s, 2)), h("td", {}, fmtNum(c.t_end_s, 2)),
        h("td", {}, fmtNum(c.swing_paretic_s, 3)), h("td", {}, fmtNum(c.swing_non_paretic_s, 3)),
        h("td", {}, fmtNum(c.asym_sp_pct, 1)), h("td", {}, fmtNum(c.asym_sl_pct, 1))))))));
}
