"""The host's command outlets: every actuator command goes out with a sequence number, at least every heartbeat.

A command sample is ``[seq, safe, value...]`` (``config.COMMAND_HEAD`` then the actuators of that stream, in
device units): ``seq`` counts up by one per sample sent on that outlet, so a device app sees a lost, repeated or
reordered command; ``safe`` is 1 when the host puts the actuators into their safe state.  The runner writes every
control tick; a sample goes out when a value changed or when ``heartbeat_s`` has passed since the last one, so
the stream never stays silent longer than the heartbeat while the session's loop runs (``heartbeat`` from the
station's ``read``, which the runner calls every tick, also for a station without actuators).  A device app goes to its
safe state when no command sample came for its timeout (``docs/device_apps.md``).
"""

from __future__ import annotations

import threading
from typing import Any, Mapping

from backend.drivers.lsl._pylsl import pylsl_module
from backend.drivers.lsl.config import COMMAND_HEAD, CommandMap


class CommandOutlet:
    def __init__(self, cmap: CommandMap, safe_values: Mapping[str, float], heartbeat_s: float) -> None:
        pylsl = pylsl_module()
        self.cmap = cmap
        self.heartbeat_s = heartbeat_s
        info = pylsl.StreamInfo(cmap.name, cmap.type, len(COMMAND_HEAD) + len(cmap.actuators),
                                pylsl.IRREGULAR_RATE, pylsl.cf_double64, cmap.source_id)
        chans = info.desc().append_child("channels")
        for label in COMMAND_HEAD:
            ch = chans.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", "")
        for _, device_channel, unit, _scale in cmap.actuators:
            ch = chans.append_child("channel")
            ch.append_child_value("label", device_channel)
            ch.append_child_value("unit", unit)
        info.desc().append_child_value("heartbeat_ms", f"{heartbeat_s * 1e3:g}")
        self.outlet: Any = pylsl.StreamOutlet(info, 1, 360)
        self._safe = [float(safe_values[a]) * scale for a, _, _, scale in cmap.actuators]
        self._lock = threading.Lock()
        self.seq = 0
        self._last: list[float] | None = None
        self._last_safe = 1
        self._last_push = -1e300
        self._last_push_t_s: float | None = None

    def _push(self, safe: int, values: list[float], now: float) -> None:
        self.seq += 1
        self.outlet.push_sample([float(self.seq), float(safe), *values], now)
        self._last = values
        self._last_safe = safe
        self._last_push = now

    def write(self, commands: Mapping[str, float], now: float) -> bool:
        """Send the commands if they changed or the heartbeat is due; True when a sample went out."""
        values = [float(commands.get(a, self._safe[i] / scale if scale else 0.0)) * scale
                  for i, (a, _, _, scale) in enumerate(self.cmap.actuators)]
        with self._lock:
            if values != self._last or now - self._last_push >= self.heartbeat_s:
                self._push(0, values, now)
                return True
        return False

    def heartbeat(self, now: float) -> None:
        """The last commands again if the heartbeat is due (the runner writes only to stations with actuators, and
        reads every tick: the loop's ``read`` keeps the heartbeat going either way)."""
        with self._lock:
            if now - self._last_push >= self.heartbeat_s:
                last = self._last if self._last is not None else list(self._safe)
                self._push(1 if self._last is None else self._last_safe, last, now)

    def session_started(self) -> None:
        """From now on the heartbeat says the host is in control (``safe`` 0) until :meth:`safe` is called."""
        with self._lock:
            self._last_safe = 0

    def safe(self, now: float) -> None:
        """The safe state, at once (any thread)."""
        with self._lock:
            self._push(1, list(self._safe), now)

    def wait_for_device(self, timeout_s: float) -> bool:
        return bool(self.outlet.wait_for_consumers(timeout_s))

    def close(self) -> None:
        self.outlet = None
