"""Re-analysis of a stored session: how long reading its record back and computing its results again take.

    .venv/bin/python -m bench.bench_reanalyze                 # aba_gait, its default 12-minute A-B-A visit
    .venv/bin/python -m bench.bench_reanalyze set vo2_control  # other protocols, default params

Each protocol: one fast-clock session stored in a fresh SQLite file, then three times ``load_record`` (the
database to a ``RunRecord``), the pickle the sandbox worker receives, and ``reanalyze`` (the protocol's
``compute``); prints the figures and whether the results equal the stored ones (they must, bit for bit).
"""

from __future__ import annotations

import argparse
import pickle
import tempfile
import time
from pathlib import Path

from backend.core.database import make_engine, make_session_factory
from backend.core.settings import Settings
from backend.services.reanalysis import reanalyze
from backend.services.simulate import simulate_session
from backend.storage.models import SessionResult
from backend.storage.record_store import load_record


def one(protocol: str, tmp: Path) -> None:
    url = f"sqlite:///{tmp / f'{protocol}.db'}"
    settings = Settings(database_url=url, var_dir=tmp, viser_enabled=False)
    t0 = time.perf_counter()
    res = simulate_session(settings, protocol, seed=4, params={})
    print(f"{protocol}: {res['simulated_s']:.0f} s simulated in {time.perf_counter() - t0:.1f} s, {res['state']}")
    factory = make_session_factory(make_engine(url))
    for _ in range(3):
        with factory() as db:
            t0 = time.perf_counter()
            rec = load_record(db, res["session_id"])
            t_load = time.perf_counter() - t0
            stored = dict(db.get(SessionResult, res["session_id"]).data)
        n = sum(s.values.size + s.t_s.size for s in rec.streams.values())
        t0 = time.perf_counter()
        blob = pickle.dumps(rec, protocol=pickle.HIGHEST_PROTOCOL)
        t_pickle = time.perf_counter() - t0
        t0 = time.perf_counter()
        again = reanalyze(rec, stored)
        t_compute = time.perf_counter() - t0
        print(f"  load_record {t_load * 1e3:6.0f} ms ({n / 1e6:.2f} M floats, {len(rec.events)} events)  "
              f"pickle {len(blob) / 1e6:5.1f} MB {t_pickle * 1e3:4.0f} ms  compute {t_compute * 1e3:6.0f} ms  "
              f"equal to stored: {again == stored}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("protocols", nargs="*", default=["aba_gait"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for p in args.protocols:
            one(p, Path(tmp))


if __name__ == "__main__":
    main()
