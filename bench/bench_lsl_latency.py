"""LSL bridge latency: device sample -> controller input, and sample -> actuator command round trip.

A minimal device app (this file with ``--device``, its own process, SCHED_FIFO 98) pushes one sample per period at
250 Hz and 1 kHz, stamped with LSL's clock at the push, and echoes back the time of the sample whose counter each
command carries.  The host reads it through the LSL station (``backend/drivers/lsl``, the runner's read path) on a
RealClock loop at the stream's rate (SCHED_FIFO 99, as a session's process), writes the newest counter as its
command every tick, and measures:

* sample -> controller input: session time at the tick that hands the sample to the controller minus the
  sample's corrected time stamp (transport + the wait for the next tick, up to one period);
* round trip: on the device, the arrival of the command minus the push of the sample it answers (includes the
  host's tick wait, LSL both ways and the device's wait for its own next tick: it reads commands once a period).

    .venv/bin/python bench/bench_lsl_latency.py --seconds 10
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.domain.devices.base import ActuatorSpec, ChannelSpec, StationInfo, StreamSpec  # noqa: E402
from backend.domain.devices.station_config import StationConfig  # noqa: E402
from backend.domain.runner.clocks import RealClock  # noqa: E402
from backend.drivers.lsl._pylsl import pylsl_module  # noqa: E402
from backend.drivers.lsl.config import STATUS_CHANNELS  # noqa: E402
from backend.drivers.lsl.station import LslStation  # noqa: E402


def echo_info(rate_hz: float) -> StationInfo:
    return StationInfo("echo", "latency probe", (StreamSpec("sensor", rate_hz, (
        ChannelSpec("counter", "1", -1e12, 1e12), ChannelSpec("value", "1", -1e6, 1e6))),),
        (ActuatorSpec("echo", "1", -1e12, 1e12),))


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))] if s else math.nan


def realtime(priority: int) -> str:
    """SCHED_FIFO for this thread, as the service's session process runs its loop (process_runner.py)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"FIFO {priority}"
    except (AttributeError, OSError, PermissionError):
        return "ordinary"


def device(rate_hz: float, name: str, seconds: float) -> None:
    """The device app: a sensor outlet, the status stream, the host's commands echoed into round trips."""
    realtime(98)
    lsl = pylsl_module()
    info = lsl.StreamInfo("sensor", "echo", 2, rate_hz, lsl.cf_double64, name)
    ch = info.desc().append_child("channels")
    for label in ("counter", "value"):
        c = ch.append_child("channel")
        c.append_child_value("label", label)
        c.append_child_value("unit", "1")
    out = lsl.StreamOutlet(info, 1, 30)
    sinfo = lsl.StreamInfo("status", "echo", len(STATUS_CHANNELS), 20.0, lsl.cf_double64, name)
    sch = sinfo.desc().append_child("channels")
    for label in STATUS_CHANNELS:
        c = sch.append_child("channel")
        c.append_child_value("label", label)
        c.append_child_value("unit", "")
    status = lsl.StreamOutlet(sinfo, 1, 30)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *a: stop.__setitem__(0, True))
    print("ready", flush=True)
    found = lsl.resolve_bypred(f"name='commands' and source_id='{name}/host'", 1, 20.0)
    inlet = lsl.StreamInlet(found[0], recover=False)
    inlet.open_stream(5.0)
    pushed: dict[int, float] = {}
    rtts: list[float] = []
    period = 1.0 / rate_hz
    t0 = lsl.local_clock()
    k = 0
    next_status = t0
    seen = 0.0
    while not stop[0] and lsl.local_clock() - t0 < seconds:
        k += 1
        deadline = t0 + k * period
        while True:
            now = lsl.local_clock()
            if now >= deadline:
                break
            if deadline - now > 0.0003:
                time.sleep(deadline - now - 0.0002)
        now = lsl.local_clock()
        out.push_sample([float(k), math.sin(k * 0.01)], now)
        pushed[k] = now
        try:
            chunk, _ = inlet.pull_chunk(timeout=0.0)
        except Exception:  # noqa: BLE001 - the host closed its command stream: the run is over
            break
        arrived = lsl.local_clock()
        for row in chunk:
            c = int(row[2])
            if row[0] > seen and c in pushed and c > 0:
                rtts.append(arrived - pushed[c])
            seen = max(seen, row[0])
        if now >= next_status:
            next_status = now + 0.05
            status.push_sample([float(k), seen, 0.0, 0.0])
        pushed.pop(k - 2000, None)
    ms = [r * 1e3 for r in rtts[int(rate_hz):]]  # after the first second
    print(json.dumps({"n": len(ms), "p50": pct(ms, 50), "p99": pct(ms, 99)}), flush=True)


def host(rate_hz: float, seconds: float) -> dict[str, Any]:
    name = f"bench-echo-{os.getpid()}-{int(rate_hz)}"
    proc = subprocess.Popen([sys.executable, __file__, "--device", str(rate_hz), name, str(seconds + 4)],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    config = StationConfig(name="echo", kind="echo", driver="lsl", source_id=name)
    st = LslStation(config, echo_info(rate_hz), {})
    clock = RealClock()
    sched = realtime(99)
    period = 1.0 / rate_hz
    lat: list[float] = []
    late: list[float] = []
    clock.start()
    st.start(0.0)
    k = 0
    counter = 0.0
    while clock.now() < seconds:
        t = k * period
        late.append(clock.sleep_until(t))
        now = clock.now()
        for smp in st.read(t, period):
            if smp.stream == "sensor":
                if now > 1.0:  # after the first second (connection, first offsets)
                    lat.append(now - smp.t_s)
                counter = smp.values["counter"]
        st.write(t, period, {"echo": counter})
        k += 1
    st.stop()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=20)
    rtt = json.loads(out.strip().splitlines()[-1])
    ms = [x * 1e3 for x in lat]
    return {"rate_hz": rate_hz, "samples": len(ms), "input_p50_ms": round(pct(ms, 50), 3),
            "input_p99_ms": round(pct(ms, 99), 3), "input_max_ms": round(max(ms), 3),
            "round_trips": rtt["n"], "rtt_p50_ms": round(rtt["p50"], 3), "rtt_p99_ms": round(rtt["p99"], 3),
            "loop_late_p99_ms": round(pct([x * 1e3 for x in late], 99), 3), "scheduling": sched}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--device":
        device(float(sys.argv[2]), sys.argv[3], float(sys.argv[4]))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    for rate in (250.0, 1000.0):
        print(json.dumps(host(rate, args.seconds)), flush=True)


if __name__ == "__main__":
    main()
