"""The IET on a station with a gas analyser reports the V-slope ventilatory threshold (issue 18), exactly again on
re-analysis, and the simulator has a threshold to find (bicarbonate buffering above the gas-exchange threshold).
The table over presets and seeds: ``bench/bench_ventilatory_threshold.py`` (docs/vo2.md)."""

from __future__ import annotations

import json

import pytest

from sim_devices.lokomat.presets import make_lokomat_station
from sim_devices.vo2.kinetics import KineticsParams, Vo2Kinetics, gas_exchange_threshold_vo2_ml_min
from sim_devices.vo2.presets import PATIENT_RECORDS, make_vo2_station
from sim_devices.vo2.subjects import SUBJECTS
from tests.unit.protocols.helpers import REGISTRY, run

PARAMS = {"rest_s": 30.0, "passive_s": 120.0, "final_passive_s": 10.0}


def _steady_vco2(p: KineticsParams, work_rate_w: float) -> tuple[float, float]:
    k = Vo2Kinetics(p.noiseless())
    k.reset(0.0, work_rate_w, walking=True)
    return k.vo2_model_ml_min, k.vco2_ml_min


def test_vco2_gains_the_buffering_slope_above_the_threshold_only() -> None:
    p = SUBJECTS["vo2_sa"].kinetics
    get = gas_exchange_threshold_vo2_ml_min(p)
    w_thr = p.threshold_work_rate_w
    # below: exactly the RER model without buffering (so the VO2 protocols below the threshold are unchanged)
    from dataclasses import replace

    off = replace(p, vco2_buffer_slope=0.0)
    for w in (0.0, 0.5 * w_thr, w_thr):
        assert _steady_vco2(p, w) == _steady_vco2(off, w)
    # above: the excess is the buffering slope times the VO2 above the threshold
    vo2, vco2 = _steady_vco2(p, 1.3 * w_thr)
    _, vco2_off = _steady_vco2(off, 1.3 * w_thr)
    assert vo2 > get
    assert vco2 - vco2_off == pytest.approx(p.vco2_buffer_slope * (vo2 - get), rel=1e-9)


@pytest.mark.slow
def test_iet_with_a_gas_analyser_finds_the_simulators_threshold_and_reanalyses_exactly() -> None:
    patient = dict(PATIENT_RECORDS["vo2_sa"])
    r, _ = run("iet", make_vo2_station("vo2_sa", 1, patient), PARAMS, patient, 1, live_fps=1.0)
    assert r.state.value == "completed"
    res = r.results_data
    vt = res["ventilatory_threshold"]
    truth = res["simulator_truth"]["gas_exchange_threshold_vo2_ml_min"]
    # the bench's table: "high" confidence sessions are within 7 % of the truth (VCO2 lags VO2 in a ramp: high)
    assert vt["confidence"] == "high"
    assert vt["vo2_ml_min"] == pytest.approx(truth, rel=0.10)
    assert 0.0 < vt["work_rate_w"] < 150.0 and vt["t_into_phase_s"] > 60.0
    assert vt["vo2_pct_peak"] == pytest.approx(100.0 * vt["vo2_ml_min"] / vt["vo2_peak_ml_min"], abs=1e-2)
    again = REGISTRY.get("iet").compute(r.record_data)
    assert again is not None
    stored = {k: v for k, v in res.items() if k not in ("force_governor", "loop_timing")}
    assert json.dumps(again.model_dump(mode="json", by_alias=True), sort_keys=True) == json.dumps(stored,
                                                                                                  sort_keys=True)


def test_no_breath_stream_no_block() -> None:
    """A Lokomat without a gas analyser: the key is left out (results keep their keys)."""
    from tests.unit.protocols.test_work_rate_compute import SHORT

    r, _ = run("iet", make_lokomat_station("lokomat_s3", 1), SHORT["iet"], {"max_work_rate_w": 30.0}, 1)
    assert "ventilatory_threshold" not in r.results_data
