"""Each fault a device app can make, injected by ``rehabloop device-emulator``, gives its expected outcome.

A short realtime ``device_check`` runs on an LSL station over an emulator that misbehaves ``--fault-at 0.5`` s
after the session connected.  Expected: the session ``faulted`` with a high alarm naming the stream or the device
app, detected within the watchdog's threshold, the station's supervisor latched, the actuators safe, and every
sample received before the fault in the record.  Wrong data at connection (channels, units, declared rate) is
refused naming the stream.  The emulators start together (module fixture) to keep the suite short.
"""

from __future__ import annotations

from typing import Any, Iterator

import pytest

from backend.drivers.lsl._pylsl import pylsl_module
from backend.drivers.lsl.config import emulator_config, stream_maps
from backend.drivers.lsl.inlet import LslStreamError, check_stream
from backend.drivers.lsl.station import probe
from sim_devices.bench_station.station import BENCH_INFO
from tests.integration.lsl_helpers import alarms, lsl_station, run_over_lsl
from tests.integration.lsl_helpers import emulators as start_all

DEVICE_CHECK = {"tare_s": 0.5, "duration_s": 4.0, "control_rate_hz": 100.0}
CONTROL_PERIOD_S = 0.01
#: the transport allowance of these tests' stations: CI shares two cores with other suites, and a device app
#: held off the CPU for tens of ms would fault a session that tests something else (the threshold checks below
#: are against the station's own limit, whatever it is)
OPTIONS = {"transport_ms": 100.0}

FAULTS: dict[str, tuple[str, ...]] = {
    "drop": ("--drop", "load_cells"),
    "stall": ("--stall", "600"),
    "stall_long": ("--stall", "900"),
    "clock_jump": ("--clock-jump", "2.0"),
    "restart": ("--restart", "1.0"),
    "wrong_rate": ("--wrong-rate", "load_cells=0.8"),
    "jitter": ("--jitter", "3"),
    "refuse": ("--wrong-channels", "mocap=11", "--declare-rate", "load_cells=50"),
}


@pytest.fixture(scope="module")
def emulators() -> Iterator[dict[str, str]]:
    head = ("--fault-at", "0.5", "--tick-ms", "5")
    specs = {key: ("bench", "bench", 3, (*head, *flags)) for key, flags in FAULTS.items()}
    with start_all(specs) as names:
        yield names


def _silence_limit_s(station: Any, stream: str) -> float:
    """The station's own watchdog (backend/drivers/lsl/watchdog.py), checked at every read, plus the time it held
    its verdict (a host stall or late delivery in this run)."""
    return station.silence_limit_s(stream) + CONTROL_PERIOD_S + station.watch.held_s


def _faulted(emulators: dict[str, str], key: str, rate_hz: float = 60.0) -> tuple[Any, Any, list[Any]]:
    st = lsl_station("bench", emulators[key], **OPTIONS)
    runner, docs = run_over_lsl("device_check", st, DEVICE_CHECK, timeout_s=20)
    assert runner.state.value == "faulted", (key, runner.state, runner.reason)
    assert runner.supervisor.fault is not None  # latched: the next session needs a re-arm
    assert alarms(docs), "no alarm"
    assert runner.results_data is not None and runner.results_data.get("partial") is True
    rec = runner.record_data
    assert rec is not None
    # nothing received before the fault is lost: the record holds load_cells up to its last sample before it
    lc = rec.stream("load_cells")
    assert len(lc), (key, runner.reason)
    assert len(lc) >= 0.9 * rate_hz * min(lc.t_s[-1], runner.t_s - 0.2), (key, len(lc), lc.t_s[-1])
    return runner, st, docs


def test_dropped_stream_faults_within_its_watchdog(emulators: dict[str, str]) -> None:
    runner, st, docs = _faulted(emulators, "drop")
    assert runner.supervisor.fault.code == "device_error", runner.reason
    assert "stream 'load_cells' silent" in runner.reason, runner.reason
    last = runner.record_data.stream("load_cells").t_s[-1]
    detected = runner.supervisor.fault.t_s - last
    # within its silence limit (2 of its periods + the transport allowance), one read later at most
    assert detected <= _silence_limit_s(st, "load_cells") + 1e-6, detected
    # the other stream went on until the fault
    assert runner.record_data.stream("mocap").t_s[-1] > last


def test_stalled_device_app_faults(emulators: dict[str, str]) -> None:
    runner, st, docs = _faulted(emulators, "stall")
    assert runner.supervisor.fault.code in ("watchdog", "device_error")
    last = max(runner.record_data.stream(s).t_s[-1] for s in ("load_cells", "mocap"))
    assert runner.supervisor.fault.t_s - last <= _silence_limit_s(st, "load_cells") + 1e-6


def test_a_silent_status_stream_faults_within_the_device_timeout(emulators: dict[str, str]) -> None:
    """The device app's heartbeat: with watchdogs wider than the stall (a slow stream's, e.g. a breath every 4 s),
    the status stream's 250 ms timeout catches the frozen app, well within 1 s."""
    st = lsl_station("bench", emulators["stall_long"], transport_ms=1000.0, device_timeout_ms=250.0)
    runner, docs = run_over_lsl("device_check", st, DEVICE_CHECK, timeout_s=20)
    assert runner.state.value == "faulted" and runner.supervisor.fault.code == "device_error", runner.reason
    assert "status stream silent" in runner.reason
    last = max(runner.record_data.stream(s).t_s[-1] for s in ("load_cells", "mocap"))
    assert runner.supervisor.fault.t_s - last < 0.25 + 0.05 + 0.1 + CONTROL_PERIOD_S  # timeout + a status period


def test_device_clock_jump_faults(emulators: dict[str, str]) -> None:
    """A jump forward over the bridge (a jump back: tests/unit/test_lsl_health.py, on the reader itself)."""
    runner, st, docs = _faulted(emulators, "clock_jump")
    assert runner.supervisor.fault.code == "device_error" and "clock jumped" in runner.reason, runner.reason


def test_device_app_restart_during_a_session_faults(emulators: dict[str, str]) -> None:
    runner, st, docs = _faulted(emulators, "restart")
    assert runner.supervisor.fault.code in ("watchdog", "device_error"), runner.reason


def test_wrong_rate_faults_naming_the_stream(emulators: dict[str, str]) -> None:
    runner, st, docs = _faulted(emulators, "wrong_rate", rate_hz=48.0)
    assert "load_cells" in runner.reason and "runs at" in runner.reason, runner.reason


def test_jitter_is_measured_and_tolerated(emulators: dict[str, str]) -> None:
    st = lsl_station("bench", emulators["jitter"], **OPTIONS)
    seen: list[Any] = []
    runner, docs = run_over_lsl("device_check", st, {**DEVICE_CHECK, "duration_s": 2.0}, timeout_s=20,
                                during=lambda: seen.append(st.health()), during_at_s=2.0)
    assert runner.state.value == "completed", runner.reason
    health = {h.name: h for h in seen[0]}
    # 3 ms of time-stamp jitter (SD) on top of the simulator's own 0.5 / 0.2 ms
    for name in ("load_cells", "mocap"):
        assert health[name].jitter_ms is not None and 2.0 < health[name].jitter_ms < 4.5, health[name]


def test_wrong_channels_and_rate_are_refused_naming_the_stream(emulators: dict[str, str]) -> None:
    with pytest.raises(LslStreamError, match="stream 'load_cells': the device declares 50 Hz, the station expects 60"):
        lsl_station("bench", emulators["refuse"])
    reports = {h.name: h for h in probe(emulator_config("bench", emulators["refuse"]), BENCH_INFO)}
    assert "has 11 channels, expected 12" in (reports["mocap"].problem or "")
    assert "declares 50 Hz" in (reports["load_cells"].problem or "")


def test_wrong_unit_or_label_is_refused_naming_the_stream() -> None:
    """The description check itself (no device app needed: a stream info is a local object)."""
    lsl = pylsl_module()
    smap = stream_maps(emulator_config("bench", "x"), BENCH_INFO)[0]  # load_cells: left_force_lb, right_force_lb

    def info(labels: list[tuple[str, str]]) -> object:
        i = lsl.StreamInfo("load_cells", "bench", len(labels), 60.0, lsl.cf_double64, "x")
        chans = i.desc().append_child("channels")
        for label, unit in labels:
            ch = chans.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("unit", unit)
        return i

    chans, problem = check_stream(smap, info([("right_force_lb", "lb"), ("left_force_lb", "lb")]))
    assert problem is None and [c.index for c in chans] == [1, 0]  # matched by label, not by position
    _, problem = check_stream(smap, info([("left_force_lb", "N"), ("right_force_lb", "lb")]))
    assert problem == "stream 'load_cells': channel 'left_force_lb' is in 'N', expected 'lb'"
    _, problem = check_stream(smap, info([("left", "lb"), ("right_force_lb", "lb")]))
    assert problem is not None and "no channel labelled 'left_force_lb'" in problem


def test_missing_device_app_is_refused_naming_the_stream() -> None:
    with pytest.raises(LslStreamError, match="stream 'load_cells' not found"):
        lsl_station("bench", "nobody-runs-this", resolve_timeout_s=0.3)
