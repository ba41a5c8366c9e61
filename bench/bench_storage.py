"""Sample ingest into SQLite through the recorder, and reading one channel of a 12-minute 100 Hz session back.

    .venv/bin/python -m bench.bench_storage
"""

from __future__ import annotations

import tempfile
import time
from array import array
from pathlib import Path

import numpy as np

from backend.core.database import make_engine, make_session_factory
from backend.domain.runner.documents import ChannelInfo, Chunk, RunStart
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import Patient, TrainingSession
from backend.storage.recorder import Recorder
from backend.storage.timeseries import read_channel


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'b.db'}"
        upgrade_to_head(url)
        engine = make_engine(url)
        factory = make_session_factory(engine)
        with factory() as db:
            p = Patient(code="B")
            db.add(p)
            db.flush()
            s = TrainingSession(patient_id=p.id, protocol="bench", params={}, clock="fast", seed=0, state="running")
            s2 = TrainingSession(patient_id=p.id, protocol="bench", params={}, clock="fast", seed=0, state="running")
            db.add_all([s, s2])
            db.commit()
            sid, sid2 = s.id, s2.id
        rec = Recorder(factory)
        rate, minutes, n_ch, batch_s = 100.0, 12, 48, 0.5  # 16 markers x 3 axes, the NDT mocap stream
        n = int(rate * 60 * minutes)
        rng = np.random.default_rng(0)
        data = rng.normal(size=(n, n_ch))
        t = np.arange(n) / rate
        rec(RunStart(sid, "bench", [], [ChannelInfo("mocap", f"m{i}_mm", "mm", rate, i) for i in range(n_ch)], rate))
        per = int(rate * batch_s)
        docs = [Chunk(sid, "mocap", n_ch, array("d", t[i:i + per]), array("d", data[i:i + per].ravel()))
                for i in range(0, n, per)]
        t0 = time.perf_counter()
        for d in docs:
            rec(d)
        rec.flush(600)
        dt = time.perf_counter() - t0
        samples = n * n_ch
        print(f"ingest: {samples:,} samples ({n:,} rows x {n_ch} channels, {len(docs)} chunks of {batch_s} s) "
              f"in {dt:.3f} s = {samples / dt / 1e6:.2f} M samples/s")
        # time-paced ingest (as during a session: one chunk per batch window, each its own transaction)
        t0 = time.perf_counter()
        for d in docs[:200]:
            rec(Chunk(sid2, d.stream, d.n_channels, d.t_s, d.values))
            rec.flush()
        dt1 = time.perf_counter() - t0
        print(f"one transaction per chunk: {200 * per * n_ch / dt1 / 1e6:.2f} M samples/s "
              f"({dt1 / 200 * 1000:.2f} ms per 0.5 s chunk)")
        with factory() as db:
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                tt, vv = read_channel(db, sid, "mocap", "m7_mm")
                times.append(time.perf_counter() - t0)
        assert len(tt) == n and np.allclose(vv[:n], data[:, 7])
        print(f"read one channel of a {minutes}-min {rate:g} Hz session ({len(tt):,} samples): "
              f"best {min(times) * 1000:.1f} ms, median {sorted(times)[2] * 1000:.1f} ms")
        rec.close()
        engine.dispose()


if __name__ == "__main__":
    main()
