"""Protocols over the LSL bridge against the in-process simulation of the same preset and seed.

Each protocol runs twice on the same virtual patient and seed: in process (SimClock, the simulated station called by
the runner) and over LSL (``rehabloop device-emulator`` running that station in its own process, the LSL station,
RealClock; both ends ``--time-scale 20`` so a 10-minute protocol takes 30 s).  The two do not see the same numbers:
over the bridge the simulator is stepped by the emulator's own ticks (its physics steps and random draws fall
elsewhere), and the commands reach it after the transport delay.  So the results agree to within the run-to-run
spread of the protocol, not bit for bit; this prints every numeric result leaf both ways with the difference,
and each protocol's key results against its stated tolerance (:data:`TOLERANCES`, docs/device_apps.md).

    .venv/bin/python bench/bench_lsl_agreement.py [PROTOCOL ...] [--params JSON]

``--params``: overrides of the protocols' parameters (``'{"prbs_s": 500}'``: the short PRBS that identifies no
model, docs/device_apps.md).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.stats import t as student_t  # noqa: E402

from backend.domain.protocols.registry import default_registry  # noqa: E402
from backend.domain.runner.clocks import SimClock  # noqa: E402
from backend.domain.runner.runner import SessionRunner  # noqa: E402
from sim_devices import presets  # noqa: E402
from tests.integration.lsl_helpers import emulator, lsl_station, run_over_lsl  # noqa: E402

SCALE = 20.0
#: the NDT trainer's 100 Hz motion capture (48 channels) and 250 Hz loop: 2x is what the two cores carry
SCALES = {"ndt": 2.0, "bench": 1.0}  # bench: device_check at its own 100 Hz motion capture, in real time
CASES: list[tuple[str, str, dict[str, Any], dict[str, Any] | None, list[str]]] = [
    ("device_check", "bench", {"tare_s": 0.5, "duration_s": 8.0}, None,
     ["channels.0.noise_sd", "channels.1.noise_sd", "channels.0.tare_offset", "channels.1.tare_offset",
      "streams.0.achieved_rate_hz", "streams.1.achieved_rate_hz"]),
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
    # the thesis-length PRBS (the protocol's default 2000 s, ~97 samples at T = 20 s): from 500 s (22 samples, 11
    # to validate, under four time constants of the subject's ~130 s response) no model is identified even in
    # process (validation fit -111 to +3 %, static gain -7 to 14 ml/min/W over seeds 1-4), so none can agree
    ("vo2_identification", "vo2_sa", {"rest_s": 5, "passive_s": 30, "prbs_s": 2000, "discard_s": 60}, None,
     ["passive_vo2_ml_min", "breaths", "passive_calibration.offset_w", "design_model.static_gain_ml_min_per_w",
      "design_model.time_constant_s"]),
]

#: the stated tolerance of each protocol's key results over the bridge against in process (docs/device_apps.md):
#: ``("abs", x)``, ``("rel", fraction)``, ``("ci", key)`` (the difference within the 95 % interval of the difference
#: of two independent estimates, ``1.96 sqrt(se_a^2 + se_b^2)``, each ``se`` from that run's own 95 % interval
#: ``[lo, hi]`` at ``key``: ``(hi - lo) / 3.92``) or ``("two_sample", prefix)`` (within 2 standard errors of the
#: difference of two means: ``2 sqrt(sd_a^2/n_a + sd_b^2/n_b)`` from ``prefix.sd`` and ``prefix.n`` of both runs) or
#: ``("seeds", n)`` (within the 95 % prediction interval of one more run from in-process runs of seeds 1..n:
#: ``mean +- t(0.975, n-1) sd sqrt(1 + 1/n)``; for results whose own intervals are narrower than their run-to-run
#: spread, as the identified VO2 model's, docs/vo2.md)
#: ``set`` and ``device_check``: every key result within the prediction interval from in-process seeds 1-5, computed
#: by this bench (issue 13: "within stated tolerances"; the stated limits of the others were set after single runs)
TOLERANCES: dict[str, dict[str, tuple[str, Any]]] = {
    "device_check": {k: ("seeds", 5) for k in ("channels.0.noise_sd", "channels.1.noise_sd", "channels.0.tare_offset",
                                                "channels.1.tare_offset")},
    "aba_gait": {f"phases.{ph}.asym_sp_pct.mean": ("two_sample", f"phases.{ph}.asym_sp_pct")
                 for ph in ("A1", "B", "A2")},
    "set": {"passive_calibration.offset_w": ("seeds", 5), "passive_calibration.fit_pct": ("seeds", 5),
            "target_w": ("seeds", 5)},
    "max_effort": {"max_work_rate_w": ("rel", 0.10), "passive_calibration.offset_w": ("abs", 2.0),
                   "passive_calibration.fit_pct": ("abs", 5.0)},
    "iet": {"passive_calibration.offset_w": ("abs", 2.0), "passive_calibration.fit_pct": ("abs", 5.0)},
    "vo2_control": {"passive_vo2_ml_min": ("rel", 0.10), "breaths": ("rel", 0.05)},
    "vo2_identification": {"passive_vo2_ml_min": ("rel", 0.10), "breaths": ("rel", 0.05),
                           "design_model.static_gain_ml_min_per_w": ("seeds", 5),
                           "design_model.time_constant_s": ("seeds", 5)},
}


def _at(d: Any, key: str) -> Any:
    """The value at a dotted key (a number indexes a list: ``channels.0.noise_sd``)."""
    for part in key.split("."):
        if isinstance(d, dict):
            d = d.get(part)
        elif isinstance(d, list) and part.isdigit() and int(part) < len(d):
            d = d[int(part)]
        else:
            return None
    return d


def seeds_needed(protocol: str) -> int:
    """How many in-process seeds the protocol's ``seeds`` tolerances need (1: none beyond seed 1)."""
    return max([int(arg) for kind, arg in TOLERANCES.get(protocol, {}).values() if kind == "seeds"] or [1])


def within(protocol: str, a: dict[str, Any], b: dict[str, Any],
           more: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Each key result of ``protocol`` with its tolerance and whether the bridge's value ``b`` is within it of the
    in-process ``a`` (seed 1; ``more``: in-process results of seeds 2..n); ``ok: None``: a value is missing."""
    out: list[dict[str, Any]] = []
    for key, (kind, arg) in TOLERANCES.get(protocol, {}).items():
        va, vb = _at(a, key), _at(b, key)
        ok: bool | None = None
        bound: Any = None
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
            if kind == "abs":
                bound = arg
            elif kind == "rel":
                bound = arg * abs(va)
            elif kind == "two_sample":
                sa, na, sb, nb = (_at(x, f"{arg}.{f}") for x in (a, b) for f in ("sd", "n"))
                if all(isinstance(v, (int, float)) and v for v in (sa, na, sb, nb)):
                    bound = 2.0 * math.sqrt(sa**2 / na + sb**2 / nb)
            elif kind == "seeds":
                vals = [float(v) for v in (va, *(_at(x, key) for x in more or [])) if isinstance(v, (int, float))]
                if len(vals) >= 2:
                    n, mean = len(vals), sum(vals) / len(vals)
                    sd = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1))
                    half = float(student_t.ppf(0.975, n - 1)) * sd * math.sqrt(1 + 1 / n)
                    bound = [round(mean - half, 4), round(mean + half, 4)]
                    ok = bool(bound[0] <= vb <= bound[1])
                    out.append({"key": key, "in_process": va, "in_process_seeds": vals, "over_lsl": vb,
                                "tolerance": [kind, bound], "ok": ok})
                    continue
            elif kind == "ci":
                ca, cb = _at(a, arg), _at(b, arg)
                if all(isinstance(c, list) and len(c) == 2 and None not in c for c in (ca, cb)):
                    bound = 1.96 * math.hypot((ca[1] - ca[0]) / 3.92, (cb[1] - cb[0]) / 3.92)
            if bound is not None:
                ok = bool(abs(vb - va) <= bound)
        out.append({"key": key, "in_process": va, "over_lsl": vb, "tolerance": [kind, bound], "ok": ok})
    return out


def alignment(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any] | None:
    """For an identification's data (``data.u_w``, ``data.y_ml_min``): is the input the same sample for sample, the
    correlation of the two outputs at lags -1, 0, 1 (a lag would show as a higher correlation off 0), the SD of their
    difference, the lag of each side's input-output cross-correlation peak and the phase start on each side."""
    da, db = a.get("data"), b.get("data")
    if not (isinstance(da, dict) and isinstance(db, dict) and "y_ml_min" in da and "y_ml_min" in db):
        return None
    ua, ub = np.asarray(da["u_w"], float), np.asarray(db["u_w"], float)
    ya, yb = np.asarray(da["y_ml_min"], float), np.asarray(db["y_ml_min"], float)
    if ua.size != ub.size or ya.size != yb.size or ya.size < 10 or np.isnan(ya).any() or np.isnan(yb).any():
        return {"comparable": False}

    def corr(x: np.ndarray, y: np.ndarray, lag: int) -> float:
        x, y = (x[:x.size - lag], y[lag:]) if lag >= 0 else (x[-lag:], y[:y.size + lag])
        return round(float(np.corrcoef(x, y)[0, 1]), 4)

    return {"same_input": bool(np.allclose(ua, ub)),
            "output_corr_lag_-1_0_1": [corr(ya, yb, lag) for lag in (-1, 0, 1)],
            "output_diff_sd": round(float(np.std(yb - ya, ddof=1)), 2),
            "input_output_peak_lag": [int(np.argmax([corr(u, y, lag) for lag in range(6)])) for u, y in
                                      ((ua, ya), (ub, yb))],
            "phase_start_s": [da.get("t0_s"), db.get("t0_s")]}


def leaves(d: Any, prefix: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(d, dict):
        for k, v in d.items():
            if k in ("simulator_truth", "loop_timing", "data"):
                continue
            yield from leaves(v, f"{prefix}{k}.")
    elif isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
        yield prefix[:-1], float(d)


def in_process(protocol: str, preset: str, params: dict[str, Any], patient: dict[str, Any],
               seed: int = 1) -> dict[str, Any]:
    d = default_registry().get(protocol)
    st = presets.get(preset).make_station(seed, dict(patient))
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params), station=st, clock=SimClock(),
                      patient=patient, seed=seed, live_fps=0)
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
    args = sys.argv[1:]
    overrides: dict[str, Any] = {}
    if "--params" in args:
        i = args.index("--params")
        overrides = json.loads(args[i + 1])
        del args[i:i + 2]
    only = set(args)
    for protocol, preset, params, patient, keys in CASES:
        if only and protocol not in only:
            continue
        params = {**params, **overrides}
        patient = patient if patient is not None else dict(presets.get(preset).patient)
        a = in_process(protocol, preset, params, patient)
        b = over_lsl(protocol, preset, params, patient)
        more = [in_process(protocol, preset, params, patient, seed)["results"]
                for seed in range(2, seeds_needed(protocol) + 1)]
        la, lb = dict(leaves(a["results"])), dict(leaves(b["results"]))
        rows = []
        for k in keys:
            va, vb = _at(a["results"], k), _at(b["results"], k)
            if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
                rows.append({"key": k, "in_process": va, "over_lsl": vb, "diff": round(vb - va, 4)})
        common = [k for k in la if k in lb]
        rel = sorted((abs(lb[k] - la[k]) / max(abs(la[k]), 1e-9), k) for k in common)
        print(json.dumps({"protocol": protocol, "preset": preset, "in_process": a["state"],
                          "over_lsl": b["state"], "reason": b.get("reason"), "key_results": rows,
                          "tolerances": within(protocol, a["results"], b["results"], more),
                          "data_alignment": alignment(a["results"], b["results"]),
                          "leaves_compared": len(common),
                          "median_rel_diff": rel[len(rel) // 2][0] if rel else None,
                          "worst": [(round(r, 3), k) for r, k in rel[-5:]]}), flush=True)


if __name__ == "__main__":
    main()
