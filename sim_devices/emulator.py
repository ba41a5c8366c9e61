"""``rehabloop device-emulator``: today's simulated station behind LSL, exactly as a device app would be.

A separate real-time process: the preset's seeded simulated station (``sim_devices`` presets) is stepped by the
wall clock (``read``/``write`` every tick of ``tick_s``), each of its streams goes out on an LSL outlet (name =
the kind's stream, type = the kind, source id = ``--name``; channel labels and units in the description; time
stamps on LSL's clock at the moment the simulated sample was taken), the app's status stream goes out at
20 Hz, and the host's command stream (``commands``, source id ``<name>/host``) is found with a continuous resolver
and applied to the simulated actuators.  The contract it keeps is ``docs/device_apps.md``:

* a command sample ``[seq, safe, value...]`` is applied only if its ``seq`` is newer than the last one;
* no command sample for ``safe_after_ms`` (the host's heartbeat stopped): the actuators go to their safe state
  (``station.safe()`` and the safe values) and the app looks for the host again.

Fault injection (``sim_devices.emulator_faults``) makes it misbehave as real device apps do.
"""

from __future__ import annotations

import importlib
import math
import signal
import sys
import threading
import time
from typing import Any, Mapping

import numpy as np

from backend.domain.devices.base import Station, StreamSpec
from backend.drivers.lsl._pylsl import pylsl_module
from backend.drivers.lsl.config import COMMAND_HEAD, COMMAND_STREAM, STATUS_CHANNELS, STATUS_RATE_HZ, STATUS_STREAM
from sim_devices import presets as sim_presets
from sim_devices.emulator_faults import EmulatorFaults


#: the simulator module whose presets serve each kind (imported alone: a device app starts in about a second,
#: not after every simulator's imports)
KIND_MODULES = {"bench": "sim_devices.bench_station.presets", "ndt": "sim_devices.ndt.presets",
                "lokomat": "sim_devices.lokomat.presets", "lokomat_vo2": "sim_devices.vo2.presets",
                "fes_trike": "sim_devices.fes_trike.presets", "sckafo": "sim_devices.sckafo.presets"}


def _preset(kind: str, preset: str) -> sim_presets.Preset:
    module = KIND_MODULES.get(kind)
    if module is None:
        raise ValueError(f"unknown station kind {kind!r} (one of {', '.join(KIND_MODULES)})")
    importlib.import_module(module)
    found = sim_presets._PRESETS.get(preset)  # noqa: SLF001 - only this kind's module is loaded, on purpose
    return found if found is not None else sim_presets.get(preset)


class DeviceEmulator:
    def __init__(self, kind: str, preset: str, seed: int, *, name: str | None = None,
                 faults: EmulatorFaults | None = None, time_scale: float = 1.0, tick_s: float | None = None,
                 safe_after_ms: float = 250.0, patient: Mapping[str, Any] | None = None) -> None:
        p = _preset(kind, preset)
        if p.station != kind:
            raise ValueError(f"preset {preset!r} is a {p.station!r} station, not {kind!r}")
        self.kind = kind
        self.name = name or f"emulator-{kind}"
        self.faults = faults or EmulatorFaults()
        self.time_scale = time_scale
        self.station: Station = p.make_station(seed, dict(patient if patient is not None else p.patient))
        self.info = self.station.info
        self._check_faults()
        fastest = max(s.rate_hz for s in self.info.streams) * time_scale
        self.tick_s = tick_s if tick_s is not None else max(0.0005, min(0.005, 0.25 / fastest))
        self.safe_after_s = safe_after_ms * 1e-3
        self.rng = np.random.default_rng(seed + 7919)
        self.stop_event = threading.Event()
        self._lsl = pylsl_module()
        self.outlets: dict[str, Any] = {}
        self.status_outlet: Any = None
        self.cmd_inlet: Any = None
        self.cmd_columns: list[tuple[str, float]] = []
        self.commands: dict[str, float] = {a.name: a.safe_value for a in self.info.actuators}
        self.safe_state = True
        self.last_seq = 0.0
        self.lost_commands = 0
        self.last_cmd_wall: float | None = None
        self.host_connected_at: float | None = None
        self._resolver: str | None = None  # the predicate of the host's command stream (None: outlets closed)
        self._found: Any = None  # a stream info the finder thread resolved
        self._clock_shift = 0.0
        self._timed_done = False
        self._held: dict[str, tuple[float, dict[str, float]]] = {}  # wrong-rate streams: next t, last values

    def _check_faults(self) -> None:
        """A fault flag naming a stream or channel the kind does not have is refused (not silently ignored)."""
        f = self.faults
        streams = {s.name: {c.name for c in s.channels} for s in self.info.streams}
        named = set(f.drop) | set(f.rate_factor) | set(f.declare_rate) | set(f.channel_count) | {s for s, _ in f.unit}
        unknown = sorted(named - set(streams))
        if unknown:
            raise ValueError(f"kind {self.kind} has no stream {', '.join(unknown)} (it has {', '.join(streams)})")
        for s, c in f.unit:
            if c not in streams[s]:
                raise ValueError(f"stream {s} has no channel {c!r}")

    # -- outlets ------------------------------------------------------------------------------------------
    def _open_outlets(self) -> None:
        lsl, f = self._lsl, self.faults
        for spec in self.info.streams:
            labels = [(c.name, f.unit.get((spec.name, c.name), c.unit)) for c in spec.channels]
            n = f.channel_count.get(spec.name, len(labels))
            labels = (labels + [(f"extra_{i}", "") for i in range(n)])[:n]
            rate = f.declare_rate.get(spec.name, spec.rate_hz)
            info = lsl.StreamInfo(spec.name, self.kind, n, rate, lsl.cf_double64, self.name)
            chans = info.desc().append_child("channels")
            for label, unit in labels:
                ch = chans.append_child("channel")
                ch.append_child_value("label", label)
                ch.append_child_value("unit", unit)
            self.outlets[spec.name] = lsl.StreamOutlet(info, 1, 30)
        info = lsl.StreamInfo(STATUS_STREAM, self.kind, len(STATUS_CHANNELS), STATUS_RATE_HZ, lsl.cf_double64,
                              self.name)
        chans = info.desc().append_child("channels")
        for label in STATUS_CHANNELS:
            ch = chans.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", "")
        self.status_outlet = lsl.StreamOutlet(info, 1, 30)
        self._resolver = f"name='{COMMAND_STREAM}' and type='{self.kind}' and source_id='{self.name}/host'"

    def _close_outlets(self) -> None:
        self.outlets.clear()
        self.status_outlet = None
        self._drop_host()
        self._resolver = None

    def streams(self) -> tuple[StreamSpec, ...]:
        return self.info.streams

    # -- host commands --------------------------------------------------------------------------------------
    def _drop_host(self) -> None:
        # destroyed at once, without close_stream() first (backend/drivers/lsl/inlet.py, StreamReader.close)
        self.cmd_inlet = None
        self.last_cmd_wall = None

    def _go_safe(self) -> None:
        self.safe_state = True
        self.commands = {a.name: a.safe_value for a in self.info.actuators}
        self.station.safe()

    def _host_finder(self) -> None:
        """Background thread: one-shot resolves of the host's command stream while none is connected (liblsl's
        continuous resolver cancels its unicast round at every 0.5 s wave, and on this machine-only
        configuration only the unicast round reaches every process)."""
        lsl = self._lsl
        while not self.stop_event.is_set():
            pred = self._resolver
            if pred is None or self.cmd_inlet is not None or self._found is not None:
                self.stop_event.wait(0.05)
                continue
            try:
                found = lsl.resolve_bypred(pred, 1, 1.0)
            except Exception:  # noqa: BLE001 - liblsl busy or shutting down: try again
                found = []
            if found and self._resolver == pred:
                self._found = found[0]

    def _find_host(self, now: float) -> None:
        found, self._found = self._found, None
        if found is None or self._resolver is None:
            return
        lsl = self._lsl
        try:
            inlet = lsl.StreamInlet(found, max_buflen=5, recover=False)
            info = inlet.info(1.0)
        except Exception:  # noqa: BLE001 - a host stream that went away (the resolver remembers it a while)
            return
        labels = []
        ch = info.desc().child("channels").child("channel")
        while not ch.empty():
            labels.append(ch.child_value("label"))
            ch = ch.next_sibling("channel")
        if tuple(labels[:len(COMMAND_HEAD)]) != COMMAND_HEAD:
            print(f"emulator {self.name}: refusing a command stream without {COMMAND_HEAD} ({labels})",
                  file=sys.stderr, flush=True)
            return
        known = {a.name for a in self.info.actuators}
        bad = [label for label in labels[len(COMMAND_HEAD):] if label not in known]
        if bad:
            print(f"emulator {self.name}: refusing commands for unknown actuators {bad}", file=sys.stderr, flush=True)
            return
        try:
            inlet.open_stream(1.0)
        except Exception:  # noqa: BLE001 - as above
            return
        self.cmd_inlet = inlet
        print(f"emulator {self.name}: host command stream connected", flush=True)
        self.cmd_columns = [(label, 1.0) for label in labels[len(COMMAND_HEAD):]]
        self.last_cmd_wall = now
        self.last_seq = 0.0

    def _poll_commands(self, now: float) -> None:
        if self.cmd_inlet is None:
            self._find_host(now)
            return
        try:
            chunk, _ = self.cmd_inlet.pull_chunk(timeout=0.0)
        except Exception:  # noqa: BLE001 - the host's outlet went away: its heartbeat stops
            chunk = []
        for row in chunk:
            seq, safe = row[0], row[1]
            self.last_cmd_wall = now
            if self.host_connected_at is None and safe < 0.5:
                self.host_connected_at = now  # the first command out of the safe state: a session runs (faults' zero)
            if seq <= self.last_seq:
                continue  # an old or repeated command
            if self.last_seq and seq > self.last_seq + 1:
                self.lost_commands += int(seq - self.last_seq - 1)
            self.last_seq = seq
            if safe >= 0.5:
                self._go_safe()
            else:
                self.safe_state = False
                for (name, _), v in zip(self.cmd_columns, row[len(COMMAND_HEAD):]):
                    self.commands[name] = float(v)
        if self.last_cmd_wall is not None and now - self.last_cmd_wall > self.safe_after_s:
            print(f"emulator {self.name}: no command for {(now - self.last_cmd_wall) * 1e3:.0f} ms: safe state",
                  flush=True)
            self._go_safe()  # the heartbeat stopped: safe state, look for the host again
            self._drop_host()

    # -- the loop -------------------------------------------------------------------------------------------
    def _timed_faults(self, now: float) -> None:
        f = self.faults
        if self._timed_done or not f.timed or self.host_connected_at is None:
            return
        if now - self.host_connected_at < f.fault_at_s:
            return
        self._timed_done = True
        print(f"emulator {self.name}: injecting the timed faults", flush=True)
        if f.clock_jump_s:
            self._clock_shift += f.clock_jump_s
        if f.stall_ms:
            time.sleep(f.stall_ms * 1e-3)
        if f.restart_gap_s is not None:
            self._close_outlets()
            time.sleep(f.restart_gap_s)
            self._open_outlets()

    def run(self, duration_s: float | None = None, ready: Any = None) -> None:
        lsl = self._lsl
        self._open_outlets()
        threading.Thread(target=self._host_finder, name="host-finder", daemon=True).start()
        scale = self.time_scale
        t0 = lsl.local_clock()
        self.station.start(0.0)
        next_status = t0
        status_seq = 0
        status_period = 1.0 / STATUS_RATE_HZ
        if ready is not None:
            ready()
        k = 0
        while not self.stop_event.is_set():
            k += 1
            deadline = t0 + k * self.tick_s
            delay = deadline - lsl.local_clock()
            if delay > 0:
                time.sleep(delay)
            now = lsl.local_clock()
            if duration_s is not None and now - t0 >= duration_s:
                break
            self._timed_faults(now)
            now = lsl.local_clock()
            self._poll_commands(now)
            t = (now - t0) * scale
            samples = self.station.read(t, self.tick_s * scale)
            self._push(samples, t0, t)
            if self.info.actuators:
                self.station.write(t, self.tick_s * scale, dict(self.commands))
            if now >= next_status and self.status_outlet is not None:
                next_status += status_period
                if next_status < now:
                    next_status = now + status_period
                status_seq += 1
                age = (now - self.last_cmd_wall) * 1e3 if self.last_cmd_wall is not None else -1.0
                self.status_outlet.push_sample([float(status_seq), float(self.last_seq),
                                                1.0 if self.safe_state else 0.0, age])
        self._go_safe()
        self.station.stop()
        self._close_outlets()

    def _push(self, samples: Any, t0: float, t: float) -> None:
        f = self.faults
        scale = self.time_scale
        drop = f.drop if self._timed_done else set()
        jit = f.jitter_ms * 1e-3
        for smp in samples:
            out = self.outlets.get(smp.stream)
            if out is None or smp.stream in drop:
                continue
            if smp.stream in f.rate_factor:
                nxt = self._held.get(smp.stream, (smp.t_s, {}))[0]
                self._held[smp.stream] = (nxt, dict(smp.values))
                continue
            self._push_one(out, smp.stream, smp.values, t0 + smp.t_s / scale, jit)
        for stream, factor in f.rate_factor.items():  # wrong rate: the newest values on the app's own schedule
            held = self._held.get(stream)
            out = self.outlets.get(stream)
            if held is None or out is None or not held[1] or stream in drop:
                continue
            nxt, values = held
            period = self.info.stream(stream).period_s / factor
            while nxt <= t:
                self._push_one(out, stream, values, t0 + nxt / scale, jit)
                nxt += period
            self._held[stream] = (nxt, values)

    def _push_one(self, out: Any, stream: str, values: Mapping[str, float], ts: float, jit: float) -> None:
        row = [float(v) for v in values.values()]
        if len(values) != len(self.info.stream(stream).channels):
            spec = self.info.stream(stream)
            row = [float(values.get(c.name, math.nan)) for c in spec.channels]
        n = self.faults.channel_count.get(stream)
        if n is not None:
            row = (row + [0.0] * n)[:n]
        if jit:
            ts += float(self.rng.normal(0.0, jit))
        out.push_sample(row, ts + self._clock_shift)


def main(kind: str, preset: str, seed: int, *, name: str | None, faults: EmulatorFaults, time_scale: float,
         duration_s: float | None, tick_ms: float | None, safe_after_ms: float) -> int:
    """The ``device-emulator`` command: run until SIGTERM/SIGINT or ``duration_s``."""
    emu = DeviceEmulator(kind, preset, seed, name=name, faults=faults, time_scale=time_scale,
                         tick_s=None if tick_ms is None else tick_ms * 1e-3, safe_after_ms=safe_after_ms)

    def stop(signum: int, frame: Any) -> None:
        emu.stop_event.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    streams = ", ".join(f"{s.name} ({s.rate_hz:g} Hz, {len(s.channels)} ch)" for s in emu.streams())
    emu.run(duration_s, ready=lambda: print(
        f"device-emulator {emu.name}: kind {kind}, preset {preset}, seed {seed}; streams {streams}; ready",
        flush=True))
    return 0
