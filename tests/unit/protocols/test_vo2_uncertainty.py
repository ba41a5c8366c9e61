"""The arming rule's check over the design model's confidence region (issue 15, ``vo2_design.uncertainty_check``).

Over the 95 % confidence ellipse of the stored parameters (``theta``, ``covariance``), the loop designed on the
nominal model must be stable and its 10-90 % rise time within ``robust_rise_time_band`` of the nominal's;
otherwise ``create_run`` refuses (a 422) unless a clinician gives ``robustness_override_reason``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from backend.domain.protocols.vo2 import Vo2Control
from backend.domain.protocols.vo2_design import (
    closed_loop_rise_time_s,
    confidence_region_points,
    design_controller,
    uncertainty_check,
)
from sim_devices.vo2.presets import make_vo2_station
from tests.unit.protocols.helpers import REGISTRY

PATIENT = {"max_work_rate_w": 98.0, "body_mass_kg": 72.0, "vo2_peak_ml_min": 3456.0}
NOMINAL = {"A": [1.0, -0.86], "B": [0.8], "k": 1, "sample_time_s": 20.0, "fit_pct": 40.0}


def design(model: dict) -> object:
    return design_controller(model, sample_time_s=20.0, am_rise_time_s=200.0, am_damping=0.9, ao_rise_time_s=50.0,
                             ao_damping=0.9, prefilter=None)


def with_cov(sd_b: float, sd_f: float, rho: float = 0.0) -> dict:
    cov = [[sd_b**2, rho * sd_b * sd_f], [rho * sd_b * sd_f, sd_f**2]]
    return {**NOMINAL, "theta": [0.8, -0.86], "covariance": cov}


def test_rise_time_of_the_nominal_loop_is_the_design() -> None:
    d = design(NOMINAL)
    rt = closed_loop_rise_time_s(d, NOMINAL["A"], NOMINAL["B"], 1)
    # the design: A_m of rise time 200 s (thesis 5.3.5; 199.8 s on the 20 s grid)
    assert rt == pytest.approx(200.0, abs=2.0)
    # independent: the loop simulated sample by sample, plant y(t) = 0.86 y(t-1) + 0.8 u(t-1), law R u = T r - S y
    R, S, T = (np.asarray(x) for x in (d.R, d.S, d.T))
    n = 60
    y, u = np.zeros(n), np.zeros(n)
    for t in range(n):
        y[t] = 0.86 * y[t - 1] + 0.8 * u[t - 1] if t else 0.0
        acc = sum(T[j] for j in range(len(T)) if t - j >= 0) - sum(S[j] * y[t - j] for j in range(len(S)) if t - j >= 0)
        acc -= sum(R[j] * u[t - j] for j in range(1, len(R)) if t - j >= 0)
        u[t] = acc / R[0]
    z = y / y[-1]
    t10 = next(i for i, v in enumerate(z) if v >= 0.1)
    t90 = next(i for i, v in enumerate(z) if v >= 0.9)
    assert 20.0 * (t90 - t10 - 1) <= rt <= 20.0 * (t90 - t10 + 1)


def test_region_points_lie_on_the_95_percent_ellipse() -> None:
    th = np.array([0.8, -0.86])
    P = np.array([[0.01, 0.0005], [0.0005, 0.0004]])
    pts = confidence_region_points(th, P)
    assert len(pts) == 4 + 16
    d2 = [float((p - th) @ np.linalg.solve(P, p - th)) for p in pts]
    assert d2 == pytest.approx([5.991] * len(pts), rel=1e-3)  # chi2(2) 95 % quantile


def test_a_tight_model_passes_a_loose_one_fails() -> None:
    d = design(NOMINAL)
    tight = uncertainty_check(d, with_cov(0.02, 0.004), band=0.5)
    assert tight["checked"] and tight["passed"] and tight["n_unstable"] == 0
    lo, hi = tight["rise_time_range_s"]
    assert 150.0 < lo <= hi < 250.0
    # a gain uncertain by a factor of ~3 and a pole near 1: the rise time over the region leaves +-50 %
    loose = uncertainty_check(d, with_cov(0.6, 0.06), band=0.5)
    assert loose["checked"] and not loose["passed"]
    assert "rise time" in loose["reason"] or "unstable" in loose["reason"]
    # no covariance: not checked, passes, says why
    none = uncertainty_check(d, NOMINAL, band=0.5)
    assert not none["checked"] and none["passed"] and "covariance" in none["reason"]
    assert math.isfinite(tight["nominal_rise_time_s"])


def test_create_run_refuses_unless_a_clinician_overrides() -> None:
    c: Vo2Control = REGISTRY.get("vo2_control")
    info = make_vo2_station("vo2_sa", 1, PATIENT, use_lokomat=False).info
    loose = {"design_model": "custom", "custom_model": {"A": NOMINAL["A"], "B": NOMINAL["B"], "k": 1}}
    patient = {**PATIENT, "models": {"vo2_model": {**with_cov(0.6, 0.06), "session_id": 7}}}
    with pytest.raises(ValidationError) as exc:
        c.create_run(c.parse_params({"design_model": "patient"}), info, patient)
    assert exc.value.errors()[0]["loc"] == ("robustness_override_reason",)
    ok = c.create_run(c.parse_params({"design_model": "patient", "robustness_override_reason": "supervised"}),
                      info, patient)
    assert any("confidence region" in n and "supervised" in n for n in ok.notes)
    # a model without covariance (custom, thesis eq. 5.2) arms, with a note that it was not checked
    run = c.create_run(c.parse_params(loose), info, PATIENT)
    assert any("no check over a confidence region" in n for n in run.notes)
    assert "robustness_override_reason" in c.clinician_only_params
    assert "robust_rise_time_band" in c.clinician_only_params
