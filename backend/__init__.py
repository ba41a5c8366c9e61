"""RehabLoop: robot-assisted rehabilitation session service."""

import os as _os

__version__ = "0.1.0"

# One BLAS thread per process, unless the operator says otherwise.  Every matrix here is small (a design on a
# few thousand samples, a 4x4 state update), the machine is shared with a realtime control loop, and each session
# and sandbox worker is its own process: a multi-threaded BLAS only adds threads that spin against the loop and
# each other.  Measured on the 2-core machine under load: N4SID 565-590 ms with OpenBLAS's default threads,
# 20-32 ms with one (`python -m bench.bench_design`, README).  Set before numpy is first imported: every entry
# point (the CLI, spawned session, design and sandbox processes) imports this package first.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
