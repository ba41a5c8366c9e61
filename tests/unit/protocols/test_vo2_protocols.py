"""vo2_identification and vo2_control through the real runner (thesis chapter 5).

Most tests use the ``lokomat_vo2`` composite with the stand-in work-rate follower (``use_lokomat=False``: the
same
gas analyser and VO2 kinetics, a subject who follows the displayed target, 20x faster than the Lokomat
physics);
the ``slow`` ones run the full Lokomat composite.  Truth is the simulator's (kinetics gain, tau2, the
subject's true
work rate), never a measured channel.

Stated accuracy (measured, docs/protocols_work_rate_vo2.md): on S_A, arx111 identified from a 2000 s PRBS has
a
static gain within -26..+16 % of the true reference -> VO2 gain and a time constant 0-40 % shorter than tau2
(the
equation-error bias of least squares, docs/vo2.md); the closed loop's measured 10-90 % rise time is 175-215 s
for
the designed 200 s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np
import pytest
from pydantic import ValidationError

from backend.domain.analysis.vo2_averaging import average_breaths
from backend.domain.devices.base import Sample, Station
from backend.domain.runner.runner import SessionRunner
from backend.domain.protocols.vo2 import TABLE_5_2_ORDERS, Vo2Control
from backend.domain.protocols.vo2_control_results import cross_models
from backend.domain.protocols.vo2_design import THESIS_EQ_5_2, cross_subject_check, design_controller
from backend.domain.protocols.vo2_reference_models import REFERENCE_MODELS
from sim_devices import presets
from sim_devices.vo2.presets import make_vo2_station
from backend.domain.runner.documents import EventDoc, StateDoc
from tests.unit.protocols.helpers import REGISTRY, HoldingCapture, make_runner, run, stored_like_recorder

PATIENT = {"max_work_rate_w": 98.0, "body_mass_kg": 72.0, "vo2_peak_ml_min": 3456.0}
#: an identified arx214 (negative fit) whose controller has a vector margin of 0.45
LOW_MARGIN_MODEL = {"A": [1.0, -1.367674, 0.380057], "B": [-0.539624], "k": 4}
SHORT_CONTROL = {"rest_s": 60, "passive_s": 300, "armed_s": 60, "active_s": 800, "square_period_s": 800}


def follower(seed: int, preset: str = "vo2_sa", patient=PATIENT):  # noqa: ANN001, ANN201
    return make_vo2_station(preset, seed, patient, use_lokomat=False)


def assert_recomputes(protocol: str, r: SessionRunner) -> None:
    """The stored results are ``compute`` of the run's record, exactly (what re-analysis will give), and JSON;
    the runner's own blocks (``force_governor``, ``loop_timing``) aside."""
    assert r.record_data is not None and r.results_data is not None
    again = REGISTRY.get(protocol).compute(r.record_data)
    stored = {k: v for k, v in r.results_data.items() if k not in ("force_governor", "loop_timing")}
    assert again is not None and again.model_dump(mode="json") == stored
    assert json.loads(json.dumps(r.results_data, allow_nan=False)) == r.results_data


def test_phases_and_parameters() -> None:
    d = REGISTRY.get("vo2_identification")
    assert [(p.name, p.duration_s, p.patient_view) for p in d.phases(d.parse_params({}))] == [
        ("rest", 300.0, "phase"),
        ("passive", 300.0, "phase"),
        ("prbs", 2000.0, "target"),
    ]
    c = REGISTRY.get("vo2_control")
    assert [p.name for p in c.phases(c.parse_params({}))] == ["rest", "passive", "armed", "active"]
    assert {"vector_margin_override_reason", "min_vector_margin"} <= set(c.clinician_only_params)
    with pytest.raises(ValidationError):
        d.parse_params({"low_fraction": 0.5, "high_fraction": 0.25})
    with pytest.raises(ValidationError):
        c.parse_params({"design_model": "reference:nobody"})
    assert c.parse_params({"design_model": "reference:vo2_sc"}).design_model == "reference:vo2_sc"
    assert len(TABLE_5_2_ORDERS) == 16 and (4, 1, 4) in TABLE_5_2_ORDERS


def test_identification_on_a_known_subject() -> None:
    seed = 1
    r, cap = run("vo2_identification", follower(seed), {}, PATIENT, seed)
    assert r.state.value == "completed" and r.t_s == pytest.approx(2600.0)
    res = r.results_data
    assert_recomputes("vo2_identification", r)
    # contract
    assert {(m["na"], m["nb1"], m["k"]) for m in res["models"]} == set(TABLE_5_2_ORDERS)
    assert all(set(m) >= {"na", "nb1", "k", "fit_pct"} for m in res["models"])
    assert set(res["selected"]) >= {"A", "B", "k"}
    # the PRBS: 25 % / 50 % of the maximum, longest hold = the expected rise time (thesis 5.3.4)
    prbs = res["prbs"]
    assert (prbs["low_w"], prbs["high_w"]) == (24.5, 49.0)
    assert max(prbs["holds_s"][1:-1]) <= 200.0 and min(prbs["holds_s"][1:-1]) >= 40.0
    # as in the thesis, k = 1 or 2 fit much better than k = 3 or 4, and the choice rule picks a first-order
    # model
    fits = res["order_table"]
    assert max(fits["arx111"], fits["arx112"]) > max(fits["arx113"], fits["arx114"]) + 10.0
    sel = res["selected"]
    assert sel["name"] == "arx111" and sel["stable"]
    # close to the simulated truth: the reference -> VO2 gain is the kinetics gain times the inner loop's
    truth = res["simulator_truth"]
    assert truth["vo2_gain_ml_min_per_w"] == pytest.approx(5.80, rel=0.1)
    assert 0.8 < truth["inner_loop_gain_true_w_per_reference_w"] < 1.2
    expected = truth["expected_model_static_gain_ml_min_per_w"]
    assert sel["static_gain_ml_min_per_w"] == pytest.approx(expected, rel=0.30)
    assert 0.55 * truth["tau2_s"] < sel["time_constant_s"] < 1.1 * truth["tau2_s"]
    # the data are the 20 s averages of the recorded breaths (Fig. 5.2), aligned as u(k), y(k)
    breaths = cap.stream("breath")
    tb = np.array([b["t_s"] for b in breaths])
    vb = np.array([b["vo2_ml_min"] for b in breaths])
    t0 = res["data"]["t0_s"]
    _, avg, _ = average_breaths(tb, vb, period_s=20.0, t0_s=t0, t_end_s=t0 + 1980.0, max_hold_s=30.0)
    ks = res["data"]["k"]
    assert ks[0] == 10 and res["data"]["y_ml_min"][0] == pytest.approx(avg[ks[0] - 1], abs=3.0)
    assert res["data"]["y_ml_min"][-1] == pytest.approx(avg[ks[-1] - 1], abs=3.0)
    # stored on the patient for vo2_control
    vm = res["patient_updates"]["models"]["vo2_model"]
    # issue 15: the stored (design) model is the prediction-error one, not Table 5.2's least-squares choice
    dm = res["design_model"]
    assert dm["method"] == "ct_kinetics" and vm["estimator"] == dm["method"]
    assert vm["A"] == dm["A"] and vm["B"] == dm["B"] and vm["A"] != sel["A"] and vm["arx_selected"] == sel
    assert set(dm) >= {"A", "B", "k", "method", "static_gain_ml_min_per_w", "gain_ci"}
    # the continuous-time kinetics fitted on the breaths (issue 15); least squares reads 4.47 (-21 %), 97 s here;
    # truth 5.67 ml/min/W, 132 s
    assert dm["gain_ci"][0] < expected < dm["gain_ci"][1]
    assert dm["static_gain_ml_min_per_w"] == pytest.approx(expected, rel=0.10)
    assert dm["time_constant_s"] == pytest.approx(truth["tau2_s"], rel=0.15)
    assert vm["sample_time_s"] == 20.0 and vm["work_rate_range_w"] == [24.5, 49.0]
    assert vm["passive_vo2_ml_min"] == res["passive_vo2_ml_min"] > res["rest_vo2_ml_min"]


def test_closed_loop_follows_the_reference_with_the_designed_rise_time() -> None:
    seed = 1
    r, cap = run("vo2_control", follower(seed), {**SHORT_CONTROL, "active_s": 1600}, PATIENT, seed)
    assert r.state.value == "completed"
    res = r.results_data
    assert_recomputes("vo2_control", r)
    assert set(res["controller"]) >= {"R", "S", "T"} and set(res["tracking"]) >= {
        "rmse_ml_min",
        "rmse_vs_ideal_ml_min",
    }
    # no model on record: designed from the thesis's eq. 5.2 (x 72 kg), vector margin as the toolbox computes
    assert res["design_model"]["source"].startswith("thesis eq. 5.2") and res["design_notes"]
    assert res["vector_margin"] == pytest.approx(0.802, abs=0.002)
    rt = res["rise_time_s"]
    assert rt["ideal"] == pytest.approx(200.0, abs=5.0) and rt["n_steps"] == 4
    assert 140.0 < rt["measured"] < 260.0  # 4 noisy steps: 152-245 s over seeds 1-4
    # the same average read from a fitted step response (analysis/step_response_fit.py), beside the crossings
    assert 140.0 < rt["measured_fit"] < 260.0 and rt["fit"]["residual_rms"] < 0.15
    tr = res["tracking"]
    assert tr["rmse_vs_ideal_ml_min"] < 0.75 * tr["rmse_ml_min"] and tr["rmse_vs_ideal_ml_min"] < 30.0
    # armed near zero work rate, then inside the saturation limits
    w = res["windows"]
    armed = [u for u, ph in zip(w["target_w"], w["phase"]) if ph == "armed"]
    assert max(armed) < 5.0
    assert max(w["target_w"]) <= 0.5 * 98.0 + 1e-9 and min(w["target_w"]) >= 0.0
    # the live frame carries the VO2 loop
    live = cap.frames()[-1]["live"]["vo2"]
    assert {
        "breath_ml_min",
        "average_ml_min",
        "reference_ml_min",
        "ideal_ml_min",
        "target_w",
        "estimate_w",
    } <= set(live)
    rows = cap.stream("vo2_loop")
    assert any(not math.isnan(x["ideal_ml_min"]) for x in rows)
    # with the pre-filter (thesis 2.3.10) the reference response follows A_f (300 s) instead of A_m
    r, _ = run("vo2_control", follower(seed), {**SHORT_CONTROL, "active_s": 1600, "prefilter": True}, PATIENT, seed)
    pf = r.results_data
    assert pf["rise_time_s"]["ideal"] == pytest.approx(300.0, abs=5.0) and pf["rise_time_s"]["designed"] == 300.0
    assert 220.0 < pf["rise_time_s"]["measured"] < 380.0 and pf["rise_time_s"]["measured"] > rt["measured"] + 50.0
    assert pf["vector_margin"] == res["vector_margin"]  # the pre-filter is outside the feedback loop


def test_anti_windup_after_a_long_saturation() -> None:
    """An unreachable high level (60 % of the maximum with the target saturated at 30 %) for 600 s, then a low
    one: the anti-windup realisation (eq. 2.41) leaves the limit at once, the naive one winds up."""
    params = {
        **SHORT_CONTROL,
        "active_s": 1200,
        "square_period_s": 1200,
        "reference_low_fraction": 0.15,
        "reference_high_fraction": 0.6,
        "square_first": "high",
        "max_target_fraction": 0.3,
    }
    u_max = 0.3 * 98.0
    out = {}
    for aw in (True, False):
        r, _ = run("vo2_control", follower(1), {**params, "anti_windup": aw}, PATIENT, 1)
        res = r.results_data
        w = res["windows"]
        act = [(t, u, v) for t, u, v, ph in zip(w["t_s"], w["target_w"], w["v_w"], w["phase"]) if ph == "active"]
        t_drop = res["arming"]["armed_at_s"] + params["armed_s"] + 600.0  # half of the 1200 s period
        v_high = [v for t, u, v in act if t_drop - 400.0 < t <= t_drop]  # the last 400 s at the high level
        after = [u for t, u, v in act if t > t_drop]
        leave = next((i for i, u in enumerate(after) if u < u_max - 1e-6), len(after))
        out[aw] = (max(v_high), leave)
        assert res["saturation"]["fraction_of_active_periods"] > 0.4
    assert out[True][0] < 2.0 * u_max and out[True][1] <= 1
    assert out[False][0] > 5.0 * u_max and out[False][1] >= 8


def test_arming_rule_refuses_a_low_vector_margin_unless_overridden() -> None:
    d: Vo2Control = REGISTRY.get("vo2_control")
    info = follower(1).info
    low = {"design_model": "custom", "custom_model": LOW_MARGIN_MODEL}
    assert (
        design_controller(
            LOW_MARGIN_MODEL,
            sample_time_s=20,
            am_rise_time_s=200,
            am_damping=0.9,
            ao_rise_time_s=50,
            ao_damping=0.9,
            prefilter=None,
        ).vector_margin
        < 0.5
    )
    with pytest.raises(ValidationError) as exc:
        d.create_run(d.parse_params(low), info, PATIENT)
    err = exc.value.errors()[0]
    assert err["loc"] == ("vector_margin_override_reason",) and "vector margin 0.45" in err["msg"]
    ok = d.create_run(
        d.parse_params({**low, "vector_margin_override_reason": "supervised test, HR monitored"}),
        info,
        PATIENT,
    )
    assert any("override" in n for n in ok.notes)
    # a stored model that is unusable: 'patient' refuses, 'auto' falls back to eq. 5.2 and says so
    bad = {**PATIENT, "models": {"vo2_model": {"A": [1.0, -0.8], "B": [0.9], "k": 1, "fit_pct": -12.0}}}
    with pytest.raises(ValidationError) as exc:
        d.create_run(d.parse_params({"design_model": "patient"}), info, bad)
    assert exc.value.errors()[0]["loc"] == ("design_model",) and "fit" in exc.value.errors()[0]["msg"]
    auto = d.create_run(d.parse_params({}), info, bad)
    assert auto.model["source"].startswith("thesis eq. 5.2") and "-12.0" in auto.notes[0]


def test_control_designs_from_the_identified_model_on_record() -> None:
    r, _ = run("vo2_identification", follower(1), {}, PATIENT, 1)
    ident = r.results_data
    assert ident["selected"]["fit_pct"] > 10.0  # usable (min_model_fit_pct)
    patient = stored_like_recorder(PATIENT, ident, 41)
    d: Vo2Control = REGISTRY.get("vo2_control")
    run_ = d.create_run(d.parse_params({}), follower(4).info, patient)
    # the controller is designed on the prediction-error model (issue 15), not on Table 5.2's least squares
    assert run_.model["A"] == ident["design_model"]["A"] and run_.model["A"] != ident["selected"]["A"]
    assert run_.model["estimator"] == "ct_kinetics" and "session 41" in run_.model["source"]
    assert run_.model["uncertainty_check"]["checked"] and run_.model["uncertainty_check"]["passed"]
    res_design = run_.design
    # R has the integrator; third order for arx111 (eq. 5.5), higher for the kinetics model's B of 4 taps
    # (issue 15); T(1) = S(1) (eq. 2.40)
    assert len(res_design.R) >= 4 and sum(res_design.R) == pytest.approx(0.0, abs=1e-12)
    assert sum(res_design.T) == pytest.approx(sum(res_design.S), rel=1e-9)


def test_cross_subject_check_thesis_5_4_3() -> None:
    d: Vo2Control = REGISTRY.get("vo2_control")
    run_ = d.create_run(d.parse_params({"design_model": "reference:vo2_sa"}), follower(1).info, PATIENT)
    models = cross_models(run_.model, PATIENT, d.parse_params({"design_model": "reference:vo2_sa"}))
    rows = {row["model"]: row for row in cross_subject_check(run_.design, models)}
    for p in ("vo2_sc", "vo2_se"):  # the subjects of Fig. 5.7
        row = rows[f"{p} (reference identification)"]
        assert row["stable"] and row["vector_margin"] > 0.5
    assert rows["thesis eq. 5.2"]["stable"]
    assert rows["design model"]["vector_margin"] == pytest.approx(run_.design.vector_margin, abs=2e-3)
    # an independent check of stability: the closed loop y/r = q^-k B T / (A R + q^-k B S) simulated on S_C's
    # model
    m = REFERENCE_MODELS["vo2_sc"]
    des = run_.design
    from scipy.signal import lfilter

    num = np.convolve(np.concatenate([np.zeros(m["k"]), m["B"]]), des.T)
    den = np.polyadd(
        np.convolve(m["A"], des.R)[::-1], np.convolve(np.concatenate([np.zeros(m["k"]), m["B"]]), des.S)[::-1]
    )[::-1]
    y = lfilter(num, den, np.ones(200))
    assert (
        abs(y[-1] - 1.0) < 1e-6
    )  # integral action: unit static gain on another subject's model, and settled


def test_suspender_pauses_on_heart_rate_and_a_person_resumes() -> None:
    # S_A's heart rate is ~66/min at rest and rises while walking: a 75/min ceiling is passed in the passive
    # phase.  hr_auto_resume off: otherwise the runner resumes by itself once the heart rate has been back down
    # for 30 s.  The loop thread is held at the pause and at the person's resume until this thread has acted:
    # with the fast clock the paused session otherwise runs on to its maximal duration (seconds of wall time on
    # a quiet machine) before this thread looks
    cap = HoldingCapture(lambda d: isinstance(d, StateDoc) and d.state == "paused",
                         lambda d: isinstance(d, EventDoc) and d.kind == "command" and d.message == "resume")
    r, cap = make_runner("vo2_control", follower(1),
                         {**SHORT_CONTROL, "hr_ceiling_bpm": 75.0, "hr_auto_resume": False}, PATIENT, 1,
                         capture=cap)
    r.command("start")
    assert cap.wait_held(), r.status()
    assert r.state.value == "paused"
    alarms = [e for e in cap.events("alarm") if e.data.get("code") == "suspended"]
    assert alarms and "heart rate" in alarms[0].message and alarms[0].data["level"] == "high"
    t_pause = r.t_s
    assert t_pause > 60.0  # not at rest
    r.command("resume")
    cap.release()
    assert cap.wait_held()  # the loop applied the resume
    assert [e for e in cap.events("command") if e.message == "resume"]
    r.command(
        "abort", reason="test done"
    )  # (the heart rate may pause it again meanwhile: abort works in both)
    cap.release()
    assert r.wait(10.0)
    res = r.results_data
    p = res["suspender"]["pauses"]
    assert p[0]["signal"] == "hr" and p[0]["resumed_t_s"] is not None and p[0]["resumed_by"] == "person"
    assert res["partial"] is True
    assert_recomputes("vo2_control", r)


def test_suspender_vo2_ceiling() -> None:
    # a VO2 peak of 500 ml/min puts the 80 % ceiling (400 ml/min) below S_A's passive-walking VO2 (~450)
    patient = {**PATIENT, "vo2_peak_ml_min": 500.0}
    cap = HoldingCapture(lambda d: isinstance(d, StateDoc) and d.state == "paused")  # (see the test above)
    r, _cap = make_runner("vo2_control", follower(2), SHORT_CONTROL, patient, 2, capture=cap)
    r.command("start")
    assert cap.wait_held(), r.status()
    r.command("abort")
    cap.release()
    r.wait(10.0)
    pauses = r.results_data["suspender"]["pauses"]
    assert pauses[0]["signal"] == "vo2" and "400 ml/min" in pauses[0]["reason"]


def test_breath_watchdog_and_device_check_on_a_vo2_preset() -> None:
    """Normal (irregular) breathing never trips the watchdog; device_check passes a healthy analyser and a
    silent
    one faults the session."""
    pr = presets.get("vo2_sb")  # hyperventilation episodes: the most irregular breathing
    st = pr.make_station(5, dict(pr.patient))
    r, _ = run("device_check", st, {"duration_s": 60, "control_rate_hz": 100}, pr.patient, 5)
    assert r.state.value == "completed"
    breath = next(s for s in r.results_data["streams"] if s["stream"] == "breath")
    assert breath["rate_ok"] and 0.15 < breath["achieved_rate_hz"] < 0.45
    # the watchdog allows 6 resting breath periods (~23 s); the longest silence of a long walking session is
    # far less
    gas = make_vo2_station("vo2_sd", 3, {}, use_lokomat=False)
    gas.start(0.0)
    gas.write(0.0, 1.0, {"gait_speed_m_s": 0.5})
    t_prev, gaps = 0.0, []
    for i in range(1, 2401):
        for s in gas.read(float(i), 1.0):
            if s.stream == "breath":
                gaps.append(s.t_s - t_prev)
                t_prev = s.t_s
    spec = next(s for s in gas.info.streams if s.name == "breath")
    assert max(gaps) < 0.5 * spec.watchdog_periods * spec.period_s

    class Silent:
        def __init__(self, inner: Station) -> None:
            self.inner, self.info = inner, inner.info

        def __getattr__(self, name):  # noqa: ANN001, ANN204
            return getattr(self.inner, name)

        def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
            if t_s >= 30.0:
                self.inner.inject_fault("breath", "silent")
            return self.inner.read(t_s, period_s)

    r, _ = run(
        "device_check", Silent(pr.make_station(6, dict(pr.patient))), {"duration_s": 120}, pr.patient, 6
    )
    assert r.state.value == "faulted" and "breath" in (r.reason or "")


@pytest.mark.slow
def test_reference_models_reproduce() -> None:
    """The cross-check's table (vo2_reference_models.py) is what vo2_identification gives on the preset today."""
    pr = presets.get("vo2_sa")
    patient = {**pr.patient, "models": {}}
    r, _ = run("vo2_identification", pr.make_station(1, dict(patient)), {}, patient, 1)
    sel = r.results_data["selected"]
    ref = REFERENCE_MODELS["vo2_sa"]
    assert sel["k"] == ref["k"] and sel["A"] == pytest.approx(ref["A"], abs=1e-5)
    assert sel["B"] == pytest.approx(ref["B"], abs=1e-5)


@pytest.mark.slow
def test_identification_and_control_on_the_lokomat_composite() -> None:
    """The full chain on the Lokomat simulator: estimate-driven inner loop, identification, control."""
    pr = presets.get("vo2_sa")
    patient = {**pr.patient, "models": {}}
    r, _ = run("vo2_identification", pr.make_station(8, dict(patient)), {}, patient, 8)
    ident = r.results_data
    assert_recomputes("vo2_identification", r)  # the passive model and its cross-validation from the record too
    assert ident["cross_validation"]["rows"] and ident["patient_updates"]["models"]["passive_force_model"]
    truth = ident["simulator_truth"]
    assert ident["passive_model"]["fit_pct"] > 70.0
    assert (
        0.9 < truth["inner_loop_gain_true_w_per_reference_w"] < 1.3
    )  # the corrected estimate reads ~10 % low
    assert ident["selected"]["fit_pct"] > 20.0 and ident["selected"]["stable"]
    patient = stored_like_recorder(patient, ident, 1)
    # this seed's design model (the kinetics fitted on the breaths, issue 15) passes the arming check over its
    # confidence region (the Box-Jenkins model of the same record did not: rise time 107-426 s over the region)
    c = REGISTRY.get("vo2_control")
    armed = c.create_run(c.parse_params({"active_s": 1600}), pr.make_station(9, dict(patient)).info, patient)
    assert armed.model["estimator"] == "ct_kinetics"
    assert armed.model["uncertainty_check"]["checked"] and armed.model["uncertainty_check"]["passed"]
    r, _ = run("vo2_control", pr.make_station(9, dict(patient)),
               {"active_s": 1600, "robustness_override_reason": "test of the full chain"}, patient, 9)
    res = r.results_data
    assert_recomputes("vo2_control", r)
    assert r.state.value == "completed" and res["design_model"]["source"].startswith("patient record")
    assert res["vector_margin"] > 0.5
    # the design model's error moves the rise time away from the design (a gain read low makes the controller
    # too strong, so the loop is faster); the loop stays stable and on the reference.  The controller is designed
    # on the prediction-error model (issue 15), not on Table 5.2's least-squares choice
    assert res["design_model"]["A"] == ident["design_model"]["A"] != ident["selected"]["A"]
    rt = res["rise_time_s"]
    too_low = ident["design_model"]["static_gain_ml_min_per_w"] < truth["expected_model_static_gain_ml_min_per_w"]
    if rt["measured"] is None:
        # this seed: the kinetics model reads the gain 26 % high and tau 43 % long, so
        # the controller is too weak and the ensemble step does not reach 90 % within the 400 s window
        assert not too_low
    else:
        assert 0.3 * rt["designed"] < rt["measured"] < 1.5 * rt["designed"]
        assert (rt["measured"] < rt["ideal"]) == too_low
    assert abs(res["tracking"]["mean_error_ml_min"]) < 45.0
    assert res["tracking"]["rmse_vs_ideal_ml_min"] < res["tracking"]["rmse_ml_min"]


@pytest.mark.slow
def test_identified_s_a_model_near_the_truth_over_seeds() -> None:
    """Median over 5 sessions: arx111's static gain reads 15-30 % low and its pole 0.02-0.07 low, the
    equation-error bias of least squares on a plant that is not first order (phase I, delay) with a slow
    disturbance (docs/vo2.md measured the same with its own identification: gain -18 %, pole 0.822)."""
    gains, poles, exp_g, exp_p = [], [], [], []
    for seed in range(1, 6):
        r, _ = run("vo2_identification", follower(seed), {}, PATIENT, seed)
        res = r.results_data
        m = next(x for x in res["models"] if x["name"] == "arx111")
        gains.append(m["B"][0] / (1.0 + m["A"][1]))
        poles.append(-m["A"][1])
        exp_g.append(res["simulator_truth"]["expected_model_static_gain_ml_min_per_w"])
        exp_p.append(math.exp(-20.0 / res["simulator_truth"]["tau2_s"]))
    g, eg = float(np.median(gains)), float(np.median(exp_g))
    assert 0.70 * eg < g < 0.95 * eg
    assert np.median(exp_p) - 0.08 < np.median(poles) < np.median(exp_p)
    assert THESIS_EQ_5_2["A"][1] == -0.8602


def test_a_failing_disturbance_correction_does_not_cost_the_results(monkeypatch: pytest.MonkeyPatch) -> None:
    """The disturbance-corrected rise time is a secondary figure: an exception in it is reported in its place, and
    every other result stays (issue 15)."""
    from backend.domain.protocols import vo2_control_results

    def broken(*_a: object, **_k: object) -> None:
        raise np.linalg.LinAlgError("singular matrix")

    monkeypatch.setattr(vo2_control_results, "disturbance_corrected_rise", broken)
    r, _ = run("vo2_control", follower(2), SHORT_CONTROL, PATIENT, 2)
    res = r.results_data
    assert r.state.value == "completed" and res["tracking"]["n"] > 0 and res["controller"]
    dc = res["rise_time_s"]["disturbance_corrected"]
    assert dc["measured"] is None and dc["error"] == "LinAlgError: singular matrix"
    assert res["rise_time_s"]["designed"] == 200.0
