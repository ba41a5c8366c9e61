"""Benchmark (issue 15): what one identification record allows, per subject, with the right model and no bias.

The VO2 design model (``backend/domain/design/vo2_kinetics_fit.py``) is fitted here on synthetic breaths made by
its own structure (phase I, delay, phase II: Whipp et al. 1982; Barstow & Mole 1991) with each virtual subject's
parameters (``sim_devices/vo2/subjects.py``: gain, time constants, delay, phase-I share, drift SD and correlation
time, breath noise, breathing period) and the protocol's own input (``vo2_identification``'s PRBS: its levels,
holds and 2000 s).  No hyperventilation, no patient following the target, no slow component: everything the
simulated sessions add is left out, so the spread printed is a floor, what the record's information allows even
to an estimator that knows the structure (the maximum-likelihood fit with the noise model is close to the
Cramer-Rao bound).

Printed per subject: the median error and SD per run of the gain and of the phase-II time constant, and the
probability that the median of 5 runs (issue 15's "at least 5 seeds") lies within 10 % of the truth, from the
runs drawn here (all 5-subsets of them).  Each run draws its own PRBS (seed = run, as the protocol does), breath
times and noise.

    .venv/bin/python -m bench.bench_vo2_record_information [--runs 24] [--subjects vo2_sa vo2_sc]
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time

import numpy as np

from backend.domain.design import vo2_kinetics_fit as vk
from backend.domain.protocols.vo2_identification import identification_prbs
from backend.domain.protocols.vo2_params import Vo2IdentificationParams
from sim_devices.vo2.subjects import SUBJECTS, VirtualSubject

T_S = 20.0  # the controller's sample time (thesis 5.3)
T0_S = 600.0  # PRBS start (any: the fit is shift-invariant)


def synthetic_record(subject: VirtualSubject, run: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                                 tuple[float, ...]]:
    """Breath times, breath VO2, the PRBS's switch times and levels, and the true parameters for ``run``."""
    k, b = subject.kinetics, subject.breathing
    p = Vo2IdentificationParams()
    seq = identification_prbs(p, p.low_fraction * subject.max_work_rate_w, p.high_fraction * subject.max_work_rate_w,
                              T_S, run)
    u = np.asarray(seq.values, dtype=float)
    sw = T0_S + T_S * np.arange(u.size)
    rng = np.random.default_rng(10_000 + run)
    mean_period = b.breath_period_walk_s
    shape = 1.0 / b.breath_period_cv ** 2
    tb = T0_S + np.cumsum(rng.gamma(shape, mean_period / shape, size=int(2.0 * p.prbs_s / mean_period)))
    tb = tb[tb < T0_S + p.prbs_s]
    y0 = k.vo2_rest_ml_min + k.walking_vo2_ml_min
    truth = (y0, k.gain_ml_min_per_w, k.tau2_s, k.delay2_s, k.phase1_fraction_work, k.tau1_s, 0.0)
    # the breath is the mean over its own duration: evaluated at its midpoint, as the fit does
    clean = vk.model_output(truth, tb - 0.5 * mean_period, sw, np.diff(np.r_[0.0, u]), T0_S)
    drift = vk.ou_sample_path(tb, k.drift_sd_ml_min, k.drift_tau_s, rng)
    white_sd = np.hypot(b.vo2_noise_sd_ml_min, b.vo2_noise_cv * clean)
    return tb, clean + drift + white_sd * rng.normal(size=tb.size), sw, u, truth


def within_probability(errors_pct: np.ndarray, n: int = 5, bound_pct: float = 10.0) -> float:
    """The share of the ``n``-subsets of the runs whose median error is within ``bound_pct``."""
    subsets = itertools.combinations(range(errors_pct.size), n)
    hits = total = 0
    for idx in subsets:
        total += 1
        hits += abs(float(np.median(errors_pct[list(idx)]))) <= bound_pct
    return hits / total if total else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--subjects", nargs="*", default=sorted(SUBJECTS))
    a = ap.parse_args()
    print(f"{a.runs} synthetic records per subject (the kinetics' own structure, no hyperventilation); load "
          f"average {os.getloadavg()[0]:.1f}")
    print("| subject | noise: drift SD / breath SD (ml/min) | gain error median | gain SD per run | tau error median "
          "| tau SD per run | P(median of 5 within 10 %): gain / tau | CPU |")
    print("|---|---|---|---|---|---|---|---|")
    for sid in a.subjects:
        s = SUBJECTS[sid]
        c0 = time.process_time()
        ge, te = [], []
        for run in range(1, a.runs + 1):
            tb, y, sw, u, truth = synthetic_record(s, run)
            f = vk.fit_vo2_kinetics(tb, y, sw, u, T0_S, T0_S, detect_hyperventilation=False)
            ge.append(100.0 * (f.gain / truth[1] - 1.0))
            te.append(100.0 * (f.tau2_s / truth[2] - 1.0))
        g, t = np.array(ge), np.array(te)
        print(f"| {sid} | {s.kinetics.drift_sd_ml_min:g} / {s.breathing.vo2_noise_sd_ml_min:g} | "
              f"{np.median(g):+.1f} % | {g.std(ddof=1):.1f} % | {np.median(t):+.1f} % | {t.std(ddof=1):.1f} % | "
              f"{within_probability(g):.2f} / {within_probability(t):.2f} | {time.process_time() - c0:.0f} s |")


if __name__ == "__main__":
    main()
