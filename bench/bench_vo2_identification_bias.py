"""Benchmark (issue 15): the bias of the VO2 design model and the closed loop designed on it, against the simulator.

For each preset S_A..S_E and each seed: a ``vo2_identification`` session, then a ``vo2_control`` session designed
on the model it stored (``design_model = "patient"``), both through ``rehabloop simulate``'s code path (the real
runner, the composite Lokomat + gas-analyser station, a temporary SQLite database).  Printed per run and as
medians per preset:

- the design model's (output error, ``design/unbiased.py``) static gain and time constant against the
  simulator's truth: the gain a reference-input model should have (kinetics gain x the inner loop's true W per
  reference W, ``sim_truth.expected_model_static_gain_ml_min_per_w``) and the subject's phase-II ``tau2``;
- least squares (arx111, thesis eq. 2.14) beside it, and whether the 95 % intervals contain the truth;
- the composite-station check: OE with the *true* work rate as input against the kinetics gain;
- the closed loop's measured 10-90 % rise time against the design (``rise_time_s.designed``).

    .venv/bin/python -m bench.bench_vo2_identification_bias [--seeds 5] [--presets vo2_sa,vo2_sb] [--json out.json]
    .venv/bin/python -m bench.bench_vo2_identification_bias --from-json out.json   # table from saved runs

Wall time: about 30 s per preset and seed on one core (a 2600 s identification and a 2200 s control session).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.bench_vo2_visit import PRESETS, _settings
from backend.domain.design.prediction_error import estimate_oe, gain_tau_ci
from backend.services.simulate import simulate_session


def _pct(x: float | None, ref: float | None) -> float | None:
    if x is None or ref is None or ref == 0:
        return None
    return 100.0 * (x / ref - 1.0)


def true_input_oe(res: dict[str, Any]) -> dict[str, Any] | None:
    """OE(1,1,1) with the simulator's true work rate per period as input (the composite-station check)."""
    st = res.get("sim_truth") or res.get("simulator_truth") or {}
    tw = st.get("true_work_rate_w")
    y = (res.get("data") or {}).get("y_ml_min")
    if not tw or not y:
        return None
    n = min(len(tw), len(y))
    yy = np.array([np.nan if v is None else v for v in y[:n]], dtype=float)
    uu = np.asarray(tw[:n], dtype=float)
    ok = np.isfinite(yy)
    if ok.sum() < 30 or not ok.all():
        return None
    m = estimate_oe(uu - uu.mean(), yy - yy.mean(), 1, 1, 1)
    ci = gain_tau_ci(m, 20.0)
    return {"gain": ci["static_gain"], "tau": ci["time_constant_s"]}


def one(settings: Any, preset: str, seed: int, control: bool) -> dict[str, Any]:
    t0 = time.perf_counter()
    ident = simulate_session(settings, "vo2_identification", preset=preset, seed=seed)["results"]
    st = ident.get("sim_truth") or ident.get("simulator_truth") or {}
    dm = ident.get("design_model") or {}
    ls = next((e for e in ident.get("estimators", []) if e.get("method") == "ls"), {})
    row: dict[str, Any] = {
        "preset": preset, "seed": seed,
        "true_gain": st.get("expected_model_static_gain_ml_min_per_w"), "true_tau": st.get("tau2_s"),
        "kinetics_gain": st.get("vo2_gain_ml_min_per_w"),
        "inner_loop": st.get("inner_loop_gain_true_w_per_reference_w"),
        "design": dm.get("name"), "gain": dm.get("static_gain_ml_min_per_w"), "gain_ci": dm.get("gain_ci"),
        "tau": dm.get("time_constant_s"), "tau_ci": dm.get("time_constant_ci_s"), "fit": dm.get("fit_pct"),
        "ls_gain": ls.get("static_gain_ml_min_per_w"), "ls_tau": ls.get("time_constant_s"),
        "estimators": {e.get("method"): e.get("static_gain_ml_min_per_w") for e in ident.get("estimators", [])},
        "true_input": true_input_oe(ident),
        "raw": {"u_w": (ident.get("data") or {}).get("u_w"), "y_ml_min": (ident.get("data") or {}).get("y_ml_min"),
                "true_w": st.get("true_work_rate_w"), "sim_truth": {k: v for k, v in st.items()
                                                                     if k != "true_work_rate_w"}},
    }
    if control and dm:
        params = {"design_model": "patient", "min_model_fit_pct": -100.0,
                  "robustness_override_reason": "bench: measure every preset's loop"}
        out = simulate_session(settings, "vo2_control", preset=preset, seed=seed, params=params)
        c = out["results"]
        rt = c.get("rise_time_s") or {}
        row.update({"control_state": out["state"], "rise_measured": rt.get("measured"),
                    "rise_designed": rt.get("designed"), "rise_ideal": rt.get("ideal"),
                    "overshoot": (c.get("tracking") or {}).get("overshoot_pct"),
                    "arming": (c.get("arming") or {}).get("uncertainty", {}).get("passed")})
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    return row


def _med(xs: list[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return statistics.median(v) if v else None


def _fmt(x: float | None, nd: int = 1, sign: bool = True) -> str:
    if x is None:
        return "-"
    return f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}"


def table(rows: list[dict[str, Any]]) -> None:
    print("\nper run: gain (OE design model) vs truth, tau vs tau2, LS gain error, rise time measured/designed")
    for r in rows:
        ti = r.get("true_input") or {}
        print(f"  {r['preset']} seed {r['seed']}: {r.get('design')} gain {_fmt(r['gain'], 3, False)} "
              f"CI {r['gain_ci']} truth {r['true_gain']} ({_fmt(_pct(r['gain'], r['true_gain']))} %), tau "
              f"{r['tau']} CI {r['tau_ci']} tau2 {r['true_tau']} ({_fmt(_pct(r['tau'], r['true_tau']))} %); LS "
              f"{_fmt(_pct(r['ls_gain'], r['true_gain']))} %; true-input OE gain "
              f"{_fmt(_pct(ti.get('gain'), r['kinetics_gain']))} % of kinetics gain; rise "
              f"{r.get('rise_measured')} / {r.get('rise_designed')} s")
    print("\n| preset | runs | OE gain error (median) | OE tau error (median) | gain CI covers truth | LS gain error "
          "(median) | true-input OE gain vs kinetics gain | rise time error vs design (median) |")
    print("|---|---|---|---|---|---|---|---|")
    allg, allt, allr = [], [], []
    for p in sorted({r["preset"] for r in rows}):
        rs = [r for r in rows if r["preset"] == p]
        ge = [_pct(r["gain"], r["true_gain"]) for r in rs]
        te = [_pct(r["tau"], r["true_tau"]) for r in rs]
        le = [_pct(r["ls_gain"], r["true_gain"]) for r in rs]
        ti = [_pct((r.get("true_input") or {}).get("gain"), r["kinetics_gain"]) for r in rs]
        re = [_pct(r.get("rise_measured"), r.get("rise_designed")) for r in rs]
        cover = sum(1 for r in rs if r["gain_ci"] and r["true_gain"] is not None
                    and r["gain_ci"][0] <= r["true_gain"] <= r["gain_ci"][1])
        allg += ge
        allt += te
        allr += re
        print(f"| {p} | {len(rs)} | {_fmt(_med(ge))} % | {_fmt(_med(te))} % | {cover}/{len(rs)} | "
              f"{_fmt(_med(le))} % | {_fmt(_med(ti))} % | {_fmt(_med(re))} % |")
    print(f"| all | {len(rows)} | {_fmt(_med(allg))} % | {_fmt(_med(allt))} % | | | | {_fmt(_med(allr))} % |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--no-control", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="save the runs here (appended as they finish)")
    ap.add_argument("--from-json", type=Path, default=None, help="print the table of saved runs and stop")
    a = ap.parse_args()
    if a.from_json:
        table(json.loads(a.from_json.read_text()))
        return
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for p in a.presets.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            s = _settings(tmp)
            for seed in range(a.first_seed, a.first_seed + a.seeds):
                r = one(s, p, seed, not a.no_control)
                rows.append(r)
                print(f"{p} seed {seed}: gain {r['gain']} (truth {r['true_gain']}), tau {r['tau']} (tau2 "
                      f"{r['true_tau']}), rise {r.get('rise_measured')} / {r.get('rise_designed')} s, "
                      f"{r['wall_s']} s wall", flush=True)
                if a.json:
                    a.json.write_text(json.dumps(rows))
    table(rows)
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
