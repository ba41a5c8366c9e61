"""A 12-minute RehabLoop marker export through the gait analysis: file size, parse + analysis time, peak memory.

Run: ``.venv/bin/python -m bench.bench_gait_export_upload [MINUTES]`` (default 12).

The file is built like ``GET /sessions/{id}/samples.csv`` of an A-B-A session: ``t_s``, two rope-force columns of a
250 Hz stream and the ``mocap.<MARKER>_x_mm`` columns of the 100 Hz motion capture, merged on time (a row of one
stream has the other's cells empty).  The markers are the NDT virtual walker's.  The analysis runs in a fresh
process (as in the sandbox worker); its peak resident memory is ``ru_maxrss`` of that child.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_export(path: Path, minutes: float) -> int:
    from tests.unit.analysis.ndt_synthetic_gait import walker_trial

    t, markers, _, _, _ = walker_trial(seed=1, duration_s=60.0 * minutes)
    names = sorted(markers)
    t_force = np.arange(0.0, t[-1], 1.0 / 250.0)
    rows = sorted([(x, 0, i) for i, x in enumerate(t_force)] + [(x + 1e-7, 1, i) for i, x in enumerate(t)])
    with path.open("w") as fh:
        fh.write("t_s,ropes.left_force_lb,ropes.right_force_lb,"
                 + ",".join(f"mocap.{m}_{a}_mm" for m in names for a in "xyz") + "\n")
        empty_m = "," * (3 * len(names) - 1)
        for x, kind, i in rows:
            if kind == 0:
                fh.write(f"{x:.6f},{2.0 + np.sin(x):.10g},{1.5:.10g},{empty_m}\n")
            else:
                cells = ",".join(format(float(v), ".10g") for m in names for v in markers[m][i])
                fh.write(f"{x:.6f},,,{cells}\n")
    return path.stat().st_size


CHILD = """
import sys, time
from backend.domain.analysis.marker_io import analyze_trial
t0 = time.perf_counter()
out = analyze_trial(sys.argv[1], "left", filename="export.csv")
print(f"{time.perf_counter() - t0:.2f} {out['n_frames']} {len(out['cycles'])}")
"""


def main(argv: list[str]) -> int:
    minutes = float(argv[1]) if len(argv) > 1 else 12.0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "export.csv"
        size = write_export(path, minutes)
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": os.getcwd()}, check=True)
        wall = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    analysis_s, frames, cycles = res.stdout.split()
    print(f"{minutes:g}-minute export: {size / 1e6:.1f} MB, {frames} marker frames, {cycles} cycles; "
          f"read + analysis {analysis_s} s (process {wall:.1f} s with imports), peak RSS {peak_mb:.0f} MB; "
          f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
