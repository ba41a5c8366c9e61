"""Session hashes for a before/after check of a change meant to keep fast simulations bit-identical (issue 19).

Runs each protocol under SimClock on its default preset per seed and prints two hashes: of the results
(``json.dumps(results, sort_keys=True)``) and of everything recorded (results, every stream's time stamps and values
concatenated over its chunks, so that where the chunks were cut does not matter, and the ``repr`` of every other
document but the live frames).  Run it on the tree before and after the change and compare.

    .venv/bin/python -m bench.session_hashes [aba_gait,set,...] [1,2]

(aba_gait runs with A1/B/A2 of 30/60/30 s to keep it short.)
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from array import array
from typing import Any

from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Chunk, Document, LiveDoc
from backend.domain.runner.runner import SessionRunner
from sim_devices import presets

CASES: dict[str, tuple[str | None, dict[str, Any]]] = {
    "aba_gait": ("ndt_patient_1", {"a1_s": 30.0, "b_s": 60.0, "a2_s": 30.0}),
    "set": ("lokomat_s1", {}),
    "vo2_identification": (None, {}),
    "fes_cadence": (None, {}),
    "sckafo_walk": (None, {}),
    "device_check": (None, {}),
    "iet": (None, {}),
}


def _default_preset(protocol: str) -> str:
    return next(p.id for p in presets.all_presets() if protocol in p.protocols)


def run(protocol: str, seed: int) -> tuple[str, str, float, float]:
    """(results hash, everything hash, wall s, simulated s) of one session."""
    preset_id, params = CASES.get(protocol, (None, {}))
    preset = presets.get(preset_id or _default_preset(protocol))
    d = default_registry().get(protocol)
    patient = dict(preset.patient)
    streams: dict[str, tuple[array, array]] = {}
    other: list[str] = []

    def sub(doc: Document) -> None:
        if isinstance(doc, LiveDoc):
            return
        if isinstance(doc, Chunk):
            t, v = streams.setdefault(doc.stream, (array("d"), array("d")))
            t.extend(doc.t_s)
            v.extend(doc.values)
            return
        other.append(repr(doc))

    r = SessionRunner(session_id=1, definition=d, params=d.parse_params(params),
                      station=preset.make_station(seed, patient), clock=SimClock(), patient=patient, seed=seed,
                      subscribers=[sub], live_fps=0)
    t0 = time.perf_counter()
    r.run_blocking()
    wall = time.perf_counter() - t0
    h = hashlib.sha256(json.dumps(r.results_data, sort_keys=True, default=repr).encode())
    results_hash = h.hexdigest()[:12]
    for name in sorted(streams):
        t, v = streams[name]
        h.update(name.encode())
        h.update(t.tobytes())
        h.update(v.tobytes())
    for o in other:
        h.update(o.encode())
    return results_hash, h.hexdigest()[:12], wall, r.t_s


def main() -> None:
    protocols = sys.argv[1].split(",") if len(sys.argv) > 1 else list(CASES)
    seeds = [int(s) for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [1, 2]
    for protocol in protocols:
        for seed in seeds:
            rh, ah, wall, sim_s = run(protocol, seed)
            print(f"{protocol:20s} seed {seed}: results {rh} all {ah}  {sim_s:.0f} s simulated in {wall:.2f} s",
                  flush=True)


if __name__ == "__main__":
    main()
