// The pre-start checklist of the new-session form (issue 18, found 13): what the record and the choices mean for
// the session before it is created, instead of a warning in the event log after Start.
//   - the patient record has what the protocol reads from it (maximal work rate, VO2 peak, paretic side, mass);
//   - the VO2 ceiling of the suspender is off without a VO2 peak (backend/domain/protocols/vo2_run.py on_start);
//   - the virtual patient (simulated devices) is the one the record's numbers came from: a maximal work rate
//     measured against preset S1 does not fit S3.

import { fmtNum } from "./dom.js";

const WORK_RATE = new Set(["max_effort", "set", "iet", "vo2_identification", "vo2_control"]);
const NEEDS_MAX = new Set(["set", "iet", "vo2_identification", "vo2_control"]);
const VO2 = new Set(["vo2_identification", "vo2_control"]);

/**
 * [{level: "ok" | "warn", id, text}] for a session of `protocol` for `patient` against virtual patient `preset`
 * (null: real devices), with the patient's earlier sessions `history` (newest first) and the form's `params`.
 */
export function preStartChecks({ protocol, patient, preset, presets = [], history = [], params = {} }) {
  const out = [];
  if (!patient) return out;
  if (NEEDS_MAX.has(protocol)) {
    const given = typeof params.max_work_rate_w === "number";
    if (given) out.push({ level: "ok", id: "max-work-rate", text: `Maximal work rate: ${fmtNum(params.max_work_rate_w, 1)} W (set in this form).` });
    else if (typeof patient.max_work_rate_w === "number") out.push({ level: "ok", id: "max-work-rate", text: `Maximal work rate on the record: ${fmtNum(patient.max_work_rate_w, 1)} W.` });
    else out.push({ level: "warn", id: "max-work-rate", text: "No maximal work rate on the record: run the maximal effort test first, or enter it in the settings." });
  }
  if (VO2.has(protocol)) {
    const peak = typeof params.vo2_peak_ml_min === "number" ? params.vo2_peak_ml_min : patient.vo2_peak_ml_min;
    if (typeof peak === "number" && peak > 0) out.push({ level: "ok", id: "vo2-ceiling", text: `VO2 peak ${fmtNum(peak, 0)} ml/min: the VO2 ceiling of the suspender is on.` });
    else out.push({ level: "warn", id: "vo2-ceiling", text: "No VO2 peak on the record: the VO2 ceiling of the suspender will be off (the heart-rate ceiling stays on). Enter the VO2 peak on the record or in the advanced settings." });
  }
  if (protocol === "aba_gait" && !patient.paretic_side) out.push({ level: "warn", id: "paretic-side", text: "The record has no paretic side: the asymmetry indices need it." });
  if ((WORK_RATE.has(protocol) || protocol === "sckafo_walk") && typeof patient.body_mass_kg !== "number") {
    out.push({ level: "warn", id: "body-mass", text: "The record has no body mass." });
  }
  // the virtual patient the record's numbers came from (the latest session of a preset of the same station kind)
  const chosen = presets.find((p) => p.id === preset);
  if (chosen) {
    const same = history.find((s) => s.preset && s.preset !== preset && presets.find((p) => p.id === s.preset)?.station === chosen.station
      && s.state === "completed");
    const usedChosen = history.find((s) => s.preset === preset && s.state === "completed");
    const recordNumbers = typeof patient.max_work_rate_w === "number" || typeof patient.vo2_peak_ml_min === "number";
    if (same && recordNumbers && (!usedChosen || usedChosen.id < same.id)) {
      out.push({ level: "warn", id: "virtual-patient", text: `This patient's latest sessions ran against virtual patient ${same.preset} (#${same.id}); `
        + `the record's numbers come from it. You chose ${preset}.` });
    }
  }
  return out;
}

/** The virtual patient to offer first: the one of this patient's latest completed session among `offered`. */
export function presetFromHistory(history, offered) {
  const ids = new Set(offered.map((p) => p.id));
  const s = history.find((x) => x.state === "completed" && x.preset && ids.has(x.preset));
  return s ? s.preset : null;
}
