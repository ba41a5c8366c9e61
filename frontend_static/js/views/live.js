// The live session page: phase timeline with countdown, controls, charts of every streamed channel (uPlot, drawn once
// per animation frame with the newest data), latest values, alarms with acknowledgement, events, the patient
// display link and the 3D view.  STALE banner when the newest sample is older than 250 ms; reconnection after a
// network drop (the session itself runs on the server and is never affected by this page).

import { get, post } from "../api.js";
import { AlarmPanel } from "../alarms.js";
import { auth } from "../auth.js";
import { ChannelBook, channelTitle, labelOf } from "../descriptors.js";
import { LiveCharts, rankOf, unitText } from "../charts.js";
import { $, fmtClock, fmtDateTime, fmtNum, h, replace, toast } from "../dom.js";
import { LiveSocket } from "../live_socket.js";
import { wallNowMs } from "../metrics.js";
import { protocolHooks } from "../protocols/index.js";
import { banner, confirmDialog, stateBadge, unbanner } from "../ui.js";
import { connectionCheck } from "../connection_check.js";

export const STALE_MS = 250;
const LOOPBACK = ["127.0.0.1", "localhost"];

/**
 * The viser URL for the iframe.  On one machine the dashboard and viser are both on loopback: the iframe then uses
 * the *other* loopback name, which makes it another site, so Chromium renders it in its own process (site
 * isolation).  Measured here without a GPU: a same-site 3D iframe delayed the dashboard's frames by 0.5-3.6 s
 * (the STALE banner came up); in its own process the dashboard kept p50 24 ms, p99 170 ms.
 */
export function sceneUrl(info, loc = location) {
  let host = ["0.0.0.0", "::", ""].includes(info.host) ? loc.hostname : info.host;
  if (LOOPBACK.includes(host) && LOOPBACK.includes(loc.hostname)) host = loc.hostname === "localhost" ? "127.0.0.1" : "localhost";
  // the scene is served under a per-start secret path (backend/api/scene.py): only a logged-in page learns it
  const path = typeof info.path === "string" && info.path.startsWith("/") ? info.path : "/";
  return `${loc.protocol}//${host}:${info.port}${path}`;
}
/**
 * The events list without the runner's bookkeeping flood: every "timing" event (the control loop woke late) folds
 * into one line with their count and the latest, so the clinician's own actions and the protocol's events stay
 * readable.  The results page keeps the full log.
 */
export function foldEvents(evs) {
  const timing = evs.filter((e) => e.kind === "timing");
  if (timing.length <= 1) return evs;
  const last = timing[timing.length - 1];
  const folded = { ...last, message: `${timing.length} control-loop timing events, latest: ${last.message}` };
  const out = evs.filter((e) => e.kind !== "timing");
  const at = out.findIndex((e) => (e.id ?? 0) > (last.id ?? 0));
  out.splice(at < 0 ? out.length : at, 0, folded);
  return out;
}

/** Whether the 3D view has something to draw: motion-capture markers or hip/knee joint angles (backend/api/scene.py). */
export function hasKinematics(channels) {
  return channels.some((c) => c.role === "marker" || (c.role === "joint_angle" && ["hip", "knee"].includes(c.part)));
}

const ENDED = new Set(["completed", "aborted", "faulted", "interrupted"]);
const ALLOWED = {
  start: ["created"], pause: ["running"], resume: ["paused"], advance: ["running", "paused"],
  abort: ["created", "running", "paused"],
};

export async function render(main, params) {
  const id = Number(params.id);
  let session = await get(`/sessions/${id}`);
  const [patient, protocols, events] = await Promise.all([
    get(`/patients/${session.patient_id}`), get("/protocols"), get(`/sessions/${id}/events`)]);
  const protocol = protocols.find((p) => p.id === session.protocol) || { id: session.protocol, title: session.protocol };
  const hooks = protocolHooks(session.protocol);

  const live = {
    state: session.state, phase: session.phase, phaseElapsed: session.phase_elapsed_s || 0,
    phaseDuration: session.phase_duration_s, t: session.t_s || 0, reason: session.reason,
    lastDataMs: null, frames: 0, transitMinMs: Infinity, skewMs: 0, values: {}, valuesDirty: false,
    // the protocol's reason why "Next phase" cannot advance now (live frames: live.advance_blocked), or null
    advanceBlocked: null,
  };
  window.__rehabloop.live = live;
  live.feed = (f) => onFrame(f); // tests: a known frame, as the live socket would hand it over
  let socket = null;

  // ---------------------------------------------------------------- layout
  const badge = h("span", { id: "session-state" });
  const countdown = h("div", { class: "countdown", id: "countdown", "aria-live": "off" }, "--:--");
  const countdownLabel = h("div", { class: "countdown-label", id: "countdown-label" });
  const timeline = h("ol", { class: "timeline", id: "timeline", "aria-label": "Phases" });
  const conn = h("span", { id: "conn", role: "status" });
  const btn = (name, label, cls = "btn btn-big") => h("button", { type: "button", class: cls, id: `btn-${name}`, dataset: { cmd: name } }, label);
  const buttons = {
    start: btn("start", "Start", "btn btn-primary btn-big"), pause: btn("pause", "Pause"), resume: btn("resume", "Resume", "btn btn-primary btn-big"),
    advance: btn("advance", "Next phase"), abort: btn("abort", "Abort…", "btn btn-danger btn-big"),
  };
  // why "Next phase" is refused now (e.g. phase B waits for the gait detector's calibration); the button says it too
  const advanceNote = h("span", { class: "muted", id: "advance-blocked", role: "status", hidden: true });
  const displayBtn = h("button", { type: "button", class: "btn", id: "btn-display" }, "Patient display…");
  const sceneBtn = h("button", { type: "button", class: "btn", id: "btn-scene", "aria-expanded": "false", "aria-controls": "scene-card" }, "Show 3D view");
  const resultsLink = h("a", { class: "btn btn-primary btn-big", id: "results-link", href: `#/sessions/${id}/results`, hidden: true }, "View results");
  const chartsHost = h("div", { id: "charts" });
  // markers and bookkeeping values: streamed and charted, but folded away (the key variables come first)
  const rawHost = h("div", { id: "charts-raw" });
  const rawCount = h("span", { class: "muted", id: "charts-raw-count" });
  const rawSection = h("details", { class: "card raw-streams", id: "raw-streams", hidden: true },
    h("summary", {}, "Raw streams: markers and status values ", rawCount), rawHost);
  const extraHost = h("div", { id: "protocol-live" });
  const valuesBody = h("tbody");
  // marker coordinates (tens of rows) are folded: a button shows them
  const markerBody = h("tbody", { id: "values-markers", hidden: true });
  const markerToggle = h("button", { type: "button", class: "btn btn-small", id: "values-markers-toggle", hidden: true,
    "aria-expanded": "false", "aria-controls": "values-markers" }, "Show marker values");
  markerToggle.addEventListener("click", () => {
    markerBody.hidden = !markerBody.hidden;
    markerToggle.setAttribute("aria-expanded", String(!markerBody.hidden));
    markerToggle.textContent = `${markerBody.hidden ? "Show" : "Hide"} ${markerBody.children.length} marker values`;
  });
  const alarmsHost = h("div");
  const eventsList = h("ul", { class: "events-list", id: "events" });
  /**
   * Clinician event markers ("patient stumbled"): a note at the session's current time (POST .../notes), listed with
   * the events, drawn on the results plot and printed in the report's event log.
   */
  function markerCard() {
    const input = h("input", { type: "text", id: "marker-text", maxlength: "200", autocomplete: "off",
      "aria-label": "What happened", placeholder: "what happened" });
    const send = async (text) => {
      if (!text.trim()) return;
      try {
        await post(`/sessions/${id}/notes`, { text: text.trim() });
        input.value = "";
        toast(`Marked: ${text.trim()}`);
        refreshEvents();
      } catch (err) {
        toast(err.message);
      }
    };
    const form = h("form", { class: "row", id: "marker-form", onsubmit: (ev) => { ev.preventDefault(); send(input.value); } },
      input, h("button", { type: "submit", class: "btn btn-small", id: "marker-add" }, "Mark"));
    return h("section", { class: "card", "aria-labelledby": "marker-h", id: "marker-card" },
      h("h2", { id: "marker-h" }, "Mark an event"),
      h("div", { class: "row" }, ["patient stumbled", "adjusted straps", "patient asked to rest"].map((t) =>
        h("button", { type: "button", class: "btn btn-small", dataset: { marker: t }, onclick: () => send(t) }, t))),
      form);
  }
  const sceneCard = h("section", { class: "card", id: "scene-card", hidden: true, "aria-label": "3D view" });
  const chartsNote = h("p", { class: "muted", id: "charts-note" }, "Charts appear when the session streams data.");
  // the station's own stop and its connection check (a realtime session holds its station; a fast one holds none)
  const onStation = session.clock === "realtime" && session.station ? session.station : null;
  const stationCheck = onStation ? connectionCheck(onStation, { id: "live-check", title: "Station" }) : null;
  const stationStop = onStation ? h("button", { type: "button", class: "btn btn-danger", id: "btn-station-stop",
    "aria-label": `Stop station ${onStation}`, onclick: async () => {
      const ok = await confirmDialog({ title: `Stop station ${onStation}?`, okLabel: "Stop station",
        text: "Its devices go to their safe state now and this session ends. The station stays latched until a clinician re-arms it." });
      if (!ok) return;
      try {
        await post(`/stations/${encodeURIComponent(onStation)}/stop`);
        toast(`Station ${onStation} stopped.`);
      } catch (err) {
        toast(`Stop failed: ${err.message}`, 6000);
      }
    } }, `Stop station ${onStation}`) : null;

  main.append(
    h("div", { class: "live-head" },
      h("div", {},
        h("h1", {}, `${protocol.title} · session #${id}`),
        h("div", { class: "meta" }, "Patient ", h("a", { href: `#/patients/${patient.id}`, id: "patient-code" }, patient.code),
          patient.paretic_side ? [" · paretic side ", h("span", { class: `side-${patient.paretic_side}` }, patient.paretic_side)] : null,
          ` · ${session.clock === "fast" ? "fast simulation" : "real time"}${session.station ? ` · station ${session.station}` : ""}`
          + `${session.preset ? ` · simulated: ${session.preset}` : ""}`,
          ` · seed ${session.seed}`)),
      badge,
      h("div", { class: "countdown-box" }, countdown, countdownLabel)),
    timeline,
    h("div", { class: "controls", role: "group", "aria-label": "Session controls" },
      buttons.start, buttons.pause, buttons.resume, buttons.advance, advanceNote, buttons.abort,
      stationStop, h("span", { class: "sep", "aria-hidden": "true" }), displayBtn, sceneBtn, resultsLink,
      h("span", { class: "spacer" }), conn),
    sceneCard,
    h("div", { class: "cols" },
      h("div", {}, extraHost, chartsNote, chartsHost, rawSection),
      h("div", {},
        stationCheck,
        h("section", { class: "card", "aria-labelledby": "alarms-h" },
          h("div", { class: "row" }, h("h2", { id: "alarms-h", style: { margin: 0 } }, "Alarms"), h("span", { class: "spacer" }),
            h("button", { type: "button", class: "btn btn-small", id: "ack-all", onclick: () => alarms.ackAll() }, "Acknowledge all")),
          alarmsHost),
        h("section", { class: "card", "aria-labelledby": "values-h" }, h("h2", { id: "values-h" }, "Latest values"),
          h("div", { class: "table-wrap" }, h("table", { class: "data values-table", id: "values" },
            h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Channel"), h("th", { scope: "col", class: "num" }, "Value"), h("th", { scope: "col" }, "Unit"))),
            valuesBody, markerBody)), markerToggle),
        markerCard(),
        h("section", { class: "card", "aria-labelledby": "events-h" }, h("h2", { id: "events-h" }, "Events"), eventsList))));

  // what each channel is (unit, side, role): the live socket's first message; the values table and charts use it
  const channels = new ChannelBook();
  // windows per chart from each stream's rate (a 20 s VO2 average keeps 20 min), or the protocol's hints
  const charts = new LiveCharts(chartsHost, { windowS: 10, channels, rawHost, hints: hooks });
  charts.onRaw = (n) => {
    rawSection.hidden = false;
    rawCount.textContent = `(${n} chart${n === 1 ? "" : "s"})`;
  };
  window.__rehabloop.charts = charts;
  const alarms = new AlarmPanel(alarmsHost, id);
  alarms.addEvents(events);
  const extra = hooks.live ? hooks.live(extraHost, { session, protocol, patient }) : null;
  const valueCells = new Map();

  // ---------------------------------------------------------------- rendering pieces
  function drawTimeline() {
    const idx = session.phases.findIndex((p) => p.name === live.phase);
    const ended = ENDED.has(live.state);
    replace(timeline, session.phases.map((p, i) => {
      const done = ended ? (live.state === "completed" || i < idx || idx < 0) && live.state !== "created" : i < idx;
      const current = !ended && i === idx;
      return h("li", { class: `${done ? "done" : ""} ${current ? "current" : ""}`, "aria-current": current ? "step" : false,
        dataset: { phase: p.name }, style: { flexGrow: String(Math.max(1, Math.min(8, (p.duration_s || 60) / 15))) } },
      h("span", { class: "ph-fill" }),
      h("span", { class: "ph-title" }, p.title),
      h("span", { class: "ph-dur" }, p.duration_s ? fmtClock(p.duration_s) : "until advanced",
        p.patient_view === "relax" ? " · display hidden" : ""));
    }));
  }

  let shownState = null;
  function drawState() {
    replace(badge, stateBadge(live.state, true));
    const phase = session.phases.find((p) => p.name === live.phase);
    for (const [name, b] of Object.entries(buttons)) {
      let ok = ALLOWED[name].includes(live.state);
      if (name === "advance") {
        ok = ok && Boolean(phase && phase.manual_advance);
        const why = ok && !ENDED.has(live.state) ? live.advanceBlocked : null;
        if (why) ok = false;
        b.title = why || "";
        advanceNote.textContent = why || "";
        advanceNote.hidden = !why;
      }
      b.disabled = !ok;
      b.hidden = (name === "start" && live.state !== "created") || (name === "resume" && live.state !== "paused")
        || (name === "pause" && live.state === "paused");
    }
    resultsLink.hidden = !ENDED.has(live.state);
    if (live.state !== shownState) {
      shownState = live.state;
      window.dispatchEvent(new CustomEvent("rehabloop:sessions-changed")); // the header's running indicator
    }
    auth.keepAlive = live.state === "running" || live.state === "paused";
    if (ENDED.has(live.state)) {
      unbanner("stale");
      unbanner("conn");
      const kind = live.state === "completed" ? "ok" : "bad";
      banner("ended", kind, `Session ${live.state}${live.reason ? `: ${live.reason}` : ""}.`,
        { label: "View results", onclick: () => { location.hash = `#/sessions/${id}/results`; } });
    } else if (live.state === "paused") {
      banner("ended", "info", "Session paused: every actuator is in its safe state. Resume to continue.");
    } else unbanner("ended");
    drawTimeline();
  }

  function drawClock() {
    const phase = session.phases.find((p) => p.name === live.phase);
    if (live.state === "created") {
      const total = session.phases.reduce((a, p) => a + (p.duration_s || 0), 0);
      countdown.textContent = fmtClock(total);
      countdownLabel.textContent = "planned · ready to start";
    } else if (ENDED.has(live.state)) {
      countdown.textContent = fmtClock(live.t);
      countdownLabel.textContent = `session time · ${live.state}`;
    } else if (phase && phase.duration_s) {
      countdown.textContent = fmtClock(Math.max(0, phase.duration_s - live.phaseElapsed) + 0.999);
      countdownLabel.textContent = `left in “${phase.title}”${live.state === "paused" ? " (paused)" : ""}`;
    } else {
      countdown.textContent = fmtClock(live.phaseElapsed);
      countdownLabel.textContent = phase ? `in “${phase.title}” · until you advance` : "";
    }
    const cur = timeline.querySelector("li.current .ph-fill");
    if (cur && phase && phase.duration_s) cur.style.width = `${Math.min(100, (100 * live.phaseElapsed) / phase.duration_s)}%`;
  }

  function drawValues() {
    live.valuesDirty = false;
    for (const [key, v] of Object.entries(live.values)) {
      let cell = valueCells.get(key);
      if (!cell) {
        const desc = channels.get(key);
        cell = h("td", { class: "num" });
        valueCells.set(key, cell);
        const marker = desc.role === "marker";
        const rank = rankOf(desc, hooks);
        const row = h("tr", { dataset: { key, role: desc.role, rank: String(rank) } },
          h("th", { scope: "row", class: desc.side ? `side-${desc.side}` : "", title: channelTitle(desc) }, `${desc.stream} · ${labelOf(desc)}`),
          cell, h("td", {}, unitText(desc.unit)));
        // the same order as the charts: the protocol's key variables first, commands and status values last
        const body = marker ? markerBody : valuesBody;
        body.insertBefore(row, Array.from(body.children).find((r) => Number(r.dataset.rank) > rank) || null);
        if (marker) {
          markerToggle.hidden = false;
          markerToggle.textContent = `${markerBody.hidden ? "Show" : "Hide"} ${markerBody.children.length} marker values`;
        }
      }
      cell.textContent = v === null || v === undefined ? "–" : fmtNum(v, Math.abs(v) >= 100 ? 1 : 3);
    }
  }

  async function refreshEvents() {
    try {
      const evs = await get(`/sessions/${id}/events`);
      alarms.addEvents(evs);
      replace(eventsList, foldEvents(evs).slice(-40).reverse().map((e) => h("li", { dataset: { kind: e.kind } },
        h("strong", {}, e.kind), ` ${e.message}`, h("span", { class: "muted" },
          ` · ${e.t_s === null ? fmtDateTime(e.at) : `t = ${fmtClock(e.t_s)}`}${e.username ? ` · ${e.username}` : ""}`))));
    } catch { /* shown by the next attempt */ }
  }

  async function refreshSession() {
    try {
      session = await get(`/sessions/${id}`);
      applyStatus(session);
    } catch { /* network: the socket status shows it */ }
  }

  function applyStatus(s) {
    const changed = s.state !== live.state || s.phase !== live.phase;
    live.state = s.state;
    live.phase = s.phase;
    live.reason = s.reason;
    if (s.phase_elapsed_s !== null && s.phase_elapsed_s !== undefined) live.phaseElapsed = s.phase_elapsed_s;
    if (s.t_s !== null && s.t_s !== undefined) live.t = s.t_s;
    if (changed) {
      drawState();
      refreshEvents();
    }
    drawClock();
    if (ENDED.has(live.state) && socket && !socket.stopped) setTimeout(() => socket.stop(), 500);
  }

  // ---------------------------------------------------------------- live frames
  function onChannels(list) {
    if (live.channels && JSON.stringify(live.channels) === JSON.stringify(list)) return; // a reconnection
    charts.setChannels(list);
    channels.set(list);
    live.channels = list;
    valueCells.clear(); // rows are rebuilt with the descriptors' units and sides
    valuesBody.replaceChildren();
    markerBody.replaceChildren();
    live.valuesDirty = true;
  }

  let uiRaf = 0;
  function onFrame(f) {
    const recv = wallNowMs();
    live.frames += 1;
    live.transitMinMs = Math.min(live.transitMinMs, recv - f.wall_time_s * 1000);
    // the server and this screen may not share a clock: only a gross offset (> 1 s) is treated as clock skew
    live.skewMs = Math.abs(live.transitMinMs) > 1000 ? live.transitMinMs : 0;
    live.lastDataMs = (f.sample_wall_time_s || f.wall_time_s) * 1000;
    charts.addFrame(f);
    if (f.series && Object.keys(f.series).length) chartsNote.hidden = true;
    Object.assign(live.values, f.values || {});
    live.valuesDirty = true;
    live.t = f.t_s;
    live.phaseElapsed = f.phase_elapsed_s;
    for (const a of f.alarms || []) alarms.add(a);
    if (extra) extra.onFrame(f);
    if (stationCheck && f.station_health) stationCheck.show(f.station_health); // the session's own, ~1 Hz
    const blocked = (f.live && f.live.advance_blocked) || null;
    const changed = f.state !== live.state || f.phase !== live.phase;
    const blockedChanged = blocked !== live.advanceBlocked;
    live.state = f.state;
    live.phase = f.phase;
    live.advanceBlocked = blocked;
    if (f.reason) live.reason = f.reason;
    if (blockedChanged && !changed) drawState();
    if (changed) {
      drawState();
      refreshEvents();
    }
    if (!uiRaf) {
      uiRaf = requestAnimationFrame(() => {
        uiRaf = 0;
        drawClock();
        if (live.valuesDirty) drawValues();
      });
    }
    if (ENDED.has(live.state) && socket && !socket.stopped) setTimeout(() => socket.stop(), 500);
  }

  function onStatus(status, info) {
    const text = { connecting: "connecting…", open: "live", closed: "connection lost", stopped: "not live",
      unauthorized: "not allowed", not_found: "no such session" }[status];
    replace(conn, h("span", { class: `conn-dot conn-${status === "open" ? "open" : status === "connecting" ? "connecting" : "closed"}`, "aria-hidden": "true" }),
      `Live stream: ${text}`);
    if (status === "open") {
      unbanner("conn");
      if (live.lastDataMs === null) live.lastDataMs = Date.now();
      if (info.reconnected) {
        toast("Live stream reconnected.");
        refreshSession();
        refreshEvents();
      }
    } else if ((status === "closed" || status === "connecting") && !ENDED.has(live.state)) {
      // a refused handshake (login expired) looks like a drop to the browser: a 401 here sends us to the login page
      if (status === "closed") get("/users/me").catch(() => {});
      banner("conn", "bad", `CONNECTION LOST: reconnecting to the live stream${info.attempt ? ` (attempt ${info.attempt})` : ""}… `
        + "The session keeps running on the server; use E-STOP if in doubt.");
    } else if (status === "unauthorized") {
      banner("conn", "bad", `The live stream ended for this login${info.reason ? ` (${info.reason})` : ""}: log in again.`);
      get("/users/me").catch(() => {}); // a 401 here sends us to the login page
    }
  }

  function checkStale() {
    const active = live.state === "running" || live.state === "paused";
    if (!active || live.lastDataMs === null) {
      unbanner("stale");
      chartsHost.classList.remove("stale");
      return;
    }
    const ageMs = wallNowMs() - live.skewMs - live.lastDataMs;
    live.ageMs = ageMs;
    const stale = ageMs > STALE_MS;
    if (stale) {
      banner("stale", "stale", `STALE: the newest data is ${(ageMs / 1000).toFixed(1)} s old. Do not rely on this screen.`);
    } else unbanner("stale");
    chartsHost.classList.toggle("stale", stale);
  }

  // ---------------------------------------------------------------- commands
  async function command(name) {
    if (name === "abort") {
      const reason = h("div", { class: "field" }, h("label", { for: "abort-reason" }, "Reason (optional)"),
        h("input", { id: "abort-reason", name: "reason", maxlength: "255", autocomplete: "off" }));
      const ans = await confirmDialog({ title: "Abort this session?", okLabel: "Abort session",
        text: "Every actuator goes to its safe state and the session ends now. It cannot be resumed.", extra: reason });
      if (!ans) return;
      return send("abort", ans.values.reason ? { reason: ans.values.reason } : undefined);
    }
    return send(name);
  }

  async function send(name, body) {
    const b = buttons[name];
    b.disabled = true;
    try {
      const s = await post(`/sessions/${id}/${name}`, body);
      session = { ...session, ...s, phases: s.phases?.length ? s.phases : session.phases };
      // the runner applies a command at its next tick: the answer may still show the old state, the live frames
      // show the new one; without a live stream the answer is the best we have
      if (!socket || !socket.connected || name === "start") applyStatus(s);
      toast(`${buttons[name].textContent.replace("…", "")} sent.`);
    } catch (err) {
      toast(err.status === 409 ? `Not possible now: ${err.message}` : `Failed: ${err.message}`, 6000);
      refreshSession();
    } finally {
      drawState();
    }
  }
  for (const [name, b] of Object.entries(buttons)) b.addEventListener("click", () => command(name));

  displayBtn.addEventListener("click", async () => {
    try {
      const t = await post(`/sessions/${id}/display-token`);
      const url = `${location.origin}${t.url}`;
      $("#display-url").value = url;
      $("#display-expires").textContent = fmtDateTime(t.expires_at);
      const dlg = $("#display-dialog");
      $("#display-open").onclick = () => { window.open(url, `rehabloop-display-${id}`); dlg.close(); };
      $("#display-copy").onclick = async () => {
        try { await navigator.clipboard.writeText(url); toast("Link copied."); } catch { $("#display-url").select(); }
      };
      $("#display-close").onclick = () => dlg.close();
      dlg.showModal();
      $("#display-open").focus();
    } catch (err) {
      toast(`Patient display: ${err.message}`, 6000);
    }
  });

  let sceneLoaded = false;
  sceneBtn.addEventListener("click", async () => {
    const open = sceneCard.hidden;
    sceneCard.hidden = !open;
    sceneBtn.setAttribute("aria-expanded", String(open));
    sceneBtn.textContent = open ? "Hide 3D view" : "Show 3D view";
    if (!open || sceneLoaded) return;
    sceneLoaded = true;
    replace(sceneCard, h("h2", {}, "3D view"), h("p", { class: "muted" }, "Loading…"));
    let info = null;
    try { info = await get("/scene"); } catch { info = null; }
    if (!info || !info.enabled || !info.url) {
      replace(sceneCard, h("h2", {}, "3D view"), h("p", { class: "empty", id: "scene-missing" },
        "The 3D view is not available on this server (viser disabled or not announced)."));
      return;
    }
    if (live.channels && !hasKinematics(live.channels)) {
      // nothing to draw but a floor and a dot: say so (issue 18, found 10)
      replace(sceneCard, h("h2", {}, "3D view"), h("p", { class: "empty", id: "scene-no-kinematics" },
        "This session records no kinematic data (no motion-capture markers, no joint angles): the 3D view has nothing to show."));
      sceneLoaded = false;
      return;
    }
    const url = sceneUrl(info);
    replace(sceneCard, h("h2", {}, "3D view"),
      h("p", { class: "muted" }, "Markers and leg segments from motion capture, orthosis legs from joint angles, rope forces as arrows at the ASIS. ",
        h("span", { class: "side-left" }, "left"), " / ", h("span", { class: "side-right" }, "right"), "."),
      h("iframe", { class: "scene-frame", id: "scene-frame", src: url, title: "3D view of the patient (viser)", loading: "lazy" }));
  });

  // the e-stop acts first and records its session events just after its answer (the server's e-stop journal):
  // read the events again once they have landed, so the alarm list shows who pressed it
  const onEstop = () => {
    refreshSession();
    for (const ms of [300, 1000, 3000]) setTimeout(refreshEvents, ms);
  };
  window.addEventListener("rehabloop:estop", onEstop);

  // ---------------------------------------------------------------- go
  drawState();
  drawClock();
  refreshEvents();
  if (!ENDED.has(live.state)) {
    socket = new LiveSocket(id, { onFrame, onChannels, onStatus });
    socket.connect();
  } else onStatus("stopped", {});
  const staleTimer = setInterval(checkStale, 100);
  const pollTimer = setInterval(() => { if (!socket || !socket.connected) refreshSession(); }, 5000);

  return () => {
    clearInterval(staleTimer);
    clearInterval(pollTimer);
    cancelAnimationFrame(uiRaf);
    window.removeEventListener("rehabloop:estop", onEstop);
    if (socket) socket.stop();
    charts.destroy();
    alarms.destroy();
    if (extra) extra.destroy();
    auth.keepAlive = false;
    for (const key of ["stale", "conn", "ended", "alarm"]) unbanner(key);
    delete window.__rehabloop.live;
    delete window.__rehabloop.charts;
  };
}
