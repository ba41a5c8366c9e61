"""The signed, gait-phase-resolved active-power estimate (docs/work_rate.md eq. WR.7; issue 15).

A scripted subject on the simulated Lokomat: effort 0 in the passive phase, 40 % of the maximum for two minutes,
0 again.  The estimate must read the true active power within the bounds the docs state, where the thesis's
estimate (eq. 4.32/4.41) reads far low; and its calibration must survive the session record.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.analysis.active_power import GaitLoop, fourier_basis
from backend.domain.analysis.passive_force_model import (
    PassiveCalibration,
    calibrate_passive_model,
    samples_to_arrays,
)
from sim_devices.lokomat.presets import make_lokomat_station

Session = tuple[PassiveCalibration, np.ndarray]


def _session(rate_hz: float, seed: int = 1) -> tuple[PassiveCalibration, np.ndarray]:
    st = make_lokomat_station("lokomat_s1", seed, sample_rate_hz=rate_hz,
                              scripted_effort=lambda t: 0.4 if 200.0 <= t < 320.0 else 0.0)
    st.start(0.0)
    st.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
    t, passive = 0.0, []
    while t < 190.0 - 1e-9:
        t += 0.2
        s = st.read(t, 0.2)
        if t > 10.0:
            passive += s
    cal = calibrate_passive_model(*samples_to_arrays(passive))
    assert cal.active is not None
    est, trk = cal.estimator(), cal.active.tracker()
    rows = []
    while t < 380.0 - 1e-9:
        t += 0.2
        for x in st.read(t, 0.2):
            r, a = est.update(x.t_s, x.values), trk.update(x.t_s, x.values)
            if r is not None and a is not None:
                rows.append((t, r.estimate_w, a.active_w, a.sd_w, st.truth_now()["active_work_rate_w"]))
    return cal, np.asarray(rows)


@pytest.fixture(scope="module")
def session_5hz() -> tuple[PassiveCalibration, np.ndarray]:
    return _session(5.0)


def test_active_estimate_reads_the_true_power_where_the_thesis_reads_low(session_5hz: Session) -> None:
    _, r = session_5hz
    act = (r[:, 0] > 230.0) & (r[:, 0] < 320.0)
    true_w = r[act, 4].mean()
    assert true_w == pytest.approx(14.0, rel=0.05)
    assert abs(r[act, 2].mean() - true_w) < 0.05 * true_w  # the bound of docs/work_rate.md
    assert r[act, 1].mean() < 0.7 * true_w  # the thesis's estimate: the rectification bias (eqs. 4.33-4.41)
    for lo, hi in ((190.0, 200.0), (345.0, 380.0)):  # passive walking before and after
        m = (r[:, 0] > lo) & (r[:, 0] < hi)
        assert abs(r[m, 2].mean() - r[m, 4].mean()) < 0.5


def test_active_estimate_states_its_uncertainty(session_5hz: Session) -> None:
    cal, r = session_5hz
    assert cal.active is not None
    sd = r[:, 3]
    assert np.all(np.isfinite(sd)) and 0.2 < sd[0] < 5.0
    # the stated sd covers the passive-phase scatter of the filtered estimate
    m = (r[:, 0] > 345.0) & (r[:, 0] < 380.0)
    assert np.std(r[m, 2]) < 2.0 * sd[0]
    assert 0.0 < cal.active.mean_ci_w(60.0) < cal.active.mean_ci_w(10.0)


def test_calibration_round_trips_through_the_record(session_5hz: Session) -> None:
    cal, _ = session_5hz
    back = PassiveCalibration.from_dict(cal.to_dict())
    assert back.active is not None and cal.active is not None
    assert np.allclose(back.active.forces, cal.active.forces)
    assert back.active.sd_w == pytest.approx(cal.active.sd_w)
    # a record stored before the active estimate existed still loads
    d = cal.to_dict()
    d.pop("active")
    assert PassiveCalibration.from_dict(d).active is None


def test_gait_loop_projection_recovers_the_phase() -> None:
    """The phase tracker's projection (Gauss-Newton on the learned loop) returns the phase a point was made at."""
    k = np.arange(1, 4)
    coef = np.zeros((7, 4))
    coef[1:4, 0] = 0.3 / k
    coef[4:7, 1] = 0.5 / k
    coef[1, 2], coef[4, 3] = -0.3, 0.5
    loop = GaitLoop(coef, 3, 0.5)
    for phi in (0.1, 0.37, 0.8):
        b, _ = fourier_basis(np.array([phi]), 3)
        pt = (b @ coef)[0]
        assert loop.project(pt, phi + 0.03) == pytest.approx(phi, abs=1e-6)
        assert loop.search(pt) % 1.0 == pytest.approx(phi, abs=1e-6)
    assert math.isclose(fourier_basis(np.array([0.0]), 2)[0][0, 0], 1.0)


def test_display_frame_carries_the_sd_of_the_estimate() -> None:
    from backend.domain.protocols.work_rate_feedback import display_frame

    assert display_frame(12.0, 11.6, 30.0, estimate_sd_w=1.764)["estimate_sd"] == 1.76
    assert display_frame(12.0, 11.6, 30.0)["estimate_sd"] is None
    assert display_frame(12.0, None, 30.0, estimate_sd_w=1.7)["estimate_sd"] is None
