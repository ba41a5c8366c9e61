"""Benchmark: bias of the Lokomat work-rate estimates against the simulator's truth (issue 15, docs/work_rate.md).

For each preset (S1-S3), protocol (SET, IET), sampling rate (5 Hz, 100 Hz) and seed, one whole session is driven
station.read -> estimators -> station.write at the protocols' 10 Hz control rate, with the protocols' default
phases: rest 120 s, passive 240 s (15 s settling; the passive model and the phase model are calibrated at its end),
active (SET: 600 s at 40 % of the patient record's maximum; IET: a ramp to the maximum in 600 s that ends when the
displayed estimate stays below 80 % of the target for 20 s once the target is above 25 %), final passive 240 s with
the estimate hidden.  The displayed estimate is the signed active one (eq. WR.7, the protocols' default).

Per session and estimate: the active bias, ``mean(estimate) - mean(truth)`` over the active phase from 30 s in
(the protocols' ``tracking_settle_s``), in % of the mean truth; and the passive bias, the same difference in W over
the final passive phase from 30 s in.  The table gives the median over seeds (and the range) per cell.

Run: ``.venv/bin/python bench/bench_work_rate_bias.py [--seeds 5] [--rates 5,100] [--presets s1,s2,s3]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from backend.domain.analysis.passive_force_model import calibrate_passive_model, samples_to_arrays
from sim_devices.lokomat.presets import PATIENT_RECORDS, make_lokomat_station

ESTIMATES = ("thesis", "corrected", "active")
DT_S = 0.1


@dataclass
class SessionBias:
    active_pct: dict[str, float]
    passive_w: dict[str, float]
    true_active_w: float
    true_passive_w: float
    active_sd_w: float
    #: the same biases against the signed truth (the estimand of eq. WR.8: net_active_power_w)
    active_pct_net: dict[str, float]
    passive_w_net: dict[str, float]


def run_session(preset: str, protocol: str, seed: int, rate_hz: float, **station_options: float) -> SessionBias:
    """One simulated SET or IET session; the biases of the three estimates (see the module docstring)."""
    st = make_lokomat_station(preset, seed, sample_rate_hz=rate_hz, **station_options)
    max_w = float(PATIENT_RECORDS[preset]["max_work_rate_w"])
    t = 0.0
    st.start(0.0)

    def advance(until: float, on_samples: Callable[[list], bool] | None = None) -> None:
        nonlocal t
        while t < until - 1e-9:
            t += DT_S
            s = st.read(t, DT_S)
            if on_samples is not None and on_samples(s):
                return

    st.write(0.0, DT_S, {"gait_speed_m_s": 0.0})
    advance(120.0)
    st.write(t, DT_S, {"gait_speed_m_s": 0.5})
    passive: list = []
    advance(360.0, lambda s: passive.extend(x for x in s if x.t_s > 135.0) is not None)
    cal = calibrate_passive_model(*samples_to_arrays(passive))
    assert cal.active is not None
    est = cal.estimator()
    trk = cal.active.tracker()
    for x in passive[-3:]:
        est.update(x.t_s, x.values)
        trk.update(x.t_s, x.values)
    rows: list[tuple[float, ...]] = []
    state = {"target": 0.0, "visible": True, "phase": "active", "t0": t, "below_since": None}

    def on(samples: list) -> bool:
        r = a = None
        for x in samples:
            r = est.update(x.t_s, x.values) or r
            a = trk.update(x.t_s, x.values) or a
        if r is None or a is None:
            return False
        el = t - state["t0"]
        if state["phase"] == "active":
            if protocol == "set":
                state["target"] = 0.4 * max_w
            else:
                frac = min(1.0, el / 600.0)
                state["target"] = frac * max_w
                if frac > 0.25 and a.active_w < 0.8 * state["target"]:
                    if state["below_since"] is None:
                        state["below_since"] = t
                    elif t - state["below_since"] >= 20.0:
                        return True
                else:
                    state["below_since"] = None
        st.write(t, DT_S, {"target_work_rate_w": state["target"], "estimate_work_rate_w": a.active_w,
                           "estimate_visible": 1.0 if state["visible"] else 0.0})
        now = st.truth_now()
        code = 1.0 if state["phase"] == "active" else 2.0
        rows.append((code, el, r.estimate_w, r.corrected_w or 0.0, a.active_w, now["active_work_rate_w"], a.sd_w,
                     now["net_active_power_w"]))
        return False

    advance(360.0 + (600.0 if protocol == "set" else 900.0), on)
    state.update(phase="final", target=0.0, visible=False, t0=t)
    advance(t + 240.0, on)
    r = np.asarray(rows, dtype=float)
    act = (r[:, 0] == 1.0) & (r[:, 1] >= 30.0)
    fin = (r[:, 0] == 2.0) & (r[:, 1] >= 30.0)
    ta, tp = float(r[act, 5].mean()), float(r[fin, 5].mean())
    na, npas = float(r[act, 7].mean()), float(r[fin, 7].mean())
    cols = {"thesis": 2, "corrected": 3, "active": 4}
    return SessionBias(
        {k: 100.0 * (float(r[act, c].mean()) - ta) / ta for k, c in cols.items()},
        {k: float(r[fin, c].mean()) - tp for k, c in cols.items()},
        ta,
        tp,
        float(r[act, 6].mean()),
        {k: 100.0 * (float(r[act, c].mean()) - na) / na for k, c in cols.items()},
        {k: float(r[fin, c].mean()) - npas for k, c in cols.items()},
    )


def _cell(values: list[float], fmt: str) -> str:
    return f"{statistics.median(values):{fmt}} [{min(values):{fmt}}, {max(values):{fmt}}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rates", default="5,100")
    ap.add_argument("--presets", default="s1,s2,s3")
    ap.add_argument("--protocols", default="set,iet")
    a = ap.parse_args()
    rates = [float(x) for x in a.rates.split(",")]
    print("median [min, max] over seeds; active bias in % of the true mean, final passive bias in W; truth: the "
          "thesis's measure (active_work_rate_w, sum of |segment powers|); 'vs signed' against net_active_power_w")
    print("| preset | protocol | rate | true active W | thesis (4.32) | corrected | **active (WR.7)** | "
          "active sd W | passive: thesis | corrected | **active** | active vs signed | passive vs signed |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    worst_a, worst_p = 0.0, 0.0
    wall0 = time.perf_counter()
    for p in a.presets.split(","):
        preset = f"lokomat_{p}"
        for proto in a.protocols.split(","):
            for rate in rates:
                res = [run_session(preset, proto, seed, rate) for seed in range(1, a.seeds + 1)]
                med_a = statistics.median(x.active_pct["active"] for x in res)
                med_p = statistics.median(x.passive_w["active"] for x in res)
                worst_a = max(worst_a, abs(med_a))
                worst_p = max(worst_p, abs(med_p))
                print(
                    f"| {p.upper()} | {proto.upper()} | {rate:g} Hz "
                    f"| {statistics.median(x.true_active_w for x in res):.1f} "
                    + "".join(f"| {_cell([x.active_pct[k] for x in res], '+.1f')} " for k in ESTIMATES)
                    + f"| {statistics.median(x.active_sd_w for x in res):.2f} "
                    + "".join(f"| {_cell([x.passive_w[k] for x in res], '+.2f')} " for k in ESTIMATES)
                    + f"| {_cell([x.active_pct_net['active'] for x in res], '+.1f')} "
                    + f"| {_cell([x.passive_w_net['active'] for x in res], '+.2f')} |",
                    flush=True,
                )
    print(f"worst cell median: active {worst_a:.1f} % (bound 5 %), passive {worst_p:.2f} W (bound 0.5 W); "
          f"{time.perf_counter() - wall0:.0f} s wall")


if __name__ == "__main__":
    main()
