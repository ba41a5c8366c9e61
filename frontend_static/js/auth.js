// Who is logged in, and the idle timeout with its warning.
//
// The server ends a login after `idle_timeout_s` without a request (and after `expires_in_s` in any case).  The
// dashboard measures idleness from the person's own input (keys, pointer, touch), not from background requests, so
// a screen left open is logged out even while it polls.  A warning dialog appears `warnLeadS` before; "Stay logged
// in" touches the server.  Exception, chosen for safety: while a live page shows a running or paused session the
// login is kept alive (`keepAlive`), so that Pause, Abort and the E-STOP always work while a patient is attached.

import { api, get, lastServerTouchMs, post } from "./api.js";

const STORE = "rehabloop.auth";
/** the server refreshes its idle clock at most every 15 s (backend/api/deps.py), so log out this much earlier */
const SERVER_SLACK_S = 15;

export const auth = {
  user: null,
  idleTimeoutS: 1800,
  expiresAtMs: 0,
  lastActivityMs: Date.now(),
  keepAlive: false,
};

const subscribers = [];
export function onAuthChange(fn) {
  subscribers.push(fn);
}
function changed() {
  for (const fn of subscribers) fn(auth.user);
}

function save() {
  sessionStorage.setItem(STORE, JSON.stringify({ idleTimeoutS: auth.idleTimeoutS, expiresAtMs: auth.expiresAtMs }));
}

function restore() {
  try {
    const s = JSON.parse(sessionStorage.getItem(STORE) || "{}");
    if (s.idleTimeoutS) auth.idleTimeoutS = s.idleTimeoutS;
    if (s.expiresAtMs) auth.expiresAtMs = s.expiresAtMs;
  } catch { /* nothing stored */ }
}

export async function login(username, password) {
  const out = await api("POST", "/auth/login", { username, password }, { allow401: true });
  auth.user = out.user;
  auth.idleTimeoutS = out.idle_timeout_s;
  auth.expiresAtMs = Date.now() + out.expires_in_s * 1000;
  auth.lastActivityMs = Date.now();
  save();
  changed();
  return out.user;
}

/** The logged-in user from the session cookie, or null. */
export async function whoAmI() {
  restore();
  try {
    auth.user = await get("/users/me", { allow401: true });
  } catch (err) {
    if (err.status !== 401) throw err;
    auth.user = null;
  }
  auth.lastActivityMs = Date.now();
  changed();
  return auth.user;
}

export async function logout(reason) {
  try {
    if (auth.user) await post("/auth/logout", undefined, { allow401: true });
  } catch { /* already logged out server-side */ }
  forget(reason);
}

/** Forget the login locally (after a 401 or a logout) and show the login page. */
export function forget(reason) {
  // whose page the login page may return to: only the same person's (the next user starts on the patient list)
  if (auth.user) sessionStorage.setItem("rehabloop.afterUser", auth.user.username);
  auth.user = null;
  sessionStorage.removeItem(STORE);
  if (reason) sessionStorage.setItem("rehabloop.logoutReason", reason);
  changed();
}

export const can = {
  editPatients: () => ["admin", "clinician"].includes(auth.user?.role),
  rearm: () => ["admin", "clinician"].includes(auth.user?.role),
  manageUsers: () => auth.user?.role === "admin",
  runSessions: () => Boolean(auth.user),
};

// ------------------------------------------------------------------ idle timer
export function warnLeadS() {
  return Math.min(120, Math.max(15, auth.idleTimeoutS / 4));
}

export function startIdleWatch({ onWarn, onTick, onExpire, onHideWarn }) {
  const mark = () => {
    auth.lastActivityMs = Date.now();
  };
  for (const ev of ["pointerdown", "keydown", "wheel", "touchstart"]) {
    window.addEventListener(ev, mark, { passive: true, capture: true });
  }
  let warned = false;
  let pinging = false;
  const tick = async () => {
    if (!auth.user) return;
    const now = Date.now();
    const limitS = auth.idleTimeoutS - SERVER_SLACK_S;
    if (auth.keepAlive) auth.lastActivityMs = now;
    const idleS = (now - auth.lastActivityMs) / 1000;
    // a person is active (or a session runs): keep the server's idle clock moving
    if (idleS < 30 && now - lastServerTouchMs > 60_000 && !pinging) {
      pinging = true;
      get("/users/me").catch(() => {}).finally(() => { pinging = false; });
    }
    const leftS = limitS - idleS;
    if (leftS <= 0) {
      warned = false;
      onExpire(`You were logged out after ${Math.round(auth.idleTimeoutS / 60)} min without activity.`);
      return;
    }
    if (leftS <= warnLeadS()) {
      warned = true;
      onWarn(leftS); // every tick: the dialog reopens if it was closed without activity
      onTick(leftS);
    } else if (warned) {
      warned = false;
      onHideWarn();
    }
  };
  return setInterval(tick, 1000);
}

/** "Stay logged in": count as activity and touch the server now. */
export async function stayLoggedIn() {
  auth.lastActivityMs = Date.now();
  await get("/users/me");
}
