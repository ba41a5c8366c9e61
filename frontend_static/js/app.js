// The dashboard shell: router, role-aware navigation, the always-visible E-STOP, the idle-timeout warning.

import { onApi, post } from "./api.js";
import { auth, can, forget, logout, onAuthChange, startIdleWatch, stayLoggedIn, whoAmI } from "./auth.js";
import { $, clear, fmtClock, h, toast } from "./dom.js";
import { runningSessions } from "./running.js";
import { banner, unbanner } from "./ui.js";

const ROUTES = [
  ["/login", () => import("./views/login.js")],
  ["/patients", () => import("./views/patients.js")],
  ["/patients/new", () => import("./views/patient_form.js")],
  ["/patients/:id", () => import("./views/patient.js")],
  ["/patients/:id/edit", () => import("./views/patient_form.js")],
  ["/sessions", () => import("./views/sessions.js")],
  ["/sessions/new", () => import("./views/session_new.js")],
  ["/sessions/:id/live", () => import("./views/live.js")],
  ["/sessions/:id/results", () => import("./views/results.js")],
  ["/stations", () => import("./views/stations.js")],
  ["/gait", () => import("./views/gait_upload.js")],
  ["/users", () => import("./views/users.js")],
  ["/account", () => import("./views/account.js")],
  ["/audit", () => import("./views/audit.js")],
];

const NAV = [
  { href: "#/patients", label: "Patients", show: () => true },
  { href: "#/sessions", label: "Sessions", show: () => true },
  { href: "#/gait", label: "Gait analysis", show: () => true },
  { href: "#/stations", label: "Stations", show: () => true },
  { href: "#/users", label: "Users", show: () => can.manageUsers() },
  { href: "#/audit", label: "Audit", show: () => can.manageUsers() },
];

let cleanup = null;
let renderSeq = 0;
let lastPath = null;

const LIVE_PATH = /^\/sessions\/(\d+)\/live$/;

/**
 * The header's running-sessions indicator, and the warning after leaving a live page while its session runs (the
 * session goes on on the server; the E-STOP stays in the header).  Read on every navigation and when a live page
 * sees a state change, not on a timer (a background poll would keep an idle login alive).
 */
async function refreshRunning(path = lastPath, leftLive = null) {
  const ind = $("#running-indicator");
  if (!auth.user) {
    unbanner("left-live"); // logged out: the next user is told nothing about this one's pages
    sessionStorage.removeItem("rehabloop.leftLive");
  }
  if (!auth.user || !ind) return;
  let running;
  try { running = await runningSessions(); } catch { return; }
  if (!auth.user) return;
  const n = running.length;
  ind.hidden = n === 0;
  ind.textContent = n ? `${n} session${n === 1 ? "" : "s"} running` : "";
  ind.href = n === 1 ? `#/sessions/${running[0].id}/live` : "#/sessions";
  ind.title = running.map((r) => `#${r.id} ${r.protocol} (${r.state}${r.station ? `, station ${r.station}` : ""})`).join("; ");
  const onLive = (path || "").match(LIVE_PATH);
  const left = leftLive !== null ? running.find((r) => r.id === leftLive) : null;
  if (left && !(onLive && Number(onLive[1]) === left.id)) {
    banner("left-live", "info", `You left the live page of session #${left.id} (${left.protocol}): it is still ${left.state} `
      + `on the server${left.station ? ` on station ${left.station}` : ""}. Pause or abort it from its live page; E-STOP stops everything.`,
    { label: `Back to session #${left.id}`, onclick: () => { location.hash = `#/sessions/${left.id}/live`; } });
  } else if (onLive || !running.some((r) => r.id === Number(sessionStorage.getItem("rehabloop.leftLive")))) {
    unbanner("left-live");
  }
  if (left) sessionStorage.setItem("rehabloop.leftLive", String(left.id));
}

function match(path) {
  for (const [pattern, load] of ROUTES) {
    const names = [];
    const re = new RegExp(`^${pattern.replace(/:(\w+)/g, (_, n) => { names.push(n); return "([^/]+)"; })}$`);
    const m = path.match(re);
    if (m) return { load, params: Object.fromEntries(names.map((n, i) => [n, decodeURIComponent(m[i + 1])])) };
  }
  return null;
}

async function route() {
  const seq = ++renderSeq;
  const raw = location.hash.replace(/^#/, "") || "/patients";
  const [path, qs] = raw.split("?");
  const query = new URLSearchParams(qs || "");
  if (!auth.user && path !== "/login") {
    sessionStorage.setItem("rehabloop.after", raw);
    location.hash = "#/login";
    return;
  }
  const m = match(path) || match("/patients");
  const wasLive = (lastPath || "").match(LIVE_PATH);
  const leftLive = wasLive && !(path.match(LIVE_PATH) && path === lastPath) ? Number(wasLive[1]) : null;
  lastPath = path;
  if (cleanup) {
    try { cleanup(); } catch (err) { console.error(err); }
    cleanup = null;
  }
  drawNav(path);
  refreshRunning(path, leftLive);
  const main = $("#main");
  const mod = await m.load();
  if (seq !== renderSeq) return;
  clear(main);
  try {
    cleanup = (await mod.render(main, m.params, query)) || null;
  } catch (err) {
    console.error(err);
    if (seq !== renderSeq) return;
    main.appendChild(h("div", { class: "form-error", role: "alert" }, `This page could not be shown: ${err.message}`));
  }
  if (seq === renderSeq && !main.contains(document.activeElement)) main.focus({ preventScroll: true });
}

function drawNav(path) {
  const nav = clear($("#nav"));
  const box = clear($("#userbox"));
  const estop = $("#estop");
  estop.hidden = !auth.user;
  $("#estop-note").hidden = Boolean(auth.user);
  if (!auth.user) return;
  for (const item of NAV) {
    if (!item.show()) continue;
    const current = path === item.href.slice(1) || path.startsWith(`${item.href.slice(1)}/`);
    nav.appendChild(h("a", { href: item.href, "aria-current": current ? "page" : false }, item.label));
  }
  box.appendChild(h("a", { id: "running-indicator", class: "running-indicator", href: "#/sessions", hidden: true }));
  box.appendChild(h("span", {}, h("strong", { id: "whoami" }, auth.user.username), ` (${auth.user.role})`));
  box.appendChild(h("a", { class: "btn btn-small", id: "account-link", href: "#/account" }, "Password"));
  box.appendChild(h("button", { type: "button", class: "btn btn-small", id: "logout",
    onclick: () => logout("You logged out.") }, "Log out"));
}

// ------------------------------------------------------------------ e-stop
async function estop() {
  const btn = $("#estop");
  btn.disabled = true;
  banner("estop", "bad", "EMERGENCY STOP sent: setting every actuator safe…");
  try {
    const out = await post("/estop");
    const n = out.stopped_sessions.length;
    const latched = out.latched_stations.join(", ") || "none";
    banner("estop", "bad", `EMERGENCY STOP done: ${n} running session${n === 1 ? "" : "s"} aborted; stations latched: `
      + `${latched}. A clinician re-arms them on the Stations page once the patient is safe.`,
    { label: "Dismiss", onclick: () => unbanner("estop") });
    window.dispatchEvent(new CustomEvent("rehabloop:estop", { detail: out }));
  } catch (err) {
    banner("estop", "bad", `E-STOP REQUEST FAILED (${err.message}). Use the device's hardware stop button NOW.`,
      { label: "Retry", onclick: estop });
  } finally {
    btn.disabled = false;
  }
}

// ------------------------------------------------------------------ idle warning
function setupIdle() {
  const dlg = $("#idle-dialog");
  const count = $("#idle-count");
  $("#idle-stay").addEventListener("click", async () => {
    dlg.close();
    try { await stayLoggedIn(); toast("You stay logged in."); } catch { /* 401 handled globally */ }
  });
  $("#idle-logout").addEventListener("click", () => { dlg.close(); logout("You logged out."); });
  startIdleWatch({
    onWarn: () => {
      if (!dlg.open) {
        dlg.showModal();
        $("#idle-stay").focus();
      }
    },
    onTick: (leftS) => { count.textContent = fmtClock(leftS); },
    onHideWarn: () => { if (dlg.open) dlg.close(); },
    onExpire: (reason) => { if (dlg.open) dlg.close(); logout(reason); },
  });
}

/** The absolute login lifetime (settings.session_absolute_timeout_s) ends whatever the activity: say so in time. */
function watchAbsoluteExpiry() {
  setInterval(() => {
    if (!auth.user || !auth.expiresAtMs) return unbanner("expiry");
    const leftMs = auth.expiresAtMs - Date.now();
    if (leftMs > 0 && leftMs <= 5 * 60_000) {
      banner("expiry", "info", `Your login ends in ${fmtClock(leftMs / 1000)} (maximal login time): finish or pause, `
        + "then log in again.");
    } else unbanner("expiry");
  }, 5000);
}

async function main() {
  $("#estop").addEventListener("click", estop);
  for (const b of document.querySelectorAll("[data-estop]")) {
    b.addEventListener("click", () => {
      b.closest("dialog")?.close("cancel"); // whatever the dialog was for, it is cancelled
      estop();
    });
  }
  watchAbsoluteExpiry();
  onApi("unauthorized", () => {
    if (auth.user) forget("Your login has expired: please log in again.");
  });
  onAuthChange((user) => {
    if (!user && !location.hash.startsWith("#/login")) {
      sessionStorage.setItem("rehabloop.after", location.hash.replace(/^#/, "") || "/patients");
      location.hash = "#/login";
    } else if (!user) route();
  });
  window.addEventListener("hashchange", route);
  window.addEventListener("rehabloop:sessions-changed", () => refreshRunning());
  setupIdle();
  try {
    await whoAmI();
  } catch (err) {
    $("#main").replaceChildren(h("div", { class: "form-error", role: "alert" }, err.message));
    return;
  }
  route();
}

window.__rehabloop = window.__rehabloop || {};
main();
