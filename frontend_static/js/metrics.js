// Sensor-to-screen latency, measured where the data is drawn: now (wall clock, ms) minus the frame's
// `sample_wall_time_s` (the wall time the newest sample was taken, set by the runner in realtime sessions).
//
// "Now" is performance.timeOrigin + performance.now() (sub-millisecond), re-anchored to Date.now() so that it is the
// same system clock as the server's time.time() when both run on one machine.  Samples are kept in memory for the
// browser tests and bench/bench_browser_latency.py (window.__rehabloop.metrics), never sent anywhere.

const MAX_SAMPLES = 50_000;
const anchorMs = Date.now() - (performance.timeOrigin + performance.now());

export function wallNowMs() {
  return performance.timeOrigin + performance.now() + anchorMs;
}

export const latency = {
  samples: { dashboard: [], display: [] },
  draws: { dashboard: 0, display: 0 },
  record(kind, sampleWallMs) {
    const arr = this.samples[kind] || (this.samples[kind] = []);
    this.draws[kind] = (this.draws[kind] || 0) + 1;
    if (arr.length >= MAX_SAMPLES) arr.shift();
    arr.push(wallNowMs() - sampleWallMs);
  },
  reset() {
    for (const k of Object.keys(this.samples)) this.samples[k] = [];
  },
};

window.__rehabloop = window.__rehabloop || {};
window.__rehabloop.metrics = latency;
