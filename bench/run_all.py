"""Run every benchmark in bench/ one after the other and print their figures (``make bench``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: (module, arguments); the loop-lateness run takes 4 x 60 s, the platform floor 4 x 60 s
BENCHES: list[tuple[str, list[str]]] = [
    ("bench.bench_storage", []),
    ("bench.bench_simclock", []),
    ("bench.bench_ws_latency", ["--clients", "20", "--seconds", "20"]),
    ("bench.bench_loop_lateness", ["--seconds", "60"]),
    ("bench.bench_platform_floor", ["--seconds", "60"]),
    ("bench.bench_load", []),  # 200 parallel requests x 3 rounds, 500 WebSockets, an e-stop in every burst
    ("bench.bench_soak", ["--seconds", "300"]),  # memory, descriptors and threads over 5 min of mixed load
    # Schemathesis over the whole OpenAPI: ~3800 stateless cases and 100 stateful scenarios, about 5 min
    ("bench.bench_fuzz", ["--examples", "100", "--scenarios", "100", "--steps", "10"]),
]
OPTIONAL = ["bench_priority", "bench_tick_work", "bench_offload", "bench_design", "bench_controllers",
            "bench_work_rate", "bench_aba_session", "bench_vo2_visit", "bench_set_session", "bench_browser_latency",
            "bench_tick_phase_changes", "bench_lsl_latency", "bench_lsl_detection", "bench_lsl_agreement"]


def main() -> int:
    failed = 0
    benches = list(BENCHES) + [(f"bench.{m}", []) for m in OPTIONAL if (HERE / f"{m}.py").exists()]
    for module, args in benches:
        print(f"\n=== {module} {' '.join(args)}", flush=True)
        rc = subprocess.call([sys.executable, "-m", module, *args], cwd=ROOT)
        failed += rc != 0
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
