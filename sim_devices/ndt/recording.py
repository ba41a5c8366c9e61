"""Turning the NDT station's samples back into arrays (for tests, benchmarks and offline analysis of a sim run).

``markers_from_samples`` gives what :func:`backend.domain.analysis.gait_events.detect_gait_events` takes
(``t_s`` and marker name -> ``(n, 3)`` mm, NaN gaps); ``forces_from_samples`` the load-cell channels.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from backend.domain.devices.base import Sample
from sim_devices.ndt.walker import HELEN_HAYES_MARKERS


def markers_from_samples(
    samples: Iterable[Sample], names: Sequence[str] = HELEN_HAYES_MARKERS
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    mocap = [s for s in samples if s.stream == "mocap"]
    t = np.array([s.t_s for s in mocap])
    out = {}
    for m in names:
        keys = (f"{m}_x_mm", f"{m}_y_mm", f"{m}_z_mm")
        out[m] = np.array([[s.values.get(k, np.nan) for k in keys] for s in mocap], dtype=float).reshape(-1, 3)
    return t, out


def forces_from_samples(samples: Iterable[Sample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_s``, left and right rope force (lb) of the load-cell samples."""
    lc = [s for s in samples if s.stream == "load_cells"]
    t = np.array([s.t_s for s in lc])
    return t, np.array([s.values["left_force_lb"] for s in lc]), np.array([s.values["right_force_lb"] for s in lc])
