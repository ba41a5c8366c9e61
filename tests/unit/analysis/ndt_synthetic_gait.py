"""Synthetic gait trials with known event times, from the NDT virtual walker (the simulator's kinematic model).

Used by the gait-analysis tests as *known simulated truth*: the walker's planned heel strikes and toe offs are
the truth, the markers come from its leg model, noise and gaps are added here, and the lab frame is rotated so
that no axis is given away.
"""

from __future__ import annotations

import math

import numpy as np

from sim_devices.ndt.walker import HemipareticWalker, WalkerParams


def rotation(heading_deg: float, up: str = "y", tilt_deg: float = 0.8) -> np.ndarray:
    """Treadmill (x fwd, y left, z up) -> a lab frame with vertical ``up``, a heading and a small tilt."""
    h = math.radians(heading_deg)
    yaw = np.array([[math.cos(h), -math.sin(h), 0], [math.sin(h), math.cos(h), 0], [0, 0, 1.0]])
    a = math.radians(tilt_deg)
    tilt = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    perm = {"z": np.eye(3), "y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}[up]
    return perm @ tilt @ yaw


def walker_trial(
    seed: int = 0,
    duration_s: float = 40.0,
    rate_hz: float = 100.0,
    *,
    params: WalkerParams | None = None,
    noise_mm: float = 0.5,
    R: np.ndarray | None = None,
    overground: bool = False,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, list[float]], list[dict[str, float]], np.ndarray]:
    """``(t_s, markers_mm, true_events, true_strides, R)``; ``overground`` adds the belt's travel back in."""
    w = HemipareticWalker(params or WalkerParams(), np.random.default_rng(seed), 0.0)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    chunks: dict[str, list[np.ndarray]] = {}
    i = 0
    while i < len(t):
        pl = w.stride()
        while t[i] >= pl.t1:
            pl = w.advance_stride()
        j = int(np.searchsorted(t, pl.t1, side="left"))
        for k, v in w.render(t[i:j]).items():
            chunks.setdefault(k, []).append(v)
        i = j
    while w.stride().t1 < duration_s + 5.0:  # log the strides that ended inside the trial
        w.advance_stride()
    R = rotation(37.0) if R is None else R
    rng = np.random.default_rng(seed + 1000)
    markers = {}
    for k, v in chunks.items():
        xyz = np.concatenate(v)
        if overground:
            xyz = xyz + np.outer(w.v * t, [1.0, 0.0, 0.0])
        lab = (xyz * 1000.0) @ R.T + np.array([350.0, -120.0, 900.0])
        markers[k] = lab + rng.normal(0.0, noise_mm / math.sqrt(3.0), lab.shape)
    truth = w.truth()
    return t, markers, truth["events"], truth["strides"], R  # type: ignore[return-value]


def match(detected: list[float] | tuple[float, ...], true: list[float], lo: float, hi: float, tol: float = 0.15
          ) -> tuple[np.ndarray, int]:
    """Signed errors (s) of the detections matched to true events in ``[lo, hi]``, and how many were missed."""
    det = np.asarray(detected)
    errs, missed = [], 0
    for x in true:
        if not lo <= x <= hi:
            continue
        if len(det) == 0 or np.min(np.abs(det - x)) > tol:
            missed += 1
            continue
        errs.append(float(det[np.argmin(np.abs(det - x))] - x))
    return np.array(errs), missed
