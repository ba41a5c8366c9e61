"""One kind stream read from an LSL inlet: resolved by name, type and source id, checked, mapped, timed.

:func:`open_stream` resolves the stream (``resolve_bypred`` on name, type and source id) and refuses, naming
the stream, a device stream whose channel count, channel labels, units, format or declared rate differ from the
station's configuration: wrong data is refused before a session starts, never accepted silently.

:class:`StreamReader` drains the inlet without blocking (``pull_chunk(timeout=0)``) at every control tick and
hands back samples stamped on the session clock (:mod:`backend.drivers.lsl.timebase`), with the device time
stamp and the offset used (recorded in the ``<stream>_lsl`` side stream).  It raises :class:`LslStreamError`
for a device clock fault: a time stamp from the future (later than its arrival by more than the allowed clock
error) or one that goes backwards.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from backend.domain.devices.base import DeviceError
from backend.drivers.lsl._pylsl import pylsl_module
from backend.drivers.lsl.config import ChannelMap, StreamMap
from backend.drivers.lsl.health import StreamTracker
from backend.drivers.lsl.timebase import OffsetLine

#: a declared rate within this fraction of the expected one is the expected rate
DECLARED_RATE_TOLERANCE = 1e-3
#: clock-offset estimates are taken this often (wall seconds; liblsl renews its estimate every 2 s)
OFFSET_EVERY_S = 0.5


class LslStreamError(DeviceError):
    """A device stream is missing, does not match its configuration, or misbehaves (the message names it)."""


def desc_channels(info: Any) -> list[tuple[str, str]]:
    """``(label, unit)`` of each channel the stream's description declares (``desc/channels/channel``)."""
    out = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        out.append((ch.child_value("label"), ch.child_value("unit")))
        ch = ch.next_sibling("channel")
    return out


def check_stream(smap: StreamMap, info: Any) -> tuple[tuple[ChannelMap, ...], str | None]:
    """The channel map with each kind channel's device column, and a refusal naming the stream (None: fits)."""
    name = smap.spec.name
    n_dev = info.channel_count()
    pylsl = pylsl_module()
    if info.channel_format() == pylsl.cf_string:
        return smap.channels, f"stream {name!r}: the device sends text, the station needs numbers"
    declared = info.nominal_srate()
    if declared <= 0.0 and smap.spec.rate_tolerance_fraction <= 0.05:
        return smap.channels, f"stream {name!r}: the device declares an irregular rate, expected {smap.rate_hz:g} Hz"
    if declared > 0.0 and abs(declared - smap.rate_hz) > DECLARED_RATE_TOLERANCE * smap.rate_hz:
        return smap.channels, (f"stream {name!r}: the device declares {declared:g} Hz, the station expects "
                               f"{smap.rate_hz:g} Hz")
    chans = desc_channels(info)
    if n_dev != len(smap.channels) and not chans:
        return smap.channels, f"stream {name!r} has {n_dev} channels, expected {len(smap.channels)}"
    if chans and len(chans) != n_dev:
        return smap.channels, f"stream {name!r}: {n_dev} channels but {len(chans)} channel descriptions"
    if n_dev != len(smap.channels):
        return smap.channels, (f"stream {name!r} has {n_dev} channels, expected {len(smap.channels)} "
                               f"({', '.join(c.device_label for c in smap.channels)})")
    out = []
    labels = [c[0] for c in chans]
    for i, cm in enumerate(smap.channels):
        if chans:
            if cm.device_label not in labels:
                return smap.channels, (f"stream {name!r}: no channel labelled {cm.device_label!r} "
                                       f"(the device sends {', '.join(labels)})")
            j = labels.index(cm.device_label)
            unit = chans[j][1]
            if unit != cm.unit:
                return smap.channels, (f"stream {name!r}: channel {cm.device_label!r} is in {unit or 'no unit'!r}, "
                                       f"expected {cm.unit!r}")
        else:
            j = i  # no description: the configured order
        out.append(ChannelMap(cm.channel, cm.device_label, cm.unit, j, cm.scale, cm.offset))
    return tuple(out), None


def resolve_all(smaps: Sequence[StreamMap], timeout_s: float) -> dict[str, list[Any]]:
    """The LSL streams matching each of ``smaps`` (by kind stream name), in one resolve per source id.

    One resolve waits a whole query round (liblsl's 0.5 s by default), so the streams of one device app are
    resolved together (``source_id='...'``, returning as soon as that many are seen) and matched on name and type
    here; a stream with no source id is resolved on its own."""
    lsl = pylsl_module()
    by_source: dict[str, list[StreamMap]] = {}
    for m in smaps:
        by_source.setdefault(m.source_id, []).append(m)
    out: dict[str, list[Any]] = {}
    for source, group in by_source.items():
        if not source:
            for m in group:
                out[m.spec.name] = list(lsl.resolve_bypred(m.predicate(), 1, timeout_s))
            continue
        found = list(lsl.resolve_bypred(f"source_id='{source}'", len(group), timeout_s))
        for m in group:
            out[m.spec.name] = [i for i in found if i.name() == m.name and (not m.type or i.type() == m.type)]
    return out


def open_stream(smap: StreamMap, timeout_s: float,
                found: list[Any] | None = None) -> tuple[Any, tuple[ChannelMap, ...]]:
    """Check and open the inlet of ``smap`` among ``found`` (resolved now if None); raises
    :class:`LslStreamError` naming the stream."""
    if found is None:
        found = resolve_all([smap], timeout_s)[smap.spec.name]
    if not found:
        raise LslStreamError(f"stream {smap.spec.name!r} not found: no LSL stream {smap.label} on this machine "
                             f"within {timeout_s:g} s (is the device app running?)")
    if len(found) > 1:
        raise LslStreamError(f"stream {smap.spec.name!r}: {len(found)} LSL streams match {smap.label}; give the "
                             "station's streams distinct source ids")
    pylsl = pylsl_module()
    # recover=False: a stream that goes away is silence, which the watchdog handles (pylsl issue 88: with
    # recover=True a lost stream is reported only after its timeout); reconnection happens per session
    inlet = pylsl.StreamInlet(found[0], max_buflen=30, recover=False, processing_flags=pylsl.proc_none)
    info = inlet.info(timeout_s)
    chans, problem = check_stream(smap, info)
    if problem is not None:
        del inlet  # destroyed here, without close_stream() first (StreamReader.close)
        raise LslStreamError(problem)
    inlet.open_stream(timeout_s)
    return inlet, chans


class StreamReader:
    """Reads one kind stream (see the module docstring)."""

    def __init__(self, smap: StreamMap, inlet: Any, channels: tuple[ChannelMap, ...], *, time_scale: float,
                 max_clock_error_s: float, window_s: float) -> None:
        self.smap = smap
        self.name = smap.spec.name
        self.inlet = inlet
        self.channels = channels
        self.time_scale = time_scale
        self.max_clock_error_s = max_clock_error_s
        self.offset = OffsetLine()
        clocked = smap.spec.rate_tolerance_fraction <= 0.05
        self.tracker = StreamTracker(self.name, smap.rate_hz, clocked=clocked, window_s=window_s)
        self.t0_lsl: float | None = None
        self._next_offset_t = -math.inf
        self._last_device_t: float | None = None
        self.connected = True

    def update_offset(self, now: float, timeout: float = 0.0) -> None:
        """Take liblsl's newest clock-offset estimate into the line (non-blocking unless ``timeout``)."""
        if now < self._next_offset_t:
            return
        self._next_offset_t = now + OFFSET_EVERY_S
        try:
            self.offset.add(now, float(self.inlet.time_correction(timeout)))
        except Exception:  # noqa: BLE001 - no estimate yet (timeout) or the outlet is gone: keep the line
            pass

    def start(self, t0_lsl: float) -> None:
        """Session start: forget what queued before it (and, in :meth:`pull`, what was stamped before it)."""
        self.t0_lsl = t0_lsl
        self.inlet.flush()
        self._last_device_t = None

    def session_time(self, device_t: float) -> float:
        assert self.t0_lsl is not None
        corrected = device_t + self.offset.offset(device_t)
        return (corrected - self.t0_lsl) * self.time_scale

    def pull(self, now: float) -> list[tuple[float, float, float, dict[str, float]]]:
        """New samples as ``(session t, device t, offset, {channel: value})`` (raises LslStreamError)."""
        self.update_offset(now)
        inlet = self.inlet
        if inlet is None:
            raise LslStreamError(f"stream {self.name!r} was closed (the station stopped)")
        try:
            chunk, stamps = inlet.pull_chunk(timeout=0.0)
        except Exception as exc:  # pylsl's LostError (recover=False): the outlet is gone
            self.connected = False
            raise LslStreamError(f"stream {self.name!r} lost: the device app closed it or stopped "
                                 f"({type(exc).__name__})") from exc
        if not stamps:
            return []
        out = []
        chans = self.channels
        for row, ts in zip(chunk, stamps):
            off = self.offset.offset(ts)
            ahead = ts + off - now
            if ahead > self.max_clock_error_s:
                raise LslStreamError(f"stream {self.name!r}: a time stamp {ahead * 1e3:.0f} ms in the future "
                                     "(the device's clock jumped)")
            last = self._last_device_t
            if last is not None and ts < last - self.max_clock_error_s:
                raise LslStreamError(f"stream {self.name!r}: time stamps went back by {(last - ts) * 1e3:.0f} ms "
                                     "(the device's clock jumped)")
            self._last_device_t = ts
            t = self.session_time(ts)
            if t < 0.0:
                # stamped before the session started but still in flight at its start's flush: not the session's
                # (measured: under load such a sample came 0.5 s old, and the runner's watchdog, taking the
                # newest sample's time as the stream's last, faulted at once)
                continue
            values = {c.channel: c.scale * float(row[c.index]) + c.offset for c in chans}
            self.tracker.add(ts * self.time_scale, t)
            out.append((t, ts, off, values))
        return out

    def close(self) -> None:
        """Destroy the inlet now, on this thread, while its outlet is still there (idempotent).

        Not ``close_stream()`` first, and not left to the garbage collector: closing breaks the connection before
        liblsl's destructor raises its shutdown flag, and the destruction then races with the lost connection's
        handling, which can crash the process (sccn/liblsl#220; mne-lsl destroys its inlets the same way).  Our CI
        crashed so once (a segfault in tests/integration/test_lsl_bridge.py, the inlets of a closed station
        collected a test later, after their device app had gone).  A thread inside a call on the inlet holds a
        reference to it, so liblsl's ``lsl_destroy_inlet`` runs only once that call has returned."""
        inlet, self.inlet = self.inlet, None
        self.connected = False
        del inlet
