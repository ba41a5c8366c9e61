"""aba_gait's ropes as a runner-owned controller (issue 12): the slot ``ropes`` claims both motors, the law is
engaged for the trainer's B only (the runner holds the motors safe otherwise and records the law's terms), and
the law itself: the profile reference with its ramp, capped at the limit, through each rope's loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.control.ndt_force_loop import RopeForceLaw
from backend.domain.protocols.aba_gait import ROPES, AbaGait
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.components import check_claims
from backend.domain.runner.record import RunRecord
from backend.domain.runner.runner import SessionRunner
from sim_devices.ndt.station import NDT_INFO
from sim_devices.presets import get

PATIENT = {"paretic_side": "left", "code": "ndt_patient_1"}


@pytest.fixture(scope="module")
def record() -> RunRecord:
    d = AbaGait()
    params = d.parse_params({"tare_s": 2.0, "a1_s": 25.0, "b_s": 30.0, "a2_s": 20.0, "guide": "trainer"})
    r = SessionRunner(session_id=1, definition=d, params=params,
                      station=get("ndt_patient_1").make_station(1, PATIENT), clock=SimClock(), patient=PATIENT,
                      live_fps=0)
    r.run_blocking()
    assert r.state.value == "completed", r.reason
    assert r.record_data is not None
    return r.record_data


def test_the_ropes_slot_claims_both_motors_of_the_ndt_station() -> None:
    assert ROPES.actuators == ("left_motor_rate_khz", "right_motor_rate_khz")
    run = AbaGait().create_run(AbaGait().parse_params({}), NDT_INFO, PATIENT)
    comps = run.components()
    assert comps.controllers == (ROPES,)
    check_claims(comps, NDT_INFO)  # no ValueError: the station has both actuators, claimed once


def test_the_law_runs_in_the_trainer_b_only_and_its_terms_are_recorded(record: RunRecord) -> None:
    b = record.phase("B")
    assert b is not None and b.t_end_s is not None
    ctrl = record.stream("ctrl_ropes")
    assert ctrl.names == tuple(f"{s}_{k}" for s in ("left", "right") for k in ("ref_lb", "measured_lb",
                                                                               "command_khz"))
    # one row per 250 Hz tick of B, none outside it
    assert ctrl.t_s[0] == b.t_start_s and ctrl.t_s[-1] < b.t_end_s
    assert len(ctrl) == round((b.t_end_s - b.t_start_s) * 250.0)
    cmd = record.stream("commands")
    # the runner's safe value while nothing is engaged (after B, once the supervisor's 200 kHz/s rate limit
    # has brought the motors down from at most 10 kHz: 50 ms)
    outside = (cmd.t_s < b.t_start_s) | (cmd.t_s >= b.t_end_s + 0.05)
    assert (cmd.values[outside] == 0.0).all()
    assert np.abs(cmd.values[(cmd.t_s >= b.t_start_s) & (cmd.t_s < b.t_end_s)]).max() > 0.1
    engaged = [(e.t_s, e.message) for e in record.events_of("controller")]
    assert engaged == [(b.t_start_s, "controller ropes engaged"), (b.t_end_s, "controller ropes disengaged")]
    # the reference ramps in from 0 and stays within the limit; the measured term follows it
    ref = ctrl.column("left_ref_lb")
    assert ref[0] == 0.0 and ref.max() <= 15.0 and ref.max() > 3.0
    late = ctrl.t_s > b.t_start_s + 10.0
    err = ctrl.column("left_measured_lb")[late] - ref[late]
    assert float(np.sqrt(np.mean(err * err))) < 1.0


class _Echo:
    """A stand-in for RopeForceLoop: returns reference + mean - measured, so the test sees what it was given."""

    def step(self, reference_lb: float, mean_lb: float, measured_lb: float) -> float:
        return reference_lb + 10.0 * mean_lb - 100.0 * measured_lb


class _Flat:
    f_min_lb, f_max_lb = 2.0, 8.0

    def __call__(self, t_s: float) -> float:
        return 8.0


def test_rope_force_law_ramps_caps_and_reads_the_newest_measured_force() -> None:
    measured = {"left": 0.0, "right": 0.0}
    law = RopeForceLaw({"left": _Echo(), "right": _Echo()}, {"left": _Flat(), "right": _Flat()},  # type: ignore[dict-item]
                       window=(10.0, 40.0), ramp_s=5.0, limit_lb=6.0, measured=measured)
    assert law.reference("left", 10.0) == (0.0, 0.0)
    assert law.reference("left", 12.5) == pytest.approx((4.0, 2.5))  # half way up the ramp
    assert law.reference("left", 20.0) == (6.0, 5.0)  # capped at the limit; the mean (2 + 8) / 2
    assert law.reference("left", 37.5) == pytest.approx((4.0, 2.5))  # half way down
    assert law.reference("left", 40.0) == (0.0, 0.0)
    measured["left"] = 0.01
    out = law.step(20.0)
    assert out.commands == {"left_motor_rate_khz": pytest.approx(6.0 + 50.0 - 1.0),
                            "right_motor_rate_khz": pytest.approx(56.0)}
    assert out.terms["left_measured_lb"] == 0.01 and out.terms["left_ref_lb"] == 6.0
    assert out.terms["right_command_khz"] == out.commands["right_motor_rate_khz"]
    no_ramp = RopeForceLaw({"left": _Echo(), "right": _Echo()}, {"left": _Flat(), "right": _Flat()},  # type: ignore[dict-item]
                           window=(10.0, 40.0), ramp_s=0.0, limit_lb=6.0, measured=measured)
    assert no_ramp.ramp(9.99) == 0.0 and no_ramp.ramp(10.0) == 1.0 and no_ramp.ramp(40.0) == 0.0
    assert not math.isnan(no_ramp.step(39.0).commands["left_motor_rate_khz"])


def test_sample_buffer_rows_give_the_columns_as_they_were_added() -> None:
    """The run's sample buffer keeps its rows interleaved in one array (issue 19); a window gives each column as
    the samples had it (NaN for a missing name), bit for bit, and the marker stacks from them."""
    import math
    import random

    import numpy as np

    from backend.domain.protocols.aba_gait_analysis import SampleBuffer

    rng = random.Random(5)
    names = [f"{m}_{a}_mm" for m in ("LHEE", "RHEE") for a in "xyz"]
    buf = SampleBuffer(names)
    cols: dict[str, list[float]] = {n: [] for n in names}
    for k in range(200):
        values = {n: rng.choice([rng.uniform(-1e3, 1e3), -0.0, math.nan]) for n in names}
        if k % 7 == 0:
            del values[rng.choice(names)]
        if k % 5 == 0:
            values = dict(reversed(list(values.items())))
        buf.add(0.01 * k, values)
        for n in names:
            cols[n].append(values.get(n, math.nan))
    t, got = buf.window(0.3, 1.2)
    i0, i1 = 30, 120
    assert [x.hex() for x in t] == [(0.01 * k).hex() for k in range(i0, i1)]
    for n in names:
        assert [x.hex() for x in got[n]] == [x.hex() for x in cols[n][i0:i1]]
    _, markers = buf.markers(["LHEE"], 0.3, 1.2)
    assert markers["LHEE"].shape == (i1 - i0, 3)
    assert np.array_equal(markers["LHEE"][:, 1], got["LHEE_y_mm"], equal_nan=True)
    assert buf.window(5.0, 6.0)[0].size == 0
    import pickle

    back = pickle.loads(pickle.dumps(buf))  # picklable, as the plain columns were
    assert [x.hex() for x in back.window(0.3, 1.2)[1]["RHEE_z_mm"]] == [x.hex() for x in got["RHEE_z_mm"]]
