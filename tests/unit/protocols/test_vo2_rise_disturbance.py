"""The rise time of ``vo2_control`` with the measured disturbance taken out (issue 15, S_B/S_D).

A synthetic closed loop, made here and not with the simulator: the RST law of the protocol (``Vo2RstLaw``) on a
known first-order plant at the 20 s samples, the square-wave reference, the VO2 windows averaged from breaths
(``BreathAverager``, thesis Fig. 5.2), and hyperventilation episodes added to the breaths' VO2 at the output.
In an episode VCO2 rises ``ratio`` times as much as VO2 and VE by 90 %, as a hyperventilating subject's does.
The episodes start 20-50 s after each reference step and are larger than the step, so they cross the 90 %
level before the kinetics do.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from backend.domain.analysis.vo2_averaging import BreathAverager
from backend.domain.protocols.vo2_control import Vo2RstLaw, design_for
from backend.domain.control.rst import RSTController
from backend.domain.protocols.vo2_control_results import corrected_rows, episode_vo2, loop_disturbance_effect, \
    output_sensitivity, window_means
from backend.domain.protocols.vo2_params import Vo2ControlParams
from backend.domain.protocols.vo2_results import rise_times

TS = 20.0
K, TAU = 5.0, 100.0  # ml/min per W, s
RER, RATIO = 0.85, 2.2  # metabolic RER; an episode's excess VCO2 per excess VO2
TAU_C = 20.0  # s, the lag of the metabolic VCO2 behind VO2 (the CO2 stores)
Y0, M_W = 800.0, 100.0  # passive VO2, maximal work rate


def _episodes(t: np.ndarray, starts: list[float]) -> np.ndarray:
    """Trapezoids of 260 ml/min over 60 s (8 s ramps) starting at ``starts``."""
    x = np.zeros_like(t)
    for s in starts:
        dt = t - s
        x += 260.0 * np.clip(np.minimum(dt, 60.0 - dt) / 8.0, 0.0, 1.0)
    return x


def _loop(episodes: bool, noise: bool) -> tuple[list[dict], dict[str, Any]]:
    """The armed (120 s) and active (1600 s, square period 800 s) windows of the synthetic loop, and the
    breaths (``t``, ``vo2``, ``vco2``, ``ve``) from 240 s before arming."""
    p = Vo2ControlParams()
    a = math.exp(-TS / TAU)
    design = design_for({"A": [1.0, -a], "B": [K * (1.0 - a)], "k": 1}, p)
    levels = (Y0 + K * p.reference_low_fraction * M_W, Y0 + K * p.reference_high_fraction * M_W)
    law = Vo2RstLaw(design, p, 1000.0, Y0, levels)
    rng = np.random.default_rng(3)
    t_arm = 600.0
    t_b = t_arm - 240.0 + np.cumsum(rng.gamma(25.0, 3.0 / 25.0, size=800))
    steps = [t_arm + p.armed_s + j * 0.5 * p.square_period_s for j in range(4)]
    x = _episodes(t_b, [s + 20.0 + 10.0 * j for j, s in enumerate(steps)]) if episodes else np.zeros_like(t_b)
    n_v = 10.0 * rng.normal(size=t_b.size) if noise else np.zeros_like(t_b)
    n_c = 10.0 * rng.normal(size=t_b.size) if noise else np.zeros_like(t_b)
    avg = BreathAverager(TS, t_arm)
    y_met, u, rows = Y0, 0.0, []
    vo2, vco2 = np.zeros_like(t_b), np.zeros_like(t_b)
    before = t_b < t_arm
    vo2[before] = Y0 + x[before] + n_v[before]
    vco2[before] = RER * Y0 + RATIO * x[before] + n_c[before]
    lag_c = np.exp(-np.diff(t_b, prepend=t_b[0]) / TAU_C)
    c_met = Y0  # the CO2 stores' lag of the metabolic VCO2 (tau_c): steady before arming
    n_win = int((p.armed_s + p.active_s) / TS)
    for k in range(1, n_win + 1):
        y_met = a * y_met + (1.0 - a) * (Y0 + K * u)  # y(k) from u(k-1): the model's one sample of delay
        t_end = t_arm + k * TS
        inw = (t_b >= t_end - TS) & (t_b < t_end)
        vo2[inw] = y_met + x[inw] + n_v[inw]
        for i in np.flatnonzero(inw):
            c_met = lag_c[i] * c_met + (1.0 - lag_c[i]) * y_met
            vco2[i] = RER * c_met + RATIO * x[i] + n_c[i]
        for ti, vi in zip(t_b[inw], vo2[inw]):
            avg.add_breath(float(ti), float(vi))
        (w,) = avg.update(t_end)
        phase = "armed" if t_end <= t_arm + p.armed_s + 1e-9 else "active"
        if phase == "active" and law.active_t0 is None:
            law.active_t0 = t_end - TS
        out = law.window(t_end, w.value)
        u = out["target_w"]
        rows.append({"phase": phase, "t_s": t_end, "vo2_ml_min": w.value, **out})
    used = t_b < t_arm + n_win * TS
    ve = 0.03 * vco2 * (1.0 + 0.9 * (x > 0))
    return rows, {"t": t_b[used], "vo2": vo2[used], "vco2": vco2[used], "ve": ve[used], "design": design}


def _corrected(rows: list[dict], br: dict, limits: tuple[float, float] | None) -> float | None:
    md = {"used": True, "gain_ml_min_per_ml_min": [1.0 / (RATIO - RER)], "tau_z_s": 2.0, "tau_co2_lag_s": TAU_C}
    theta = {"K": K, "tau2": TAU, "Td": 0.0, "f": 0.0, "tau1": 1.0}
    loop = [r for r in rows if r["target_w"] is not None]
    t, d, rer = episode_vo2(br["t"], br["vo2"], br["vco2"], br["ve"], md, theta,
                            np.array([r["t_s"] for r in loop]), np.array([r["target_w"] for r in loop]))
    assert abs(rer - RER) < 0.01
    d_w = window_means(t, d, [r["t_s"] for r in rows], TS)
    return rise_times(corrected_rows(rows, d_w, br["design"], limits), TS, 200.0)["measured"]


def test_corrected_rise_time_matches_the_loop_without_episodes() -> None:
    clean_rows, _ = _loop(episodes=False, noise=False)
    clean = rise_times(clean_rows, TS, 200.0)["measured"]
    assert clean is not None and abs(clean / 200.0 - 1.0) < 0.15  # the synthetic loop meets its design
    rows, br = _loop(episodes=True, noise=False)
    raw = rise_times(rows, TS, 200.0)["measured"]
    corrected = _corrected(rows, br, (0.0, 1000.0))  # the law's limits: the episodes drive it to 0 W
    assert raw is not None and abs(raw / clean - 1.0) > 0.5, (raw, clean)
    assert corrected is not None and abs(corrected / clean - 1.0) < 0.15, (corrected, raw, clean)
    # with breath noise the rise time moves by itself (4 steps only): compared with the same loop and noise
    # without episodes
    rows_n, br_n = _loop(episodes=True, noise=True)
    quiet = rise_times(_loop(episodes=False, noise=True)[0], TS, 200.0)["measured"]
    raw_n = rise_times(rows_n, TS, 200.0)["measured"]
    corrected_n = _corrected(rows_n, br_n, (0.0, 1000.0))
    assert quiet is not None and raw_n is not None and corrected_n is not None
    assert abs(raw_n / quiet - 1.0) > 0.5 and abs(corrected_n / quiet - 1.0) < 0.15, (corrected_n, raw_n, quiet)


def test_output_sensitivity_is_the_loop_response_to_an_output_disturbance() -> None:
    """``S_yp`` and the nominal-loop simulation without limits against a run of the controller on the plant,
    a constant reference and a disturbance pulse at the output: the same output change, and zero in steady state
    (integral action).  With a 0 W limit the loop's reaction to a positive pulse is smaller than ``S_yp``'s."""
    p = Vo2ControlParams()
    a = math.exp(-TS / TAU)
    design = design_for({"A": [1.0, -a], "B": [K * (1.0 - a)], "k": 1}, p)
    ctrl = RSTController.from_design(design)
    ctrl.enable(0.0)
    dist = np.r_[np.zeros(3), 100.0 * np.ones(4), np.zeros(40)]
    y_p, u, ys = 0.0, 0.0, []
    for dk in dist:
        y_p = a * y_p + (1.0 - a) * K * u
        ys.append(y_p + dk)
        u = ctrl.step(0.0, ys[-1])
    s = output_sensitivity(design, dist)
    assert np.allclose(s, ys, atol=1e-6)
    assert abs(s[-1]) < 1.0
    rows = [{"reference_ml_min": 0.0, "vo2_ml_min": 0.0}] * dist.size
    free = loop_disturbance_effect(design, rows, dist.tolist(), (-math.inf, math.inf))
    assert np.allclose(free, ys, atol=1e-6)
    held = loop_disturbance_effect(design, rows, dist.tolist(), (0.0, math.inf))
    assert held.min() > s.min() + 10.0  # the undershoot after the pulse: u cannot go below 0 W
