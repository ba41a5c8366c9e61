// Which sessions are running now, and on which station: the header's running-sessions indicator, the Stations
// page's "in use by #N (user)" and the warning after leaving a live page read it.  A realtime session holds its
// station from its start until it has ended (paused included); a fast simulation holds none.  The station of a
// realtime session is the API's `station` (the configured station it runs on), else, for a session recorded
// before stations were configured, its simulated preset's kind (GET /presets: the default station's name).

import { get } from "./api.js";

export const ACTIVE = new Set(["running", "paused"]);

/** Running and paused sessions, each with `station` (or null: a fast simulation, or not known). */
export async function runningSessions() {
  const [sessions, presets] = await Promise.all([get("/sessions?limit=200"), get("/presets")]);
  const stationOf = new Map(presets.map((p) => [p.id, p.station]));
  return sessions.filter((s) => ACTIVE.has(s.state)).map((s) => ({
    ...s, station: s.clock === "realtime" ? s.station || stationOf.get(s.preset) || null : null }));
}

/** Who started a session (its "start" command event), or who created it; null if neither is recorded. */
export async function startedBy(sessionId) {
  const events = await get(`/sessions/${sessionId}/events`);
  const start = events.find((e) => e.kind === "command" && e.message === "start");
  const created = events.find((e) => e.kind === "command" && e.message === "created");
  return start?.username || created?.username || null;
}
