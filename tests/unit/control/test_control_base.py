"""Every runtime controller satisfies the Controller protocol and its shared conventions."""

from __future__ import annotations

import math

import pytest

from backend.domain.control.base import Controller, clamp
from backend.domain.control.fractional import FractionalIPDController, FractionalPIController
from backend.domain.control.pid import PIDController
from backend.domain.control.rst import RSTController
from backend.domain.control.statespace import StateSpaceController
from backend.domain.design.rst_design import design_rst


def _all() -> list[Controller]:
    return [
        PIDController(1.0, 0.5, 0.05, 0.01),
        # designed (not the rounded printed) polynomials: T(1) = S(1) and R(1) = 0 make the enable exact
        RSTController.from_design(design_rst([1.0, -0.7456], [213.4], 2, [1.0, -1.4526, 0.5276],
                                             [1.0, -0.5559, 0.0775], 0.2)),
        StateSpaceController.from_continuous({"num": [3.746, 171.8, 1131], "den": [1, 84.06, 5588]}, 0.01),
        FractionalPIController(37.46, 90.0, 0.68, 0.001, band_rad_s=(0.1, 1000.0)),
        FractionalIPDController(360.8, 3.608, 5 / 9, 0.001, method="gl", memory=64),
    ]


@pytest.mark.parametrize("ctrl", _all(), ids=lambda c: type(c).__name__)
def test_protocol_limits_reset_terms(ctrl: Controller) -> None:
    assert isinstance(ctrl, Controller)
    ctrl.set_output_limits(-0.5, 0.5)
    assert ctrl.output_limits == (-0.5, 0.5)
    outs = [ctrl.step(1.0, 0.0) for _ in range(50)]
    assert all(-0.5 <= u <= 0.5 for u in outs)
    t = ctrl.terms()
    assert "u" in t and all(isinstance(v, float) and math.isfinite(v) for v in t.values())
    ctrl.reset()
    again = [ctrl.step(1.0, 0.0) for _ in range(50)]
    assert again == outs
    with pytest.raises(ValueError):
        ctrl.set_output_limits(1.0, 1.0)


@pytest.mark.parametrize("ctrl", _all(), ids=lambda c: type(c).__name__)
def test_disable_holds_and_enable_is_bumpless(ctrl: Controller) -> None:
    for _ in range(10):
        ctrl.step(1.0, 0.2)
    ctrl.disable(0.25)
    assert not ctrl.enabled
    assert ctrl.step(5.0, -3.0) == 0.25
    ctrl.enable(0.25)
    assert ctrl.enabled
    assert ctrl.step(0.7, 0.7) == pytest.approx(0.25, abs=1e-9)


def test_clamp() -> None:
    assert clamp(2.0, -1.0, 1.0) == 1.0 and clamp(-2.0, -1.0, 1.0) == -1.0 and clamp(0.3, -1.0, 1.0) == 0.3
