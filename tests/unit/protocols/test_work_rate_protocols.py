"""max_effort, set and iet through the real runner on the simulated Lokomat (thesis chapter 4).

Stated accuracy (measured, docs/protocols_work_rate_vo2.md): at 5 Hz, a subject whose true active work rate is
7-16 W is read 7-27 % low by the rectification-corrected estimate (RMSE 2.5-4.3 W) and 43-77 % low by the
thesis's estimate (eq. 4.41); at zero power the thesis's estimate reads 0 +- 1 W and the corrected one
+2.5-4.5 W.
Phases are shortened where the claim does not need full length.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import pytest
from pydantic import ValidationError

from backend.domain.devices.base import Sample
from backend.domain.protocols.passive_model_history import (
    HISTORY_LENGTH,
    patient_record_update,
    stored_entries,
)
from backend.domain.protocols.util import TrackingStats
from backend.domain.protocols.work_rate_feedback import PassiveCollector
from sim_devices.lokomat.presets import make_lokomat_station, subject_params
from sim_devices.lokomat.station import LokomatStation
from tests.unit.protocols.helpers import REGISTRY, run, stored_like_recorder

SHORT_SET = {"rest_s": 10, "passive_s": 120, "active_s": 150, "final_passive_s": 60}
#: Table 4.3's overall range of best fits per structure (all subjects, all sessions), %
TABLE_4_3_RANGE = (52.8, 88.9)


def quiet_station(pid: str, seed: int, effort=None) -> LokomatStation:  # noqa: ANN001
    sp = dataclasses.replace(subject_params(pid), spasm_rate_per_min=0.0)
    return LokomatStation(sp, seed, scripted_effort=effort)


def test_phases_views_and_parameters() -> None:
    d = REGISTRY.get("set")
    ph = d.phases(d.parse_params({}))
    assert [(p.name, p.duration_s, p.patient_view) for p in ph] == [
        ("rest", 120.0, "phase"),
        ("passive", 240.0, "phase"),
        ("active", 600.0, "target"),
        ("final", 240.0, "relax"),
    ]
    assert d.phases(d.parse_params({"show_estimate_in_final_passive": True}))[-1].patient_view == "target"
    iet = REGISTRY.get("iet").phases(REGISTRY.get("iet").parse_params({}))
    assert [p.name for p in iet] == ["rest", "passive", "active", "final"] and iet[2].duration_s == 900.0
    me = REGISTRY.get("max_effort")
    assert [p.name for p in me.phases(me.parse_params({"bouts": 2}))] == [
        "rest",
        "passive",
        "bout_1",
        "recovery_1",
        "bout_2",
        "recovery_2",
    ]
    with pytest.raises(ValidationError):
        d.parse_params({"settle_s": 80, "passive_s": 120})
    with pytest.raises(ValidationError):
        d.parse_params({"feedback_estimate": "truth"})


def test_set_needs_a_maximal_work_rate() -> None:
    d = REGISTRY.get("set")
    st = make_lokomat_station("lokomat_s1", 1)
    with pytest.raises(ValidationError) as exc:
        d.create_run(d.parse_params({}), st.info, {})
    assert exc.value.errors()[0]["loc"] == ("max_work_rate_w",)
    assert "max_effort" in exc.value.errors()[0]["msg"]
    run_ = d.create_run(d.parse_params({"max_work_rate_w": 20.0}), st.info, {"max_work_rate_w": 35.0})
    assert run_.max_work_rate_w == 20.0 and run_.max_source == "parameter"


@pytest.mark.parametrize("seed", [1, 2])
def test_estimate_follows_a_known_subject_at_zero_and_known_power(seed: int) -> None:
    """Scripted subject: effort 0 except 40 % of the maximum during the active phase (t 130-280 s)."""
    st = quiet_station("lokomat_s1", seed, lambda t: 0.4 if 130.0 <= t < 280.0 else 0.0)
    r, _ = run("set", st, SHORT_SET, {"max_work_rate_w": 30.0}, seed)
    assert r.state.value == "completed"
    res = r.results_data
    truth = res["simulator_truth"]
    true_w = truth["active_mean_true_w"]
    assert true_w == pytest.approx(0.4 * 35.0, rel=0.03)  # the scripted effort in the thesis's measure (4.32)
    corr = truth["estimate_minus_truth"]["corrected"]
    thes = truth["estimate_minus_truth"]["thesis"]
    offset = res["passive_calibration"]["offset_w"]
    assert -0.30 * true_w <= corr["mean_w"] <= 0.05 * true_w and corr["rmse_w"] < 5.0
    # the thesis's estimate reads low by about the passive offset (noise rectification, eqs. 4.32/4.41)
    assert thes["mean_w"] < -0.35 * true_w and abs(thes["mean_w"]) < offset + 3.0
    # zero power in the final passive phase: the thesis's estimate reads 0, the corrected one a few W
    sec = res["secondary_passive"]
    assert truth["secondary_passive_true_mean_w"] < 0.5
    assert abs(sec["thesis_estimate_mean_w"]) < 1.0
    assert 1.0 < sec["corrected_mean_w"] < 5.0
    # the displayed estimate is the signed active one (docs/work_rate.md eq. WR.7): about 0 where the truth is
    # (one short session: 0.75 W; the +-0.5 W bound is on the median over seeds, bench/bench_work_rate_bias.py)
    assert abs(sec["offset_w"] - truth["secondary_passive_true_mean_w"]) < 0.75
    # the signed active estimate in the results, with its CI (docs/work_rate.md eqs. WR.12-WR.13)
    act = res["active_estimate"]
    # (one short session, 100 s of calibration: 10 %; the 5 % bound is on the median over seeds, bench)
    assert abs(act["active_mean_w"] - true_w) < 0.10 * true_w and 0.0 < act["active_ci95_w"] < 3.0
    assert abs(truth["estimate_minus_truth"]["active"]["mean_w"]) < 0.10 * true_w
    assert act["live_sd_w"] > 0.0 and act["secondary_passive_ci95_w"] > 0.0


def test_short_set_with_the_volitional_subject() -> None:
    st = make_lokomat_station("lokomat_s1", 3)
    r, cap = run("set", st, SHORT_SET, {"max_work_rate_w": 29.0}, 3, live_fps=1e6)
    assert r.state.value == "completed" and r.t_s == pytest.approx(340.0)
    res = r.results_data
    # contract keys
    assert res["max_work_rate_w"] == 29.0 and res["target_w"] == pytest.approx(11.6)
    assert set(res["passive_model"]) == {"type", "order", "fit_pct"}
    assert {"rmse_w", "within_10pct_fraction"} <= set(res["tracking"])
    # passive fits in the range of Table 4.3
    assert TABLE_4_3_RANGE[0] < res["passive_model"]["fit_pct"] < TABLE_4_3_RANGE[1]
    left_upper = res["passive_calibration"]["table_4_3"][0]
    assert left_upper["channel"] == "left_hip_force_n"
    for kind in ("Fourier", "Interp. I", "Interp. II", "Polynomial"):
        assert TABLE_4_3_RANGE[0] - 2 < left_upper[kind]["fit_pct"] < TABLE_4_3_RANGE[1] + 2
    # the subject holds the displayed (signed active, the default) estimate near the target
    tr = res["tracking"]
    assert tr["estimate"] == "active"
    assert abs(tr["mean_w"] - 11.6) < 0.1 * 11.6 and tr["rmse_w"] < 4.0 and tr["within_10pct_fraction"] > 0.15
    # ... while truly producing more (the estimate reads low, see the scripted test)
    assert res["simulator_truth"]["active_mean_true_w"] > tr["mean_w"]
    # recorded estimates and commands: the estimate is shown in the active phase only
    est = cap.stream("work_rate_estimate")
    cmds = cap.stream("commands")
    assert len(est) > 0.9 * 5 * (340 - 130)
    active = [c for c in cmds if 130.0 + 1 < c["t_s"] < 280.0 - 1]
    final = [c for c in cmds if c["t_s"] > 281.0]
    rest = [c for c in cmds if c["t_s"] < 9.9]
    assert all(
        c["estimate_visible"] == 1.0 and c["target_work_rate_w"] == pytest.approx(11.6) for c in active
    )
    assert all(c["estimate_visible"] == 0.0 and c["target_work_rate_w"] == 0.0 for c in final)
    assert all(c["gait_speed_m_s"] == 0.0 for c in rest) and final[0]["gait_speed_m_s"] > 0.4
    # the patient display: target and estimate in the active phase, nothing in the final one
    frames = cap.frames()
    act = [
        f
        for f in frames
        if f["phase"] == "active" and f["live"].get("display", {}).get("estimate") is not None
    ]
    assert act and act[-1]["patient_view"] == "target"
    d = act[-1]["live"]["display"]
    assert (
        d["unit"] == "W" and d["target"] == pytest.approx(11.6) and d["band"] == pytest.approx([10.44, 12.76])
    )
    assert [f["patient_view"] for f in frames if f["phase"] == "final"][-1] == "relax"
    # events: the calibration is announced with the model
    assert any("passive model" in e.message for e in cap.events("setting"))
    # the session's passive model goes to the patient record
    pm = res["patient_updates"]["models"]["passive_force_model"]
    assert pm["current"]["summary"] == res["passive_model"] and pm["history"] == []


def test_thesis_estimate_as_feedback_makes_the_subject_work_harder() -> None:
    """Same subject and seed, only the displayed estimate differs: with the thesis's estimate (reads low by
    about
    the offset) the subject truly works much more for the same displayed target."""
    out = {}
    for fb in ("thesis", "corrected"):
        r, _ = run(
            "set",
            make_lokomat_station("lokomat_s1", 2),
            {**SHORT_SET, "feedback_estimate": fb},
            {"max_work_rate_w": 29.0},
            2,
        )
        out[fb] = r.results_data
    assert out["thesis"]["feedback_estimate"] == "thesis"
    for fb in out:
        assert abs(out[fb]["tracking"]["mean_w"] - 11.6) < 1.5  # each holds its displayed estimate on target
    t_thesis = out["thesis"]["simulator_truth"]["active_mean_true_w"]
    t_corr = out["corrected"]["simulator_truth"]["active_mean_true_w"]
    assert t_thesis > t_corr + 3.0
    assert t_corr < 1.45 * 11.6 < t_thesis


def test_iet_ends_when_the_subject_cannot_follow() -> None:
    # S3 (true maximum 18 W) on a ramp to 30 W in 200 s: the ramp passes what she can do
    params = {
        "rest_s": 10,
        "passive_s": 80,
        "ramp_to_max_s": 200,
        "max_active_s": 400,
        "final_passive_s": 20,
        "end_after_s": 15,
    }
    r, cap = run("iet", make_lokomat_station("lokomat_s3", 1), params, {"max_work_rate_w": 30.0}, 1)
    assert r.state.value == "completed"
    res = r.results_data
    end = res["active_end"]
    assert "could no longer follow" in end["reason"]
    assert end["elapsed_s"] < 400 - 1
    # it ended beyond her sustainable power and below the ramp's end
    assert 18.0 * 0.6 < end["target_w"] < 30.0
    assert res["peak_work_rate_w"] < end["target_w"]
    assert res["ramp"]["slope_w_per_min"] == pytest.approx(9.0)
    phases = [e.data.get("phase") for e in cap.events("phase") if e.message.endswith("started")]
    assert phases == ["rest", "passive", "active", "final"]
    assert r.t_s == pytest.approx(90 + end["elapsed_s"] + 20, abs=0.2)


def test_max_effort_measures_and_stores_the_maximum() -> None:
    params = {"rest_s": 5, "passive_s": 80, "bouts": 2, "bout_s": 10, "bout_settle_s": 4, "recovery_s": 20}
    r, cap = run("max_effort", make_lokomat_station("lokomat_s2", 1), params, {}, 1, live_fps=1e6)
    assert r.state.value == "completed"
    res = r.results_data
    true_max = res["simulator_truth"]["true_max_work_rate_w"]
    assert true_max == 40.0
    # the corrected estimate at 5 Hz reads 80-85 % of the truth; the thesis's reads lower still
    assert 0.7 * true_max < res["max_work_rate_w"] <= true_max
    assert all(b["thesis_estimate_mean_w"] < b["corrected_mean_w"] for b in res["bouts"])
    assert res["max_work_rate_w"] == max(b["mean_w"] for b in res["bouts"])
    up = res["patient_updates"]
    assert up["max_work_rate_w"] == res["max_work_rate_w"]
    assert up["models"]["work_rate_max"]["estimate"] == "active"
    assert "passive_force_model" in up["models"]
    # bouts ask for a maximal effort and show the estimate without a target line
    bout_cmds = [c for c in cap.stream("commands") if 85.5 < c["t_s"] < 94.5]
    assert all(c["target_work_rate_w"] == 500.0 and c["estimate_visible"] == 1.0 for c in bout_cmds)
    disp = [f["live"]["display"] for f in cap.frames() if f["phase"] == "bout_1" and "display" in f["live"]]
    assert disp[-1]["target"] is None and disp[-1]["estimate"] is not None and "hard" in disp[-1]["message"]


def test_cross_validation_against_earlier_sessions_table_4_2() -> None:
    patient: dict = {"max_work_rate_w": 29.0, "models": {}}
    short = {"rest_s": 5, "passive_s": 120, "active_s": 30, "final_passive_s": 10}
    results = []
    for sid, seed in ((11, 1), (12, 2)):  # every seed is a new strap fitting
        r, _ = run("set", make_lokomat_station("lokomat_s1", seed), short, patient, seed)
        res = r.results_data
        results.append(res)
        patient = stored_like_recorder(patient, res, sid)
    cv = results[1]["cross_validation"]
    own, other = cv["rows"][0], cv["rows"][1]
    assert own["own"] and other["model"] == "set #11"
    # Table 4.2: another day's model fits this day's data much worse than the day's own
    assert other["mean_fit_pct"] < own["mean_fit_pct"] - 8.0
    assert other["fit_pct"] < own["fit_pct"]
    assert cv["recommendation"]["recalibrate"] is True
    assert any("much worse" in reason for reason in cv["recommendation"]["reasons"])
    assert [e["session_id"] for e in stored_entries(patient)] == [11, 12]


def test_patient_record_keeps_the_last_four_passive_models() -> None:
    class Cal:  # the parts of a PassiveCalibration the record uses
        offset_w, fit_pct = 5.0, 80.0

        class model:  # noqa: N801
            @staticmethod
            def to_dict() -> dict:
                return {"maps": {}}

        @staticmethod
        def summary() -> dict:
            return {"type": "fourier", "order": 4, "fit_pct": 80.0}

    patient: dict = {"models": {}}
    for sid in range(1, 7):
        up = patient_record_update(patient, Cal, "set", sid)  # type: ignore[arg-type]
        patient = stored_like_recorder(
            patient, {"patient_updates": {"models": {"passive_force_model": up}}}, sid
        )
    assert [e["session_id"] for e in stored_entries(patient)] == [3, 4, 5, 6]
    assert len(stored_entries(patient)) == HISTORY_LENGTH


def test_silent_orthosis_faults_the_session_with_partial_results() -> None:
    class Failing(LokomatStation):
        def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
            if t_s >= 150.0:
                self.inject_fault("orthosis", "silent")
            return super().read(t_s, period_s)

    st = Failing(subject_params("lokomat_s1"), 1)
    r, _cap = run("set", st, SHORT_SET, {"max_work_rate_w": 29.0}, 1)
    assert r.state.value == "faulted" and "watchdog" in (r.reason or "")
    assert 150.0 < r.t_s < 151.0
    res = r.results_data
    assert res["partial"] is True and res["passive_model"]["fit_pct"] > 50.0
    assert "patient_updates" in res  # stored only for a completed session (the recorder checks the state)


def test_collector_and_tracking_statistics() -> None:
    c = PassiveCollector(settle_s=5.0)
    with pytest.raises(ValueError, match="too short"):
        c.calibrate()
    ts = TrackingStats()
    for target, value in ((10.0, 9.5), (10.0, 12.0), (10.0, 10.0), (0.0, math.nan)):
        ts.add(target, value)
    d = ts.to_dict()
    assert d["n"] == 3 and d["within_10pct_fraction"] == pytest.approx(2 / 3, abs=1e-3)
    assert d["rmse_w"] == pytest.approx(math.sqrt((0.25 + 4.0) / 3), abs=1e-3)
