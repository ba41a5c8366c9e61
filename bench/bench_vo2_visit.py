"""Benchmark: a VO2 identification visit then a VO2 control visit (thesis 5.3.6) in fast simulated time.

Both sessions run through ``rehabloop simulate`` (the real runner, recorded to a temporary SQLite database,
the same
virtual patient, so the control visit designs its controller from the model the identification stored).
Prints
wall time, simulated seconds per wall second, and the main results.

    .venv/bin/python -m bench.bench_vo2_visit [--preset vo2_sa] [--seed 1]
    .venv/bin/python -m bench.bench_vo2_visit --all-presets      # identification on every preset, then the
                                                                 # cross-subject check of S_A's controller
                                                                 (5.4.3)
    .venv/bin/python -m bench.bench_vo2_visit --reference-models # print vo2_reference_models.py's table
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from backend.core.settings import Settings
from backend.services.simulate import simulate_session

PRESETS = ("vo2_sa", "vo2_sb", "vo2_sc", "vo2_sd", "vo2_se")


def _settings(tmp: str) -> Settings:
    return Settings(database_url=f"sqlite:///{Path(tmp) / 'vo2.db'}", var_dir=Path(tmp), viser_enabled=False)


def run(
    settings: Settings, protocol: str, preset: str, seed: int, params: dict[str, Any] | None = None
) -> dict[str, Any]:
    t0 = time.perf_counter()
    out = simulate_session(settings, protocol, preset=preset, seed=seed, params=params or {})
    wall = time.perf_counter() - t0
    print(
        f"{protocol} {preset} seed {seed}: {out['state']}, {out['simulated_s']:.0f} s simulated in "
        f"{out['wall_s']:.2f} s wall ({out['simulated_s'] / out['wall_s']:.0f} simulated s per wall s; "
        f"{wall:.2f} s with set-up)"
    )
    return out


def identification_summary(res: dict[str, Any]) -> None:
    if "selected" not in res:
        print("  identification failed:", res.get("identification_error"))
        return
    sel = res["selected"]
    st = res.get("simulator_truth") or {}
    print(f"  order table (fit %): {res['order_table']}")
    print(
        f"  selected {sel['name']}: A = {sel['A']}, B = {sel['B']}, fit {sel['fit_pct']} %, static gain "
        f"{sel['static_gain_ml_min_per_w']} ml/min/W, time constant {sel['time_constant_s']} s"
    )
    if st:
        print(
            f"  simulator truth: VO2 gain {st.get('vo2_gain_ml_min_per_w')} ml/min per true W, tau2 "
            f"{st.get('tau2_s')} s, inner loop {st.get('inner_loop_gain_true_w_per_reference_w')} true W per "
            f"reference W -> expected static gain {st.get('expected_model_static_gain_ml_min_per_w')}"
        )
    print(f"  inner loop (displayed estimate vs reference): {res['inner_loop_tracking']}")


def control_summary(res: dict[str, Any]) -> None:
    print(f"  design model: {res['design_model'].get('source')}; vector margin {res['vector_margin']}")
    print(
        f"  R = {[round(x, 4) for x in res['controller']['R']]}, S = {[round(x, 4) for x in res['controller']['S']]}, "
        f"T = {[round(x, 4) for x in res['controller']['T']]}"
    )
    print(
        f"  tracking: {res['tracking']}; rise time {res['rise_time_s']['measured']} s measured, "
        f"{res['rise_time_s']['ideal']} s ideal ({res['rise_time_s']['n_steps']} steps); saturated "
        f"{res['saturation']['fraction_of_active_periods']}"
    )
    for row in res["cross_subject_check"]:
        print(
            f"    cross-check {row['model']:<40} stable {row.get('stable')}  vector margin {row.get('vector_margin')}"
        )


def reference_models(seed: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        s = _settings(tmp)
        table = {}
        for p in PRESETS:
            res = run(s, "vo2_identification", p, seed)["results"]
            sel = res["selected"]
            table[p] = {
                "A": sel["A"],
                "B": sel["B"],
                "k": sel["k"],
                "fit_pct": sel["fit_pct"],
                "name": sel["name"],
                "sample_time_s": 20.0,
                "seed": seed,
                "work_rate_range_w": res["patient_updates"]["models"]["vo2_model"]["work_rate_range_w"],
            }
        print("REFERENCE_MODELS: dict[str, dict[str, Any]] = {")
        for p, m in table.items():
            print(f"    {p!r}: {json.dumps(m)},")
        print("}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="vo2_sa", choices=PRESETS)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--all-presets", action="store_true")
    ap.add_argument("--reference-models", action="store_true")
    a = ap.parse_args()
    if a.reference_models:
        reference_models(a.seed)
        return
    presets = PRESETS if a.all_presets else (a.preset,)
    with tempfile.TemporaryDirectory() as tmp:
        s = _settings(tmp)
        t0 = time.perf_counter()
        sim = 0.0
        for p in presets:
            out = run(s, "vo2_identification", p, a.seed)
            sim += out["simulated_s"]
            identification_summary(out["results"])
        out = run(s, "vo2_control", presets[0], a.seed)
        sim += out["simulated_s"]
        control_summary(out["results"])
        wall = time.perf_counter() - t0
        print(
            f"visit total: {sim:.0f} s simulated in {wall:.1f} s wall ({sim / wall:.0f} simulated s per wall s)"
        )


if __name__ == "__main__":
    main()
