"""The SCKAFO controllers as they run at 1 kHz (``sckafo_knee.make_controller``) match their ideal fractional
frequency responses, I^alpha(PD) ``s^-alpha (Kp + Kd s)`` (eq. 7) and PI^lambda ``Kp + Ki s^-lambda`` (eq. 8),
within 1 dB and 2 deg from 1 to 1000 rad/s (issue 17, "done means").  The response is computed from the
runtime objects' own coefficients (biquads, trapezoidal integrator) and checked against what ``step`` does with
a sine; a band ending below Nyquist does not meet it (the reason for the analog band)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.control.fractional import FractionalIPDController, FractionalPIController
from backend.domain.control.sckafo_knee import SAMPLE_TIME_S, make_controller
from backend.domain.design.fractional import design_fopi, design_ipd

H = SAMPLE_TIME_S
W = np.logspace(0, 3, 121)
Z = np.exp(1j * W * H)
IPD = design_ipd(3.58, 0.01, 100.0, 40.0)
FOPI = design_fopi(3.58, 0.01, 100.0, 40.0, lam=0.68)
DESIGNS = {"i_alpha_pd": {"kp": IPD.kp, "kd": IPD.kd, "alpha": IPD.alpha},
           "pi_lambda": {"kp": FOPI.kp, "ki": FOPI.ki, "lam": FOPI.lam}}
IDEAL = {"i_alpha_pd": (1j * W) ** -IPD.alpha * (IPD.kp + IPD.kd * 1j * W),
         "pi_lambda": FOPI.kp + FOPI.ki * (1j * W) ** -FOPI.lam}


def response(c: FractionalIPDController | FractionalPIController, z: np.ndarray = Z) -> np.ndarray:
    f = c.derivative.filter  # type: ignore[union-attr]
    d = np.full_like(z, f.gain)
    for b0, b1, b2, a1, a2 in f.sections:
        d *= (b0 + b1 / z + b2 / z ** 2) / (1 + a1 / z + a2 / z ** 2)
    integ = H / 2 * (1 + 1 / z) / (1 - 1 / z)
    return c.c0 + c.c1 * d + c.c2 * integ * d


@pytest.mark.parametrize("kind", ["i_alpha_pd", "pi_lambda"])
def test_within_1_db_and_2_deg_from_1_to_1000_rad_s(kind: str) -> None:
    c = make_controller(kind, DESIGNS[kind], v_max=1e9)  # type: ignore[arg-type]
    r = response(c) / IDEAL[kind]  # type: ignore[arg-type]
    assert np.max(np.abs(20 * np.log10(np.abs(r)))) < 1.0
    assert np.max(np.abs(np.degrees(np.angle(r)))) < 2.0


def test_the_coefficients_are_what_step_runs() -> None:
    c = make_controller("i_alpha_pd", DESIGNS["i_alpha_pd"], v_max=1e9)
    w = 300.0
    n = np.arange(20000)
    e = np.sin(w * n * H)
    u = np.array([c.step(x, 0.0) for x in e])   # reference e, measurement 0: the controller's input is e
    tail = slice(10000, None)
    basis = np.column_stack([np.sin(w * n * H), np.cos(w * n * H)])[tail]
    (a, b), *_ = np.linalg.lstsq(basis, u[tail], rcond=None)
    got = complex(a, b)  # u = a sin + b cos = Im((a + j b) e^{j w t})
    want = response(c, np.array([np.exp(1j * w * H)]))[0]  # type: ignore[arg-type]
    assert abs(got) == pytest.approx(abs(want), rel=0.01)
    assert np.angle(got) == pytest.approx(np.angle(want), abs=0.01)


def test_a_band_ending_below_nyquist_does_not_meet_it() -> None:
    c = FractionalIPDController(IPD.kp, IPD.kd, IPD.alpha, H, band_rad_s=(0.1, 1500.0), order=5)
    r = response(c) / IDEAL["i_alpha_pd"]
    assert np.max(np.abs(np.degrees(np.angle(r)))) > 2.0
