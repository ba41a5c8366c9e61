"""fes_cadence (issue 16, step 4): the RST design from eq. 3.1, the arming rule, the tracking tests of thesis
Figs. 3.10-3.11 on the simulated empty trike (square steps against the designed 2 s rise time, the ramp into
saturation without wind-up, pushes at 20 s and 40 s), a short clinical session on a virtual child (Fig. 3.12:
the motor voltage rises as the muscles fatigue), and results as a pure function of the record."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from backend.domain.protocols.fes_cadence import STALE_CADENCE_S, FesCadence, FesCadenceParams, design_for
from backend.domain.protocols.fes_identification import MODEL_KEY
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.runner import SessionRunner
from sim_devices.fes_trike.rider import RiderParams
from sim_devices.fes_trike.station import FesTrikeStation


def run(station: FesTrikeStation, patient: dict[str, Any] | None = None, **params: Any) -> SessionRunner:
    definition, p = FesCadence(), FesCadenceParams(**params)
    definition.check_patient(p, patient or {})
    runner = SessionRunner(session_id=1, definition=definition, params=p, station=station, clock=SimClock(),
                           subscribers=[], live_fps=0, seed=1, patient=patient or {})
    runner.run_blocking()
    assert runner.state.value == "completed", runner.reason
    return runner


def test_the_design_from_eq_3_1_gives_eqs_3_4_to_3_6_and_its_vector_margin() -> None:
    d = design_for({"A": [1.0, -0.7456], "B": [213.4], "k": 2}, FesCadenceParams(printed_am_ao=True))
    assert d.R == pytest.approx([1.0, -1.2629, 0.3178, -0.0548], abs=1e-4)
    assert d.S == pytest.approx([0.7181e-3, -0.5347e-3], abs=1e-7)
    assert d.T == pytest.approx([0.3515e-3, -0.1954e-3, 0.0272e-3], abs=1e-7)
    assert d.vector_margin == pytest.approx(0.745, abs=1e-3)       # the thesis prints 1.00: not reproduced
    specs = design_for({"A": [1.0, -0.7456], "B": [213.4], "k": 2}, FesCadenceParams())
    assert specs.vector_margin == pytest.approx(0.737, abs=1e-3)   # docs/control_toolbox.md


def test_the_arming_rule_refuses_a_design_below_the_minimum_vector_margin() -> None:
    with pytest.raises(ValidationError, match="vector margin 0.45"):
        FesCadence().check_patient(FesCadenceParams(am_rise_time_s=0.4), {})
    FesCadence().check_patient(FesCadenceParams(am_rise_time_s=0.4, min_vector_margin=0.4), {})
    with pytest.raises(ValidationError, match="run fes_identification first"):
        FesCadence().check_patient(FesCadenceParams(model="stored"), {})


def test_square_wave_tracking_on_the_empty_trike() -> None:
    res = run(FesTrikeStation(1), reference="square", level_rpm=20.0, amplitude_rpm=5.0, period_s=20.0,
              track_s=60.0).results_data
    assert res is not None
    rises = [s["rise_time_s"] for s in res["steps"]]
    assert len(rises) == 5 and all(1.2 <= r <= 2.6 for r in rises), rises     # designed: 2 s (10-90 %)
    assert all(s["overshoot_pct"] < 15.0 for s in res["steps"]), res["steps"]
    seg = [s["rmse_rpm"] for s in res["segments"]][1:]                        # after the start from rest
    assert all(r < 4.0 for r in seg), seg
    assert res["saturation"]["time_s"] == 0.0


def test_the_ramp_into_saturation_recovers_without_wind_up() -> None:
    params: dict[str, Any] = dict(reference="ramp", level_rpm=15.0, ramp_rpm_s=1.0, ramp_top_rpm=45.0,
                                  track_s=80.0)
    aw = run(FesTrikeStation(1), **params).results_data
    naive = run(FesTrikeStation(1), anti_windup=False, **params).results_data
    assert aw is not None and naive is not None
    last_aw, last_naive = aw["saturation"]["episodes"][-1], naive["saturation"]["episodes"][-1]
    assert last_aw["at_v"] == 5.0 and aw["saturation"]["time_s"] > 5.0          # it did saturate at 5 V
    assert last_aw["recovery_s"] is not None and last_aw["recovery_s"] <= 1.0
    # the naive loop (no anti-windup) stays saturated long after the ramp turned and recovers late
    assert naive["saturation"]["time_s"] > aw["saturation"]["time_s"] + 4.0
    assert last_naive["recovery_s"] is not None and last_naive["recovery_s"] > 3.0


def test_pushes_at_20_and_40_s_are_rejected() -> None:
    st = FesTrikeStation(2)
    st.push(20.0, 0.5, 4.0)
    st.push(40.0, 0.5, 4.0)
    res = run(st, reference="constant", level_rpm=20.0, track_s=55.0).results_data
    assert res is not None
    d = res["disturbances"]
    assert [x["t_s"] for x in d] == [20.0, 40.0]
    assert all(x["peak_deviation_rpm"] > 2.0 and x["recovery_s"] is not None and x["recovery_s"] < 8.0 for x in d)


@pytest.fixture(scope="module")
def clinical() -> SessionRunner:
    rider = RiderParams(fatigue_s=25.0)  # fast fatigue: a short test shows the trend of a 20-minute session
    model = {"A": [1.0, -0.74], "B": [215.0], "k": 2, "sample_time_s": 0.2}
    return run(FesTrikeStation(3, rider=rider), patient={"models": {MODEL_KEY: model}}, session="clinical",
               model="stored", level_rpm=20.0, active_trainer_level=2.0, rest_s=2.0, passive_s=20.0,
               zero_watt_s=20.0, active_s=120.0, cooldown_s=5.0)


def test_a_clinical_session_shows_the_fatigue_trend(clinical: SessionRunner) -> None:
    res = clinical.results_data
    assert res is not None
    assert res["model"]["source"] == MODEL_KEY
    assert [s["phase"] for s in res["segments"]] == ["passive", "zero_watt", "active", "cooldown"]
    assert res["voltage_trend_active_v_per_min"] > 0.05           # the motor takes over as the muscles tire
    torque = res["rider_torque_nm_by_phase"]
    assert torque["active"] > torque["passive"] + 0.5               # the child's stimulated torque
    dose = res["stimulation_dose"]
    assert set(dose) == {f"{m}_{s}" for s in ("left", "right") for m in ("quadriceps", "hamstrings", "gluteals")}
    assert all(v["charge_uc"] > 0 and v["mean_current_ma_when_on"] <= 50.0 for v in dose.values())
    # stimulation only in the stimulated phases: none while passive
    cm = clinical.record_data.stream("commands") if clinical.record_data else None
    assert cm is not None
    ph = {p.name: p for p in clinical.record_data.phases} if clinical.record_data else {}
    passive = cm.window(ph["passive"].t_start_s, ph["passive"].t_end_s or 0.0)
    assert passive.column("stim_quadriceps_left_ma").max() == 0.0


def test_clinical_results_are_a_pure_function_of_the_record(clinical: SessionRunner) -> None:
    rec = clinical.record_data
    assert rec is not None
    again = FesCadence().compute(rec).model_dump(mode="json")
    stored = dict(clinical.results_data or {})
    stored.pop("force_governor", None)
    assert json.dumps(again, sort_keys=True) == json.dumps(stored, sort_keys=True)


def test_sine_tracking_and_the_patient_display() -> None:
    runner = run(FesTrikeStation(4), reference="sine", level_rpm=20.0, amplitude_rpm=4.0, period_s=20.0,
                 track_s=45.0)
    res = runner.results_data
    assert res is not None
    (seg,) = res["segments"]
    assert seg["reference_rpm"] is None and seg["rmse_rpm"] < 4.0   # whole sine, the start from rest included
    rec = runner.record_data
    assert rec is not None
    c = rec.stream("ctrl_cadence")
    late = c.t_s > c.t_s[0] + 10.0                                  # after the start from rest
    y, r = c.column("cadence_rpm")[late], c.column("reference_rpm")[late]
    rmse = float(np.sqrt(np.mean((y - r) ** 2)))
    # it follows the sine (a cadence held at the mean would give an RMSE of 4 / sqrt 2 = 2.8 rpm)
    assert rmse < 2.0 and float(np.corrcoef(y, r)[0, 1]) > 0.8, rmse   # measured: 1.22 rpm, 0.90
    display = runner._live["display"]   # what the patient display shows: cadence against its target, in rpm
    assert display["unit"] == "rpm" and 15.0 <= display["target"] <= 25.0 and display["estimate"] > 10.0


def test_after_a_pause_the_controller_restarts_from_the_motor_at_rest() -> None:
    """Paused at 20 s (throttle 0 V, the trike coasts), resumed 3 s later: the RST starts again from 0 V, not
    from the voltage it held before the pause, and brings the cadence back without overshooting."""
    holder: dict[str, SessionRunner] = {}
    state = {"paused": False, "resumed": False}

    def drive(doc: object) -> None:
        r = holder.get("r")
        if r is None:
            return
        if not state["paused"] and r.t_s >= 20.0 and r.state.value == "running":
            state["paused"] = True
            r.command("pause")
        elif state["paused"] and not state["resumed"] and r.t_s >= 23.0 and r.state.value == "paused":
            state["resumed"] = True
            r.command("resume")

    p = FesCadenceParams(reference="constant", level_rpm=20.0, track_s=50.0)
    runner = SessionRunner(session_id=1, definition=FesCadence(), params=p, station=FesTrikeStation(5),
                           clock=SimClock(), subscribers=[drive], live_fps=0, seed=5, batch_s=0.0)
    holder["r"] = runner
    runner.run_blocking()
    assert state["resumed"] and runner.state.value == "completed"
    rec = runner.record_data
    assert rec is not None
    resumed = [e.t_s for e in rec.events_of("command") if e.message == "resume"][0]
    c = rec.stream("ctrl_cadence")
    before = c.column("throttle_v")[c.t_s < 20.0][-1]
    after = c.window(resumed, resumed + 30.0)
    u, y = after.column("throttle_v"), after.column("cadence_rpm")
    assert before > 1.5 and u[0] < 0.5 * before        # from the motor at rest, not the old voltage
    assert y.max() < 20.0 + 2.5 and abs(y[-10:].mean() - 20.0) < 1.0


def test_a_stale_encoder_lets_the_motor_go_instead_of_winding_up() -> None:
    """The encoder's angle turns invalid at 20 s (the stream goes on): the cadence estimate freezes, and a loop
    fed a frozen cadence would integrate to 5 V; the law writes 0 V instead, within 0.3 s plus a period."""
    station = FesTrikeStation(6)
    holder: dict[str, SessionRunner] = {}

    def fault(doc: object) -> None:
        r = holder.get("r")
        if r is not None and r.t_s >= 20.0 and station.crank_fault is None:
            station.crank_fault = "nan_angle"

    p = FesCadenceParams(reference="constant", level_rpm=20.0, track_s=30.0)
    runner = SessionRunner(session_id=1, definition=FesCadence(), params=p, station=station, clock=SimClock(),
                           subscribers=[fault], live_fps=0, seed=6, batch_s=0.0)
    holder["r"] = runner
    runner.run_blocking()
    rec = runner.record_data
    assert rec is not None
    c = rec.stream("ctrl_cadence")
    t_fault = float(rec.stream("crank").t_s[np.isnan(rec.stream("crank").column("crank_angle_deg"))][0])
    u = c.column("throttle_v")
    assert u[c.t_s < t_fault].max() > 1.5
    assert np.all(u[c.t_s > t_fault + STALE_CADENCE_S + 0.2] == 0.0)
