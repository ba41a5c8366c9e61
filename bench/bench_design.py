"""Cost of each control-design call (issue 3): ``.venv/bin/python bench/bench_design.py``.

Prints the median wall time of each call in microseconds (and milliseconds) over a few repeats.  The service's
BLAS threading applies (one thread per process, ``backend/__init__.py``); ``OPENBLAS_NUM_THREADS=2`` before the
command measures the library default on this 2-core machine.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import backend  # noqa: F401  (first: the service's BLAS threading, before numpy)
import numpy as np
from scipy.signal import lfilter

from backend.domain.design.arx import identify_arx
from backend.domain.design.fractional import design_fopi, design_ipd, oustaloup_error
from backend.domain.design.loopshaping import design_loopshaping, stability_margin_b
from backend.domain.design.nugap import nominal_of_family, nu_gap, perturbed_family
from backend.domain.design.prbs import prbs
from backend.domain.design.rst_design import design_rst
from backend.domain.design.subspace import n4sid

G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}
K_PAPER = {"num": [3.746, 171.8, 1131], "den": [1, 84.06, 5588]}


def bench(name: str, fn: Callable[[], object], repeats: int = 5) -> None:
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    print(f"{name:<48s} {med * 1e6:12.0f} us  ({med * 1e3:8.2f} ms)")


def main() -> None:
    rng = np.random.default_rng(0)
    u = prbs(600, low=0.25, high=0.5, min_hold=2, max_hold=10, seed=1).values
    y = lfilter([0, 0.01127], [1, -0.8602], u) + lfilter([1], [1, -0.8602], 0.0005 * rng.standard_normal(600))
    orders = [(na, 1, k) for na in range(1, 5) for k in range(1, 5)]
    fam = perturbed_family(G0, 10, 0.02, seed=0)
    from backend.domain.design.prbs import prbs as _p

    u2 = _p(2000, min_hold=2, max_hold=40, seed=2).values
    import control

    y2 = control.forced_response(control.c2d(control.tf(G0["num"], G0["den"]), 0.01), U=u2).outputs
    print("design call                                        median cost")
    bench("prbs(3000, mls)", lambda: prbs(3000, min_hold=2, max_hold=20, seed=3))
    bench("identify_arx (16 orders, 600 samples)", lambda: identify_arx(u, y, orders, 0.5))
    bench("n4sid (order 2, 2000 samples, 10 block rows)", lambda: n4sid(u2, y2, 2, sample_time_s=0.01), 3)
    bench("design_rst cadence (Am/Ao given, 3.1-3.6)", lambda: design_rst(
        [1, -0.7456], [213.4], 2, [1, -1.4526, 0.5276], [1, -0.5559, 0.0775], 0.2))
    bench("design_rst VO2 (rise-time specs)", lambda: design_rst(
        [1, -0.8602], [0.01127], 1, {"rise_time_s": 200, "damping": 0.9}, {"rise_time_s": 50, "damping": 0.9}, 20.0))
    bench("design_loopshaping (NDT, full order)", lambda: design_loopshaping(G0, W, 1.1))
    bench("design_loopshaping (NDT, order 2, best reduction)", lambda: design_loopshaping(G0, W, 1.1, 2))
    shaped = design_loopshaping(G0, W, 1.1).shaped_plant
    bench("stability_margin_b (paper K)", lambda: stability_margin_b(shaped, K_PAPER))
    bench("nu_gap (two 2nd-order plants)", lambda: nu_gap(G0, fam.plants[1]))
    bench("nominal_of_family (10 plants, 45 gaps)", lambda: nominal_of_family(fam.plants), 3)
    bench("perturbed_family (10 plants, gap 0.02)", lambda: perturbed_family(G0, 10, 0.02, seed=1), 3)
    bench("design_ipd (SCKAFO eqs. 5-7)", lambda: design_ipd(3.58, 0.01, 100.0, 40.0))
    bench("design_fopi lambda = 0.68 (eqs. 14-18)", lambda: design_fopi(3.58, 0.01, 100.0, 40.0, 0.68))
    bench("design_fopi lambda free", lambda: design_fopi(3.58, 0.01, 100.0, 40.0, None))
    bench("oustaloup_error (N = 4, 400 points)", lambda: oustaloup_error(0.32, 1.0, 1e4, 4))


if __name__ == "__main__":
    main()
