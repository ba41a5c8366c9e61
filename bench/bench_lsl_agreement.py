"""Protocols over the LSL bridge against the in-process simulation of the same preset and seed.

Each protocol runs twice on the same virtual patient and seed: in process (SimClock, the simulated station called by
the runner) and over LSL (``rehabloop device-emulator`` running that station in its own process, the LSL station,
RealClock; both ends ``--time-scale 20`` so a 10-minute protocol takes 30 s).  The two do not see the same numbers:
over the bridge the simulator is stepped by the emulator's own ticks (its physics steps and random draws fall
elsewhere), and the commands reach it after the transport delay.  So the results agree to within the run-to-run
spread of the protocol, not bit for bit; this prints every numeric result leaf both ways with the difference.

    .venv/bin/python bench/bench_lsl_agreement.py [PROTOCOL ...]
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.domain.protocols.registry import default_registry  # noqa: E402
from backend.domain.runner.clocks import SimClock  # noqa: E402
from backend.domain.runner.runner import SessionRunner  # noqa: E402
from sim_devices import presets  # noqa: E402
from tests.integration.lsl_helpers import emulator, lsl_station, run_over_lsl  # noqa: E402

SCALE = 20.0
#: the NDT trainer's 100 Hz motion capture (48 channels) and 250 Hz loop: 2x is what the two cores carry
SCALES = {"ndt": 2.0}
CASES = [
    ("aba_gait", "ndt_patient_1", {"guide": "trainer", "tare_s": 1, "a1_s": 20, "b_s": 20, "a2_s": 20, "rest_s": 0,
                                   "rest_phase_s": 5}, None,
     ["phases.A1.asym_sp_pct.mean", "phases.B.asym_sp_pct.mean", "phases.A2.asym_sp_pct.mean",
      "phases.A1.asym_sp_pct.n", "force_tracking_rmse_lb.left", "force_tracking_rmse_lb.right"]),
    ("set", "lokomat_s1", {"rest_s": 5, "passive_s": 60, "active_s": 120, "final_passive_s": 20},
     {"max_work_rate_w": 29.0, "body_mass_kg": 102.0},
     ["passive_calibration.offset_w", "passive_calibration.fit_pct", "target_w"]),
    ("max_effort", "lokomat_s1", {"rest_s": 5, "passive_s": 60, "bouts": 2, "bout_s": 8, "recovery_s": 20},
     {"body_mass_kg": 102.0}, ["max_work_rate_w", "passive_calibration.offset_w", "passive_calibration.fit_pct"]),
    ("iet", "lokomat_s1", {"rest_s": 5, "passive_s": 60, "max_active_s": 120, "final_passive_s": 20},
     {"max_work_rate_w": 29.0, "body_mass_kg": 102.0},
     ["passive_calibration.offset_w", "passive_calibration.fit_pct"]),
    ("vo2_control", "vo2_sa", {"rest_s": 5, "passive_s": 30, "armed_s": 60, "active_s": 200,
                               "square_period_s": 200}, None, ["passive_vo2_ml_min", "breaths"]),
    ("vo2_identification", "vo2_sa", {"rest_s": 5, "passive_s": 30, "prbs_s": 500, "discard_s": 60}, None,
     ["passive_vo2_ml_min", "breaths", "passive_calibration.offset_w"]),
]


def leaves(d: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(d, dict):
        for k, v in d.items():
            if k in ("simulator_truth", "loop_timing", "data"):
                continue
            yield from leaves(v, f"{prefix}{k}.")
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
        yield prefix[:-1], float(d)


def in_process(protocol: str, preset: str, params: dict[str, Any], patient: dict[str, Any]) -> dict[str, Any]:
    d = default_registry().get(protocol)
    st = presets.get(preset).make_station(1, dict(patient))
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params), station=st, clock=SimClock(),
                      patient=patient, seed=1, live_fps=0)
    r.run_blocking()
    return {"state": r.state.value, "results": r.results_data or {}}


def over_lsl(protocol: str, preset: str, params: dict[str, Any], patient: dict[str, Any]) -> dict[str, Any]:
    kind = presets.get(preset).station
    scale = SCALES.get(kind, SCALE)
    with emulator(kind, preset, 1, time_scale=scale) as (name, _):
        st = lsl_station(kind, name, time_scale=scale, transport_ms=300.0, device_timeout_ms=1000.0)
        r, _ = run_over_lsl(protocol, st, params, patient, time_scale=scale, timeout_s=600)
    return {"state": r.state.value, "reason": r.reason, "results": r.results_data or {}}


def main() -> None:
    only = set(sys.argv[1:])
    for protocol, preset, params, patient, keys in CASES:
        if only and protocol not in only:
            continue
        patient = patient if patient is not None else dict(presets.get(preset).patient)
        a = in_process(protocol, preset, params, patient)
        b = over_lsl(protocol, preset, params, patient)
        la, lb = dict(leaves(a["results"])), dict(leaves(b["results"]))
        rows = []
        for k in keys:
            if k in la and k in lb:
                rows.append({"key": k, "in_process": la[k], "over_lsl": lb[k], "diff": round(lb[k] - la[k], 4)})
        common = [k for k in la if k in lb]
        rel = sorted((abs(lb[k] - la[k]) / max(abs(la[k]), 1e-9), k) for k in common)
        print(json.dumps({"protocol": protocol, "preset": preset, "in_process": a["state"],
                          "over_lsl": b["state"], "reason": b.get("reason"), "key_results": rows,
                          "leaves_compared": len(common),
                          "median_rel_diff": rel[len(rel) // 2][0] if rel else None,
                          "worst": [(round(r, 3), k) for r, k in rel[-5:]]}), flush=True)


if __name__ == "__main__":
    main()
