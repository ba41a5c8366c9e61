"""Exports of a stored session (issue 20): time and size of each format for a realistic session.

    .venv/bin/python -m bench.bench_exports                 # aba_gait, its default 12-minute A-B-A visit
    .venv/bin/python -m bench.bench_exports sckafo_walk     # other protocols, default params

One fast-clock session stored in a fresh SQLite file, its record read back (``load_record``), then each export
function as the sandbox worker runs it (C3D with both event conventions, the BIDS zip, the FHIR Bundle, the PDF
report), in this process; prints wall time, CPU time and size, and the largest grid shift (frames) of the
streams.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from backend import __version__
from backend.core.database import make_engine, make_session_factory
from backend.core.settings import Settings
from backend.services.exports.bids_export import bids_zip
from backend.services.exports.c3d_export import c3d_bytes
from backend.services.exports.common import SessionMeta, grid_shift_frames, is_uniform_rate
from backend.services.exports.fhir_export import session_bundle
from backend.services.exports.pdf_report import report_pdf
from backend.services.simulate import simulate_session
from backend.storage.record_store import load_record


def _timed(name: str, fn: Callable[[], Any]) -> None:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    size = len(out) if isinstance(out, (bytes, bytearray)) else len(json.dumps(out))
    print(f"  {name:<24} {time.perf_counter() - w0:7.2f} s wall {time.process_time() - c0:7.2f} s CPU "
          f"{size / 1e6:8.2f} MB")


def one(protocol: str, tmp: Path) -> None:
    url = f"sqlite:///{tmp / f'{protocol}.db'}"
    settings = Settings(database_url=url, var_dir=tmp, viser_enabled=False)
    res = simulate_session(settings, protocol, seed=1)
    engine = make_engine(url)
    with make_session_factory(engine)() as db:
        t0 = time.perf_counter()
        record = load_record(db, res["session_id"])
        load_s = time.perf_counter() - t0
    engine.dispose()
    n = sum(st.values.size for st in record.streams.values())
    print(f"{protocol}: {res['simulated_s']:.0f} s simulated, {n / 1e6:.2f} M values, load_record {load_s:.2f} s")
    shifts = {name: round(grid_shift_frames(st.t_s, st.channels[0].rate_hz), 2)
              for name, st in record.streams.items() if st.channels and is_uniform_rate(st.channels[0].rate_hz)}
    print(f"  largest grid shift (frames) per stream: {shifts}")
    meta = SessionMeta(res["session_id"], protocol, res["state"], __version__, operator="bench",
                       results=res["results"])
    for name, fn in (("C3D (vicon)", lambda: c3d_bytes(record, meta, "vicon")),
                     ("C3D (motion_analysis)", lambda: c3d_bytes(record, meta, "motion_analysis")),
                     ("BIDS zip", lambda: bids_zip([(record, meta)], "bench")),
                     ("FHIR Bundle (JSON)", lambda: session_bundle(record, meta)),
                     ("PDF report", lambda: report_pdf(record, meta))):
        try:
            _timed(name, fn)
        except ValueError as exc:
            print(f"  {name:<24} refused: {exc}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("protocols", nargs="*", default=["aba_gait"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for p in args.protocols:
            one(p, Path(d))


if __name__ == "__main__":
    main()
