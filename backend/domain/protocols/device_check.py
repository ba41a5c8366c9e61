"""``device_check``: tare the load cells, stream every channel of a station, judge each against its specification.

Phases: ``tare`` (mean of every tareable channel at rest becomes its zero), ``stream`` (N seconds).  Per channel the
results give the achieved rate, dropouts (expected minus received samples, and gaps inside received samples),
noise (SD), offset (mean after tare for tareable channels, mean otherwise) and pass/fail with the reasons.
Statistics are accumulated sample by sample with Welford's algorithm (no buffering of the signal).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from pydantic import Field

from backend.domain.devices.base import ChannelSpec, Sample, StationInfo, StreamSpec
from backend.domain.protocols.base import Phase, ProtocolDefinition, ProtocolParams, ProtocolRun, RunContext

#: a stream passes the rate check when its achieved rate is within its ``StreamSpec.rate_tolerance_fraction``
#: of nominal (this default for clocked sensors; breath-by-breath streams set a wider band)
RATE_TOLERANCE = 0.02


class DeviceCheckParams(ProtocolParams):
    tare_s: float = Field(2.0, ge=0.5, le=30.0, description="tare phase duration (s)")
    duration_s: float = Field(10.0, ge=1.0, le=600.0, description="streaming phase duration (s)")
    control_rate_hz: float = Field(200.0, ge=100.0, le=1000.0,
                                   description="loop rate (Hz); the sensors keep their own rates")


class _Welford:
    __slots__ = ("n", "mean", "m2", "gaps")

    def __init__(self) -> None:
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.gaps = 0

    def add(self, x: float) -> None:
        if math.isnan(x):
            self.gaps += 1
            return
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self.m2 += d * (x - self.mean)

    @property
    def sd(self) -> float:
        return math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else math.nan


class DeviceCheckRun(ProtocolRun):
    def __init__(self, params: DeviceCheckParams, station: StationInfo) -> None:
        self.params = params
        self.control_rate_hz = params.control_rate_hz
        self.info = station
        self._phase = "tare"
        self._tare = {(s.name, c.name): _Welford() for s in station.streams for c in s.channels if c.tareable}
        self.offsets: dict[tuple[str, str], float] = {}
        self._stats = {(s.name, c.name): _Welford() for s in station.streams for c in s.channels}
        self._counts = {s.name: 0 for s in station.streams}
        self._stream_t0: float | None = None
        self._stream_t1: float | None = None
        self._active_s: float | None = None

    def derived_streams(self) -> Sequence[StreamSpec]:
        tared = tuple(
            ChannelSpec(f"{c.name}_tared", c.unit, c.low - 100, c.high + 100, side=c.side, role="tared_force",
                        part=c.part)
            for s in self.info.streams
            for c in s.channels
            if c.tareable
        )
        return (StreamSpec("tared", 60.0, tared),) if tared else ()

    def on_phase_start(self, phase: Phase, ctx: RunContext) -> None:
        self._phase = phase.name
        if phase.name == "stream":
            self.offsets = {k: (w.mean if w.n else 0.0) for k, w in self._tare.items()}
            ctx.event("setting", "load cells tared",
                      {"offsets": {f"{s}.{c}": round(v, 4) for (s, c), v in self.offsets.items()}})
            self._stream_t0 = ctx.t_s

    def on_phase_end(self, phase: Phase, ctx: RunContext) -> None:
        if phase.name == "stream":
            self._stream_t1 = ctx.t_s
            self._active_s = ctx.phase_elapsed_s  # paused time does not count: nothing is tallied while paused

    def step(self, t_s: float, samples: Sequence[Sample], ctx: RunContext) -> Mapping[str, float]:
        if self._phase == "tare":
            for smp in samples:
                for name, v in smp.values.items():
                    w = self._tare.get((smp.stream, name))
                    if w is not None:
                        w.add(v)
            return {}
        tared_row: dict[str, float] = {}
        for smp in samples:
            self._counts[smp.stream] += 1
            for name, v in smp.values.items():
                key = (smp.stream, name)
                off = self.offsets.get(key)
                if off is not None:
                    v = v - off
                    tared_row[f"{name}_tared"] = v
                w = self._stats.get(key)
                if w is not None:
                    w.add(v)
            if tared_row:
                ctx.record("tared", smp.t_s, tared_row)
                tared_row = {}
        return {}

    def results(self, ctx: RunContext) -> dict[str, Any]:
        if self._active_s is not None:
            duration = max(self._active_s, 1e-9)
        elif self._stream_t0 is not None and self._phase == "stream":
            duration = max(ctx.phase_elapsed_s, 1e-9)  # ended during streaming (abort, e-stop)
        else:
            duration = 1e-9
        channels = []
        streams = []
        all_pass = True
        for s in self.info.streams:
            expected = s.rate_hz * duration
            received = self._counts[s.name]
            rate = received / duration
            missing = max(0.0, expected - received)
            rate_ok = abs(rate - s.rate_hz) <= s.rate_tolerance_fraction * s.rate_hz + 1.0 / duration
            stream_pass = rate_ok
            streams.append({
                "stream": s.name, "nominal_rate_hz": s.rate_hz, "achieved_rate_hz": round(rate, 3),
                "expected_samples": round(expected), "received_samples": received,
                "dropouts": round(missing), "rate_ok": rate_ok,
            })
            for c in s.channels:
                w = self._stats[(s.name, c.name)]
                reasons = []
                gaps = w.gaps + missing
                dropout_fraction = gaps / expected if expected else 1.0
                # the specification's fraction, as a whole number of samples in this window: at least one dropout
                # is tolerated however short the window (a 1 Hz stream over 10 s cannot show "3 %"), more only as
                # the window allows
                allowed = allowed_dropouts(s.max_dropout_fraction, expected)
                if not rate_ok:
                    reasons.append(f"rate {rate:.2f} Hz, nominal {s.rate_hz:g} Hz")
                if gaps > allowed + 1e-9:
                    reasons.append(f"dropouts {gaps:.0f} ({100 * dropout_fraction:.2f} %) > {allowed} allowed "
                                   f"({100 * s.max_dropout_fraction:g} % of {expected:.0f} samples, at least 1)")
                if w.n < 2:
                    reasons.append("no data")
                sd = w.sd
                if c.noise_sd_max is not None and not (sd <= c.noise_sd_max):
                    reasons.append(f"noise SD {sd:.4g} {c.unit} > {c.noise_sd_max:g} {c.unit}")
                if c.offset_max is not None and not (abs(w.mean) <= c.offset_max):
                    reasons.append(f"offset {w.mean:.4g} {c.unit} beyond +-{c.offset_max:g} {c.unit}")
                ok = not reasons
                stream_pass = stream_pass and ok
                channels.append({
                    "stream": s.name, "channel": c.name, "unit": c.unit,
                    "achieved_rate_hz": round(rate, 3), "samples": w.n, "gaps": int(w.gaps),
                    "dropouts": round(missing), "dropout_fraction": round(dropout_fraction, 5),
                    "allowed_dropouts": allowed,
                    "noise_sd": _r(sd), "offset": _r(w.mean),
                    "tare_offset": _r(self.offsets.get((s.name, c.name))),
                    "noise_sd_max": c.noise_sd_max, "offset_max": c.offset_max,
                    "pass": ok, "reasons": reasons,
                })
            all_pass = all_pass and stream_pass
        return {"station": self.info.name, "duration_s": round(duration, 4), "pass": all_pass,
                "streams": streams, "channels": channels}


def allowed_dropouts(max_fraction: float, expected_samples: float) -> int:
    """Dropouts a window of ``expected_samples`` may have under a stream's ``max_dropout_fraction``: the fraction
    rounded up to whole samples, at least one (none when the specification allows none)."""
    if max_fraction <= 0.0:
        return 0
    return max(1, math.ceil(max_fraction * expected_samples - 1e-9))


def _r(x: float | None) -> float | None:
    if x is None or math.isnan(x):
        return None
    return round(x, 6)


class DeviceCheck(ProtocolDefinition):
    id = "device_check"
    title = "Device check"
    description = "Tare the load cells, stream every channel, report rate, dropouts, noise and offset per channel."
    Params = DeviceCheckParams

    def phases(self, params: ProtocolParams) -> list[Phase]:
        assert isinstance(params, DeviceCheckParams)
        return [
            Phase("tare", "Tare (keep the ropes slack)", params.tare_s, "relax", manual_advance=False),
            Phase("stream", "Streaming", params.duration_s, "relax"),
        ]

    def create_run(self, params: ProtocolParams, station: StationInfo, patient: Mapping[str, Any]) -> ProtocolRun:
        assert isinstance(params, DeviceCheckParams)
        return DeviceCheckRun(params, station)
