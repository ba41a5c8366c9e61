"""The simulated SCKAFO station: the 5-state Table 3 model it integrates reduces to eq. 4, the walker follows
Table 1/2, the lock holds the knee, faults read as stated."""

from __future__ import annotations

import numpy as np
import pytest

from backend.domain.design.sckafo_model import EQ4_PUBLISHED
from sim_devices.sckafo.station import SckafoStation, discretise
from sim_devices.sckafo.walker import TABLE1


def test_the_station_model_fits_the_reduced_plant() -> None:
    # a 0.5 V step on the free link (no leg torque) through the station's own discretisation; a least-squares
    # fit of G / (s (T s + 1)) to the knee velocity gives the paper's eq. 4: G = 3.58 rad/(V s) and T = 9.6 ms
    # (the slow pole alone is 8.76 ms; the fit lumps the electrical pole's lag into T, hence the paper's 0.01 s)
    ad, bd = discretise()
    x = np.zeros(5)
    w = []
    for _ in range(200):
        x = ad @ x + bd[:, 0] * 0.5
        w.append(x[3])
    w = np.asarray(w) / 0.5
    t = np.arange(1, 201) * 1e-3
    from scipy.optimize import curve_fit
    (g, tau), _ = curve_fit(lambda tt, g, tau: g * (1 - np.exp(-tt / tau)), t, w, p0=(3.0, 0.01))
    assert g == pytest.approx(EQ4_PUBLISHED[0], abs=0.01)
    assert tau == pytest.approx(EQ4_PUBLISHED[1], rel=0.06)


def test_walker_patterns_follow_table1_and_the_lock_holds() -> None:
    st = SckafoStation(2)
    st.start(0.0)
    st.write(0.001, 0.001, {"cue": 2.0, "lock_right": 1.0, "lock_left": 1.0})
    seen: set[int] = set()
    ok = n = 0
    for k in range(2, 8000):
        t = k * 1e-3
        rows = st.read(t, 1e-3)
        tr = st.truth_now()
        part = int(tr["part"])
        if part:
            seen.add(part)
            n += 1
            r, lf = TABLE1[part]
            ok += (int(tr["pattern_right"]) == int("".join(map(str, r)), 2)
                   and int(tr["pattern_left"]) == int("".join(map(str, lf)), 2))
        joints = [s for s in rows if s.stream == "joints"]
        if joints:
            assert joints[-1].values["knee_right_deg"] == pytest.approx(5.0, abs=0.1)  # locked all along
    assert seen == set(range(1, 9))
    assert ok / n > 0.95   # the rest: each sensor's own transition time
    assert st.truth()["locked_swing_s"] > 1.0  # kept locked in swing: the truth counts it


def test_dead_sensor_reads_zero() -> None:
    st = SckafoStation(3)
    st.start(0.0)
    st.inject_sensor_fault(0.5, "right", 1, "dead")
    rows = [s for k in range(1, 1000) for s in st.read(k * 1e-3, 1e-3) if s.stream == "feet"]
    assert rows[10].values["ps1_right_n"] > 30.0 and rows[-1].values["ps1_right_n"] == 0.0
