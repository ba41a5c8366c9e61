"""A simulated test bench: two rope load cells (60 Hz) and a motion-capture stream with a few static markers (100 Hz).

It is what ``device_check`` exercises in the spine, and a model of the NDT trainer's sensors at rest:
- load cells (DPM-3, NDT paper Table I): 50 lb full scale, resolution +-0.02 % of full scale (0.01 lb), a tare
  offset from the rope's preload (different every session), slow thermal drift, white noise;
- motion capture (VZ 4000, Table I): 0.5 mm RMS accuracy, 0.015 mm resolution, occasional occlusion gaps (NaN).
Both streams drift, jitter and drop isolated samples (``StreamTiming``); faults can be injected per stream.
"""

from __future__ import annotations

import math
import threading
from typing import Mapping, Sequence

import numpy as np

from backend.domain.devices.base import AXES, ChannelSpec, Sample, StationInfo, StreamSpec, marker_side
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.stream_timing import StreamTiming

LOAD_CELL_FULL_SCALE_LB = 50.0
LOAD_CELL_RESOLUTION_LB = 0.0002 * LOAD_CELL_FULL_SCALE_LB  # +-0.02 % of full scale
LOAD_CELL_NOISE_SD_LB = 0.02
MOCAP_NOISE_RMS_MM = 0.5
MOCAP_RESOLUTION_MM = 0.015
BENCH_MARKERS = ("LASI", "RASI", "LHEE", "RHEE")

#: SD of the streams' time stamps about their sample instants (``StreamTiming``; declared in the specs for the
#: watchdog)
LOAD_CELL_JITTER_S = 0.0005
MOCAP_JITTER_S = 0.0002

LOAD_CELLS = StreamSpec(
    "load_cells",
    60.0,
    tuple(
        ChannelSpec(f"{side}_force_lb", "lb", -5.0, 55.0, noise_sd_max=0.05, offset_max=0.1, tareable=True,
                    side=side, role="force", part="rope")
        for side in ("left", "right")
    ),
    timestamp_jitter_s=LOAD_CELL_JITTER_S,
)
MOCAP = StreamSpec(
    "mocap",
    100.0,
    tuple(
        ChannelSpec(f"{m}_{ax}_mm", "mm", -5000.0, 5000.0, noise_sd_max=1.0, side=marker_side(m),
                    role="marker", part=m, axis=ax)
        for m in BENCH_MARKERS
        for ax in AXES
    ),
    max_dropout_fraction=0.03,
    timestamp_jitter_s=MOCAP_JITTER_S,
)

BENCH_INFO = StationInfo("bench", "Sensor test bench (load cells + motion capture)", (LOAD_CELLS, MOCAP), ())


def _quantize(x: float, q: float) -> float:
    return round(x / q) * q


class BenchStation:
    """Seeded simulated bench.  ``read`` integrates nothing (the bench is at rest) but emits samples on time."""

    info = BENCH_INFO

    def __init__(self, seed: int, *, dropout_p: float = 0.002, marker_gap_p: float = 0.001) -> None:
        self.rng = np.random.default_rng(seed)
        rng = self.rng
        self.tare_offset_lb = {side: float(rng.uniform(-1.5, 1.5)) for side in ("left", "right")}
        self.drift_lb_per_s = {side: float(rng.normal(0.0, 0.01 / 60.0)) for side in ("left", "right")}
        self.marker_pos_mm = {
            m: (float(rng.uniform(-300, 300)), float(rng.uniform(-300, 300)), float(rng.uniform(50, 1000)))
            for m in BENCH_MARKERS
        }
        self.marker_gap_p = marker_gap_p
        self.timing = {
            "load_cells": StreamTiming(60.0, rng, drift_ppm=float(rng.normal(0, 50)), jitter_s=LOAD_CELL_JITTER_S,
                                       dropout_p=dropout_p),
            "mocap": StreamTiming(100.0, rng, drift_ppm=float(rng.normal(0, 20)), jitter_s=MOCAP_JITTER_S,
                                  dropout_p=dropout_p),
        }
        self._stuck: dict[str, Mapping[str, float]] = {}
        self._lock = threading.Lock()
        self.safe_calls = 0
        #: what the simulator exposes about itself (RunContext.sim): its true tare offsets, noise and dropouts
        self.sim = SimHooks(truth=self.truth)

    # -- Station -------------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        for timing in self.timing.values():
            timing.start(t_s)

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        out: list[Sample] = []
        with self._lock:
            for ts in self.timing["load_cells"].due(t_s):
                out.append(self._emit("load_cells", ts, self._load_cells(ts)))
            for ts in self.timing["mocap"].due(t_s):
                out.append(self._emit("mocap", ts, self._mocap(ts)))
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        if commands:
            raise ValueError("the bench has no actuators")

    def safe(self) -> None:
        self.safe_calls += 1

    def stop(self) -> None:
        pass

    # -- faults and truth ------------------------------------------------------------------------------
    def inject_fault(self, stream: str, kind: str | None) -> None:
        with self._lock:
            self.timing[stream].inject_fault(kind)
            self._stuck.pop(stream, None)

    def truth(self) -> dict[str, object]:
        return {
            "tare_offset_lb": dict(self.tare_offset_lb),
            "load_cell_noise_sd_lb": LOAD_CELL_NOISE_SD_LB,
            "marker_noise_rms_mm": MOCAP_NOISE_RMS_MM,
            "emitted": {k: v.emitted for k, v in self.timing.items()},
            "dropped": {k: v.dropped for k, v in self.timing.items()},
        }

    # -- physics ---------------------------------------------------------------------------------------
    def _emit(self, stream: str, ts: float, values: dict[str, float]) -> Sample:
        fault = self.timing[stream].fault
        if fault == "stuck":
            values = dict(self._stuck.setdefault(stream, values))
        elif fault == "out_of_range":
            name = next(iter(values))
            values = {**values, name: 1e6}
        return Sample(stream, ts, values)

    def _load_cells(self, ts: float) -> dict[str, float]:
        out = {}
        for side in ("left", "right"):
            f = self.tare_offset_lb[side] + self.drift_lb_per_s[side] * ts + self.rng.normal(0.0, LOAD_CELL_NOISE_SD_LB)
            f = min(max(f, -LOAD_CELL_FULL_SCALE_LB), LOAD_CELL_FULL_SCALE_LB)
            out[f"{side}_force_lb"] = _quantize(f, LOAD_CELL_RESOLUTION_LB)
        return out

    def _mocap(self, ts: float) -> dict[str, float]:
        out = {}
        noise = self.rng.normal(0.0, MOCAP_NOISE_RMS_MM / math.sqrt(3.0), size=3 * len(BENCH_MARKERS))
        for i, m in enumerate(BENCH_MARKERS):
            gap = self.rng.random() < self.marker_gap_p
            for j, ax in enumerate("xyz"):
                v = math.nan if gap else _quantize(self.marker_pos_mm[m][j] + noise[3 * i + j], MOCAP_RESOLUTION_MM)
                out[f"{m}_{ax}_mm"] = v
        return out
