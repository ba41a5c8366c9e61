"""The simulated paediatric FES trike (sim_devices/fes_trike): calibration against thesis eq. 3.1 and Table 3.1,
the one-sided motor, the encoder, the stimulator's keep-alive, and the virtual rider (windows, fatigue, spasms).

Calibration tolerance: each seed draws a different trike (inertia and motor gain +-4 %, frictions +-15 %), and
the ARX estimate of a plant with a throttle lag is itself biased; across seeds 1-3 the arx112 pole lands within
0.02 of 0.7456 and its gain within 4 % of 213.4 (see the printed values in the assertion messages), so the
tolerances 0.03 and 8 % leave room without accepting a different plant (a 10 % slower trike moves the pole by
0.025 and the gain by 8 %)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.control.fes_stimulation import (
    DEFAULT_WINDOWS_DEG,
    StimulationSettings,
    current_actuator,
    stimulation_commands,
    window_for,
)
from backend.domain.design.arx import choose_model, identify_arx
from backend.domain.design.prbs import prbs
from sim_devices import presets
from sim_devices.fes_trike.rider import N_TABLE, RiderParams, leg_tables
from sim_devices.fes_trike.station import KEEPALIVE_S, FesTrikeStation

TABLE_3_1_ORDERS = [(na, 1, k) for na in (1, 2, 3, 4) for k in (1, 2, 3)]
TICK = 0.02


def drive(station: FesTrikeStation, throttle: np.ndarray, every: int = 10, stim: dict | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """Run the station as the runner does (read, write every 20 ms), the throttle changing every ``every``
    ticks; returns (u, y in mrad/s) sampled at the throttle's rate."""
    station.start(0.0)
    us, ys, y = [], [], 0.0
    for k, u in enumerate(throttle):
        for j in range(every):
            t = (k * every + j) * TICK
            crank = [s for s in station.read(t, TICK) if s.stream == "crank"]
            if j == 0:
                if crank:
                    y = crank[-1].values["cadence_rpm"] * 2 * math.pi / 60 * 1000
                us.append(u)
                ys.append(y)
            station.write(t, TICK, {"throttle_v": float(u), **(stim or {})})
    return np.array(us), np.array(ys)


def identify(seed: int) -> dict:
    seq = prbs(600, low=2.0, high=3.5, min_hold=5, max_hold=20, seed=seed).values  # 120 s at 0.2 s
    u, y = drive(FesTrikeStation(seed), np.concatenate([np.full(50, 2.75), seq]))
    ident = identify_arx(u[50:], y[50:], TABLE_3_1_ORDERS)
    return {m.name: m for m in ident.models} | {"best": ident.best}


@pytest.fixture(scope="module")
def tables() -> dict[int, dict]:
    return {seed: identify(seed) for seed in (1, 2, 3)}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_identifying_the_empty_trike_gives_eq_3_1(tables: dict[int, dict], seed: int) -> None:
    m = tables[seed]
    arx112 = m["arx112"]
    a1, b = arx112.A[1], arx112.B[0]
    msg = f"seed {seed}: a1 {a1:.4f}, b {b:.1f}, gain {b / (1 + a1):.0f}"
    assert a1 == pytest.approx(-0.7456, abs=0.03), msg
    assert b == pytest.approx(213.4, rel=0.08), msg
    assert b / (1 + a1) == pytest.approx(839.0, rel=0.08), msg
    # delay 2 is the best of the first-order models, and the choice rule of arx.py picks arx112 (thesis 3.4.1)
    assert max(("arx111", "arx112", "arx113"), key=lambda n: m[n].fit_pct) == "arx112", msg
    assert m["best"].name == "arx112"
    assert choose_model([m[n] for n in m if n != "best"]).name == "arx112"


def test_the_order_table_has_the_shape_of_table_3_1(tables: dict[int, dict]) -> None:
    for seed, m in tables.items():
        fits = {n: v.fit_pct for n, v in m.items() if n != "best"}
        assert 84.0 <= fits["arx112"] <= 94.0, (seed, fits)                    # thesis 89.0
        for na in (1, 2, 3, 4):                                                 # k = 3 is the worst delay
            assert fits[f"arx{na}13"] < min(fits[f"arx{na}11"], fits[f"arx{na}12"]), (seed, fits)
        for na in (2, 3, 4):   # a second pole captures the throttle lag: delay 1 then beats delay 2 (90.6 > 89.5)
            assert fits[f"arx{na}11"] > fits[f"arx{na}12"] - 0.5, (seed, fits)
            # and higher orders gain little over arx112 (thesis: at most 2.5 points)
            assert fits[f"arx{na}11"] - fits["arx112"] < 4.0, (seed, fits)
        assert fits["arx112"] - fits["arx111"] > 5.0, (seed, fits)             # thesis 89.0 vs 81.0


def test_the_motor_accelerates_but_never_brakes() -> None:
    st = FesTrikeStation(4)
    st.push(1.0, 3.0, 15.0)   # a hand pushes the crank well above what 1 V holds
    torques = []
    st.start(0.0)
    for k in range(400):
        t = k * TICK
        st.read(t, TICK)
        st.write(t, TICK, {"throttle_v": 1.0})
        torques.append(st.truth_now()["motor_torque_nm"])
    tq = np.array(torques)
    assert tq.min() >= 0.0
    assert (tq[150:220] == 0.0).any()   # overrun: back-EMF exceeds the throttle's torque, clamped at 0
    assert tq[-1] > 0.0                 # back at the throttle's speed, driving again


def test_encoder_angle_is_quantised_and_cadence_positive() -> None:
    st = FesTrikeStation(5)
    st.start(0.0)
    angles, cad = [], []
    for k in range(300):
        t = k * TICK
        for s in st.read(t, TICK):
            if s.stream == "crank":
                angles.append(s.values["crank_angle_deg"])
                cad.append(s.values["cadence_rpm"])
        st.write(t, TICK, {"throttle_v": 3.0})
    steps = np.array(angles) / (360.0 / 4096)
    assert np.allclose(steps, np.round(steps))
    assert np.mean(cad[-50:]) > 10.0


def test_the_stimulator_keep_alive_stops_a_channel_not_refreshed() -> None:
    st = FesTrikeStation(6)
    st.start(0.0)
    ch = current_actuator("quadriceps", "left")
    pw = ch.replace("_ma", "_us")
    delivered = []
    for k in range(40):
        t = k * TICK
        out = [s for s in st.read(t, TICK) if s.stream == "stim"]
        delivered += [(s.t_s, s.values["quadriceps_left_ma"]) for s in out]
        if t < 0.3:
            st.write(t, TICK, {ch: 40.0, pw: 250.0})
    last_write = 0.28
    assert any(v == 40.0 for t, v in delivered if t < last_write)
    assert all(v == 0.0 for t, v in delivered if t > last_write + KEEPALIVE_S + 1e-9)


def test_default_windows_are_where_each_muscle_drives_the_crank() -> None:
    """The windows of backend/domain/control/fes_stimulation.py agree with the rider's kinematics: inside
    each window (both legs), the muscle's moment maps to a positive crank torque."""
    p = RiderParams()
    legs = {"left": leg_tables(p, 0.0), "right": leg_tables(p, math.pi)}
    for side, leg in legs.items():
        arm = {"quadriceps": -leg.dknee, "hamstrings": leg.dknee - 0.5 * leg.dhip, "gluteals": -leg.dhip}
        for m in DEFAULT_WINDOWS_DEG:
            a, b = window_for(m, side)
            width = (b - a) % 360
            for d in np.linspace(0, width, 20):
                idx = int(((a + d) % 360) / 360 * N_TABLE) % N_TABLE
                assert arm[m][idx] > 0, (m, side, (a + d) % 360)


def _ride(seed: int, seconds: float, stimulate: bool, rider: RiderParams | None = None
          ) -> tuple[FesTrikeStation, list[float], list[float]]:
    st = FesTrikeStation(seed, rider=rider or RiderParams())
    settings = StimulationSettings({"quadriceps": 50, "hamstrings": 40, "gluteals": 45},
                                   {"quadriceps": 300, "hamstrings": 300, "gluteals": 300}, 60.0, 300.0)
    st.start(0.0)
    cad, muscle = [], []
    angle, rpm = 0.0, 0.0
    for k in range(int(seconds / TICK)):
        t = k * TICK
        for s in st.read(t, TICK):
            if s.stream == "crank":
                angle, rpm = s.values["crank_angle_deg"], s.values["cadence_rpm"]
                cad.append(rpm)
        cmds = stimulation_commands(angle, rpm, settings) if stimulate else {}
        st.write(t, TICK, {"throttle_v": 3.0, **cmds})
        muscle.append(st.truth_now()["muscle_torque_nm"])
    return st, cad, muscle


def test_stimulation_in_the_windows_drives_the_crank_and_the_muscles_fatigue() -> None:
    _, cad_off, _ = _ride(7, 20.0, False)
    st, cad_on, muscle = _ride(7, 90.0, True, RiderParams(fatigue_s=30.0))  # fast fatigue: a short test
    assert np.mean(cad_on[500:1000]) > np.mean(cad_off[500:]) + 1.0   # the rider's torque adds cadence
    m = np.array(muscle)
    early, late = m[500:1500].mean(), m[-1000:].mean()
    assert early > 0.5 and late < 0.8 * early          # fatigue: the same stimulation gives less torque
    truth = st.truth()["rider"]
    assert max(truth["fitness"].values()) < 0.9
    assert all(v > 0 for v in truth["dose_uc"].values())


def test_spasms_come_at_random_and_more_with_spasticity() -> None:
    calm = RiderParams(spasm_rate_hz=0.0, spasm_rate_per_rad_s=0.0)
    spastic = RiderParams(spasm_rate_hz=0.2, spasm_rate_per_rad_s=0.2)
    st0, _, _ = _ride(8, 30.0, False, calm)
    st1, _, _ = _ride(8, 30.0, False, spastic)
    assert st0.truth()["rider"]["spasms"] == 0
    assert st1.truth()["rider"]["spasms"] >= 3


def test_presets_are_registered() -> None:
    ids = {p.id for p in presets.all_presets()}
    assert {"fes_trike_empty", "fes_child_sci_a", "fes_child_sci_b"} <= ids
    a = presets.get("fes_child_sci_a")
    st = a.make_station(1, dict(a.patient))
    assert isinstance(st, FesTrikeStation) and st.rider is not None and st.sim is not None
    assert presets.get("fes_trike_empty").make_station(1, {}).rider is None  # type: ignore[attr-defined]
    pushed = presets.get("fes_trike_pushes").make_station(1, {})
    assert [p["t_s"] for p in pushed.truth()["pushes"]] == [20.0, 40.0]  # type: ignore[attr-defined]


def _fingerprint(seed: int) -> str:
    """A hash of everything a stimulated 6 s ride streams and tells (samples, truth_now every tick, truth): a
    push, throttle and trainer changes, the stimulation switched on and off, and safe()."""
    import hashlib

    st = FesTrikeStation(seed, rider=RiderParams(fatigue_s=20.0, spasm_rate_hz=0.5))
    st.push(1.0, 0.3, 3.0)
    settings = StimulationSettings({"quadriceps": 50, "hamstrings": 40, "gluteals": 45},
                                   {"quadriceps": 300, "hamstrings": 300, "gluteals": 300}, 60.0, 300.0)
    st.start(0.0)
    h = hashlib.sha256()
    angle, rpm = 0.0, 0.0
    for k in range(300):
        t = k * TICK
        for s in st.read(t, TICK):
            h.update(repr((s.stream, float(s.t_s), sorted((n, float(v)) for n, v in s.values.items()))).encode())
            if s.stream == "crank":
                angle, rpm = s.values["crank_angle_deg"], s.values["cadence_rpm"]
        cmds = stimulation_commands(angle, max(rpm, 6.0), settings) if 50 <= k < 250 else {}
        st.write(t, TICK, {"throttle_v": 2.0 + (k % 40) / 20.0, "trainer_level": 1.0 + (k // 100), **cmds})
        if k == 280:
            st.safe()
        h.update(repr(sorted((n, float(v)) for n, v in st.truth_now().items())).encode())
    h.update(repr(st.truth()).encode())
    return h.hexdigest()[:16]


def test_the_fast_integration_is_bit_identical_to_the_plain_one() -> None:
    """Issue 19: the station's loop and the rider's step were rewritten for speed (locals, cached stimulation
    patterns, the force-velocity factor inlined) with the same operations in the same order.  These
    fingerprints were computed with the plain code before that change (commit 0d4eed3): any change of a bit of
    the simulation changes them."""
    assert [_fingerprint(1), _fingerprint(2)] == ["07bedd28004678bc", "fd113cd20dd59fd7"]
