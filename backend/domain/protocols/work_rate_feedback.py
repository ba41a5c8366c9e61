"""The inner loop shared by the Lokomat protocols: passive calibration, the work-rate estimate, the display.

Thesis Fig. 4.11 (section 4.3.10): the subject sees a target work rate and the estimate of their own active
work rate on a screen and adjusts their effort.  This module holds the parts that ``max_effort``, ``set``, ``iet``
(chapter 4) and ``vo2_identification``/``vo2_control`` (chapter 5, whose plant contains this loop, Fig. 5.3)
share:

* :class:`PassiveCollector` keeps the orthosis samples of the primary passive phase after a settling time and
  calibrates the passive force model at its end (thesis 4.3.5-4.3.8, ``calibrate_passive_model``);
* :class:`WorkRateFeedback` feeds every orthosis sample to the runtime estimator (eqs. 4.9-4.41) and says
  which estimate the display shows (``feedback_estimate``, below), and builds the display actuator commands the
  simulated subject (and a real screen) reacts to;
* :func:`true_active_work_rate_w` reads the simulated subject's true active work rate from
  ``ctx.sim.truth_now()`` (never a measured channel: the runs record it as the labelled ``sim_truth_work_rate``
  stream, results report it in their ``sim_truth`` block; on a real station ``ctx.sim`` is ``None`` and there is
  none).

The running statistics (``TrackingStats``, ``RunningMean``) and ``json_safe``/``rounded`` live in
:mod:`backend.domain.protocols.util`; the walking loop that holds these parts is :mod:`.work_rate_walk`.

Which estimate drives the biofeedback (``feedback_estimate``):

* ``"active"`` (default, the one docs/work_rate.md recommends): the signed, gait-phase-resolved estimate of
  :mod:`backend.domain.analysis.active_power` (eq. WR.7), with its sd.  Its bias is bounded and stated (docs/
  work_rate.md: within +-5 % of the true active power and +-0.5 W in passive walking over S1-S3, SET and IET, at
  5 and 100 Hz); it falls back to ``"corrected"`` when the calibration has no phase model.
* ``"corrected"``: the rectification-corrected estimate of
  ``backend.domain.analysis.work_rate`` (our extension).  The thesis's estimate (eq. 4.41) removes the passive
  offset, which is right at zero power but reads low by up to that offset once the subject works (docs/
  work_rate.md: a subject truly at 14 W reads ~7-8 W).  That error is nearly *additive*, so a target set as a
  fraction of a maximum measured with the same estimate (thesis 4.3.11: 40 % in the SET) is not that fraction
  of the subject's true maximum; the corrected estimate's error is nearly *proportional* (-15..-20 % at 5 Hz,
  a few % at 100 Hz), so fractions of the maximum keep their meaning.  Measured in
  docs/protocols_work_rate_vo2.md.
* ``"thesis"``: the thesis's estimate exactly (eq. 4.41), to reproduce the thesis's scheme.

Both are always recorded and reported, with the simulator's truth when there is one.

A station without an orthosis stream but with a ``work_rate`` stream (``work_rate_w``: the stand-in of
``sim_devices.vo2.work_rate_follower``, or any device that estimates the work rate itself) is used as it is:
its value is both estimates, and there is nothing to calibrate.

Plain Python per sample (the estimator's own step is plain Python too); numpy only in the calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

from backend.domain.analysis.active_power import ActivePowerTracker
from backend.domain.analysis.passive_force_model import (
    PassiveCalibration,
    calibrate_passive_model,
    samples_to_arrays,
    validation_half,
)
from backend.domain.analysis.work_rate import ORTHOSIS_STREAM, WorkRateEstimator, display_bias_range_w
from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec

__all__ = [
    "DIRECT_STREAM", "MAXIMAL_EFFORT_TARGET_W", "SIM_TRUTH_STREAM", "WORK_RATE_RECORD", "FeedbackSample",
    "PassiveCollector", "WorkRateFeedback", "check_work_rate_station", "display_commands", "display_frame",
    "sample_rate_hz", "sim_truth_record_spec", "true_active_work_rate_w", "true_value", "work_rate_record_spec",
]

FeedbackEstimate = Literal["active", "corrected", "thesis"]
#: stream of a station that delivers a work-rate estimate itself
DIRECT_STREAM = "work_rate"
DIRECT_CHANNEL = "work_rate_w"
#: the Lokomat's display actuators (sim_devices/lokomat/station.py)
DISPLAY_ACTUATORS = ("gait_speed_m_s", "target_work_rate_w", "estimate_work_rate_w", "estimate_visible")
#: a target the simulated subject cannot reach asks for a maximal effort (the top of the actuator's range)
MAXIMAL_EFFORT_TARGET_W = 500.0
#: derived stream recorded by the protocols: one row per orthosis sample once the estimator runs
WORK_RATE_RECORD = "work_rate_estimate"
#: labelled simulator truth, recorded only on a simulated station (``ctx.sim``): one row per estimate row
SIM_TRUTH_STREAM = "sim_truth_work_rate"
SIM_TRUTH_CHANNEL = "active_work_rate_w"


def work_rate_record_spec(rate_hz: float) -> StreamSpec:
    """The estimates, the target and the session time of the tick that computed them (``tick_t_s``: the phase
    a row belongs to, as the run saw it; a sample's own time can fall a jitter before its phase's first tick)."""
    return StreamSpec(
        WORK_RATE_RECORD,
        rate_hz,
        (
            ChannelSpec("target_w", "W", 0.0, 500.0, role="reference"),
            ChannelSpec("estimate_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("corrected_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("displayed_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("raw_w", "W", 0.0, 2000.0, role="estimate"),
            ChannelSpec("active_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("active_sd_w", "W", 0.0, 500.0, role="estimate"),
            ChannelSpec("tick_t_s", "s", 0.0, 1e6, role="status"),
        ),
    )


def sim_truth_record_spec(rate_hz: float) -> StreamSpec:
    """The simulated subject's true active work rate (``ctx.sim.truth_now()``), never a measurement: rows only on
    a simulated station, at the times of the estimate rows (the truth of the tick that computed them)."""
    return StreamSpec(
        SIM_TRUTH_STREAM, rate_hz, (ChannelSpec(SIM_TRUTH_CHANNEL, "W", -500.0, 2000.0, role="status"),)
    )


def check_work_rate_station(info: StationInfo) -> None:
    """Raise ValueError when the station offers neither orthosis forces/angles nor a work-rate estimate, or
    lacks the display actuators."""
    names = {s.name for s in info.streams}
    if ORTHOSIS_STREAM not in names and DIRECT_STREAM not in names:
        raise ValueError(
            f"station {info.name} has neither an {ORTHOSIS_STREAM!r} nor a {DIRECT_STREAM!r} stream"
        )
    acts = {a.name for a in info.actuators}
    missing = [a for a in DISPLAY_ACTUATORS if a not in acts]
    if missing:
        raise ValueError(f"station {info.name} lacks the actuators {missing}")


def sample_rate_hz(info: StationInfo) -> float:
    for s in info.streams:
        if s.name in (ORTHOSIS_STREAM, DIRECT_STREAM):
            return s.rate_hz
    return 5.0


# ------------------------------------------------------------------------------------------ calibration


class PassiveCollector:
    """Orthosis samples of the primary passive phase, from ``settle_s`` after its start (the treadmill and the
    reference gait reach their speed, the subject settles), for the passive model of thesis 4.3.5."""

    def __init__(self, settle_s: float) -> None:
        self.settle_s = settle_s
        self.samples: list[Sample] = []
        self._t_from: float | None = None

    def start(self, t_s: float) -> None:
        self.samples = []
        self._t_from = t_s + self.settle_s

    def add(self, samples: Sequence[Sample]) -> None:
        t_from = self._t_from
        if t_from is None:
            return
        for s in samples:
            if s.stream == ORTHOSIS_STREAM and s.t_s >= t_from:
                self.samples.append(s)

    def stop(self) -> None:
        self._t_from = None

    def calibrate(self) -> PassiveCalibration:
        """Fit and choose the passive model (first half fits, second validates; thesis 4.3.5, 4.5)."""
        if len(self.samples) < 40:
            raise ValueError(
                f"only {len(self.samples)} passive orthosis samples: the passive phase was too short "
                f"or the sensors were silent"
            )
        t, values = samples_to_arrays(self.samples)
        return calibrate_passive_model(t, values)

    def validation_data(self) -> dict[str, Any]:
        """The validation half (thesis Table 4.2's own-session data), as arrays per channel."""
        t, values = samples_to_arrays(self.samples)
        return validation_half(t, values)[1]


# ------------------------------------------------------------------------------------------ estimate


@dataclass(frozen=True, slots=True)
class FeedbackSample:
    """One estimate: the thesis's (eq. 4.41), the corrected one, the signed active one (eq. WR.7) with its sd,
    and the one the display shows."""

    t_s: float
    estimate_w: float
    corrected_w: float
    displayed_w: float
    raw_w: float
    active_w: float = math.nan
    active_sd_w: float = math.nan


class WorkRateFeedback:
    """Estimator and display of the inner loop (thesis Fig. 4.11); see the module docstring."""

    def __init__(self, info: StationInfo, feedback_estimate: FeedbackEstimate = "active") -> None:
        names = {s.name for s in info.streams}
        self.direct = ORTHOSIS_STREAM not in names and DIRECT_STREAM in names
        self.feedback_estimate = feedback_estimate
        self.calibration: PassiveCalibration | None = None
        self._est: WorkRateEstimator | None = None
        self._active: ActivePowerTracker | None = None
        self.last: FeedbackSample | None = None
        self._warm: list[Sample] = []

    @property
    def ready(self) -> bool:
        return self.direct or self._est is not None

    def set_calibration(self, cal: PassiveCalibration, warm_up: Sequence[Sample] = ()) -> None:
        """Use this passive model from now on; ``warm_up`` (the last passive samples) starts the filter."""
        self.calibration = cal
        self._est = cal.estimator()
        self._active = cal.active.tracker() if cal.active is not None else None
        for s in warm_up:
            if s.stream == ORTHOSIS_STREAM:
                self._est.update(s.t_s, s.values)
                if self._active is not None:
                    self._active.update(s.t_s, s.values)

    def update(self, samples: Sequence[Sample]) -> list[FeedbackSample]:
        """Feed new samples; return the estimates they produced (one per orthosis sample, after the first)."""
        out: list[FeedbackSample] = []
        if self.direct:
            for s in samples:
                if s.stream == DIRECT_STREAM:
                    v = s.values.get(DIRECT_CHANNEL)
                    if v is not None and math.isfinite(v):
                        fs = FeedbackSample(s.t_s, v, v, v, v)
                        out.append(fs)
                        self.last = fs
            return out
        est = self._est
        if est is None:
            return out
        choice = self.feedback_estimate
        trk = self._active
        for s in samples:
            if s.stream != ORTHOSIS_STREAM:
                continue
            a = trk.update(s.t_s, s.values) if trk is not None else None
            r = est.update(s.t_s, s.values)
            if r is None:
                continue
            corrected = r.corrected_w if r.corrected_w is not None else r.estimate_w
            active = a.active_w if a is not None else math.nan
            active_sd = a.sd_w if a is not None else math.nan
            if choice == "thesis":
                shown = r.estimate_w
            elif choice == "active" and a is not None:
                shown = active
            else:
                shown = corrected
            fs = FeedbackSample(r.t_s, r.estimate_w, corrected, shown, r.raw_w, active, active_sd)
            out.append(fs)
            self.last = fs
        return out

    @property
    def displayed_w(self) -> float | None:
        return None if self.last is None else self.last.displayed_w

    @property
    def displayed_sd_w(self) -> float | None:
        """The sd of the displayed estimate when it is the active one (the others state no sd), else None."""
        last = self.last
        if last is None or self.feedback_estimate != "active" or not math.isfinite(last.active_sd_w):
            return None
        return last.active_sd_w if last.displayed_w == last.active_w else None

    def bias_range_w(self, level_w: float) -> tuple[float, float] | None:
        """Expected noise-rectification bias of the thesis's estimate at ``level_w`` (eqs. 4.33-4.41), for the
        clinician next to the estimate; ``None`` without a calibration."""
        if self.calibration is None:
            return None
        return display_bias_range_w(level_w, self.calibration.segment_residual_sd_w)


def display_commands(
    walking_speed_m_s: float, target_w: float, estimate_w: float | None, visible: bool
) -> dict[str, float]:
    """Every display actuator, written every control period (the runner holds nothing for us)."""
    return {
        "gait_speed_m_s": walking_speed_m_s,
        "target_work_rate_w": max(0.0, target_w),
        "estimate_work_rate_w": 0.0 if estimate_w is None else max(-200.0, min(500.0, estimate_w)),
        "estimate_visible": 1.0 if (visible and estimate_w is not None) else 0.0,
    }


def display_frame(
    target_w: float | None,
    estimate_w: float | None,
    scale_max_w: float,
    message: str = "",
    band_fraction: float = 0.1,
    estimate_sd_w: float | None = None,
) -> dict[str, Any]:
    """The patient display's object (frontend_static/js/display.js): target, estimate (with its sd when it has
    one: the active estimate, shown as "+- sd"), +-10 % band, scale."""
    band = None
    if target_w is not None and target_w > 0.0:
        band = [round(target_w * (1.0 - band_fraction), 2), round(target_w * (1.0 + band_fraction), 2)]
    return {
        "unit": "W",
        "target": None if target_w is None else round(target_w, 2),
        "estimate": None if estimate_w is None else round(estimate_w, 2),
        "estimate_sd": None if (estimate_w is None or estimate_sd_w is None) else round(estimate_sd_w, 2),
        "band": band,
        "scale_max": round(scale_max_w, 1),
        "message": message,
    }


# ------------------------------------------------------------------------------------------ sim truth


def true_active_work_rate_w(truth_now: Mapping[str, Any]) -> float:
    """The simulated subject's true active work rate in ``sim.truth_now()``: the Lokomat station's own dict, or
    a composite station's dict keyed by part name (the part that has it); NaN when none has it."""
    v = truth_now.get(SIM_TRUTH_CHANNEL)
    if v is None:
        for part in truth_now.values():
            if isinstance(part, Mapping) and SIM_TRUTH_CHANNEL in part:
                v = part[SIM_TRUTH_CHANNEL]
                break
    return math.nan if v is None else float(v)


def true_value(truth: Mapping[str, Any] | None, key: str) -> Any:
    """``key`` of a simulated station's ``truth()`` as the record stores it (``record.sim_truth``): its own
    dict, or a composite station's parts (keyed by part name); ``None`` when absent or on a real station."""
    if truth is None:
        return None
    if key in truth:
        return truth[key]
    for part in truth.values():
        if isinstance(part, Mapping) and key in part:
            return part[key]
    return None
