"""Asym_SP of the simulated NDT patients' A1 through both gait-event detectors (docs/gait_analysis.md, "In aba_gait").

Run: ``.venv/bin/python -m bench.bench_aba_gait_detectors [SECONDS] [SEED]`` (default 90 s, seed 1).

The aba_gait results use Zeni et al. (2008), through which the walker presets reproduce Table II's A columns; the
live detector uses the foot-speed rules.  This prints both, the walker's truth and the paper's value.
"""

from __future__ import annotations

import sys

import numpy as np

from backend.domain.analysis.asymmetry import cycles_from_events, summarize
from backend.domain.analysis.gait_events import detect_gait_events
from backend.domain.analysis.gait_foot_speed import detect_foot_speed_events
from sim_devices.ndt.presets import TABLE_II_A
from sim_devices.ndt.recording import markers_from_samples
from sim_devices.presets import get


def main(argv: list[str]) -> int:
    seconds = float(argv[1]) if len(argv) > 1 else 90.0
    seed = int(argv[2]) if len(argv) > 2 else 1
    for preset in ("ndt_patient_1", "ndt_patient_2"):
        st = get(preset).make_station(seed, {})
        st.start(0.0)
        samples = []
        for k in range(1, int(seconds * 100) + 1):
            samples += st.read(k / 100.0, 0.01)
        t, markers = markers_from_samples(samples)
        side = st.walker.paretic
        zeni, _ = cycles_from_events(detect_gait_events(t, markers), side)
        foot, _ = cycles_from_events(detect_foot_speed_events(t, markers).events, side)
        truth = [s["asym_sp_pct"] for s in st.truth()["strides"] if 2.0 < s["t_start_s"] < seconds - 2.0]
        z = summarize(c.asym_sp_pct for c in zeni)
        f = summarize(c.asym_sp_pct for c in foot)
        print(f"{preset}: Asym_SP paper {TABLE_II_A[preset]['asym_sp_pct'][0]:.0f} %, Zeni {z['mean']:.1f} % "
              f"(n={z['n']}), foot speed {f['mean']:.1f} % (n={f['n']}), walker truth {np.mean(truth):.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
