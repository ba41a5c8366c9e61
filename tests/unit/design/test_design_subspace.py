"""N4SID (nfoursid) on data from a known system: the NDT nominal motor model G0."""

from __future__ import annotations

import control
import numpy as np
import pytest

from backend.domain.design.prbs import prbs
from backend.domain.design.subspace import DiscreteStateSpace, inverse_zoh, n4sid

G0 = control.tf([-21.39, 339.4], [1, 39.09, 64.89])
TS = 0.01  # 100 Hz, the VZ4000 / loop rate order of magnitude


def test_n4sid_recovers_g0_from_noisy_prbs_data() -> None:
    gd = control.c2d(G0, TS, "zoh")
    u = prbs(3000, low=-1.0, high=1.0, min_hold=2, max_hold=40, seed=2).values
    rng = np.random.default_rng(0)
    y_true = control.forced_response(gd, U=u).outputs
    y = y_true + 0.05 * rng.standard_normal(u.size)          # ~1 % of the output range
    res = n4sid(u, y, 2, num_block_rows=10, sample_time_s=TS)
    # order choice: the 2 leading singular values stand far above the rest
    assert res.singular_values[1] > 20 * res.singular_values[2]
    np.testing.assert_allclose(np.sort(res.model.eigenvalues().real), np.sort(control.poles(gd).real), atol=5e-3)
    # continuous model close to G0 in the frequency band of the identification test (0.1-3 Hz)
    w = 2 * np.pi * np.array([0.1, 0.5, 1.0, 3.0])
    g_id = np.polyval(res.continuous.num, 1j * w) / np.polyval(res.continuous.den, 1j * w)
    g_true = np.asarray(G0(1j * w)).ravel()
    np.testing.assert_allclose(np.abs(g_id), np.abs(g_true), rtol=0.03)
    assert res.continuous.den[1] == pytest.approx(39.09, rel=0.05)
    assert res.continuous.den[2] == pytest.approx(64.89, rel=0.05)


def test_inverse_zoh_undoes_c2d() -> None:
    gd = control.ss(control.c2d(control.ss(G0), TS, "zoh"))
    back = inverse_zoh(DiscreteStateSpace(gd.A, gd.B, gd.C, gd.D, TS))
    np.testing.assert_allclose(np.sort(control.poles(back).real), np.sort(control.poles(G0).real), rtol=1e-8)
    assert control.dcgain(back) == pytest.approx(control.dcgain(G0), rel=1e-8)


def test_invalid() -> None:
    with pytest.raises(ValueError):
        n4sid(np.ones(10), np.ones(11), 2)
    with pytest.raises(ValueError):
        n4sid(np.ones(500), np.ones(500), 12, num_block_rows=10)
    bad = DiscreteStateSpace(np.array([[-0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]]), 1.0)
    with pytest.raises(ValueError):
        inverse_zoh(bad)


def test_the_thin_svd_gives_the_library_s_own_model() -> None:
    """The thin-SVD observability step (subspace.py) against nfoursid's own full-SVD one, on the same data: the
    same model up to a change of state basis, so the same transfer function."""
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    gd = control.c2d(G0, TS, "zoh")
    u = prbs(1500, low=-1.0, high=1.0, min_hold=2, max_hold=40, seed=4).values
    y = control.forced_response(gd, U=u).outputs + 0.05 * np.random.default_rng(1).standard_normal(u.size)
    ours = n4sid(u - u.mean(), y - y.mean(), 2, num_block_rows=10, sample_time_s=TS, remove_mean=False).model
    lib = NFourSID(pd.DataFrame({"u": u - u.mean(), "y": y - y.mean()}), output_columns=["y"], input_columns=["u"],
                   num_block_rows=10)
    lib.subspace_identification()
    ss, _ = lib.system_identification(rank=2)
    theirs = control.ss(ss.a, ss.b, ss.c, ss.d, TS)
    w_rad_s = 2 * np.pi * np.linspace(0.05, 3.0, 12)
    np.testing.assert_allclose(ours.frequency_response(w_rad_s), np.asarray(theirs(np.exp(1j * w_rad_s * TS))).ravel(),
                               rtol=1e-8)
