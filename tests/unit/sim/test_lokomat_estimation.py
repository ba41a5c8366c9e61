"""Work-rate estimation on the simulated Lokomat against the simulator's truth (thesis 4.3-4.4).

Stated accuracy (measured on ``lokomat_s1``, seeds 1-2, 180 s passive calibration, 2 km/h; see
docs/work_rate.md): with the thesis's scheme at 5 Hz the estimate reads about 0 W (+-0.5 W) for a passive
subject and about half the true work rate for an active one (the rectification bias of eqs. 4.32/4.41);
our rectification-corrected estimate reads +2-3 W for a passive subject, 80-85 % of the truth at 5 Hz
and within a few percent of it at 100 Hz.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.domain.analysis.passive_force_model import (
    PassiveCalibration,
    calibrate_passive_model,
    cross_validation_table,
    samples_to_arrays,
    validation_half,
)
from sim_devices.lokomat.presets import SUBJECTS, make_lokomat_station, subject_params
from sim_devices.lokomat.station import LokomatStation

TABLE_4_3_LEFT_UPPER = {  # thesis Table 4.3, max fit per structure, upper actuator of the left leg
    "lokomat_s1": {"fourier": (70.3, 87.3), "interp_equal_count": (80.4, 87.7), "polynomial": (70.6, 87.8)},
    "lokomat_s2": {"fourier": (77.8, 86.2), "interp_equal_count": (82.2, 88.9), "polynomial": (78.3, 85.6)},
    "lokomat_s3": {"fourier": (66.4, 76.1), "interp_equal_count": (52.8, 86.8), "polynomial": (67.9, 81.4)},
}


def passive_session(
    pid: str, seed: int, duration_s: float = 240.0, rate_hz: float = 5.0
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    st = make_lokomat_station(pid, seed, sample_rate_hz=rate_hz)
    st.start(0.0)
    st.write(0.0, 0.5, {"gait_speed_m_s": 0.5})
    out, t = [], 0.0
    while t < duration_s + 15.0 - 1e-9:
        t += 0.5
        s = st.read(t, 0.5)
        if t > 15.0:
            out += s
    return samples_to_arrays(out)


def test_passive_fits_in_the_range_of_table_4_3() -> None:
    means = {}
    for pid in SUBJECTS:
        cal = calibrate_passive_model(*passive_session(pid, 1))
        row = cal.table["left_hip_force_n"]
        fits = {k: f for k, (_, f) in row.items()}
        # every structure's best fit lies within the thesis's overall range (52.8-88.9 %), +-1.5 points
        assert all(51.3 < f < 90.4 for f in fits.values()), (pid, fits)
        # as in Table 4.3 for S1 and S2, interpolation method II beats the additive Fourier series
        assert fits["interp_equal_count"] > fits["fourier"]
        # and the Fourier column lies in the table's span over all subjects (66.4-87.3 %)
        assert 66.4 - 3.0 < fits["fourier"] < 87.3
        means[pid] = cal.fit_pct
    # S3 (more spasticity, thesis 4.5) is fitted worse
    assert means["lokomat_s3"] < min(means["lokomat_s1"], means["lokomat_s2"]) - 3.0


def test_a_model_from_another_strap_fitting_fits_worse_table_4_2() -> None:
    models, data = {}, {}
    for seed in (1, 2, 3):
        t, v = passive_session("lokomat_s1", seed, duration_s=180.0)
        models[seed] = calibrate_passive_model(t, v).model
        data[seed] = validation_half(t, v)[1]
    tab = cross_validation_table(models, data, "left_knee_force_n")  # Table 4.2: lower left drive
    diag = [tab[s][s] for s in models]
    off = [tab[d][m] for d in models for m in models if d != m]
    assert all(52.0 < f < 88.0 for f in diag)  # Table 4.2 diagonal spans 52.6-87.1
    assert np.mean(off) < np.mean(diag) - 8.0
    assert max(off) < max(diag)


def run_scripted(
    pid: str, seed: int, effort: float, rate_hz: float, t_pass: float = 180.0, t_act: float = 150.0
) -> tuple[PassiveCalibration, np.ndarray, np.ndarray, np.ndarray]:
    """Passive calibration, then a subject holding a known effort; mean estimate vs mean truth."""
    sp = dataclasses.replace(subject_params(pid), spasm_rate_per_min=0.0)
    t_on = 10.0 + t_pass
    st = LokomatStation(sp, seed, sample_rate_hz=rate_hz, scripted_effort=lambda t: effort if t > t_on else 0.0)
    st.start(0.0)
    st.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
    t, passive = 0.0, []
    while t < t_on - 1e-9:
        t += 0.2
        s = st.read(t, 0.2)
        if t > 10.0:
            passive += s
    cal = calibrate_passive_model(*samples_to_arrays(passive))
    est = cal.estimator()
    for s in passive[-3:]:
        est.update(s.t_s, s.values)
    e, c, tr = [], [], []
    while t < t_on + t_act - 1e-9:
        t += 0.2
        for s in st.read(t, 0.2):
            r = est.update(s.t_s, s.values)
        if t > t_on + 30.0 and r is not None:
            e.append(r.estimate_w)
            c.append(r.corrected_w)
            tr.append(st.truth()["active_work_rate_w"])
    return cal, np.array(e), np.array(c), np.array(tr)


def test_estimate_of_a_passive_subject_is_near_zero() -> None:
    cal, e, c, tr = run_scripted("lokomat_s1", 1, 0.0, 5.0)
    assert np.all(tr == 0.0)
    assert abs(e.mean()) < 1.0  # offset removal (eq. 4.41) brings the passive reading to ~0
    assert np.sqrt(np.mean(e**2)) < 2.5
    assert 0.0 < c.mean() < 4.5  # the corrected estimate keeps a small positive passive bias
    assert 3.0 < cal.offset_w < 9.0


def test_estimate_of_a_known_active_subject_at_5_hz() -> None:
    cal, e, c, tr = run_scripted("lokomat_s1", 1, 0.4, 5.0)
    truth = tr.mean()
    assert truth == pytest.approx(0.4 * subject_params("lokomat_s1").max_work_rate_w, rel=0.03)
    # thesis scheme: reads low by about the passive offset (noise rectification, eqs. 4.32, 4.41)
    assert 0.35 * truth < e.mean() < 0.7 * truth
    assert truth - e.mean() == pytest.approx(cal.offset_w, rel=0.5)
    # corrected estimate: 70-95 % of the truth at 5 Hz (the rest is lost to 5 Hz sampling)
    assert 0.7 * truth < c.mean() < 0.95 * truth
    assert np.sqrt(np.mean((c - tr) ** 2)) < 0.35 * truth


@pytest.mark.slow
def test_corrected_estimate_of_a_known_active_subject_at_100_hz() -> None:
    cal, e, c, tr = run_scripted("lokomat_s1", 2, 0.8, 100.0, t_pass=150.0, t_act=120.0)
    truth = tr.mean()
    assert c.mean() == pytest.approx(truth, rel=0.1)
    assert np.sqrt(np.mean((c - tr) ** 2)) < 0.12 * truth
    assert e.mean() < truth - 0.5 * cal.offset_w
