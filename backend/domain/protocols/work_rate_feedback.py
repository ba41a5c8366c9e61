"""The inner loop shared by the Lokomat protocols: passive calibration, the work-rate estimate, the display.

Thesis Fig. 4.11 (section 4.3.10): the subject sees a target work rate and the estimate of their own active
work
rate on a screen and adjusts their effort.  This module holds the parts that ``max_effort``, ``set``, ``iet``
(chapter 4) and ``vo2_identification``/``vo2_control`` (chapter 5, whose plant contains this loop, Fig. 5.3)
share:

* :class:`PassiveCollector` keeps the orthosis samples of the primary passive phase after a settling time and
  calibrates the passive force model at its end (thesis 4.3.5-4.3.8, ``calibrate_passive_model``);
* :class:`WorkRateFeedback` feeds every orthosis sample to the runtime estimator (eqs. 4.9-4.41) and says
  which
  estimate the display shows (``feedback_estimate``, below), and builds the display actuator commands the
  simulated subject (and a real screen) reacts to;
* :class:`TrackingStats` accumulates the RMSE and the fraction of time within +-10 % of the target;
* :func:`truth_probe` finds a simulated station's ground truth of the active work rate (never a measured
  channel: results report it as *simulator truth*).

Which estimate drives the biofeedback (``feedback_estimate``):

* ``"corrected"`` (default, our choice): the rectification-corrected estimate of
  ``backend.domain.analysis.work_rate`` (our extension).  The thesis's estimate (eq. 4.41) removes the passive
  offset, which is right at zero power but reads low by up to that offset once the subject works (docs/
  work_rate.md: a subject truly at 14 W reads ~7-8 W).  That error is nearly *additive*, so a target set as a
  fraction of a maximum measured with the same estimate (thesis 4.3.11: 40 % in the SET) is not that fraction
  of the subject's true maximum; the corrected estimate's error is nearly *proportional* (-15..-20 % at 5 Hz,
  a
  few % at 100 Hz), so fractions of the maximum keep their meaning.  Measured in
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
from typing import Any, Callable, Literal, Mapping, Sequence

from backend.domain.analysis.passive_force_model import (
    PassiveCalibration,
    calibrate_passive_model,
    samples_to_arrays,
    validation_half,
)
from backend.domain.analysis.work_rate import ORTHOSIS_STREAM, WorkRateEstimator, display_bias_range_w
from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec

FeedbackEstimate = Literal["corrected", "thesis"]
#: stream of a station that delivers a work-rate estimate itself
DIRECT_STREAM = "work_rate"
DIRECT_CHANNEL = "work_rate_w"
#: the Lokomat's display actuators (sim_devices/lokomat/station.py)
DISPLAY_ACTUATORS = ("gait_speed_m_s", "target_work_rate_w", "estimate_work_rate_w", "estimate_visible")
#: a target the simulated subject cannot reach asks for a maximal effort (the top of the actuator's range)
MAXIMAL_EFFORT_TARGET_W = 500.0
#: derived stream recorded by the protocols: one row per orthosis sample once the estimator runs
WORK_RATE_RECORD = "work_rate_estimate"


def work_rate_record_spec(rate_hz: float) -> StreamSpec:
    return StreamSpec(
        WORK_RATE_RECORD,
        rate_hz,
        (
            ChannelSpec("target_w", "W", 0.0, 500.0, role="reference"),
            ChannelSpec("estimate_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("corrected_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("displayed_w", "W", -200.0, 500.0, role="estimate"),
            ChannelSpec("raw_w", "W", 0.0, 2000.0, role="estimate"),
        ),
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
    """One estimate: the thesis's (eq. 4.41), the corrected one, and the one the display shows."""

    t_s: float
    estimate_w: float
    corrected_w: float
    displayed_w: float
    raw_w: float


class WorkRateFeedback:
    """Estimator and display of the inner loop (thesis Fig. 4.11); see the module docstring."""

    def __init__(self, info: StationInfo, feedback_estimate: FeedbackEstimate = "corrected") -> None:
        names = {s.name for s in info.streams}
        self.direct = ORTHOSIS_STREAM not in names and DIRECT_STREAM in names
        self.feedback_estimate = feedback_estimate
        self.calibration: PassiveCalibration | None = None
        self._est: WorkRateEstimator | None = None
        self.last: FeedbackSample | None = None
        self._warm: list[Sample] = []

    @property
    def ready(self) -> bool:
        return self.direct or self._est is not None

    def set_calibration(self, cal: PassiveCalibration, warm_up: Sequence[Sample] = ()) -> None:
        """Use this passive model from now on; ``warm_up`` (the last passive samples) starts the filter."""
        self.calibration = cal
        self._est = cal.estimator()
        for s in warm_up:
            if s.stream == ORTHOSIS_STREAM:
                self._est.update(s.t_s, s.values)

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
        thesis = self.feedback_estimate == "thesis"
        for s in samples:
            if s.stream != ORTHOSIS_STREAM:
                continue
            r = est.update(s.t_s, s.values)
            if r is None:
                continue
            corrected = r.corrected_w if r.corrected_w is not None else r.estimate_w
            fs = FeedbackSample(
                r.t_s, r.estimate_w, corrected, r.estimate_w if thesis else corrected, r.raw_w
            )
            out.append(fs)
            self.last = fs
        return out

    @property
    def displayed_w(self) -> float | None:
        return None if self.last is None else self.last.displayed_w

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
) -> dict[str, Any]:
    """The patient display's object (frontend_static/js/display.js): target, estimate, +-10 % band, scale."""
    band = None
    if target_w is not None and target_w > 0.0:
        band = [round(target_w * (1.0 - band_fraction), 2), round(target_w * (1.0 + band_fraction), 2)]
    return {
        "unit": "W",
        "target": None if target_w is None else round(target_w, 2),
        "estimate": None if estimate_w is None else round(estimate_w, 2),
        "band": band,
        "scale_max": round(scale_max_w, 1),
        "message": message,
    }


# ------------------------------------------------------------------------------------------ statistics


class TrackingStats:
    """RMSE and fraction within +-``band`` of the target, sample by sample (plain Python)."""

    __slots__ = ("band", "n", "sse", "se", "inside", "sum_value", "sum_target")

    def __init__(self, band: float = 0.1) -> None:
        self.band = band
        self.n = 0
        self.sse = 0.0
        self.se = 0.0
        self.inside = 0
        self.sum_value = 0.0
        self.sum_target = 0.0

    def add(self, target: float, value: float) -> None:
        if not (math.isfinite(target) and math.isfinite(value)):
            return
        e = value - target
        self.n += 1
        self.sse += e * e
        self.se += e
        self.sum_value += value
        self.sum_target += target
        if abs(e) <= self.band * abs(target):
            self.inside += 1

    def to_dict(self, digits: int = 3) -> dict[str, float | int | None]:
        if self.n == 0:
            return {
                "rmse_w": None,
                "within_10pct_fraction": None,
                "mean_error_w": None,
                "mean_w": None,
                "mean_target_w": None,
                "n": 0,
            }
        return {
            "rmse_w": round(math.sqrt(self.sse / self.n), digits),
            "within_10pct_fraction": round(self.inside / self.n, digits),
            "mean_error_w": round(self.se / self.n, digits),
            "mean_w": round(self.sum_value / self.n, digits),
            "mean_target_w": round(self.sum_target / self.n, digits),
            "n": self.n,
        }


class RunningMean:
    __slots__ = ("n", "total")

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0

    def add(self, x: float | None) -> None:
        if x is not None and math.isfinite(x):
            self.n += 1
            self.total += x

    @property
    def mean(self) -> float | None:
        return self.total / self.n if self.n else None


# ------------------------------------------------------------------------------------------ sim truth


def truth_probe(station: Any) -> Callable[[], Mapping[str, Any]] | None:
    """A callable returning the simulated orthosis's ground truth (a dict with ``active_work_rate_w``), or
    ``None`` for a station without one (a real device).  Looks into a composite station's parts."""
    parts = getattr(station, "parts", None)
    candidates = list(parts) if parts else [station]
    for part in candidates:
        fn = getattr(part, "truth", None)
        if not callable(fn):
            continue
        try:
            d = fn()
        except Exception:  # noqa: BLE001 - a truth hook must never break a session
            continue
        if isinstance(d, Mapping) and "active_work_rate_w" in d:
            return fn
    return None


def json_safe(obj: Any) -> Any:
    """Results are stored and served as JSON: non-finite floats become ``None``, numpy scalars and tuples
    plain
    Python (a NaN in a response would make the API fail)."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if obj is None or isinstance(obj, (str, bool)):
        return obj
    kind = getattr(getattr(obj, "dtype", None), "kind", None)  # numpy scalars
    if kind == "b":
        return bool(obj)
    if kind in ("i", "u") or (kind is None and isinstance(obj, int)):
        return int(obj)
    try:
        f = float(obj)
    except (TypeError, ValueError):
        return str(obj)
    return f if math.isfinite(f) else None


def rounded(x: float | None, digits: int = 3) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)
