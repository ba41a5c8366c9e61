"""Runtime RST (thesis 2.3.7-2.3.10): matches an lfilter simulation, anti-windup, bumpless, pre-filter."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
from scipy.signal import lfilter

from backend.domain.control.base import Controller
from backend.domain.control.rst import RSTController
from backend.domain.design import polynomials as qp
from backend.domain.design.rst_design import design_rst

CAD = dict(A=[1.0, -0.7456], B=[213.4], delay=2, Am=[1.0, -1.4526, 0.5276], Ao=[1.0, -0.5559, 0.0775],
           sample_time_s=0.2)
VO2 = dict(A=[1.0, -0.8602], B=[0.01127], delay=1, Am=[1.0, -1.5283, 0.5933], Ao=[1.0, -0.6160, 0.1239],
           sample_time_s=20.0)


class ArxPlant:
    """A y = q^-k B u + d, plain Python (the test's own plant)."""

    def __init__(self, A: Sequence[float], B: Sequence[float], k: int) -> None:
        self.A, self.B, self.k = list(A), list(B), k
        self.y = [0.0] * len(A)
        self.u = [0.0] * (k + len(B))

    def output(self) -> float:
        return self.y[0]

    def advance(self, u: float, d: float = 0.0) -> None:
        self.u = [u] + self.u[:-1]
        new = d + sum(b * self.u[self.k - 1 + i] for i, b in enumerate(self.B)) \
            - sum(a * self.y[i] for i, a in enumerate(self.A[1:]))
        self.y = [new] + self.y[:-1]


def _run(
    ctrl: Controller, plant: ArxPlant, r: Sequence[float], d: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    ys, us = [], []
    for t in range(len(r)):
        y = plant.output()
        u = ctrl.step(r[t], y)
        ys.append(y)
        us.append(u)
        plant.advance(u, 0.0 if d is None else d[t])
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("case", [CAD, VO2])
@pytest.mark.parametrize("anti_windup", [True, False])
def test_runtime_matches_lfilter_closed_loop(case: dict, anti_windup: bool) -> None:
    des = design_rst(**case)
    ctrl = RSTController.from_design(des, anti_windup=anti_windup)
    plant = ArxPlant(des.A, des.B, des.delay)
    rng = np.random.default_rng(1)
    r = np.repeat(rng.uniform(-1, 1, 20), 10)
    d = 0.01 * rng.standard_normal(r.size)
    y, u = _run(ctrl, plant, r, d)
    # y = q^-k B T / (A R + q^-k B S) r + R / (A R + q^-k B S) d  (thesis eq. 2.18); the plant's output at
    # time t is read before u(t) is applied, and d enters the plant equation -> y(t) includes d(t-1)
    bk = qp.delay(des.B, des.delay)
    char = qp.padd(qp.pmul(des.A, des.R), qp.pmul(bk, des.S))
    y_ref = lfilter(qp.pmul(bk, des.T), char, r) + lfilter(qp.delay(des.R, 1), char, d)
    np.testing.assert_allclose(y, y_ref, atol=1e-9 * max(1.0, np.max(np.abs(y_ref))))
    u_ref = lfilter(qp.pmul(des.A, des.T), char, r) - lfilter(qp.delay(qp.pmul(des.S), 1), char, d)
    np.testing.assert_allclose(u, u_ref, atol=1e-9 * max(1.0, np.max(np.abs(u_ref))))


def test_anti_windup_no_windup_after_long_saturation() -> None:
    """VO2 loop, work-rate command limited to [0, 50] W, reference unreachable for 300 samples."""
    des = design_rst(**VO2)
    r = np.r_[np.full(300, 5.0), np.full(100, 0.2)]   # 5 l/min deviation is unreachable with 50 W (gain 0.08)
    results = {}
    for aw in (True, False):
        ctrl = RSTController.from_design(des, output_low=0.0, output_high=50.0, anti_windup=aw)
        plant = ArxPlant(des.A, des.B, des.delay)
        vs = []
        ys, us = [], []
        for t in range(r.size):
            y = plant.output()
            u = ctrl.step(r[t], y)
            vs.append(ctrl.terms()["v"])
            ys.append(y)
            us.append(u)
            plant.advance(u)
        results[aw] = (np.array(vs), np.array(us), np.array(ys))
    v_aw, u_aw, y_aw = results[True]
    v_nv, u_nv, _ = results[False]
    assert np.all(u_aw[50:300] == 50.0)
    # with anti-windup v settles while saturated; the naive v grows without bound (integrator)
    assert abs(v_aw[299] - v_aw[200]) < 1e-6 * abs(v_aw[299]) + 1e-6
    assert v_nv[299] - v_nv[200] > 300.0 and v_nv[299] > 20 * 50.0   # linear growth, far past the limit
    # recovery after the reference becomes reachable: AW leaves saturation within a few samples
    leave_aw = int(np.argmax(u_aw[300:] < 50.0))
    leave_nv = int(np.argmax(u_nv[300:] < 50.0)) if np.any(u_nv[300:] < 50.0) else 100
    assert leave_aw <= 3
    assert leave_nv > 50
    assert abs(y_aw[-1] - 0.2) < 0.02


def test_bumpless_enable_and_disable_hold() -> None:
    des = design_rst(**CAD)
    ctrl = RSTController.from_design(des, output_low=0.0, output_high=5.0)
    ctrl.disable(2.5)
    assert ctrl.step(10.0, 3.0) == 2.5 and not ctrl.enabled
    ctrl.enable(1.7)
    assert ctrl.step(3.0, 3.0) == pytest.approx(1.7, abs=1e-12)     # r = y: exactly u0
    u2 = ctrl.step(3.0, 3.0)
    assert u2 == pytest.approx(1.7, abs=1e-12)                       # and it stays there
    ctrl.enable(1.0)
    u = ctrl.step(4.0, 3.0)
    assert u == pytest.approx(1.0 + des.T[0] * 1.0, abs=1e-12)       # only the T0 (r - y) kick


def test_prefilter_sets_reference_response() -> None:
    """With F = lambda_f Am/Af the r -> y response is q^-k B- lambda_f Am(1)/(B-(1) Af) (eq. 2.46)."""
    af = [1.0, -0.95]
    des = design_rst(**VO2, Af=af)
    ctrl = RSTController.from_design(des, use_prefilter=True)
    plant = ArxPlant(des.A, des.B, des.delay)
    r = np.ones(200)
    y, _ = _run(ctrl, plant, r)
    gain = qp.value_at_one(af) * qp.value_at_one(des.Am) / (qp.value_at_one(des.B_minus) * qp.value_at_one(des.Am))
    expected = lfilter(qp.delay(np.asarray(des.B_minus) * gain, des.delay), af, r)
    np.testing.assert_allclose(y, expected, atol=1e-9)


def test_reset_returns_to_zero_state() -> None:
    des = design_rst(**VO2)
    ctrl = RSTController.from_design(des)
    first = [ctrl.step(1.0, 0.1 * i) for i in range(10)]
    ctrl.reset()
    again = [ctrl.step(1.0, 0.1 * i) for i in range(10)]
    assert first == again


def test_invalid_construction() -> None:
    with pytest.raises(ValueError):
        RSTController([2.0, -1.0], [1.0], [1.0], 1.0, Ao=[1.0])
    with pytest.raises(ValueError):
        RSTController([1.0, -1.0], [1.0], [1.0], 1.0)            # anti-windup needs Ao
    with pytest.raises(ValueError):
        RSTController([1.0, -1.0], [1.0], [1.0], 1.0, Ao=[1.0], output_low=1.0, output_high=0.0)
