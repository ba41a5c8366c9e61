"""Benchmark: Lokomat work-rate estimation cost and a whole simulated SET (thesis ch. 4).

Prints
* the runtime estimator's cost per orthosis sample (us), for each passive-model structure;
* the passive calibration's cost (all candidate structures and orders) for a 4-minute passive phase at
  5 Hz and at 100 Hz;
* a whole SET in fast simulated time -- rest 2 min, passive 4 min (calibration), active 10 min at a step to
  40 % of the maximal work rate with the estimate shown, final passive 4 min with it hidden (thesis 4.3.11,
  4.5) -- driven at 5 Hz as station.read -> estimator -> station.write: wall time, and the estimate vs
  the simulator's true active work rate.

Run: ``.venv/bin/python bench/bench_work_rate.py [--preset lokomat_s1] [--seed 1] [--rate 5]``
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from backend.domain.analysis.passive_force_model import calibrate_passive_model, samples_to_arrays
from backend.domain.analysis.work_rate import WorkRateEstimator
from backend.domain.design.static_maps import MAP_KINDS, Candidate, evaluate_candidates
from backend.domain.devices.base import Sample
from sim_devices.lokomat.presets import SUBJECTS, make_lokomat_station


def passive_samples(preset: str, seed: int, rate_hz: float, duration_s: float = 240.0) -> list:
    st = make_lokomat_station(preset, seed, sample_rate_hz=rate_hz)
    st.start(0.0)
    st.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
    out, t = [], 0.0
    while t < duration_s + 10.0 - 1e-9:
        t += 0.2
        s = st.read(t, 0.2)
        if t > 10.0:
            out += s
    return out


def bench_estimator(preset: str, seed: int) -> None:
    samples = passive_samples(preset, seed, 5.0)
    t, v = samples_to_arrays(samples)
    cal = calibrate_passive_model(t, v)
    print(f"passive model chosen: {cal.summary()}  offset {cal.offset_w:.2f} W")
    for kind in MAP_KINDS:
        order = cal.table["left_hip_force_n"][kind][0]
        maps = {}
        for c in cal.model.maps:
            side = c.split("_")[0]
            (res,) = evaluate_candidates(v[f"{side}_hip_angle_rad"], v[f"{side}_knee_angle_rad"], v[c],
                                         [Candidate(kind, order)])
            maps[c] = res.model
        est = WorkRateEstimator(maps, cal.offset_w, segment_noise_w=cal.segment_mean_abs_w)
        rows = [(s.t_s, dict(s.values)) for s in samples]
        n = 0
        t0 = time.perf_counter()
        for _ in range(5):
            est.reset()
            for ts, vals in rows:
                est.update(ts, vals)
                n += 1
        us = (time.perf_counter() - t0) / n * 1e6
        print(f"  estimator step, {kind:>18} order {order:2d}: {us:6.1f} us/sample")


def bench_calibration(preset: str, seed: int) -> None:
    for rate in (5.0, 100.0):
        t, v = samples_to_arrays(passive_samples(preset, seed, rate))
        t0 = time.perf_counter()
        cal = calibrate_passive_model(t, v)
        dt = time.perf_counter() - t0
        print(f"calibration, 4 min passive at {rate:5.1f} Hz ({t.size} samples, {len(cal.candidates)} candidates): "
              f"{dt * 1e3:7.1f} ms, fit {cal.fit_pct:.1f} % ({cal.summary()['type']} {cal.summary()['order']})")


def bench_set(preset: str, seed: int, rate_hz: float, fraction: float = 0.4) -> None:
    st = make_lokomat_station(preset, seed, sample_rate_hz=rate_hz)
    p_max = SUBJECTS[preset]["params"].max_work_rate_w
    dt = 0.2
    t = 0.0
    st.start(0.0)
    steps = 0
    t_est = 0.0
    wall0 = time.perf_counter()

    def advance(until: float, on_samples: Callable[[list[Sample]], None] | None = None) -> None:
        nonlocal t, steps
        while t < until - 1e-9:
            t += dt
            s = st.read(t, dt)
            steps += 1
            if on_samples is not None:
                on_samples(s)

    st.write(0.0, dt, {"gait_speed_m_s": 0.0})
    advance(120.0)  # rest
    st.write(t, dt, {"gait_speed_m_s": 0.5})
    passive: list = []
    advance(360.0, lambda s: passive.extend(x for x in s if x.t_s > 135.0))  # passive, 15 s to settle
    t0 = time.perf_counter()
    cal = calibrate_passive_model(*samples_to_arrays(passive))
    t_cal = time.perf_counter() - t0
    est = cal.estimator()
    for x in passive[-3:]:
        est.update(x.t_s, x.values)
    rec: list[tuple[float, float, float, float, float]] = []

    def loop(target: float, visible: bool) -> Callable[[list], None]:
        def on(samples: list) -> None:
            nonlocal t_est
            r = None
            a = time.perf_counter()
            for x in samples:
                r = est.update(x.t_s, x.values) or r
            t_est += time.perf_counter() - a
            if r is None:
                return
            st.write(t, dt, {"target_work_rate_w": target, "estimate_work_rate_w": r.estimate_w,
                             "estimate_visible": 1.0 if visible else 0.0})
            rec.append((t, target, r.estimate_w, r.corrected_w or 0.0, st.truth()["active_work_rate_w"]))

        return on

    target = fraction * p_max
    advance(960.0, loop(target, True))  # active step, estimate shown
    advance(1200.0, loop(0.0, False))  # final passive, estimate hidden
    wall = time.perf_counter() - wall0
    r = np.array(rec)
    act = (r[:, 0] > 420.0) & (r[:, 0] <= 960.0)
    fin = r[:, 0] > 990.0
    print(f"SET {preset} seed {seed} at {rate_hz:g} Hz: {t:.0f} s simulated in {wall:.2f} s wall "
          f"({t / wall:.0f}x real time), {steps} station steps, calibration {t_cal * 1e3:.0f} ms, "
          f"estimator total {t_est * 1e3:.0f} ms")
    print(f"  passive model {cal.summary()['type']} {cal.summary()['order']}, fit {cal.fit_pct:.1f} %, "
          f"offset {cal.offset_w:.2f} W")
    e, c, tr = r[act, 2], r[act, 3], r[act, 4]
    print(f"  active (target {target:.1f} W, estimate shown): estimate {e.mean():.2f} W, corrected {c.mean():.2f} W, "
          f"true {tr.mean():.2f} W; tracking RMSE {np.sqrt(np.mean((e - target) ** 2)):.2f} W, "
          f"within +-10 %: {np.mean(np.abs(e - target) <= 0.1 * target):.2f}")
    print(f"  final passive (estimate hidden): estimate {r[fin, 2].mean():.2f} W, true {r[fin, 4].mean():.2f} W")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="lokomat_s1", choices=sorted(SUBJECTS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=5.0, help="orthosis sample rate for the SET (Hz)")
    a = ap.parse_args()
    bench_estimator(a.preset, a.seed)
    bench_calibration(a.preset, a.seed)
    bench_set(a.preset, a.seed, a.rate)


if __name__ == "__main__":
    main()
