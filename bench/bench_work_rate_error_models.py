"""Independent check of the work-rate estimates: a Monte Carlo over passive-model error models (issue 15).

The estimator (docs/work_rate.md eq. WR.7) was designed on one argument: an error that is the same in the passive
and the active phase is calibrated out, whatever its shape; an error that appears only later biases the estimate by
its own cycle-mean power along the drives' motion (eq. WR.9), which is zero for a conservative (configuration-only)
change.  This bench tests that argument on error models the simulator does not have and the estimator was not
fitted on.  One simulated S1 session (5 Hz; passive 240 s, then a scripted 40 % effort for 300 s) is recorded once;
each error model adds a force error to the four drive-force channels, then the passive model is calibrated and the
three estimates run on the active part, as in a session.

Error models (each drawn ``--draws`` times with random parameters):

* ``white``: Gaussian, sd 15 N, both phases;  ``ar1``: coloured (AR(1), 1 s), sd 15 N, both phases;
* ``locked``: gait-locked, a random Fourier series in the true gait phase (6 harmonics, 30 N rms per drive), both
  phases (what a passive model of another structure or fitting leaves);
* ``locked_change``: the same, in the active phase only;
* ``conservative_change``: a force that depends on the drive length only, ``a sin(2 pi x / 20 mm + psi)``, active
  phase only;
* ``viscous_change``: ``c dx/dt`` on each drive (c 10-30 N s/m), active phase only.

The prediction of eq. WR.9, ``-f * sum_j integral e_j(phi) dx_j/dphi dphi``, is computed independently of the
estimator: from the simulator's reference gait and drive geometry on a fine phase grid (not the learned loop, not the
estimator's moment arms), with the true gait frequency.

Run: ``.venv/bin/python bench/bench_work_rate_error_models.py [--draws 6] [--seed 1]``
"""

from __future__ import annotations

import argparse
import math
import statistics

import numpy as np

from backend.domain.analysis.lokomat_geometry import LOKOMAT_GEOMETRY, THREE_HALVES_PI
from backend.domain.analysis.passive_force_model import calibrate_passive_model, samples_to_arrays
from backend.domain.analysis.work_rate import FORCE_CHANNELS, LEGS
from sim_devices.lokomat.presets import make_lokomat_station
from sim_devices.lokomat.reference_gait import hip_angle, knee_angle

PASSIVE_END_S = 250.0
ACTIVE_FROM_S = 280.0
END_S = 550.0
HARMONICS = 6


def record_session(seed: int) -> dict:
    """One session: samples, the true gait phase per sample, the truth, the gait frequency."""
    st = make_lokomat_station("lokomat_s1", seed, sample_rate_hz=5.0,
                              scripted_effort=lambda t: 0.4 if t >= PASSIVE_END_S else 0.0)
    st.start(0.0)
    st.write(0.0, 0.2, {"gait_speed_m_s": 0.5})
    t, samples, phase, truth, freq = 0.0, [], [], [], []
    while t < END_S - 1e-9:
        t += 0.2
        new = st.read(t, 0.2)
        tr = st.truth()
        f = st._gait_frequency_hz()  # the simulator's own (a bench of the simulator may look inside)
        for s in new:
            samples.append(s)
            phase.append(tr["gait_phase"] - f * (t - s.t_s))
            truth.append(tr["active_work_rate_w"])
            freq.append(f)
    tt, v = samples_to_arrays(samples)
    return {"t": tt, "v": v, "phase": np.asarray(phase) % 1.0, "truth": np.asarray(truth), "f": np.asarray(freq)}


def _drive_lengths(phi: np.ndarray, leg: int) -> tuple[np.ndarray, np.ndarray]:
    q = (phi + 0.5 * leg) % 1.0
    th = np.array([hip_angle(float(x))[0] for x in q])
    tk = np.array([knee_angle(float(x))[0] for x in q])
    t1 = THREE_HALVES_PI + th
    g = LOKOMAT_GEOMETRY
    x1 = np.array([g.hip_actuator_length_m(float(a)) for a in t1])
    x2 = np.array([g.knee_actuator_length_m(float(a), float(a - k)) for a, k in zip(t1, tk)])
    return x1, x2


GRID = np.arange(4000) / 4000.0
_X = [_drive_lengths(GRID, leg) for leg in (0, 1)]
#: dx/dphi per drive in FORCE_CHANNELS order, by central differences on the grid (m per cycle)
DXDPHI = np.column_stack([(np.roll(x, -1) - np.roll(x, 1)) / (2.0 / GRID.size) for leg in _X for x in leg])
XGRID = np.column_stack([x for leg in _X for x in leg])


def _fourier(phi: np.ndarray, coef: np.ndarray) -> np.ndarray:
    k = np.arange(1, HARMONICS + 1)
    x = 2.0 * math.pi * np.outer(phi, k)
    return np.cos(x) @ coef[:, 0] + np.sin(x) @ coef[:, 1]


def draw_error(kind: str, rng: np.random.Generator, data: dict) -> tuple[np.ndarray, float]:
    """The force error (n, 4) and the predicted bias of the active estimate (W, eq. WR.9)."""
    n = data["t"].size
    phi = data["phase"]
    f = float(np.median(data["f"]))
    active = data["t"] >= PASSIVE_END_S
    if kind == "white":
        return 15.0 * rng.standard_normal((n, 4)), 0.0
    if kind == "ar1":
        a = math.exp(-0.2 / 1.0)
        e = np.zeros((n, 4))
        w = 15.0 * math.sqrt(1 - a * a) * rng.standard_normal((n, 4))
        for i in range(1, n):
            e[i] = a * e[i - 1] + w[i]
        return e, 0.0
    if kind in ("locked", "locked_change"):
        e = np.zeros((n, 4))
        pred = 0.0
        for j in range(4):
            coef = rng.standard_normal((HARMONICS, 2)) * (30.0 / math.sqrt(HARMONICS))
            e[:, j] = _fourier(phi, coef)
            pred -= f * float(np.mean(_fourier(GRID, coef) * DXDPHI[:, j]))
        if kind == "locked":
            return e, 0.0
        e[~active] = 0.0
        return e, pred
    if kind == "conservative_change":
        e = np.zeros((n, 4))
        pred = 0.0
        for j, ch in enumerate(FORCE_CHANNELS):
            leg = 0 if ch.startswith("left") else 1
            amp, psi = float(rng.uniform(10.0, 30.0)), float(rng.uniform(0, 2 * math.pi))
            th = data["v"][LEGS[leg].hip_angle]
            tk = data["v"][LEGS[leg].knee_angle]
            t1 = THREE_HALVES_PI + th
            g = LOKOMAT_GEOMETRY
            if "hip" in ch:
                x = np.array([g.hip_actuator_length_m(float(a)) for a in t1])
            else:
                x = np.array([g.knee_actuator_length_m(float(a), float(a - k)) for a, k in zip(t1, tk)])
            e[:, j] = amp * np.sin(2 * math.pi * x / 0.02 + psi)
            pred -= f * float(np.mean(amp * np.sin(2 * math.pi * XGRID[:, j] / 0.02 + psi) * DXDPHI[:, j]))
        e[~active] = 0.0
        return e, pred
    if kind == "viscous_change":
        c = float(rng.uniform(10.0, 30.0))
        e = np.zeros((n, 4))
        idx = np.clip(np.round(phi * GRID.size).astype(int) % GRID.size, 0, GRID.size - 1)
        for j in range(4):
            e[:, j] = c * DXDPHI[idx, j] * data["f"]
        e[~active] = 0.0
        return e, -c * f * f * float(np.mean((DXDPHI ** 2).sum(axis=1)))
    raise ValueError(kind)


def run_estimates(data: dict, err: np.ndarray) -> dict[str, float]:
    """Calibrate on the passive part with the error added, run the three estimates; mean minus truth (W)."""
    v = {c: a.copy() for c, a in data["v"].items()}
    for j, c in enumerate(FORCE_CHANNELS):
        v[c] = v[c] + err[:, j]
    t = data["t"]
    pas = (t > 10.0) & (t < PASSIVE_END_S)
    cal = calibrate_passive_model(t[pas], {c: a[pas] for c, a in v.items()})
    assert cal.active is not None
    est, trk = cal.estimator(), cal.active.tracker()
    rows = []
    for i in np.flatnonzero(t >= PASSIVE_END_S - 20.0):
        vals = {c: float(a[i]) for c, a in v.items()}
        r, a = est.update(float(t[i]), vals), trk.update(float(t[i]), vals)
        if r is not None and a is not None and t[i] >= ACTIVE_FROM_S:
            rows.append((r.estimate_w, r.corrected_w or 0.0, a.active_w, data["truth"][i]))
    x = np.asarray(rows)
    return {"thesis": float(x[:, 0].mean() - x[:, 3].mean()), "corrected": float(x[:, 1].mean() - x[:, 3].mean()),
            "active": float(x[:, 2].mean() - x[:, 3].mean()), "truth": float(x[:, 3].mean())}


def base_error(data: dict) -> dict[str, float]:
    """The three estimates' errors on the recorded session without added error."""
    return run_estimates(data, np.zeros((data["t"].size, 4)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    data = record_session(a.seed)
    base = base_error(data)
    print(f"S1 seed {a.seed}, 5 Hz, true active power {base['truth']:.2f} W; without added error: thesis "
          f"{base['thesis']:+.2f} W, corrected {base['corrected']:+.2f} W, active {base['active']:+.2f} W")
    print("bias change caused by the added error, W: median [min, max] over draws; 'active - predicted' is the "
          "active estimate's bias change minus eq. WR.9's prediction")
    print("| error model | thesis (4.32) | corrected | active (WR.7) | predicted (WR.9) | active - predicted |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(12345)
    for kind in ("white", "ar1", "locked", "locked_change", "conservative_change", "viscous_change"):
        rows = []
        for _ in range(a.draws):
            err, pred = draw_error(kind, rng, data)
            r = run_estimates(data, err)
            rows.append((r["thesis"] - base["thesis"], r["corrected"] - base["corrected"],
                         r["active"] - base["active"], pred))
        cols = list(zip(*rows))
        cells = [*cols, [x[2] - x[3] for x in rows]]
        print(f"| {kind} | " + " | ".join(
            f"{statistics.median(c):+.2f} [{min(c):+.2f}, {max(c):+.2f}]" for c in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
