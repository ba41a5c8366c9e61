// Patient biofeedback display (/display/<token>): what the patient sees, read-only, for one session.
//
// It follows the frame's `patient_view` (set per phase by the protocol):
//   "target": the target and the patient's estimate as a big bar and a short trace (work-rate tests, thesis 4.4:
//             "the estimated work rate was displayed ... along with the reference work rate signal");
//             a target without an estimate (VO2 control, thesis 5.3.4) shows the target only;
//   "phase":  the phase, time left and guidance; for gait trials the asymmetry marker and its target band;
//   "relax":  nothing but "Relax" (the final passive phase of SET/IET: the patient must not see feedback).
// The values come from the frame's `display` object (frame.live.display on the server), documented in
// docs/frontend.md.  The token scopes the page to one session; an expired or foreign token is refused.

import { LiveSocket } from "./live_socket.js";
import { latency } from "./metrics.js";

const TRACE_S = 15;
const ENDED = new Set(["completed", "aborted", "faulted", "interrupted"]);
const token = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
const $ = (id) => document.getElementById(id);

const view = {
  sessionId: null, phases: [], frame: null, pendingWallMs: null, raf: 0, trace: [], scaleMax: 0, mode: "info",
  refused: false,
};
window.__rehabloop = window.__rehabloop || {};
window.__rehabloop.display = view;

function fmtClock(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "";
  const t = Math.max(0, Math.ceil(s));
  return `${Math.floor(t / 60)}:${String(t % 60).padStart(2, "0")}`;
}

/** Whole numbers from 10 up, one decimal below: what can be read at 4 m. */
function num(x) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  return Math.abs(x) >= 10 ? x.toFixed(0) : x.toFixed(1);
}

function show(mode) {
  view.mode = mode;
  $("d-target").hidden = mode !== "target";
  $("d-phase-view").hidden = mode !== "phase";
  $("d-relax").hidden = mode !== "relax";
  $("d-info").hidden = mode !== "info";
  document.body.dataset.view = mode;
}

function info(text, title = "") {
  $("d-info-text").textContent = text;
  $("d-phase").textContent = title;
  $("d-time").textContent = "";
  show("info");
}

/** The link was refused or has ended (the server closes the socket with 4401 "link expired" when it expires). */
function refuse(reason = "") {
  view.refused = true;
  view.refusedReason = reason;
  if (window.__rehabloop.displaySocket) window.__rehabloop.displaySocket.stop();
  info("Link expired: this display link has expired or is not valid. Please ask your therapist for a new one.",
    "Link expired");
  document.body.dataset.refused = "true";
  $("d-conn").hidden = true;
}

// ---------------------------------------------------------------- drawing
function phaseOf(name) {
  return view.phases.find((x) => x.name === name) || null;
}

/**
 * The phase title in the patient's words (issue 18, found 9): from what the phase does (`kind`, `role`), not the
 * protocol's engineering title ("B: walking guided by the NDT trainer", "PRBS on the throttle"); the protocol's
 * title only when the kind is unknown.
 */
export function patientTitle(phase, protocol = "") {
  if (!phase) return "";
  const cycling = /^fes_/.test(protocol);
  if (isBaseline(phase)) return "Walk as you normally do";
  if (phase.role === "bout") return "Push as hard as you can";
  if (phase.role === "recovery") return "Walk easily and recover";
  switch (phase.kind) {
    case "tare": return protocol === "sckafo_walk" ? "Stand and shift your weight" : "Stand still";
    case "stream": return "Stand still";
    case "rest": return "Rest";
    case "passive": return cycling ? "Let the motor turn the pedals" : "Walk with the machine";
    case "guided_walk": return "Walk with the guidance";
    case "walk": return "Walk";
    case "active": case "control": case "prbs": return cycling ? "Pedal" : "Follow the target";
    default: return phase.title || phase.name || "";
  }
}

/** A baseline phase (the A of an A-B-A design) must show no feedback at all: no cue, no asymmetry marker. */
export function isBaseline(phase) {
  return Boolean(phase) && /^A\d?$/.test(phase.role || "");
}

/** The end message follows how the session ended (no "Well done!" after an abort or a fault). */
export function endMessage(state) {
  if (state === "completed") return "Session finished. Well done!";
  if (state === "aborted") return "The session has ended.";
  return "The session was stopped. Please wait for your therapist.";
}

function niceCeil(x) {
  if (!(x > 0)) return 10;
  const p = 10 ** Math.floor(Math.log10(x));
  for (const m of [1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10]) if (m * p >= x) return m * p;
  return 10 * p;
}

function drawTarget(f, d) {
  const unit = d.unit || "";
  const target = d.target ?? null;
  const est = d.estimate ?? null;
  const band = Array.isArray(d.band) ? d.band : null;
  const want = Math.max(target ?? 0, band ? band[1] : 0, est ?? 0) * 1.25;
  view.scaleMax = d.scale_max || Math.max(niceCeil(want), view.scaleMax * 0.999); // never jumps down
  const pct = (x) => `${Math.max(0, Math.min(100, (100 * x) / view.scaleMax))}%`;
  $("d-fill").hidden = est === null;
  if (est !== null) $("d-fill").style.height = pct(est);
  $("d-target-line").style.bottom = pct(target ?? 0);
  $("d-target-line").hidden = target === null;
  $("d-band").hidden = !band;
  if (band) {
    $("d-band").style.bottom = pct(band[0]);
    $("d-band").style.height = `calc(${pct(band[1])} - ${pct(band[0])})`;
  }
  $("d-estimate").textContent = num(est);
  $("d-target-value").textContent = num(target);
  // the active estimate states its uncertainty (docs/work_rate.md): "12 ± 1.8 W"
  const sd = typeof d.estimate_sd === "number" && Number.isFinite(d.estimate_sd) ? d.estimate_sd : null;
  $("d-estimate-unit").textContent = sd !== null && est !== null ? ` ± ${sd.toFixed(1)} ${unit}` : unit;
  $("d-target-unit").textContent = unit;
  document.querySelector(".d-num-you").hidden = est === null;
  // max effort has no target (its 500 W "ceiling" is not one): no TARGET number, line or legend key
  document.querySelector(".d-num-target").hidden = target === null;
  $("d-key-target").hidden = target === null;
  // VO2 control: the oxygen uptake (20 s average) against its goal, beside the work rate to follow
  const vo2 = f.vo2 && typeof f.vo2.average_ml_min === "number" ? f.vo2 : null;
  $("d-vo2").hidden = !vo2;
  if (vo2) {
    $("d-vo2-value").textContent = vo2.average_ml_min.toFixed(0);
    $("d-vo2-goal").textContent = typeof vo2.reference_ml_min === "number" ? vo2.reference_ml_min.toFixed(0) : "–";
  }
  let cue = d.message || "";
  if (!cue && est !== null && target !== null) {
    const lo = band ? band[0] : target * 0.9;
    const hi = band ? band[1] : target * 1.1;
    cue = est < lo ? "▲ a little more" : est > hi ? "▼ a little less" : "● right on target";
  }
  $("d-cue").textContent = cue;
  drawTrace();
}

function drawTrace() {
  const c = $("d-trace");
  const w = c.clientWidth;
  const hgt = c.clientHeight;
  if (!w || !hgt) return;
  const dpr = window.devicePixelRatio || 1;
  if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(hgt * dpr); }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, hgt);
  const pts = view.trace;
  if (pts.length < 2) return;
  // fills from the left, then scrolls: the newest point is at the right once TRACE_S seconds are shown
  const t0 = Math.max(pts[pts.length - 1].t - TRACE_S, pts[0].t);
  const x = (t) => (w * (t - t0)) / TRACE_S;
  const y = (v) => hgt - 8 - (hgt - 16) * Math.max(0, Math.min(1, v / view.scaleMax));
  const line = (key, color, width, dash) => {
    g.beginPath();
    g.setLineDash(dash);
    g.lineWidth = width;
    g.strokeStyle = color;
    g.lineJoin = "round";
    let started = false;
    for (const p of pts) {
      if (p[key] === null || p[key] === undefined) { started = false; continue; }
      if (!started) { g.moveTo(x(p.t), y(p[key])); started = true; } else g.lineTo(x(p.t), y(p[key]));
    }
    g.stroke();
  };
  line("target", "#ffffff", 6, [18, 12]);
  line("estimate", "#56b4e9", 9, []);
}

/** The orthosis's cue (sckafo_walk's display `cue`): 1 standing calibration, 2 walking. */
const ORTHOSIS_CUES = { 1: "Shift your weight slowly from one foot to the other", 2: "Walk with your crutches" };

/**
 * Walking in the orthosis: a large indicator per leg (stance: the knee is locked; swing: the knee moves), from the
 * detected part of the gait cycle (SCKAFO paper, Tables 1-2: own parts 1-5 stance, 6-8 swing; the left leg's
 * part i is the right's i + 4), the cue, and a sensor fault in plain words.
 */
function drawGait(d) {
  $("d-gait").hidden = false;
  const part = Math.round(d.part || 0);
  for (const leg of ["left", "right"]) {
    const own = !part ? 0 : leg === "right" ? part : ((part + 3) % 8) + 1;
    const stance = own === 0 || own <= 5;
    $(`d-leg-${leg}`).dataset.stance = String(stance);
    $(`d-leg-${leg}-state`).textContent = own === 0 ? "STAND" : stance ? "STANCE" : "SWING";
  }
  return d.fault ? "Stop and stand still: both knees are locked" : ORTHOSIS_CUES[Math.round(d.cue || 0)] || "";
}

function drawPhase(f, d) {
  const baseline = isBaseline(phaseOf(f.phase));
  const gait = !baseline && d && typeof d.part === "number";
  $("d-gait").hidden = true;
  let msg = baseline ? "" : d?.message || (f.state === "paused" ? "" : "Follow your therapist.");
  if (gait) msg = drawGait(d) || msg;
  $("d-message").textContent = msg;
  const asym = !baseline && d && typeof d.asymmetry_pct === "number" ? d.asymmetry_pct : null;
  $("d-asym").hidden = asym === null;
  if (asym !== null) {
    const band = Array.isArray(d.asymmetry_band_pct) ? d.asymmetry_band_pct : [-5, 5];
    const range = Math.max(30, Math.abs(asym) * 1.2, Math.abs(band[0]) * 2, Math.abs(band[1]) * 2);
    // NDT eqs. 12-13: positive = the paretic side's swing (step) is the longer; drawn towards that side's end
    const paretic = d.paretic_side === "left" || d.paretic_side === "right" ? d.paretic_side : null;
    const sign = paretic === "left" ? -1 : 1;
    $("d-asym-left").textContent = paretic ? "◀ LEFT longer" : "◀ other leg longer";
    $("d-asym-right").textContent = paretic ? "RIGHT longer ▶" : "weaker leg longer ▶";
    const pos = (v) => `${50 + (50 * Math.max(-range, Math.min(range, sign * v))) / range}%`;
    const [b0, b1] = sign > 0 ? band : [band[1], band[0]];
    $("d-asym-band").style.left = pos(b0);
    $("d-asym-band").style.width = `calc(${pos(b1)} - ${pos(b0)})`;
    $("d-asym-marker").style.left = pos(asym);
    const inside = asym >= band[0] && asym <= band[1];
    $("d-asym-value").textContent = `${inside ? "● inside the band" : "◆ outside the band"} (${asym.toFixed(0)} %)`;
  }
}

function render() {
  view.raf = 0;
  const f = view.frame;
  if (!f || view.refused) return;
  if (ENDED.has(f.state)) {
    info(endMessage(f.state), "");
    return;
  }
  if (f.state === "created") {
    info("Get ready…", "");
    return;
  }
  const left = f.phase_duration_s ? f.phase_duration_s - f.phase_elapsed_s : null;
  const pv = f.patient_view || "phase";
  const d = f.display || null;
  if (pv === "relax") {
    $("d-phase").textContent = "";
    $("d-time").textContent = "";
    show("relax");
  } else {
    $("d-phase").textContent = f.state === "paused" ? "Paused" : patientTitle(phaseOf(f.phase) || { name: f.phase }, view.protocol);
    $("d-time").textContent = fmtClock(left);
    if (pv === "target" && d && (d.target !== undefined || d.estimate !== undefined)) {
      show("target");
      drawTarget(f, d);
    } else {
      show("phase");
      drawPhase(f, d);
    }
  }
  if (view.pendingWallMs !== null) {
    latency.record("display", view.pendingWallMs);
    view.pendingWallMs = null;
  }
}

function onFrame(f) {
  view.frame = f;
  if (ENDED.has(f.state) && window.__rehabloop.displaySocket) setTimeout(() => window.__rehabloop.displaySocket.stop(), 500);
  const d = f.display;
  if (d && f.patient_view === "target") {
    view.trace.push({ t: f.t_s, target: d.target ?? null, estimate: d.estimate ?? null });
    while (view.trace.length && view.trace[0].t < f.t_s - TRACE_S) view.trace.shift();
  }
  if (f.sample_wall_time_s) view.pendingWallMs = f.sample_wall_time_s * 1000;
  if (!view.raf) view.raf = requestAnimationFrame(render);
}

view.feed = onFrame; // the browser tests draw known frames through the same path as the socket's

async function loadSession() {
  const res = await fetch(`/api/v1/display/${encodeURIComponent(token)}/session`, { cache: "no-store", credentials: "omit" });
  if (res.status === 401 || res.status === 404) return null;
  if (!res.ok) throw new Error(`HTTP ${res.status}`);
  return res.json();
}

async function start() {
  if (!token) return refuse();
  let meta;
  for (;;) {
    try {
      meta = await loadSession();
      break;
    } catch {
      info("Waiting for the connection…");
      await new Promise((r) => setTimeout(r, 2000));
    }
  }
  if (!meta) return refuse();
  view.sessionId = meta.session_id;
  view.phases = meta.phases || [];
  view.protocol = meta.protocol || "";
  if (ENDED.has(meta.state)) info(endMessage(meta.state));
  else info(meta.state === "created" ? "Get ready…" : "Connecting…");
  const socket = new LiveSocket(meta.session_id, {
    token,
    onFrame,
    onStatus(status, st) {
      if (status === "unauthorized" || status === "not_found") { refuse(st.reason || ""); return; }
      if (status === "closed") {
        // a refused handshake looks like a network drop to the browser (HTTP 403, close code 1006): ask again
        loadSession().then((m) => { if (!m) { socket.stop(); refuse(); } }).catch(() => {});
      }
      $("d-conn").hidden = status === "open" || status === "stopped" || view.refused;
      if (status === "open" && st.reconnected) loadSession().then((m) => { if (m) view.phases = m.phases || view.phases; }).catch(() => {});
    },
  });
  socket.connect();
  window.__rehabloop.displaySocket = socket;
  window.addEventListener("resize", () => { if (view.mode === "target") drawTrace(); });
}

start();
