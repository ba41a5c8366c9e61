"""``device_check``: tare the load cells, stream every channel of a station, judge each against its specification.

Phases: ``tare`` (mean of every tareable channel at rest becomes its zero), ``stream`` (N seconds).  Per channel the
results give the achieved rate, dropouts (expected minus received samples, and gaps inside received samples),
noise (SD), offset (mean after tare for tareable channels, mean otherwise) and pass/fail with the reasons.

With ``patient_attached`` (a person in the device, moving: the NDT trainer's walker) a channel's spread and mean
are the person's movement and posture, not the sensor's noise and offset (48 of 52 marker channels failed "noise"
with a walking patient).  Then the noise is estimated from the third differences of consecutive samples, which
cancel a smooth movement (a cubic locally) and keep white measurement noise: ``var(d3 x) = 20 sigma^2`` for white
noise (a difference-based variance estimator, Gasser, Sroka & Jennen-Steinmetz 1986; Hall, Kay & Titterington
1990), taken robustly as ``1.4826 MAD(d3 x) / sqrt(20)`` so that an occasional marker jump does not dominate; offsets
are reported, not judged; and a channel fails when it leaves its declared range or does not change at all (a
stuck sensor: a moving person's signals always change).

The results are a pure function of the record (:meth:`DeviceCheck.compute`), so a stored check can be re-analysed:
the run tares live (the ``tared`` stream) and records the specification it is judged against (a ``setting`` event
as the tare starts); ``compute`` reads the samples each stream delivered in each phase while the session ran
(``RunRecord.running`` and ``RunRecord.delivered``: pauses cut out).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolResults, ProtocolRun, \
    RunContext
from backend.domain.runner.record import RunRecord

SPEC_MESSAGE = "device specification"


class DeviceCheckParams(ProtocolParams):
    tare_s: float = Field(2.0, ge=0.5, le=30.0, description="tare phase duration (s)")
    duration_s: float = Field(10.0, ge=1.0, le=600.0, description="streaming phase duration (s)")
    control_rate_hz: float = Field(200.0, ge=100.0, le=1000.0,
                                   description="loop rate (Hz); the sensors keep their own rates")
    patient_attached: bool = Field(False, description="a person is in the device and moving: noise from "
                                   "sample-to-sample differences, offsets not judged, range and stuck checks")


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid", serialize_by_alias=True, validate_by_name=True)


class StreamCheck(_Out):
    stream: str
    nominal_rate_hz: float
    achieved_rate_hz: float
    expected_samples: int
    received_samples: int
    dropouts: int
    rate_ok: bool


class ChannelCheck(_Out):
    stream: str
    channel: str
    unit: str
    achieved_rate_hz: float
    samples: int
    gaps: int
    dropouts: int
    dropout_fraction: float
    allowed_dropouts: int
    noise_sd: float | None
    offset: float | None
    tare_offset: float | None
    noise_sd_max: float | None
    offset_max: float | None
    passed: bool = Field(alias="pass")
    reasons: list[str]


class DeviceCheckResults(ProtocolResults):
    model_config = ConfigDict(extra="forbid", serialize_by_alias=True, validate_by_name=True)

    station: str
    duration_s: float
    #: "at_rest" (spread = noise, mean = offset) or "patient_attached" (noise from third differences)
    mode: str = "at_rest"
    passed: bool = Field(alias="pass")
    streams: list[StreamCheck]
    channels: list[ChannelCheck]


class DeviceCheckRun(ProtocolRun):
    def __init__(self, params: DeviceCheckParams, station: StationInfo) -> None:
        self.control_rate_hz = params.control_rate_hz
        self.info = station
        self._phase = "tare"
        self._sums = {(s.name, c.name): [0, 0.0] for s in station.streams for c in s.channels if c.tareable}
        self.offsets: dict[tuple[str, str], float] = {}

    def derived_streams(self) -> Sequence[StreamSpec]:
        tared = tuple(ChannelSpec(f"{c.name}_tared", c.unit, c.low - 100, c.high + 100, side=c.side,
                                  role="tared_force", part=c.part)
                      for s in self.info.streams for c in s.channels if c.tareable)
        return (StreamSpec("tared", 60.0, tared),) if tared else ()

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self._phase = phase.name
        if phase.name == "tare":
            ctx.event("setting", SPEC_MESSAGE, {"streams": [asdict(s) for s in self.info.streams]})
        elif phase.name == "stream":
            self.offsets = {k: (s / n if n else 0.0) for k, (n, s) in self._sums.items()}
            ctx.event("setting", "load cells tared",
                      {"offsets": {f"{s}.{c}": round(v, 4) for (s, c), v in self.offsets.items()}})

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        """Tare: sum the tareable channels.  Stream: record them tared (what the live page shows)."""
        for smp in samples:
            row = {}
            for name, v in smp.values.items():
                key = (smp.stream, name)
                if self._phase == "tare" and key in self._sums and not math.isnan(v):
                    self._sums[key][0] += 1
                    self._sums[key][1] += v
                elif self._phase == "stream" and key in self.offsets:
                    row[f"{name}_tared"] = v - self.offsets[key]
            if row:
                ctx.record("tared", smp.t_s, row)
        return {}


def allowed_dropouts(max_fraction: float, expected_samples: float) -> int:
    """Dropouts a window of ``expected_samples`` may have under a stream's ``max_dropout_fraction``: the fraction
    rounded up to whole samples, at least one (none when the specification allows none)."""
    if max_fraction <= 0.0:
        return 0
    return max(1, math.ceil(max_fraction * expected_samples - 1e-9))


#: var(d3 x) / sigma^2 for white noise: the binomial coefficients 1, -3, 3, -1 squared and summed
D3_VARIANCE_FACTOR = 20.0
#: MAD -> SD of a normal distribution
MAD_TO_SD = 1.4826


def difference_noise_sd(x: np.ndarray) -> float:
    """Measurement noise SD of a moving signal from its third differences (module docstring): robust
    ``1.4826 MAD(d3 x) / sqrt(20)``; NaN with fewer than 8 samples.  ``x`` holds consecutive samples (gaps
    removed: a jump across a gap is one outlier among the differences, which the MAD ignores)."""
    if len(x) < 8:
        return math.nan
    d3 = np.diff(x, n=3)
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return MAD_TO_SD * mad / math.sqrt(D3_VARIANCE_FACTOR)


def _r(x: float | None) -> float | None:
    return None if x is None or math.isnan(x) else round(x, 6)


class DeviceCheck(ProtocolDefinition[DeviceCheckParams]):
    id = "device_check"
    title = "Device check"
    description = "Tare the load cells, stream every channel, report rate, dropouts, noise and offset per channel."
    Params = DeviceCheckParams
    Results = DeviceCheckResults

    def phases(self, params: DeviceCheckParams) -> list[Phase]:
        return [Phase("tare", "Tare (keep the ropes slack)", params.tare_s, "relax", manual_advance=False,
                      kind="tare"),
                Phase("stream", "Streaming", params.duration_s, "relax", kind="stream")]

    def create_run(self, params: DeviceCheckParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        return DeviceCheckRun(params, station)

    def compute(self, record: RunRecord) -> DeviceCheckResults:
        spec = next((e.data for e in record.events_of("setting") if e.message == SPEC_MESSAGE), None)
        if spec is None:
            raise ValueError(f"the record of session {record.session_id} has no {SPEC_MESSAGE!r} event")
        attached = bool((record.params or {}).get("patient_attached", False))
        tare_ticks, _ = record.running("tare")
        stream_ticks, ran_s = record.running("stream")
        duration = max(ran_s, 1e-9)
        streams, channels = [], []
        for s in spec["streams"]:
            tare, active = record.delivered(s["name"], tare_ticks), record.delivered(s["name"], stream_ticks)
            nominal = s["rate_hz"]
            expected = nominal * duration
            received = int(active.sum())
            rate = received / duration
            missing = max(0.0, expected - received)
            rate_ok = abs(rate - nominal) <= s["rate_tolerance_fraction"] * nominal + 1.0 / duration
            streams.append(StreamCheck(stream=s["name"], nominal_rate_hz=nominal, achieved_rate_hz=round(rate, 3),
                                       expected_samples=round(expected), received_samples=received,
                                       dropouts=round(missing), rate_ok=rate_ok))
            rec = record.stream(s["name"])
            for c in s["channels"]:
                x, x0 = rec.column(c["name"])[active], rec.column(c["name"])[tare]
                x0 = x0[~np.isnan(x0)]
                off = (float(x0.mean()) if len(x0) else 0.0) if c["tareable"] and record.phase("stream") else None
                good = x[~np.isnan(x)] - (off or 0.0)
                gaps = len(x) - len(good) + missing
                mean = float(good.mean()) if len(good) else 0.0  # (0 without data, as the run's running mean)
                if attached:
                    sd = difference_noise_sd(good)
                else:
                    sd = float(good.std(ddof=1)) if len(good) > 1 else math.nan
                allowed = allowed_dropouts(s["max_dropout_fraction"], expected)
                reasons = []
                if not rate_ok:
                    reasons.append(f"rate {rate:.2f} Hz, nominal {nominal:g} Hz")
                if gaps > allowed + 1e-9:
                    reasons.append(f"dropouts {gaps:.0f} ({100 * gaps / expected:.2f} %) > {allowed} allowed "
                                   f"({100 * s['max_dropout_fraction']:g} % of {expected:.0f} samples, at least 1)")
                if len(good) < 2:
                    reasons.append("no data")
                if c["noise_sd_max"] is not None and not (sd <= c["noise_sd_max"]):
                    reasons.append(f"noise SD {sd:.4g} {c['unit']} > {c['noise_sd_max']:g} {c['unit']}")
                if not attached and c["offset_max"] is not None and not (abs(mean) <= c["offset_max"]):
                    reasons.append(f"offset {mean:.4g} {c['unit']} beyond +-{c['offset_max']:g} {c['unit']}")
                if attached and len(good) >= 2:
                    raw = good + (off or 0.0)
                    outside = int(np.count_nonzero((raw < c["low"]) | (raw > c["high"])))
                    if outside:
                        reasons.append(f"{outside} samples outside its range {c['low']:g} to {c['high']:g} "
                                       f"{c['unit']}")
                    if c["noise_sd_max"] is not None and len(good) >= 10 and float(np.ptp(good)) == 0.0:
                        reasons.append("no change over the whole stream (stuck)")
                channels.append(ChannelCheck(
                    stream=s["name"], channel=c["name"], unit=c["unit"], achieved_rate_hz=round(rate, 3),
                    samples=len(good), gaps=len(x) - len(good), dropouts=round(missing),
                    dropout_fraction=round(gaps / expected if expected else 1.0, 5), allowed_dropouts=allowed,
                    noise_sd=_r(sd), offset=_r(mean), tare_offset=_r(off), noise_sd_max=c["noise_sd_max"],
                    offset_max=c["offset_max"], passed=not reasons, reasons=reasons))
        passed = all(st.rate_ok for st in streams) and all(ch.passed for ch in channels)
        return DeviceCheckResults(station=record.station, duration_s=round(duration, 4),
                                  mode="patient_attached" if attached else "at_rest",
                                  passed=passed, streams=streams, channels=channels,
                                  partial=not record.completed, sim_truth=record.sim_truth)

