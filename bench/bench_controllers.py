"""Cost of one runtime controller step (issue 3): ``.venv/bin/python bench/bench_controllers.py``.

Each controller is stepped N times with a changing measurement; the best of 5 runs is printed in
microseconds per step (plain Python arithmetic, no numpy per step).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.domain.control.base import Controller
from backend.domain.control.fractional import FractionalIPDController, FractionalPIController
from backend.domain.control.pid import PIDController
from backend.domain.control.rst import RSTController
from backend.domain.control.statespace import StateSpaceController
from backend.domain.design.fractional import design_ipd
from backend.domain.design.loopshaping import design_loopshaping, phase_lead
from backend.domain.design.rst_design import design_rst

N = 20000


def per_step_us(make: Callable[[], Controller]) -> float:
    best = float("inf")
    for _ in range(5):
        c = make()
        ys = [0.001 * (i % 97) for i in range(N)]
        step = c.step
        t0 = time.perf_counter()
        for y in ys:
            step(1.0, y)
        best = min(best, (time.perf_counter() - t0) / N)
    return best * 1e6


def main() -> None:
    cad = design_rst([1, -0.7456], [213.4], 2, [1, -1.4526, 0.5276], [1, -0.5559, 0.0775], 0.2, Af=[1, -0.8])
    ls = design_loopshaping({"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]},
                            {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}, 1.1)
    k_paper = {"num": [3.746, 171.8, 1131], "den": [1, 84.06, 5588]}
    ipd = design_ipd(3.58, 0.01, 100.0, 40.0)
    cases: list[tuple[str, Callable[[], Controller]]] = [
        ("PID (back-calculation, filtered D)",
         lambda: PIDController(1.0, 0.5, 0.05, 0.01, output_low=-5, output_high=5)),
        ("RST cadence (anti-windup 2.41)", lambda: RSTController.from_design(cad, output_low=0, output_high=5)),
        ("RST cadence + pre-filter",
         lambda: RSTController.from_design(cad, output_low=0, output_high=5, use_prefilter=True)),
        ("state space: paper K_inf (2 states, Hanus)", lambda: StateSpaceController.from_continuous(
            k_paper, 0.01, output_low=-50, output_high=50)),
        ("state space: W K central (6 states)", lambda: StateSpaceController.from_continuous(
            ls.final_controller, 0.01, output_low=-50, output_high=50)),
        ("state space: W K + C_pre (6 + 1 states)", lambda: StateSpaceController.from_continuous(
            ls.final_controller, 0.01, reference_filter=phase_lead(0.737, 6.5, 40.0).to_dict(),
            output_low=-50, output_high=50)),
        ("PI^lambda Oustaloup N=4 (9 sections)", lambda: FractionalPIController(
            37.46, 90.0, 0.68, 0.001, band_rad_s=(0.1, 1500.0), order=4, output_low=-18, output_high=18)),
        ("PI^lambda GL memory 64", lambda: FractionalPIController(
            37.46, 90.0, 0.68, 0.001, method="gl", memory=64, output_low=-18, output_high=18)),
        ("I^alpha(PD) Oustaloup N=4", lambda: FractionalIPDController(
            ipd.kp, ipd.kd, ipd.alpha, 0.001, band_rad_s=(0.1, 1500.0), order=4, output_low=-18, output_high=18)),
        ("I^alpha(PD) GL memory 64", lambda: FractionalIPDController(
            ipd.kp, ipd.kd, ipd.alpha, 0.001, method="gl", memory=64, output_low=-18, output_high=18)),
    ]
    print("runtime controller                                 us / step")
    for name, make in cases:
        print(f"{name:<48s} {per_step_us(make):10.2f}")


if __name__ == "__main__":
    main()
