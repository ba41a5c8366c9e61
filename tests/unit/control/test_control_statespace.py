"""Discrete state-space runtime controller vs control.c2d(..., 'tustin'), anti-windup, bumpless."""

from __future__ import annotations

import control
import numpy as np
import pytest

from backend.domain.control.statespace import DiscreteFilter, StateSpaceController
from backend.domain.design.loopshaping import design_loopshaping, phase_lead
from backend.domain.design.transfer_functions import TF, to_control

G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}
K_PAPER = {"num": [3.746, 171.8, 1131], "den": [1, 84.06, 5588]}
DT = 0.01


def _final_controller() -> TF:
    return design_loopshaping(G0, W, 1.1).final_controller


@pytest.mark.parametrize("prewarp", [None, 2 * np.pi * 1.0])
def test_matches_python_control_tustin_response(prewarp: float | None) -> None:
    k = _final_controller()
    ctrl = StateSpaceController.from_continuous(k.to_dict(), DT, prewarp_rad_s=prewarp, anti_windup="none")
    rng = np.random.default_rng(3)
    e = np.repeat(rng.standard_normal(60), 5)
    u = np.array([ctrl.step(float(x), 0.0) for x in e])
    kd = control.c2d(to_control(k), DT, "tustin", prewarp_frequency=prewarp)
    expected = control.forced_response(kd, U=e).outputs
    np.testing.assert_allclose(u, expected, rtol=1e-8, atol=1e-10 * np.max(np.abs(expected)))


def test_reference_precompensator_is_applied_to_r() -> None:
    c_pre = phase_lead(0.737, 6.5, 40.0)
    ctrl = StateSpaceController.from_continuous(K_PAPER, DT, reference_filter=c_pre.to_dict(), anti_windup="none")
    r = np.sin(2 * np.pi * 0.8 * np.arange(300) * DT)
    u = np.array([ctrl.step(float(x), 0.0) for x in r])
    chain = control.c2d(to_control(K_PAPER), DT, "tustin") * control.c2d(to_control(c_pre), DT, "tustin")
    np.testing.assert_allclose(u, control.forced_response(chain, U=r).outputs, atol=1e-10)


def test_discrete_filter_steady_state_reset() -> None:
    f = DiscreteFilter.from_continuous(phase_lead(0.737, 6.5, 40.0).to_dict(), DT)
    f.reset(2.0)
    assert f.step(2.0) == pytest.approx(0.737 * 2.0, rel=1e-12)


def _pi_controller(mode: str) -> StateSpaceController:
    # PI: K(s) = 2 (s + 1)/s  -> Tustin has D != 0 and its zero (s = -1) is stable: Hanus applies
    return StateSpaceController.from_continuous({"num": [2.0, 2.0], "den": [1.0, 0.0]}, 0.01, anti_windup=mode,
                                                output_low=-1.0, output_high=1.0)


def test_auto_mode_picks_hanus_when_valid_and_clamp_otherwise() -> None:
    assert _pi_controller("auto").anti_windup == "hanus"
    strictly_proper = StateSpaceController.from_continuous(K_PAPER, DT)     # Tustin zero at z = -1
    assert strictly_proper.anti_windup in ("hanus", "clamp")
    kf = StateSpaceController.from_continuous({"num": [1.0], "den": [1.0, 1.0]}, DT)
    assert kf.anti_windup == "clamp"                                        # zero at z = -1 -> not Hanus
    with pytest.raises(ValueError):
        StateSpaceController.from_continuous({"num": [1.0], "den": [1.0, 1.0]}, DT, anti_windup="hanus")


@pytest.mark.parametrize("mode", ["hanus", "clamp"])
def test_no_windup_after_long_saturation(mode: str) -> None:
    ctrl = _pi_controller(mode)
    naive = _pi_controller("none")
    for c in (ctrl, naive):
        for _ in range(2000):          # 20 s of error +1 while the output is held at +1
            c.step(1.0, 0.0)
    # unsaturated output v = C x + D e: the naive integral has grown to 2 (1 + 20 s) = 42, far past the limit
    assert naive.terms()["v"] == pytest.approx(42.0, rel=0.01)
    assert ctrl.terms()["v"] < 3.5       # u_sat + D e with D = 2.01: no accumulated integral
    # error reverses: the anti-windup controller leaves the limit at once, the naive one stays saturated
    assert ctrl.step(-1.0, 0.0) < 1.0
    assert naive.step(-1.0, 0.0) == 1.0


def test_clamp_does_not_latch_past_the_limit() -> None:
    """Conditional integration must not latch: an integrator ``x+ = x + T e``, ``u = x + (T/2) e`` (Tustin of 1/s at
    100 Hz, so D = 0.005) limited to +-1.  An unsaturated step with a large error leaves the state past the limit
    (v = 0.975 -> x = 1.05); then the error turns negative.  Frozen in every saturated step (the old rule), the
    output stayed at +1 for as long as D e could not undo the 0.05 (e > -10): the force loop's latch at 500 Hz.
    Now the update that brings the output back is taken, and the output leaves the limit at once; an update
    that drives it further in is still refused (no windup)."""
    T = 0.01
    c = StateSpaceController([[1.0]], [[T]], [[1.0]], [[T / 2]], T, output_low=-1.0, output_high=1.0,
                             anti_windup="clamp")
    c.x = [0.9]
    assert c.step(15.0, 0.0) == pytest.approx(0.975)  # unsaturated: x -> 1.05
    assert c.x[0] == pytest.approx(1.05)
    outs = [c.step(-8.0, 0.0) for _ in range(20)]
    assert outs[0] == 1.0  # v = 1.05 - 0.04: still at the limit this step...
    assert outs[1] < 1.0 and outs[-1] < outs[1]  # ...then off it, going down (the old rule: 1.0 for ever)
    # windup still refused: saturated with the error pushing further up, the state does not move
    c.x = [1.5]
    c.step(5.0, 0.0)
    assert c.x == [1.5]


def test_bumpless_enable() -> None:
    ctrl = StateSpaceController.from_continuous(_final_controller().to_dict(), DT, output_low=-50, output_high=50)
    ctrl.enable(7.5)
    assert ctrl.step(1.0, 1.0) == pytest.approx(7.5, abs=1e-9)
    ctrl.disable()
    assert ctrl.step(100.0, 0.0) == pytest.approx(7.5, abs=1e-9)


def test_invalid_prewarp() -> None:
    with pytest.raises(ValueError):
        StateSpaceController.from_continuous(K_PAPER, DT, prewarp_rad_s=1e4)


@pytest.mark.parametrize("n", [0, 1, 2, 4, 7, 17])
def test_written_out_updates_give_the_bits_of_the_loops(n: int) -> None:
    """The state update and output written out per matrix (issue 19) are the loops' floats bit for bit (17
    states: past UNROLL_MAX_N, the loop itself), and a controller stepped with them follows one stepped with the
    loops exactly, in every anti-windup mode."""
    import random

    from backend.domain.control import statespace as ss

    rng = random.Random(n)
    a = [[rng.uniform(-0.5, 0.5) / max(n, 1) for _ in range(n)] for _ in range(n)]
    b = [rng.choice([rng.uniform(-2.0, 2.0), 0.0, -0.0]) for _ in range(n)]
    c = [rng.uniform(-2.0, 2.0) for _ in range(n)]
    upd, out = ss._update_fn(a, b), ss._output_fn(c, 0.7)
    for _ in range(200):
        x = [rng.choice([rng.uniform(-1e3, 1e3), 0.0, -0.0, 1e-300]) for _ in range(n)]
        w = rng.choice([rng.uniform(-5.0, 5.0), 0.0, -0.0])
        z = 0.7 * w
        for ci, xi in zip(c, x):
            z += ci * xi
        assert [v.hex() for v in upd(x, w)] == [v.hex() for v in ss._state_update(a, x, b, w)]
        assert out(x, w).hex() == z.hex()
    for mode in ("clamp", "none", "hanus"):
        d = [[0.9]]
        try:
            fast = StateSpaceController(a or [[]], [[v] for v in b] or [[]], [c] if n else [[]], d, 0.01,
                                        output_low=-3.0, output_high=3.0, anti_windup=mode)  # type: ignore[arg-type]
        except ValueError:
            continue  # hanus needs a stable A - B D^-1 C
        if fast.n != n:
            continue
        slow_x = list(fast.x)
        for k in range(300):
            r, y = rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0)
            e = r - y
            v = fast._d * e
            for ci, xi in zip(fast._c, slow_x):
                v += ci * xi
            u = min(max(v, -3.0), 3.0)
            if fast.anti_windup == "hanus":
                slow_x = ss._state_update(fast._ah, slow_x, fast._bh, u)
            elif fast.anti_windup == "clamp" and u != v:
                nx = ss._state_update(fast.A, slow_x, fast._b, e)
                nv = fast._d * e
                for ci, xi in zip(fast._c, nx):
                    nv += ci * xi
                if (nv < v) if u == 3.0 else (nv > v):  # back towards the limits: taken
                    slow_x = nx
            else:
                slow_x = ss._state_update(fast.A, slow_x, fast._b, e)
            assert fast.step(r, y).hex() == u.hex(), (mode, k)
            assert [q.hex() for q in fast.x] == [q.hex() for q in slow_x], (mode, k)
