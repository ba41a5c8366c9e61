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
    w = np.asarray(w) / 0.5  # type: ignore[assignment]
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


def _fingerprint(seed: int, kind: str) -> str:
    """A hash of 9 s at 1 kHz of the station with the gait detector and the decision law in the loop (stand,
    shift the weight, walk, a stuck sensor, stop): every sample, and every 7 ms the truth, the law's terms and
    the controller's."""
    import hashlib

    from backend.domain.control.sckafo_gait import GaitPhaseDetector, Thresholds
    from backend.domain.control.sckafo_knee import DecisionKneeLaw, ReferenceBounds
    from backend.domain.protocols.sckafo_walk import design_controllers

    st = SckafoStation(seed)
    st.start(0.0)
    det = GaitPhaseDetector()
    det.set_thresholds(Thresholds([p + 35.0 for leg in st.legs for p in leg.preload],
                                  [p + 60.0 for leg in st.legs for p in leg.preload]))
    law = DecisionKneeLaw(lambda: det.out, kind,  # type: ignore[arg-type]
                          design_controllers(3.58, 0.01, 100.0, 40.0, 0.68)[kind], ReferenceBounds(), v_max=2.5)
    st.inject_sensor_fault(8.0, "right", 2, "stuck")
    h = hashlib.sha256()
    for k in range(1, 9001):
        t = k * 1e-3
        samples = st.read(t, 1e-3)
        for s in samples:
            h.update(repr((s.stream, float(s.t_s), [(n, float(v)) for n, v in s.values.items()])).encode())
        det.update(t, samples)
        cue = 1.0 if 0.5 <= t < 2.5 else 2.0 if 2.5 <= t < 8.5 else 0.0
        out = law.step(t) if 3.0 <= t else None
        cmds = dict(out.commands) if out is not None else {"lock_right": 1.0, "lock_left": 1.0}
        st.write(t, 1e-3, {**cmds, "cue": cue})
        if k % 7 == 0:
            h.update(repr(sorted((n, float(v)) for n, v in st.truth_now().items())).encode())
            if out is not None:
                h.update(repr(sorted((n, float(v)) for n, v in out.terms.items())).encode())
                h.update(repr(sorted(law.legs[0].c.terms().items())).encode())
    h.update(repr(st.truth()).encode())
    return h.hexdigest()[:16]


def test_the_fast_simulation_is_bit_identical_to_the_plain_one() -> None:
    """Issue 19: the station's step (plain floats instead of 4-element numpy arrays, the walker's part by
    bisection and its knee curve without np.interp), the detector and the decision law (names built once, the
    stride median kept) were rewritten for speed with the same operations in the same order.  These
    fingerprints were computed with the code before that change (commit ce53830): a change of any bit of the
    simulation, the estimate or the law changes them."""
    assert [_fingerprint(1, "i_alpha_pd"), _fingerprint(2, "pi_lambda")] == ["756b3d4dafc79f94",
                                                                           "9e325dd40b071285"]


def test_the_walkers_plain_knee_curve_and_part_are_numpys_and_the_loops() -> None:
    """The walker's knee curve is np.interp's arithmetic, and its part by bisection the plain loop's, on random
    phases and at and beside every knot and bound."""
    from sim_devices.sckafo.walker import _KNEE_XS, _KNEE_YS, BOUNDS_PCT, _interp_knee, _part_sorted, part_of

    rng = np.random.default_rng(3)
    knots = np.array(_KNEE_XS[:-1])
    xs = np.concatenate([rng.random(20000), knots, np.nextafter(knots, 1.0), np.nextafter(knots[1:], 0.0)])
    assert all(_interp_knee(x) == float(np.interp(x, _KNEE_XS, _KNEE_YS)) for x in xs.tolist())
    bounds = (0.0, *sorted(b + float(rng.normal(0.0, 1.0)) for b in BOUNDS_PCT[1:-1]), 100.0)
    ps = np.concatenate([rng.uniform(-0.5, 1.5, 20000), np.array(bounds) / 100.0])
    assert all(_part_sorted(100.0 * (p % 1.0), bounds) == part_of(p, bounds) for p in ps.tolist())
