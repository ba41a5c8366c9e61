"""The decision-based knee law's safety rules (each test fails when its rule is removed) and the detector's
accuracy and latency against the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.control.sckafo_gait import GaitPhaseDetector, Thresholds
from backend.domain.control.sckafo_knee import DecisionKneeLaw, ReferenceBounds, design_pid
from backend.domain.design.fractional import design_ipd
from sim_devices.sckafo.station import SckafoStation

IPD = design_ipd(3.58, 0.01, 100.0, 40.0).to_dict()


def _g(**kw: float) -> dict[str, float]:
    g = {"part": 6.0, "fault": 0.0, "calibrated": 1.0, "part_elapsed_s": 0.05, "part_expected_s": 0.25,
         "stance_right": 0.0, "stance_left": 1.0, "loaded_right": 0.0, "loaded_left": 1.0,
         "knee_right_deg": 10.0, "knee_left_deg": 5.0}
    g.update(kw)
    return g


def _law(est: dict[str, float], **kw: float) -> DecisionKneeLaw:
    return DecisionKneeLaw(lambda: est, "i_alpha_pd", IPD, ReferenceBounds(), **kw)  # type: ignore[arg-type]


def test_rule1_released_in_swing_locked_in_stance() -> None:
    out = _law(_g()).step(0.0)
    assert out.commands["lock_right"] == 0.0      # right leg in swing: never locked
    assert out.commands["lock_left"] == 1.0       # left in stance: locked, 0 V
    assert out.commands["knee_left_v"] == 0.0


def test_rule2_never_released_under_load() -> None:
    out = _law(_g(loaded_right=1.0)).step(0.0)    # a detected swing with the foot still loaded
    assert out.commands["lock_right"] == 1.0 and out.commands["knee_right_v"] == 0.0


def test_rule3_voltage_and_rate_limited() -> None:
    est = _g()
    law = _law(est, v_max=6.0, rate_v_per_s=1000.0)
    law.step(0.0)                                 # released at 10 deg, the reference starts there
    est["knee_right_deg"] = -40.0                 # then 50 deg below it: the law asks for far more
    vs = [law.step(k * 1e-3).commands["knee_right_v"] for k in range(1, 50)]
    assert max(abs(v) for v in vs) == pytest.approx(6.0)
    assert max(abs(b - a) for a, b in zip([0.0] + vs, vs)) <= 1.0 + 1e-9


def test_rule4_fault_or_uncalibrated_locks_both() -> None:
    for kw in ({"fault": 1.0}, {"calibrated": 0.0}):
        out = _law(_g(**kw)).step(0.0)
        assert out.commands["lock_right"] == 1.0 and out.commands["lock_left"] == 1.0
        assert out.commands["knee_right_v"] == 0.0


def test_bumpless_release_starts_from_zero_volts_at_the_measured_angle() -> None:
    est = _g(stance_right=1.0, loaded_right=1.0)
    law = _law(est)
    law.step(0.0)
    est.update(stance_right=0.0, loaded_right=0.0)
    out = law.step(0.001)
    assert out.terms["ref_right_deg"] == pytest.approx(10.0, abs=1e-6)   # starts where the knee is
    assert abs(out.commands["knee_right_v"]) < 0.05


def test_pid_meets_the_same_specifications() -> None:
    d = design_pid(3.58, 0.01, 100.0, 40.0)
    w = 100.0
    s = 1j * w
    loop = (d["kp"] + d["ki"] / s + d["kd"] * s) * 3.58 / (s * (0.01 * s + 1))
    assert abs(loop) == pytest.approx(1.0, rel=1e-6)
    assert 180.0 + np.degrees(np.angle(loop)) == pytest.approx(40.0, abs=1e-6)


def _walk(seed: int, fault: bool = False) -> tuple[list[float], list[float], list[float], GaitPhaseDetector]:
    st = SckafoStation(seed)
    st.start(0.0)
    det = GaitPhaseDetector(Thresholds([60.0] * 8, [100.0] * 8))
    det.set_thresholds(Thresholds([p + 35.0 for leg in st.legs for p in leg.preload],
                                  [p + 60.0 for leg in st.legs for p in leg.preload]))
    if fault:
        st.inject_sensor_fault(8.0, "left", 1, "dead")
    st.write(0.0, 1e-3, {"cue": 2.0})
    ts, true, got = [], [], []
    for k in range(1, 20000):
        t = k * 1e-3
        out = det.update(t, st.read(t, 1e-3)) or {}
        ts.append(t)
        true.append(st.truth_now()["part"])
        got.append(out.get("part", 0.0))
    return ts, true, got, det


def test_detection_accuracy_and_latency_against_the_truth() -> None:
    ts, true, got, det = _walk(4)
    t, tp, gp = np.asarray(ts), np.asarray(true), np.asarray(got)
    sel = t > 3.0
    acc = float(np.mean(tp[sel] == gp[sel]))
    lat = []
    for i in np.flatnonzero(np.diff(tp) != 0) + 1:
        if t[i] < 3.0:
            continue
        hit = np.flatnonzero(gp[i - 50:i + 500] == tp[i])
        lat.append((hit[0] - 50) * 1e-3)
    assert acc > 0.85                      # ~25 ms behind at each of 8 changes per ~1.9 s cycle
    assert 0.010 < float(np.median(lat)) < 0.045   # debouncing (15 ms) plus the sensors' settling
    assert det.steps[0] >= 8 and not det.fault


def test_a_dead_sensor_is_a_fault() -> None:
    *_, det = _walk(5, fault=True)
    assert det.fault and "Table 1" in det.fault_reason


def test_paper_simulation_tracks_the_whole_cycle_closely() -> None:
    from backend.domain.control.sckafo_knee import paper_simulation
    from backend.domain.protocols.sckafo_walk import design_controllers

    d = design_controllers(3.58, 0.01, 100.0, 40.0, 0.68)
    res = {k: paper_simulation(k, d[k]) for k in d}  # type: ignore[arg-type]
    # within half a degree on the reduced plant; the paper's MSE (0.0025 / 0.0031) does not reproduce in rad^2
    assert all(0.05 < r["rmse_deg"] < 0.5 for r in res.values())
    assert res["i_alpha_pd"]["rmse_deg"] < res["pi_lambda"]["rmse_deg"]
