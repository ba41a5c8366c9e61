"""NDT rope force loop: the paper's reference path against its own test signal, the two-degree-of-freedom path on a
training profile, on the nominal plant and on the worst corners of the simulator's plant family."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.control.ndt_force_loop import design_force_loop
from sim_devices.ndt.rope_drive import RopeDrive, RopePlant, corner_plants

RATE = 250.0


def run(design, plant, reference, mean, seconds=30.0, settle=10.0):  # noqa: ANN001, ANN201
    loop = design.runtime(RATE, 10.0)
    drive = RopeDrive(plant)
    err = []
    for k in range(int(seconds * RATE)):
        t = k / RATE
        y = drive.force_lb()
        drive.u_khz = loop.step(reference(t), mean(t), y)
        drive.advance(1 / RATE)
        if t >= settle:
            err.append(y - reference(t))
    return math.sqrt(float(np.mean(np.square(err))))


def test_paper_path_tracks_zero_mean_sinusoid_like_the_paper() -> None:
    """The paper (Fig. 7c): 0.0472 lb RMS in a linear simulation of a sinusoid; its C_pre gives unit gain near
    1 Hz.  Checked on the linear loop with python-control (a real rope cannot push, so the simulator's rope drive
    cannot follow a zero-mean force), with our discretised runtime loop against the same linear plant."""
    import control

    d = design_force_loop("paper", "paper", 1.0)
    assert d.b_margin == pytest.approx(0.2506, abs=1e-3)
    g = control.c2d(control.ss(control.tf([-21.39, 339.4], [1, 39.09, 64.89])), 1 / RATE, "zoh")
    loop = d.runtime(RATE, 10.0)
    x = np.zeros((g.nstates, 1))
    err = []
    for k in range(int(20 * RATE)):
        t = k / RATE
        y = float((g.C @ x).item())
        r = 2.0 * math.sin(2 * math.pi * 1.0 * t)
        u = loop.step(r, 0.0, y)
        x = g.A @ x + g.B * u
        if t > 5:
            err.append(y - r)
    assert math.sqrt(float(np.mean(np.square(err)))) < 0.05


def test_paper_path_loses_the_mean_of_a_training_profile() -> None:
    """Documented deviation: with T(0) = 0.46 and C_pre(0) = 0.737 the mean reaches a third of its value."""
    d = design_force_loop("paper", "paper", 0.6)
    ref = lambda t: 1.0 + 3.0 * (1 + math.sin(2 * math.pi * 0.6 * t))  # noqa: E731
    assert run(d, RopePlant.nominal(), ref, lambda t: 4.0) > 2.0


@pytest.mark.parametrize("plant", [RopePlant.nominal()] + corner_plants(), ids=lambda p: f"g{p.gain:.1f}")
def test_two_dof_tracks_training_profile_on_every_family_corner(plant: RopePlant) -> None:
    d = design_force_loop("paper", "two_dof", 0.6)
    ref = lambda t: 1.0 + 3.0 * (1 + math.sin(2 * math.pi * 0.6 * t - math.pi / 2))  # noqa: E731
    rmse = run(d, plant, ref, lambda t: 4.0, seconds=25.0)
    nominal = plant.gain == RopePlant.nominal().gain and plant.zero == RopePlant.nominal().zero
    assert rmse < (0.05 if nominal else 0.15)


def test_output_limited_and_no_windup() -> None:
    d = design_force_loop("paper", "two_dof", 0.6)
    loop = d.runtime(RATE, 10.0)
    # a rope held slack by hand (force stays 0) for 20 s while 30 lb is asked: the command saturates ...
    for _ in range(int(20 * RATE)):
        u = loop.step(30.0, 30.0, 0.0)
        assert -10.0 <= u <= 10.0
    assert u == pytest.approx(10.0)
    # ... and once the reference drops to the measured force it leaves the limit within 0.5 s (no wound-up state)
    for _ in range(int(0.5 * RATE)):
        u = loop.step(5.0, 5.0, 5.0)
    assert abs(u) < 10.0


def test_a_rope_loop_designed_in_another_process_comes_back_pickled_and_steps_the_same() -> None:
    """Under RealClock the trainer's loops are designed in the session's design process and come back pickled
    (``ctx.design(isolate=True)``); the controllers' written-out updates (issue 19, functions made by ``exec``,
    which do not pickle) are made again on the way back: the same commands, bit for bit."""
    import pickle

    loop = design_force_loop("paper", "two_dof", 1.0).runtime(250.0, 3.7)
    back = pickle.loads(pickle.dumps(loop))
    for k in range(500):
        ref = 10.0 + 8.0 * math.sin(2 * math.pi * k / 250.0)
        y = 9.0 + 7.0 * math.sin(2 * math.pi * (k - 20) / 250.0)
        assert back.step(ref, 10.0, y).hex() == loop.step(ref, 10.0, y).hex()
