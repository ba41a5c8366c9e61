"""A thesis-like identification visit on the virtual subjects (thesis 5.3.4, 5.3.6, Table 5.2).

The experiment: rest 300 s, passive walking 300 s, then a PRBS reference work rate between 25 % and 50 % of
the subject's maximum with holds of 40-200 s (the longest near the expected rise time, 5.3.4) for 2000 s; VO2
averaged over 20 s (Fig. 5.2); the first 200 s of the PRBS dropped (the walk from 0 W to the PRBS levels);
operating point = means (eqs. 2.1-2.2); arx111 by least squares (eq. 2.14) on the first half, fit (eq. 2.15)
of its simulated output on the second half.  The ARX fit here is our own few lines, independent of the
toolbox.

Sample convention: ``u(k)`` is the reference over ``[20k, 20k + 20)``, ``y(k)`` the 20 s average over
``[20(k-1), 20k)`` (the ZOH output at ``20k``), so arx111's one sample of delay is the averaging.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.analysis.vo2_averaging import average_breaths
from sim_devices.vo2 import subjects as subjects_mod
from sim_devices.vo2.presets import make_vo2_station

REST_S, PASSIVE_S, ACTIVE_S, T_S = 300.0, 300.0, 2000.0, 20.0


def prbs_levels(seed: int, n: int) -> np.ndarray:
    """Two-level sequence with holds of 2..10 samples (40..200 s)."""
    rng = np.random.default_rng([seed, 77])
    out: list[int] = []
    level = int(rng.integers(2))
    while len(out) < n:
        out += [level] * int(rng.integers(2, 11))
        level = 1 - level
    return np.array(out[:n])


def identification_visit(subject_id: str, seed: int, dt: float = 0.5) -> tuple[np.ndarray, np.ndarray, dict]:
    st = make_vo2_station(subject_id, seed, {}, use_lokomat=False)
    max_w = st.truth()["gas_analyser"]["max_work_rate_w"]
    n = int(ACTIVE_S / T_S)
    u = np.where(prbs_levels(seed, n) == 1, 0.5 * max_w, 0.25 * max_w)
    t0 = REST_S + PASSIVE_S
    st.start(0.0)
    breaths: list[tuple[float, float]] = []
    shown = None
    for i in range(1, int((t0 + ACTIVE_S) / dt) + 1):
        t = i * dt
        st.set_walking(t > REST_S)
        k = int((t - t0) // T_S)
        target = float(u[min(k, n - 1)]) if t >= t0 else None
        if target != shown:
            st.show_target(target, True)
            shown = target
        for s in st.read(t, dt):
            if s.stream == "breath":
                breaths.append((s.t_s, s.values["vo2_ml_min"]))
        st.write(t, dt, {})
    tb, vb = np.array(breaths).T
    _, windows, _ = average_breaths(tb, vb, period_s=T_S, t0_s=t0, t_end_s=t0 + ACTIVE_S)
    # y(k) = windows[k - 1]; keep k = 10 .. n - 1 with u(k) aligned
    y = windows[9 : n - 1]
    uu = u[10:n]
    return uu, y, st.truth()


def arx111_fit(u: np.ndarray, y: np.ndarray, split: float = 0.5) -> tuple[float, float, float]:
    """(a1, b0, validation fit %) of y(k) = -a1 y(k-1) + b0 u(k-1), thesis eqs. 2.7-2.15."""
    ud, yd = u - u.mean(), y - y.mean()
    ne = round(split * yd.size)
    phi = np.column_stack([-yd[: ne - 1], ud[: ne - 1]])
    a1, b0 = np.linalg.lstsq(phi, yd[1:ne], rcond=None)[0]
    ys = np.empty(yd.size - ne)
    prev = yd[ne - 1]
    for i, k in enumerate(range(ne, yd.size)):
        prev = -a1 * prev + b0 * ud[k - 1]
        ys[i] = prev
    yv = yd[ne:]
    fit = 100.0 * (1.0 - np.linalg.norm(yv - ys) / np.linalg.norm(yv - yv.mean()))
    return float(a1), float(b0), float(fit)


def test_hyperventilation_worsens_the_arx_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    seeds = range(4)
    with_hyper = [arx111_fit(*identification_visit("vo2_sb", s)[:2])[2] for s in seeds]
    calm_sb = subjects_mod.SUBJECTS["vo2_sb"]
    from dataclasses import replace

    calm = replace(calm_sb, breathing=replace(calm_sb.breathing, hyperventilation_rate_per_min=0.0))
    monkeypatch.setitem(subjects_mod.SUBJECTS, "vo2_sb", calm)
    without = [arx111_fit(*identification_visit("vo2_sb", s)[:2])[2] for s in seeds]
    # same seeds, same subject, only the episodes removed
    assert np.median(without) > 25.0
    assert np.median(with_hyper) < 12.0
    assert np.median(without) - np.median(with_hyper) > 20.0


@pytest.mark.slow
def test_arx111_fits_near_table_5_2_and_s_a_model_near_eq_5_2() -> None:
    """Median over 8 seeded visits.  Table 5.2 arx111: S_A 42.5, S_C 16.5, S_E 35.1; S_B, S_D 'mostly
    negative'.
    """
    med = {}
    models = []
    for sid in ("vo2_sa", "vo2_sb", "vo2_sc", "vo2_sd", "vo2_se"):
        res = [arx111_fit(*identification_visit(sid, s)[:2]) for s in range(8)]
        med[sid] = float(np.median([r[2] for r in res]))
        if sid == "vo2_sa":
            models = res
    assert med["vo2_sa"] == pytest.approx(42.5, abs=10.0)
    assert med["vo2_sc"] == pytest.approx(16.5, abs=10.0)
    assert med["vo2_se"] == pytest.approx(35.1, abs=10.0)
    assert med["vo2_sc"] < med["vo2_se"] < med["vo2_sa"] + 5.0
    assert med["vo2_sb"] < 8.0 and med["vo2_sd"] < 8.0
    # S_A's identified arx111 is near eq. 5.2 (a1 = -0.8602, b0 = 0.01127 ml/kg/min/W x 72 kg = 0.811
    # ml/min/W)
    a1 = float(np.median([m[0] for m in models]))
    b0 = float(np.median([m[1] for m in models]))
    assert -a1 == pytest.approx(0.8602, abs=0.06)
    assert b0 == pytest.approx(0.811, rel=0.25)
