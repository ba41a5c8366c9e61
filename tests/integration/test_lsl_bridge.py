"""The LSL bridge end to end: ``rehabloop device-emulator`` as the device app, an LSL station, the runner.

* a short realtime ``device_check`` over LSL completes with its results and per-stream health, and records both
  the device's and the corrected time stamp of every sample (the ``<stream>_lsl`` side streams);
* the device app's contract: commands arrive with their sequence numbers, and the device goes to its safe state
  when the host's heartbeat stops;
* (a device app restarted between two sessions is found again by the next session: tests/api/test_lsl_api.py);
* a short ``set`` (work-rate step on the Lokomat) over LSL completes with its results (20x accelerated on both
  ends: ``--time-scale 20``, 75 s of session in ~4 s).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from backend.drivers.lsl._pylsl import local_clock
from backend.drivers.lsl.config import emulator_config
from backend.drivers.lsl.inlet import LslStreamError
from backend.drivers.lsl.station import probe
from sim_devices.bench_station.station import BENCH_INFO
from tests.integration.lsl_helpers import alarms, emulator, lsl_station, run_over_lsl, wait_until

#: see test_lsl_faults.OPTIONS (CI shares two cores with other suites: the allowances are loose here, the
#: detection thresholds are tested against the station's own limits in test_lsl_faults)
OPTIONS = {"transport_ms": 100.0, "device_timeout_ms": 1000.0}


def test_device_check_over_lsl_completes_with_results_health_and_both_time_stamps() -> None:
    with emulator("bench", "bench", 2) as (name, _):
        # the probe below runs in this process, beside the session's loop thread (in the service it runs in the web
        # process, the session in its own): a wider allowance keeps their GIL sharing from faulting the session
        st = lsl_station("bench", name, **{**OPTIONS, "transport_ms": 300.0})
        seen: list[list] = []
        probed: list[list] = []

        def during() -> None:
            seen.append(st.health())
            # the connection check beside the running session (GET /stations/{name}/health): inlets only
            probed.append(probe(emulator_config("bench", name), BENCH_INFO))

        runner, docs = run_over_lsl("device_check", st, {"tare_s": 0.5, "duration_s": 2.5}, timeout_s=20,
                                    during=during, during_at_s=1.0)
        assert runner.state.value == "completed", runner.reason
        res = runner.results_data
        assert res is not None and res["pass"] is True, res
        by_stream = {s["stream"]: s for s in res["streams"]}
        assert by_stream["load_cells"]["rate_ok"] and by_stream["mocap"]["rate_ok"]
        assert not alarms(docs)
        health = {h.name: h for h in seen[0]}  # while the session ran
        for name_, rate in (("load_cells", 60.0), ("mocap", 100.0)):
            h = health[name_]
            assert h.connected and h.channel_count == h.expected_channel_count
            assert h.measured_rate_hz == pytest.approx(rate, rel=0.05)
            assert h.clock_offset_s is not None and abs(h.clock_offset_s) < 0.005  # one machine, one clock
            assert h.jitter_ms is not None and h.jitter_ms < 5.0
            assert h.last_sample_age_s is not None and h.last_sample_age_s < 0.5
        assert not any(h.connected for h in st.health())  # the session's end closed the inlets
        assert all(h.connected and h.problem is None for h in probed[0]), probed[0]
        # both time stamps of every sample: the side stream has one row per sample, at the same session times
        rec = runner.record_data
        assert rec is not None
        lc, side = rec.stream("load_cells"), rec.stream("load_cells_lsl")
        assert len(side) == len(lc) and np.array_equal(side.t_s, lc.t_s)
        device_t = side.column("device_t_s")
        corrected = device_t + side.column("clock_offset_s")
        # session time = corrected LSL time - the LSL time at the session start: a constant difference
        d = corrected - lc.t_s
        assert float(np.ptp(d)) < 1e-6


def test_commands_carry_sequence_numbers_and_the_device_goes_safe_without_heartbeat() -> None:
    with emulator("lokomat", "lokomat_s1", 1) as (name, _):
        st = lsl_station("lokomat", name, **OPTIONS)
        try:
            st.start(0.0)
            st.read(0.0, 0.1)
            end = local_clock() + 0.6
            while local_clock() < end:  # the loop's writes: the commands, then the heartbeat
                st.write(0.0, 0.1, {"gait_speed_m_s": 0.3})
                st.read(0.0, 0.1)
                time.sleep(0.01)
            state = st.device_state
            assert state["safe"] == 0.0, state  # the device applies the commands
            sent = st.outlets[0].seq
            # it saw them, in order (its status, 20 Hz, lags the newest by a status period or two on a loaded CI)
            assert 0 <= sent - state["last_command_seq"] <= 10, (sent, state)
            # the host's loop hangs (no read, no write: no heartbeat) -> after 250 ms the device goes safe; its status
            # is read straight from the status inlet (a station ``read`` would send the heartbeat)
            t_stop = local_clock()
            assert st.status is not None

            def device_safe() -> bool:
                rows = st.status.pull(local_clock())
                return bool(rows) and rows[-1][3]["safe"] == 1.0

            assert wait_until(device_safe, 2.0)
            assert local_clock() - t_stop < 1.0  # its 250 ms timeout, a status period, and a loaded CI
        finally:
            st.stop()


@pytest.mark.slow
def test_set_over_lsl_completes_with_results() -> None:
    with emulator("lokomat", "lokomat_s1", 1, time_scale=20.0) as (name, _):
        # at 20x a wall hiccup of the loaded CI counts twenty times: a wider transport allowance (this test is about
        # the protocol completing over the bridge, the watchdog's thresholds are test_lsl_faults')
        st = lsl_station("lokomat", name, time_scale=20.0, **{**OPTIONS, "transport_ms": 300.0})
        runner, docs = run_over_lsl("set", st, {"rest_s": 5, "passive_s": 30, "active_s": 30, "final_passive_s": 10},
                                    {"max_work_rate_w": 29.0, "body_mass_kg": 102.0}, time_scale=20.0, timeout_s=60)
    assert runner.state.value == "completed", runner.reason
    res = runner.results_data
    assert res is not None and not res.get("partial") and "passive_calibration" in res, res


def test_stopping_a_station_destroys_its_inlets_at_once_not_the_garbage_collector() -> None:
    """The inlets go while their device app is still there, without ``close_stream()`` first (a closed inlet
    destroyed later, by the collector after its outlet had gone, crashed CI: StreamReader.close)."""
    import gc
    import weakref

    with emulator("bench", "bench", 3) as (name, _):
        st = lsl_station("bench", name, **OPTIONS)
        readers = st.readers + ([st.status] if st.status is not None else [])
        assert len(readers) == 3  # load cells, mocap, the device app's status
        st.start(0.0)
        st.read(0.0, 0.01)
        inlets = [weakref.ref(r.inlet) for r in readers]
        gc.disable()
        try:
            st.stop()
            assert [ref() for ref in inlets] == [None, None, None]  # liblsl's destroy ran in stop()
        finally:
            gc.enable()
        with pytest.raises(LslStreamError, match="was closed"):
            readers[0].pull(local_clock())
        st.stop()  # again: nothing left to close
