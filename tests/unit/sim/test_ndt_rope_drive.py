"""The rope-drive plant family around G0 (NDT section IV-A) and its exact per-step integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from sim_devices.ndt.rope_drive import G0_DEN, G0_NUM, PAPER_MAX_GAP, RopeDrive, RopePlant, corner_plants, sample_plant


def _chordal_sup(a: RopePlant, b: RopePlant) -> float:
    """sup over frequency of the chordal distance (= the nu-gap for these stable plants with the same RHP zero
    count, where the winding condition holds): an independent check of the family's spread."""
    w = np.logspace(-2, 3, 4000)
    ga, gb = a.freq_response(w), b.freq_response(w)
    return float(np.max(np.abs(ga - gb) / np.sqrt((1 + np.abs(ga) ** 2) * (1 + np.abs(gb) ** 2))))


def test_nominal_plant_is_g0() -> None:
    tf = RopePlant.nominal().tf()
    assert tf["num"] == pytest.approx(list(G0_NUM), rel=1e-9)
    assert tf["den"] == pytest.approx(list(G0_DEN), rel=1e-9)
    assert RopePlant.nominal().gain == pytest.approx(339.4 / 64.89)


def test_exact_step_integration_matches_scipy_lsim() -> None:
    plant = sample_plant(np.random.default_rng(3))
    tf = plant.tf()
    t = np.arange(0, 3.0, 0.001)
    u = np.where(t < 1.0, 1.5, np.where(t < 2.0, -0.5, 2.0))
    _, y_ref, _ = signal.lsim(signal.TransferFunction(tf["num"], tf["den"]), u, t, interp=False)  # ZOH
    drive = RopeDrive(plant)
    y = [0.0]
    steps = np.diff(t)
    rng = np.random.default_rng(0)
    for k, h in enumerate(steps):
        drive.u_khz = float(u[k])
        # split each interval at random: exact for any step, so the result must not depend on the split
        a = float(rng.uniform(0, h))
        drive.advance(a)
        drive.advance(h - a)
        y.append(drive.linear_output_lb())
    assert np.max(np.abs(np.array(y) - y_ref)) < 1e-6 * max(1.0, np.max(np.abs(y_ref)))


def test_family_spread_is_the_papers() -> None:
    rng = np.random.default_rng(2024)
    g0 = RopePlant.nominal()
    maxima = []
    for _ in range(20):  # twenty "identification campaigns" of ten plants
        maxima.append(max(_chordal_sup(g0, sample_plant(rng)) for _ in range(10)))
    med = float(np.median(maxima))
    assert 0.5 * PAPER_MAX_GAP < med < 2.0 * PAPER_MAX_GAP  # the paper: 0.019427
    worst = max(_chordal_sup(g0, c) for c in corner_plants())
    assert PAPER_MAX_GAP < worst < 0.1  # the corners are the family's edge, still far inside b = 0.2579


def test_rope_only_pulls() -> None:
    drive = RopeDrive(RopePlant.nominal())
    drive.u_khz = -2.0
    drive.advance(2.0)
    assert drive.linear_output_lb() < -5.0
    assert drive.force_lb(disturbance_lb=3.0) == 0.0  # slack: the patient's motion does not load it
    drive.u_khz = 2.0
    drive.advance(5.0)
    assert drive.force_lb() == pytest.approx(2.0 * RopePlant.nominal().gain, rel=1e-3)
    assert drive.force_lb(disturbance_lb=-0.5) == pytest.approx(2.0 * RopePlant.nominal().gain - 0.5, rel=1e-3)
