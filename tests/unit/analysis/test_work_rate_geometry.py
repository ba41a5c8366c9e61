"""Lokomat geometry (thesis eqs. 4.11-4.18) against independent vector geometry and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.domain.analysis.lokomat_geometry import (
    LOKOMAT_GEOMETRY,
    segment_angles,
    segment_angles_array,
    segment_rates,
)
from sim_devices.lokomat.leg_mechanics import DrivePoints

G = LOKOMAT_GEOMETRY
DRIVES = DrivePoints(G, thigh_length_m=0.44)
# the gait's joint ranges (thesis 4.3.5: 0.68 rad hip, 1.07 rad knee) and a margin
HIP = np.linspace(-0.35, 0.5, 9)
KNEE = np.linspace(0.0, 1.2, 9)


def grid() -> list[tuple[float, float]]:
    return [segment_angles(float(h), float(k)) for h in HIP for k in KNEE]


def test_moment_arms_equal_finite_differences_of_attachment_point_lengths() -> None:
    """Eqs. 4.11-4.14 vs central differences of drive lengths computed from attachment points."""
    h = 1e-6
    for t1, t2 in grid():
        a11, a21, a22 = G.moment_arms(t1, t2)
        x1p, x2p = DRIVES.lengths(t1 + h, t2)
        x1m, x2m = DRIVES.lengths(t1 - h, t2)
        assert a11 == pytest.approx((x1p - x1m) / (2 * h), abs=1e-8)
        assert a21 == pytest.approx((x2p - x2m) / (2 * h), abs=1e-8)
        x1p, x2p = DRIVES.lengths(t1, t2 + h)
        x1m, x2m = DRIVES.lengths(t1, t2 - h)
        assert (x1p - x1m) / (2 * h) == pytest.approx(0.0, abs=1e-8)  # eq. 4.12
        assert a22 == pytest.approx((x2p - x2m) / (2 * h), abs=1e-8)


def test_closed_form_lengths_and_vector_jacobian_agree() -> None:
    for t1, t2 in grid():
        x1, x2 = DRIVES.lengths(t1, t2)
        assert G.hip_actuator_length_m(t1) == pytest.approx(x1, abs=1e-12)
        assert G.knee_actuator_length_m(t1, t2) == pytest.approx(x2, abs=1e-12)
        assert DRIVES.jacobian(t1, t2) == pytest.approx(G.moment_arms(t1, t2), abs=1e-12)


def test_moment_arms_plausible_and_without_sign_change_over_gait() -> None:
    arms = np.array([G.moment_arms(t1, t2) for t1, t2 in grid()])
    assert 0.10 < arms[:, 0].min() and arms[:, 0].max() < 0.14  # hip drive
    assert 0.04 < arms[:, 1].min() and arms[:, 1].max() < 0.075  # knee drive
    assert np.allclose(arms[:, 2], -arms[:, 1])


def test_array_and_scalar_forms_agree() -> None:
    th, tk = np.meshgrid(HIP, KNEE)
    t1, t2 = segment_angles_array(th.ravel(), tk.ravel())
    arr = np.column_stack(G.moment_arms_array(t1, t2))
    sca = np.array([G.moment_arms(a, b) for a, b in zip(t1, t2)])
    assert np.allclose(arr, sca, atol=1e-15)


def test_angle_transformation_matches_the_drawn_segments() -> None:
    """Eqs. 4.15-4.16: theta_1 is the thigh's direction from the x axis, theta_2 the shank's."""
    t1, t2 = segment_angles(0.0, 0.0)
    assert t1 == pytest.approx(1.5 * math.pi)  # thigh hanging straight down
    assert t2 == pytest.approx(t1)
    # hip flexion swings the thigh forward (+x); knee flexion swings the shank backward relative to it
    t1, t2 = segment_angles(0.3, 0.5)
    assert math.cos(t1) > 0.0
    assert t1 - t2 == pytest.approx(0.5)
    assert segment_rates(1.0, 3.0) == (1.0, -2.0)  # eqs. 4.17-4.18


def test_machine_power_equals_force_times_drive_velocity() -> None:
    """Eq. 4.1 (F dx/dt) equals eqs. 4.5-4.6 (moment arm form) along a motion."""
    f1, f2 = 250.0, -180.0
    dt = 1e-6
    for th, tk, vh, vk in [(0.1, 0.3, 1.2, -2.0), (-0.2, 0.9, -0.8, 4.0), (0.35, 0.1, 0.2, 0.5)]:
        t1, t2 = segment_angles(th, tk)
        v1, v2 = segment_rates(vh, vk)
        a11, a21, a22 = G.moment_arms(t1, t2)
        p_upper = (f1 * a11 + f2 * a21) * v1
        p_lower = (f2 * a22) * v2
        x1a, x2a = DRIVES.lengths(t1, t2)
        x1b, x2b = DRIVES.lengths(t1 + v1 * dt, t2 + v2 * dt)
        assert p_upper + p_lower == pytest.approx(f1 * (x1b - x1a) / dt + f2 * (x2b - x2a) / dt, rel=1e-5)
