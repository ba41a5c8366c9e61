"""aba_gait and the patient's rope force limit (issue 11, finding 5).

"Next phase" into a trainer B before the gait detector had calibrated drove the ropes to 23.5-29 lb against a
20 lb limit, and faulted only after the overrun.  Now B is refused until the calibration it needs is done, and
the force governor keeps the rope force at or below the limit even when B does start early (gating switched
off here) or the force loop misbehaves in an ordinary B (ndt_patient_2: 23.3 lb against 15 lb before the
governor).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from backend.domain.protocols import aba_gait, aba_gait_live
from backend.domain.protocols.registry import default_registry
from backend.domain.runner.clocks import SimClock
from backend.domain.runner.documents import Chunk, EventDoc
from backend.domain.runner.runner import CommandRefused, SessionRunner
from sim_devices.presets import get

TARE_S = 3.0


class Recorder:
    """Tared rope forces and references (the ``force_ref`` stream) and the session's events."""

    def __init__(self) -> None:
        self.t: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.events: list[EventDoc] = []

    def __call__(self, doc: Any) -> None:
        if isinstance(doc, Chunk) and doc.stream == "force_ref":
            self.t.append(np.array(doc.t_s))
            self.v.append(np.array(doc.values).reshape(-1, doc.n_channels))
        elif isinstance(doc, EventDoc):
            self.events.append(doc)

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        col = ("left_ref_lb", "left_force_tared_lb", "right_ref_lb", "right_force_tared_lb").index(name)
        return np.concatenate(self.t), np.concatenate(self.v)[:, col]

    def max_force(self) -> float:
        return max(float(np.nanmax(self.column(f"{s}_force_tared_lb")[1])) for s in ("left", "right"))

    def event_t(self, message: str) -> float:
        return next(e.t_s for e in self.events if e.message.startswith(message))


class Presser:
    """Presses "next phase" from inside the loop (the station's read, at exact session times): first at
    ``first_s``, then every 0.25 s until it is accepted; keeps every refusal."""

    def __init__(self, station: Any, first_s: float) -> None:
        self.station, self.next_s = station, first_s
        self.info = station.info
        self.runner: SessionRunner | None = None
        self.refusals: list[tuple[float, str]] = []
        self.accepted_s: float | None = None
        self.ready_when_accepted: str | None = "not asked"

    def read(self, t_s: float, period_s: float):  # noqa: ANN201
        if self.accepted_s is None and t_s >= self.next_s - 1e-9:
            assert self.runner is not None
            try:
                self.runner.command("advance", 1)
                self.accepted_s = t_s
                self.ready_when_accepted = self.runner.run.b_not_ready()  # type: ignore[attr-defined]
            except CommandRefused as exc:
                self.refusals.append((t_s, str(exc)))
                self.next_s = t_s + 0.25
        return self.station.read(t_s, period_s)

    def __getattr__(self, name: str) -> Any:  # start, write, safe, stop, therapist, truth...
        return getattr(self.station, name)


def run_early_b(seed: int, press_at_s: float,
                limit_lb: float = 20.0) -> tuple[SessionRunner, Presser, Recorder]:
    d = default_registry().get("aba_gait")
    patient = {"paretic_side": "left", "code": "ndt_patient_1", "rope_force_limit_lb": limit_lb}
    station = Presser(get("ndt_patient_1").make_station(seed, patient), press_at_s)
    rec = Recorder()
    params = d.parse_params({"guide": "trainer", "tare_s": TARE_S, "a1_s": 60, "b_s": 40, "a2_s": 20})
    r = SessionRunner(session_id=1, definition=d, params=params, station=station, clock=SimClock(),
                      patient=patient, subscribers=[rec], live_fps=0)
    station.runner = r
    r.run_blocking()
    return r, station, rec


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_early_next_phase_is_refused_until_calibrated_and_force_stays_below_limit(seed: int) -> None:
    r, presser, rec = run_early_b(seed, TARE_S + 13.0)  # ~13 s into A, as in the report
    assert r.state.value == "completed", r.reason
    # refused with the reason, then accepted once the gait detector is calibrated and has seen enough strides
    assert presser.refusals and presser.refusals[0][0] == pytest.approx(TARE_S + 13.0)
    why = "phase B needs the gait detector's calibration: "
    assert all(msg.startswith(why) for _, msg in presser.refusals)
    assert any(msg.endswith(f"of {aba_gait.MIN_STRIDES_FOR_B} strides seen") for _, msg in presser.refusals)
    assert presser.accepted_s is not None and presser.ready_when_accepted is None
    assert presser.accepted_s > rec.event_t("gait detection calibrated")
    assert rec.event_t("phase B started") == pytest.approx(presser.accepted_s, abs=0.01)  # at the next tick
    # the measured rope force stays at or below the patient's limit for the whole session
    assert rec.max_force() <= 20.0
    # the trainer ramps in: the reference starts from 0 over ramp_s (5 s)
    t, ref = rec.column("left_ref_lb")
    b0 = presser.accepted_s
    first = ref[(t >= b0) & (t < b0 + 0.5)]
    assert len(first) and np.nanmax(first) <= 0.1 * 6.0 + 1e-9
    assert np.nanmax(ref[(t >= b0 + 6.0) & (t < b0 + 12.0)]) > 4.0


def test_pressing_before_the_walking_window_says_how_much_is_recorded() -> None:
    r, presser, _ = run_early_b(1, TARE_S + 5.0)
    assert presser.refusals[0][1] == ("phase B needs the gait detector's calibration: "
                                      "5 of 10 s of walking recorded")
    assert r.state.value == "completed"


def test_tare_cannot_be_skipped() -> None:
    r, presser, _ = run_early_b(1, 1.0)
    assert presser.refusals[0][1].startswith("the tare phase cannot be skipped")


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_governor_alone_keeps_an_early_b_below_the_limit(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The finding's case itself: B started 5 s into A, before calibration (the gating switched off); the
    profile switches on mid-B as a step.  Before the governor: 23.9-24.8 lb against 20 lb in this set-up."""
    monkeypatch.setattr(aba_gait.AbaGaitRun, "b_not_ready", lambda self: None)
    r, presser, rec = run_early_b(seed, TARE_S + 5.0)
    assert presser.accepted_s == pytest.approx(TARE_S + 5.0)
    assert rec.event_t("phase B started") < rec.event_t("gait detection calibrated")
    assert r.state.value == "completed", r.reason
    assert rec.max_force() <= 20.0


@pytest.mark.slow
def test_patient_2_trainer_b_stays_below_the_limit() -> None:
    """An ordinary trainer session: the right rope's loop bursts on ndt_patient_2 (seed 5) pulled 23.3 lb
    against the 15 lb default limit before the governor, in bursts too short for the 0.25 s over-limit
    fault."""
    d = default_registry().get("aba_gait")
    patient = {"paretic_side": "right", "code": "ndt_patient_2"}
    rec = Recorder()
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"a1_s": 90, "b_s": 150, "a2_s": 30}),
                      station=get("ndt_patient_2").make_station(5, patient), clock=SimClock(),
                      patient=patient, subscribers=[rec], live_fps=0)
    r.run_blocking()
    assert r.state.value == "completed" and r.results_data["force_limit_lb"] == 15.0
    assert rec.max_force() <= 15.0
    assert set(r.results_data["force_governor"]) == {"left_motor_rate_khz", "right_motor_rate_khz"}


def test_advance_into_b_is_409_with_the_reason_over_the_api(client, login) -> None:  # noqa: ANN001
    """A real-time session (its own process, as in production): "next phase" during the tare and early in A is
    answered 409 with the reason, which the live frames also carry for the dashboard's button."""
    h = login("clinician")
    pid = client.post("/api/v1/patients", json={"code": "NDT-409", "paretic_side": "left",
                                                "rope_force_limit_lb": 20}, headers=h).json()["id"]
    body = {"patient_id": pid, "protocol": "aba_gait", "clock": "realtime", "preset": "ndt_patient_1",
            "seed": 1, "params": {"guide": "trainer", "tare_s": 2.0, "a1_s": 60, "b_s": 20, "a2_s": 20}}
    sid = client.post("/api/v1/sessions", json=body, headers=h).json()["id"]
    assert client.post(f"/api/v1/sessions/{sid}/start", headers=h).status_code == 200
    seen: dict[str, str] = {}
    deadline = time.monotonic() + 30
    while "A1" not in seen:
        assert time.monotonic() < deadline, seen
        phase = client.get(f"/api/v1/sessions/{sid}", headers=h).json()["phase"]
        if phase in ("tare", "A1") and phase not in seen:
            r = client.post(f"/api/v1/sessions/{sid}/advance", headers=h)
            # "has just started": the parent saw the new phase before the child's first live frame of it
            if r.status_code == 409 and "has just started" not in r.json()["detail"]:
                seen[phase] = r.json()["detail"]
        time.sleep(0.05)
    assert seen["A1"].startswith("phase B needs the gait detector's calibration: ")
    if "tare" in seen:  # the tare lasts 2 s after the process has started: usually caught
        assert seen["tare"].startswith("the tare phase cannot be skipped")
    assert client.get(f"/api/v1/sessions/{sid}", headers=h).json()["phase"] == "A1"
    assert client.post(f"/api/v1/sessions/{sid}/abort", headers=h).status_code == 200


def test_a_is_held_while_calibration_fails_then_the_session_faults(monkeypatch: pytest.MonkeyPatch) -> None:
    """A's duration ends before the gait detector could calibrate (here it never can): A is held on with an
    alarm, the ropes stay idle, and after B_HOLD_MAX_S the session faults instead of starting B blind."""

    def no_axes(*args: Any) -> Any:
        raise ValueError("no strides found")

    monkeypatch.setattr(aba_gait_live, "calibrate", no_axes)  # the live detector's calibration (issue 14)
    d = default_registry().get("aba_gait")
    patient = {"paretic_side": "left", "code": "ndt_patient_1"}
    rec = Recorder()
    r = SessionRunner(session_id=1, definition=d, params=d.parse_params({"a1_s": 20, "b_s": 20, "a2_s": 20}),
                      station=get("ndt_patient_1").make_station(1, patient), clock=SimClock(),
                      patient=patient, subscribers=[rec], live_fps=0)
    r.run_blocking()
    assert r.state.value == "faulted" and "phase B needs the gait detector's calibration" in (r.reason or "")
    held = [e for e in rec.events if e.kind == "alarm" and e.data.get("code") == "phase_held"]
    assert len(held) == 1 and held[0].t_s == pytest.approx(TARE_S + 20.0, abs=0.01)
    assert r.t_s == pytest.approx(TARE_S + 20.0 + aba_gait.B_HOLD_MAX_S, abs=0.1)
    assert not any(e.message == "phase B started" for e in rec.events)
    assert rec.max_force() < 3.0  # motors idle throughout (rope preload and the walker's tug only)
