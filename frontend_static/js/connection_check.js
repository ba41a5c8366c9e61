// The connection check of one station (GET /stations/{name}/health): the streams its kind expects against the
// connected ones, each with its rate, last-sample age, dropouts, jitter, clock offset and drift, and what is missing
// or wrong.  Shown on the new-session page, the live page and the Stations page.  It refreshes while it is on the
// page and the tab is visible, for at most 5 minutes (an open page must not keep an idle login alive), and on "Check
// again".  While a session runs on the station, the health is the session's own (its inlets, `session_id` set): the
// live page also shows it from the live frames as they come (`panel.show(health)`, about once a second).

import { get } from "./api.js";
import { fmtNum, h, replace } from "./dom.js";

const REFRESH_MS = 3000;
/** A station's first connection check is still running: ask again this soon. */
const CHECKING_RETRY_MS = 1000;
const REFRESH_FOR_MS = 5 * 60 * 1000;

function cell(value, digits = 2, unit = "") {
  return value === null || value === undefined ? "–" : `${fmtNum(value, digits)}${unit}`;
}

/** A rate to 4 significant digits (100 Hz, 59.9 Hz, 0.2632 Hz). */
function rate(value) {
  return value === null || value === undefined ? "–" : `${Number(Number(value).toPrecision(4))} Hz`;
}

/** A panel element for station `name` (null: nothing to check yet); `panel.check(name)` switches station. */
export function connectionCheck(name, { id = "connection-check", title = "Connection check" } = {}) {
  const status = h("p", { class: "conn-status", id: `${id}-status`, role: "status", "aria-live": "polite" }, "Checking…");
  const body = h("tbody");
  const problems = h("ul", { class: "conn-problems", id: `${id}-problems` });
  const again = h("button", { type: "button", class: "btn", id: `${id}-again` }, "Check again");
  const heading = h("h2", {}, title);
  const panel = h("section", { class: "card conn-check", id, "aria-labelledby": `${id}-title`, dataset: { ready: "" } },
    h("div", { class: "page-head" }, heading, again),
    status, problems,
    h("div", { class: "table-wrap" }, h("table", { class: "data", id: `${id}-table` },
      h("thead", {}, h("tr", {}, ["Stream", "Connected", "Expected rate", "Measured rate", "Last sample", "Dropouts",
        "Jitter", "Clock offset", "Clock drift", "Problem"].map((t) => h("th", { scope: "col" }, t)))), body)));
  heading.id = `${id}-title`;
  let station = name;
  let timer = null;
  let started = Date.now();

  async function load() {
    if (!station) {
      panel.hidden = true;
      return;
    }
    panel.hidden = false;
    heading.textContent = `${title}: ${station}`;
    let health;
    try {
      health = await get(`/stations/${encodeURIComponent(station)}/health`);
    } catch (err) {
      panel.dataset.ready = "false";
      status.textContent = `The check failed: ${err.message}`;
      return;
    }
    render(health);
    if (health.checking) setTimeout(() => { if (panel.isConnected) load(); }, CHECKING_RETRY_MS);
  }

  /** Show one StationHealth (GET /stations/{name}/health, or a live frame's `station_health`). */
  function render(health) {
    panel.dataset.ready = String(Boolean(health.ready));
    panel.dataset.session = health.session_id ?? "";
    const source = health.session_id ? ` Measured by session ${health.session_id}.` : "";
    status.textContent = (health.ready
      ? `Ready: every stream is connected (${health.driver === "sim" ? "simulated devices" : `driver ${health.driver}`}).`
      : health.checking ? "Checking the connection…"
        : health.checked === false ? (health.session_id ? "Not checked yet." : "Not checked: the driver reports no stream health.")
        : "Not ready.") + source;
    status.className = `conn-status ${health.ready ? "pass" : "fail"}`;
    replace(problems, (health.problems || []).map((p) => h("li", {}, p)));
    replace(body, (health.streams || []).map((s) => h("tr", { dataset: { stream: s.name, connected: String(Boolean(s.connected)) } },
      h("th", { scope: "row" }, s.name),
      h("td", {}, h("span", { class: `badge ${s.connected ? "pass" : "fail"}` }, s.connected ? "connected" : "missing")),
      h("td", {}, rate(s.expected_rate_hz)),
      h("td", {}, rate(s.measured_rate_hz)),
      h("td", {}, cell(s.last_sample_age_s, 2, " s ago")),
      h("td", {}, s.dropouts ?? "–"),
      h("td", {}, cell(s.jitter_ms, 2, " ms")),
      h("td", {}, cell(s.clock_offset_s === null || s.clock_offset_s === undefined ? null : s.clock_offset_s * 1000, 2, " ms")),
      h("td", {}, cell(s.clock_drift_ppm, 1, " ppm")),
      h("td", {}, s.problem || "–"))));
  }

  function tick() {
    timer = null;
    if (!panel.isConnected || Date.now() - started > REFRESH_FOR_MS) return;
    if (document.visibilityState === "visible") load();
    timer = setTimeout(tick, REFRESH_MS);
  }

  again.addEventListener("click", () => { started = Date.now(); load(); if (!timer) timer = setTimeout(tick, REFRESH_MS); });
  panel.check = (next) => { station = next; started = Date.now(); return load(); };
  panel.show = (health) => { if (station && health) { panel.hidden = false; render(health); } };
  panel.ready = load().then(() => { timer = setTimeout(tick, REFRESH_MS); });
  return panel;
}
