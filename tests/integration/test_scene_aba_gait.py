"""Issue 12, "done means: the 3D view draws the tared rope force": an aba_gait session run by the real runner
on the simulated NDT trainer, its start document's channel descriptors and live frames handed to the 3D view's
model exactly as the live hub hands them (``channels`` message first, then frames).

Before issue 12 the view's name pattern wanted ``<side>_force_lb_tared``; aba_gait emits
``force_ref.<side>_force_tared_lb``, so the raw load cell (tare included) was drawn instead."""

from __future__ import annotations

import math
from typing import Any

import pytest

from backend.api.scene import ARROW_M_PER_LB, ARROW_MAX_M, build_model, channels_from_message
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import LiveDoc, RunStart, channels_message
from backend.domain.runner.runner import SessionRunner
from sim_devices.presets import get


def test_the_3d_view_draws_the_tared_rope_force_of_an_aba_gait_session() -> None:
    docs: list[Any] = []
    d = default_registry().get("aba_gait")
    patient = {"paretic_side": get("ndt_patient_1").patient["paretic_side"], "code": "ndt_patient_1"}
    station = get("ndt_patient_1").make_station(1, patient)
    params = d.parse_params({"a1_s": 20, "b_s": 40, "a2_s": 20, "guide": "trainer"})
    SessionRunner(session_id=1, definition=d, params=params, station=station, clock=SimClock(),
                  patient=patient, subscribers=[docs.append], live_fps=1000.0).run_blocking()  # many frames
    start = next(x for x in docs if isinstance(x, RunStart))
    channels = channels_from_message(channels_message(1, start.channels))  # what the hub sends first
    frames = [x.to_json() for x in docs if isinstance(x, LiveDoc)]
    drawn = 0
    for f in frames:
        tared = {s: f["values"].get(f"force_ref.{s}_force_tared_lb") for s in ("left", "right")}
        raw = {s: f["values"].get(f"load_cells.{s}_force_lb") for s in ("left", "right")}
        arrows = {side: math.dist(a, b) for a, b, side in build_model(1, f, channels).arrows}
        for side, v in tared.items():
            if v is None or not math.isfinite(v) or v <= 0.05 or raw[side] is None:
                continue
            assert abs(raw[side] - v) > 1e-9  # the tare is not zero: raw and tared differ
            expected = min(ARROW_MAX_M, ARROW_M_PER_LB * v)
            assert arrows[side] == pytest.approx(expected, abs=1e-9), (f["phase"], side, v, raw[side])
            drawn += 1
    assert drawn > 50, drawn  # B pulls the ropes: many frames draw the tared force
    in_b = [f for f in frames
            if f["phase"] == "B" and (f["values"].get("force_ref.left_force_tared_lb") or 0) > 1]
    assert in_b, "the trainer's B never pulled a rope"
