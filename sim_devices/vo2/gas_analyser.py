"""Simulated breath-by-breath gas analyser with chest-belt heart rate (the MetaMax 3B of thesis 5.3.1).

``GasAnalyserStation`` implements the Station Protocol of ``backend.domain.devices.base``.  Streams:

- ``breath``: one sample per breath at the breath's end (irregular times, thesis 5.3.3) with ``vo2_ml_min``,
  ``vco2_ml_min`` and ``ve_l_min`` (minute ventilation, which shows hyperventilation).  Its nominal rate is
  the subject's mean breathing rate at rest (about 0.26 Hz; faster when walking) and the watchdog allows 6
  nominal periods (about 23 s) of silence: breaths are irregular, but such a silence is a disconnected mask or
  analyser;
- ``heart_rate``: ``hr_bpm`` at 1 Hz from the chest belt (respiratory sinus arrhythmia, beat noise, dropouts).

No actuators.  The subject's metabolic load comes from two callables given at construction (or later with
:meth:`connect`): ``work_rate_source(t_s) -> W``, the subject's *actual* active mechanical work rate (the
composite with the orthosis station wires it to the orthosis subject's ground truth, never to the estimate),
and ``walking_source(t_s) -> bool``, whether the orthosis is walking the subject (``None``: always walking).
Both are called once per ``read`` and held over that read's interval.

Fault injection (``inject_fault(stream, kind)``, kind in ``"silent"``, ``"stuck"``, ``"out_of_range"``, or
``None`` to clear) and ground truth (``truth()``: the kinetics' true VO2, its components, hyperventilation
state, the subject's drawn parameters) are for tests and honest comparison; truth is never a measured channel.
Protocols reach the truth through the typed hooks ``self.sim`` (``SimHooks``: ``truth`` at the end of a run,
``truth_now`` the instantaneous true VO2, heart rate and the work rate the subject metabolises), never by
looking attributes up.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.stream_timing import FAULT_KINDS, StreamTiming
from sim_devices.vo2.breathing import Breath, BreathingPattern
from sim_devices.vo2.kinetics import Vo2Kinetics
from sim_devices.vo2.subjects import VirtualSubject

BREATH_STREAM = "breath"
HR_STREAM = "heart_rate"

BREATH_CHANNELS = (
    ChannelSpec("vo2_ml_min", "ml/min", 0.0, 8000.0, noise_sd_max=150.0),
    ChannelSpec("vco2_ml_min", "ml/min", 0.0, 9000.0, noise_sd_max=150.0),
    ChannelSpec("ve_l_min", "l/min", 0.0, 250.0),
)
HR_CHANNELS = (ChannelSpec("hr_bpm", "1/min", 25.0, 230.0, noise_sd_max=6.0),)


def gas_analyser_streams(breath_rate_hz: float = 1.0 / 3.8) -> tuple[StreamSpec, ...]:
    return (
        StreamSpec(
            BREATH_STREAM, breath_rate_hz, BREATH_CHANNELS, max_dropout_fraction=0.35, watchdog_periods=6.0,
            # the breathing rate is the person's (gamma-distributed breaths, CV 0.2): device_check accepts
            # +-50 % of the resting rate, which still catches an analyser losing every other breath
            rate_tolerance_fraction=0.5,
        ),
        StreamSpec(HR_STREAM, 1.0, HR_CHANNELS, max_dropout_fraction=0.03, watchdog_periods=3.0),
    )


class GasAnalyserStation:
    """Breath-by-breath VO2/VCO2/VE and heart rate of one virtual subject (see the module docstring)."""

    def __init__(
        self,
        subject: VirtualSubject,
        seed: int,
        work_rate_source: Callable[[float], float] | None = None,
        walking_source: Callable[[float], bool] | None = None,
        *,
        max_step_s: float = 0.5,
        hr_rsa_bpm: float = 2.5,
        hr_noise_bpm: float = 1.0,
    ) -> None:
        self.subject = subject
        self.seed = seed
        ss = np.random.SeedSequence(seed)
        kin_ss, br_ss, hr_ss = ss.spawn(3)
        self.kinetics = Vo2Kinetics(subject.kinetics, np.random.default_rng(kin_ss))
        self.breathing = BreathingPattern(subject.breathing, np.random.default_rng(br_ss))
        self._hr_rng = np.random.default_rng(hr_ss)
        self._hr_timing = StreamTiming(1.0, self._hr_rng, drift_ppm=20.0, jitter_s=0.005, dropout_p=0.005)
        self.info = StationInfo(
            name="gas_analyser",
            title=f"Breath-by-breath gas analyser and heart-rate belt ({subject.title})",
            streams=gas_analyser_streams(1.0 / subject.breathing.breath_period_rest_s),
        )
        self.work_rate_source = work_rate_source or (lambda t_s: 0.0)
        self.walking_source = walking_source
        self.max_step_s = max_step_s
        self.hr_rsa_bpm = hr_rsa_bpm
        self.hr_noise_bpm = hr_noise_bpm
        self._faults: dict[str, str] = {}
        self._last_values: dict[str, dict[str, float]] = {}
        self._t = 0.0
        self._started = False
        self._stopped = False
        self._breaths: list[Breath] = []
        self.keep_breaths = True
        #: the typed simulator hooks (RunContext.sim); a real analyser has none
        self.sim = SimHooks(truth=self.truth, truth_now=self.truth_now)

    # -- wiring ------------------------------------------------------------------------------------------
    def connect(
        self,
        work_rate_source: Callable[[float], float],
        walking_source: Callable[[float], bool] | None = None,
    ) -> None:
        """(Re)wire the subject's actual work rate (W) and walking state (e.g. to the orthosis station's
        truth).
        """
        self.work_rate_source = work_rate_source
        self.walking_source = walking_source

    def _inputs(self, t_s: float) -> tuple[float, bool]:
        wr = float(self.work_rate_source(t_s))
        walking = True if self.walking_source is None else bool(self.walking_source(t_s))
        if not math.isfinite(wr):
            wr = 0.0
        return (max(0.0, wr) if walking else 0.0), walking

    # -- Station Protocol -------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        wr, walking = self._inputs(t_s)
        self.kinetics.reset(t_s, wr, walking)
        self.breathing.reset(t_s, walking)
        self._hr_timing.start(t_s)
        self._t = t_s
        self._started = True
        self._stopped = False

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        if not self._started:
            self.start(t_s - period_s)
        if self._stopped or t_s <= self._t:
            return []
        wr, walking = self._inputs(t_s)
        out: list[Sample] = []
        kin = self.kinetics
        n = max(1, math.ceil((t_s - self._t) / self.max_step_s - 1e-9))
        dt = (t_s - self._t) / n
        for i in range(n):
            t_end = self._t + dt if i < n - 1 else t_s
            kin.step(t_end - self._t, wr, walking)
            for b in self.breathing.advance(t_end, kin):
                if self.keep_breaths:
                    self._breaths.append(b)
                if b.dropped:
                    continue
                smp = self._emit(
                    BREATH_STREAM,
                    b.t_s,
                    {
                        "vo2_ml_min": b.vo2_ml_min,
                        "vco2_ml_min": b.vco2_ml_min,
                        "ve_l_min": b.ve_l_min,
                    },
                )
                if smp is not None:
                    out.append(smp)
            for ts in self._hr_timing.due(t_end):
                smp = self._emit(HR_STREAM, ts, {"hr_bpm": self._hr_value(ts)})
                if smp is not None:
                    out.append(smp)
            self._t = t_end
        out.sort(key=lambda s: s.t_s)
        return out

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        if commands:
            raise ValueError(f"gas analyser has no actuators, got {sorted(commands)}")

    def safe(self) -> None:
        """Nothing to make safe: the analyser only measures (it keeps measuring for the recovery)."""

    def stop(self) -> None:
        self._stopped = True

    # -- sensors -----------------------------------------------------------------------------------------
    def _hr_value(self, t_s: float) -> float:
        kin = self.kinetics
        _, _, level = self.breathing.excess(t_s)
        # respiratory sinus arrhythmia at the breathing frequency (phase from the breath in progress)
        phase = 2.0 * math.pi * self.breathing.breath_phase(t_s)
        hr = kin.hr_bpm + self.subject.breathing.hyperventilation_hr_bpm * max(0.0, level)
        hr += self.hr_rsa_bpm * math.sin(phase) + self.hr_noise_bpm * float(self._hr_rng.standard_normal())
        return hr

    def _emit(self, stream: str, t_s: float, values: dict[str, float]) -> Sample | None:
        fault = self._faults.get(stream)
        if fault == "silent":
            return None
        if fault == "stuck":
            values = dict(self._last_values.get(stream, values))
        elif fault == "out_of_range":
            spec = self.info.stream(stream)
            values = {c.name: c.high * 2.0 + 1.0 for c in spec.channels}
        else:
            self._last_values[stream] = values
        return Sample(stream, t_s, values)

    def inject_fault(self, stream_name: str, kind: str | None) -> None:
        """Make ``stream_name`` go silent, stick at its last values, or report out-of-range values (None:
        clear).
        """
        self.info.stream(stream_name)  # KeyError for an unknown stream
        if kind is None:
            self._faults.pop(stream_name, None)
        elif kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; one of {FAULT_KINDS}")
        else:
            self._faults[stream_name] = kind
        if stream_name == HR_STREAM:
            self._hr_timing.inject_fault("silent" if kind == "silent" else None)

    def clear_fault(self, stream_name: str) -> None:
        self.inject_fault(stream_name, None)

    # -- ground truth ------------------------------------------------------------------------------------
    @property
    def breaths(self) -> list[Breath]:
        """Every breath generated so far (reported or dropped), with its truth, for tests."""
        return self._breaths

    def truth_now(self) -> dict[str, Any]:
        """The instantaneous truth a protocol may record as a labelled ``sim_truth`` stream: the true VO2 and
        heart rate, and the active work rate the subject metabolises now (the orthosis subject's truth)."""
        kin = self.kinetics
        return {"vo2_ml_min": kin.vo2_ml_min, "hr_bpm": kin.hr_bpm, "active_work_rate_w": kin.work_rate_w}

    def truth(self) -> dict[str, Any]:
        k = self.subject.kinetics
        out = self.kinetics.truth()
        out.update(self.breathing.truth())
        out.update(
            {
                "subject_id": self.subject.id,
                "vo2_gain_ml_min_per_w": k.gain_ml_min_per_w,
                "vo2_gain_ml_kg_min_per_w": k.gain_ml_kg_min_per_w,
                "tau2_s": k.tau2_s,
                "delay2_s": k.delay2_s,
                "vo2_rest_ml_min": k.vo2_rest_ml_min,
                "vo2_passive_walking_ml_min": k.vo2_rest_ml_min + k.walking_vo2_ml_min,
                "vo2_peak_ml_min": k.vo2_peak_ml_min,
                "hr_max_bpm": k.hr_max_bpm,
                "threshold_work_rate_w": k.threshold_work_rate_w,
                "max_work_rate_w": self.subject.max_work_rate_w,
                "faults": dict(self._faults),
            }
        )
        return out
