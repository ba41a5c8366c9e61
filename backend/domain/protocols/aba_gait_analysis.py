"""``aba_gait``'s analysis steps, pure functions of sample arrays: shared by the run (off the loop: the live
detector's calibration, the therapist's profile a following trainer B uses) and by ``compute(record)`` (the
block analyses and the learnt profile of the results).

The per-block gait analysis (the results, Table II) is Zeni et al.'s coordinate method (``detect_gait_events``; the
simulated walkers' Table II columns are reproduced through it) and the paretic cycles with NDT eqs. 12-13
(``cycles_from_events``), then split by phase (``split_by_phase``, ``phase_summaries``).  The heel strikes that time
the ropes come from the foot-speed detector validated against force plates (``detect_foot_speed_events``, as in
``/gait/analyze``), live and in the therapist's learnt profile alike, so that a profile is replayed against the
event it was learnt on.
"""

from __future__ import annotations

import math
import struct
from array import array
from bisect import bisect_left
from operator import itemgetter
from typing import Any, Mapping, Sequence

import numpy as np

from backend.domain.analysis.asymmetry import cycles_from_events, phase_summaries, split_by_phase
from backend.domain.analysis.force_profile import ForceProfile, build_expert_profiles
from backend.domain.analysis.gait_events import GaitEvents, detect_gait_events
from backend.domain.analysis.gait_foot_speed import detect_foot_speed_events
from backend.domain.analysis.live_gait import LiveAxes
from backend.domain.devices.base import Side
from backend.domain.protocols.aba_gait_params import ANALYSIS_MARKERS

#: marker name -> (n, 3) coordinates (mm)
MarkerArrays = Mapping[str, np.ndarray]


def analysis_markers(channel_names: Sequence[str]) -> list[str]:
    """The analysis markers a mocap stream has (``<MARKER>_x_mm`` channels), in ``ANALYSIS_MARKERS`` order."""
    present = {c[: -len("_x_mm")] for c in channel_names if c.endswith("_x_mm")}
    return [m for m in ANALYSIS_MARKERS if m in present]


class SampleBuffer:
    """Append-only rows of floats (plain ``array('d')``: no numpy per sample), for the run's own use (the
    live calibration, the therapist's profile); the results read the record instead.

    The rows are kept interleaved in one array (``len(names)`` values per sample), so that a sample is one
    ``frombytes`` of its packed doubles on the loop (a motion-capture frame has 48 columns: 48 appends cost ~10 us,
    ``extend`` ~5 us, this ~2 us per frame, the same bits); a window's columns are cut from a copy of its rows, off
    the loop."""

    def __init__(self, names: Sequence[str]) -> None:
        self.t = array("d")
        self.names = tuple(names)
        self._rows = array("d")
        self._row = itemgetter(*self.names) if len(self.names) > 1 else None
        self._pack = struct.Struct(f"{len(self.names)}d").pack

    def __getstate__(self) -> dict[str, Any]:
        """Picklable, as the plain columns were (the packer is made again)."""
        return {"t": self.t, "names": self.names, "_rows": self._rows}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["names"])  # type: ignore[misc]
        self.t, self._rows = state["t"], state["_rows"]

    def add(self, t: float, values: Mapping[str, float]) -> None:
        """One sample; a name it lacks is NaN."""
        self.t.append(t)
        get = self._row
        if get is not None:
            try:
                self._rows.frombytes(self._pack(*get(values)))  # every name present: the usual sample, in C
                return
            except KeyError:
                pass
        self._rows.frombytes(self._pack(*[values.get(n, math.nan) for n in self.names]))

    def add_row(self, t: float, row: Sequence[float]) -> None:
        """One sample as its values in the order of ``names`` (every name)."""
        self.t.append(t)
        self._rows.frombytes(self._pack(*row))

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Copies of the samples with ``t0 <= t < t1``.  Safe from a worker thread while the loop appends: no
        buffer is exported (an exported ``array`` cannot grow), the rows are copied by one slice."""
        i0, i1 = bisect_left(self.t, t0), bisect_left(self.t, t1)
        m = len(self.names)
        if i1 <= i0:
            return np.empty(0), {n: np.empty(0) for n in self.names}
        rows = np.frombuffer(self._rows[i0 * m:i1 * m], dtype=float).reshape(i1 - i0, m)
        return _copy(self.t, i0, i1), {n: rows[:, j].copy() for j, n in enumerate(self.names)}

    def markers(self, names: Sequence[str], t0: float, t1: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The window's marker coordinates, ``(t, {marker: (n, 3)})``."""
        t, cols = self.window(t0, t1)
        return t, {m: np.stack([cols[f"{m}_{a}_mm"] for a in "xyz"], axis=1) for m in names}


def _copy(col: array, i0: int, i1: int) -> np.ndarray:
    """``col[i0:i1]`` as a numpy array of its own (one slice of the ``array``: no buffer stays exported)."""
    return np.frombuffer(col[i0:i1], dtype=float) if i1 > i0 else np.empty(0)


def fit_live_axes(t: np.ndarray, markers: MarkerArrays, names: Sequence[str]) -> tuple[GaitEvents, LiveAxes]:
    """The offline gait-event detection of a calibration window and the live detector's axes from it (runs in
    the session's worker thread under RealClock)."""
    ev = detect_gait_events(t, dict(markers))
    return ev, LiveAxes.from_events(ev, list(names))


def learn_expert_profiles(t_mocap: np.ndarray, markers: MarkerArrays, t_force: np.ndarray,
                          left_lb: np.ndarray, right_lb: np.ndarray) -> dict[str, ForceProfile]:
    """The therapist's expert profile per side from one B phase (NDT section III): the gait events of the
    phase's markers (foot-speed heel strikes, the live detector's rule), then each rope's tared force against the
    opposite heel strikes (``build_expert_profiles``).  ValueError when the phase gives no profile."""
    ev = detect_foot_speed_events(t_mocap, dict(markers)).events
    return build_expert_profiles(t_force, left_lb, right_lb, ev.left_hs, ev.right_hs)


def learn_from_buffers(mocap: SampleBuffer, forces: SampleBuffer, names: Sequence[str], t0: float,
                       t1: float) -> dict[str, ForceProfile]:
    """:func:`learn_expert_profiles` over the run's own copies of one B phase (``t0 <= t < t1``), windowed in the
    worker thread (a 360 s B is 36 000 mocap frames: copying them on the loop would take several periods)."""
    t_m, markers = mocap.markers(names, t0, t1)
    t_f, cols = forces.window(t0, t1)
    return learn_expert_profiles(t_m, markers, t_f, cols["left"], cols["right"])


def block_analysis(t: np.ndarray, markers: MarkerArrays, paretic: Side, guide: str,
                   bounds: Mapping[str, tuple[float, float]]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Per-phase summaries and per-cycle rows of one A-B-A block from its markers (the whole block at once, so
    that the detector sees every stride; a cycle straddling a phase change belongs to neither phase).

    Returns ``({"phases": {A1|B|A2: {index: {mean, sd, n}}}, "rejected_cycles", "stride_period_s"}, rows)``.
    ValueError when the block's markers give no gait events."""
    ev = detect_gait_events(t, dict(markers))
    cycles, rejected = cycles_from_events(ev, paretic)
    by_phase = split_by_phase(cycles, dict(bounds))
    summary = {"phases": phase_summaries(by_phase), "rejected_cycles": rejected,
               "stride_period_s": finite_or_none(ev.stride_period_s)}
    rows = [{"guide": guide, "phase": part, "t_end_s": c.t_end_s, "asym_sp_pct": finite_or_none(c.asym_sp_pct),
             "asym_sl_pct": finite_or_none(c.asym_sl_pct)} for part, cs in by_phase.items() for c in cs]
    return summary, rows


def finite_or_none(x: float) -> float | None:
    """``x`` as JSON can carry it (NaN and infinities are not JSON)."""
    return float(x) if math.isfinite(x) else None
