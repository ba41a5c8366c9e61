// Patients: list with search.

import { get } from "../api.js";
import { can } from "../auth.js";
import { fmtDateTime, fmtNum, h, replace } from "../dom.js";

export async function render(main, _params, query) {
  const q = query.get("q") || "";
  const search = h("input", { type: "search", class: "search", id: "patient-search", name: "q", value: q,
    placeholder: "Patient code", "aria-describedby": "patient-search-hint", autocomplete: "off" });
  const status = h("p", { class: "muted", id: "patient-count", role: "status", "aria-live": "polite" });
  const tbody = h("tbody");
  main.append(
    h("div", { class: "page-head" }, h("h1", {}, "Patients"),
      h("div", { class: "actions" },
        can.editPatients() ? h("a", { class: "btn btn-primary", href: "#/patients/new", id: "new-patient" }, "New patient") : null)),
    h("div", { class: "card" },
      h("label", { for: "patient-search" }, h("strong", {}, "Search")),
      search,
      h("div", { class: "hint muted", id: "patient-search-hint" }, "Part of the pseudonymous code, e.g. P00"),
      status,
      h("div", { class: "table-wrap" }, h("table", { class: "data", id: "patients-table" },
        h("caption", { class: "sr-only" }, "Patients"),
        h("thead", {}, h("tr", {},
          h("th", { scope: "col" }, "Code"), h("th", { scope: "col" }, "Paretic side"),
          h("th", { scope: "col", class: "num" }, "Body mass (kg)"), h("th", { scope: "col", class: "num" }, "BWS (%)"),
          h("th", { scope: "col", class: "num" }, "Max work rate (W)"), h("th", { scope: "col", class: "num" }, "VO2 peak (ml/min)"),
          h("th", { scope: "col" }, "Updated"))),
        tbody))));

  let seq = 0;
  async function load() {
    const mine = ++seq;
    const term = search.value.trim();
    const rows = await get(`/patients${term ? `?q=${encodeURIComponent(term)}` : ""}`);
    if (mine !== seq) return;
    status.textContent = `${rows.length} patient${rows.length === 1 ? "" : "s"}${term ? ` matching “${term}”` : ""}`;
    replace(tbody, rows.length ? rows.map((p) => h("tr", { dataset: { patient: p.code } },
      h("td", {}, h("a", { href: `#/patients/${p.id}` }, p.code)),
      h("td", {}, p.paretic_side ? h("span", { class: `side-${p.paretic_side}` }, p.paretic_side) : "–"),
      h("td", { class: "num" }, fmtNum(p.body_mass_kg, 1)),
      h("td", { class: "num" }, fmtNum(p.body_weight_support_pct, 0)),
      h("td", { class: "num" }, fmtNum(p.max_work_rate_w, 1)),
      h("td", { class: "num" }, fmtNum(p.vo2_peak_ml_min, 0)),
      h("td", {}, fmtDateTime(p.updated_at)))) : h("tr", {}, h("td", { colspan: 7, class: "empty" }, "No patients found.")));
  }
  let timer = null;
  search.addEventListener("input", () => {
    clearTimeout(timer);
    timer = setTimeout(() => {
      history.replaceState(null, "", `#/patients${search.value.trim() ? `?q=${encodeURIComponent(search.value.trim())}` : ""}`);
      load();
    }, 250);
  });
  await load();
  return () => clearTimeout(timer);
}
