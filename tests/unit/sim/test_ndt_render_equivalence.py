"""The NDT simulator's cheaper rendering gives the same output as the routine it replaced (issue 12).

The station no longer renders a stride's ~170 motion-capture frames with numpy in the tick that crosses the
stride's end (1-3 ms in the 250 Hz loop): it renders each frame in plain Python when the loop first needs it
(``HemipareticWalker.frame``, ``NdtStation._render_frame``) and draws the next stride's random parts a marker per
tick ahead (``_draw_ahead``), in the old order.  That must not change the model: for a given seed the station's
samples and the walker's ground truth stay what they were.  The routines replaced are kept below, copied verbatim
from the code before the change (only renamed; the one hook the new reads call is marked ADAPTED), as the
reference oracle; a few numbers computed by that code before the change are pinned as well, so a change made to
both copies shows too.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import sim_devices.ndt.walker as walker_mod
from sim_devices import presets
from sim_devices.ndt.station import (
    MOCAP_NOISE_RMS_MM,
    MOCAP_RESOLUTION_MM,
    NdtStation,
)
from sim_devices.ndt.walker import (
    _FOOT_CONTACT_LEN,
    _HEEL_BOTTOM,
    _HEEL_MARKER,
    _TAIL_HS_S,
    _TAIL_TO_S,
    _TOE_BOTTOM,
    _TOE_MARKER,
    HELEN_HAYES_MARKERS,
    FootStep,
    HemipareticWalker,
    StridePlan,
    WalkerParams,
    foot_pose,
    heel_marker_x,
)

# ---- the reference oracle: the code before the change ------------------------------------------------------------

def _old_mj(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0 -> 1."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _old_rot(px: float, pz: float, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(phi), np.sin(phi)
    return c * px - s * pz, s * px + c * pz


def _old_foot_pose(step: FootStep, t: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ankle x, ankle z, foot pitch (rad, + = toes up) and lateral offset (m) at times ``t`` within ``step``."""
    t = np.asarray(t, dtype=float)
    ax = np.empty_like(t)
    az = np.empty_like(t)
    phi = np.empty_like(t)
    lat = np.zeros_like(t)
    hbx, hbz = _HEEL_BOTTOM
    tbx, tbz = _TOE_BOTTOM
    stance = t < step.t_to
    ts = t[stance]
    cx = step.cx_land - v * (ts - step.t_hs)  # heel contact point on the belt
    ph = np.where(
        ts < step.t_ff,
        step.phi_hs * (1.0 - _old_mj((ts - step.t_hs) / max(step.t_ff - step.t_hs, 1e-6))),
        np.where(ts < step.t_ho, 0.0, -_old_mj((ts - step.t_ho) / max(step.t_to - step.t_ho, 1e-6)) * step.phi_to),
    )
    # before heel off the foot pivots about the heel contact point, after it about the forefoot contact point
    rx, rz = _old_rot(-hbx, -hbz, ph)  # ankle relative to the heel contact point
    fx, fz = _old_rot(-tbx, -tbz, ph)  # ankle relative to the forefoot contact point
    heel_phase = ts < step.t_ho
    ax[stance] = np.where(heel_phase, cx + rx, cx + _FOOT_CONTACT_LEN + fx)
    az[stance] = np.where(heel_phase, rz, fz)
    phi[stance] = ph
    sw = ~stance
    if sw.any():
        tw = t[sw]
        dur = max(step.t_hs_next - step.t_to, 1e-6)
        s = np.clip((tw - step.t_to) / dur, 0.0, 1.0)
        # start pose (toe off) and end pose (next heel strike)
        phi0 = -step.phi_to
        fx0, fz0 = _old_rot(-tbx, -tbz, np.array(phi0))
        x0 = step.cx_land - v * (step.t_to - step.t_hs) + _FOOT_CONTACT_LEN + float(fx0)
        z0 = float(fz0)
        rx1, rz1 = _old_rot(-hbx, -hbz, np.array(step.phi_hs_next))
        x1 = step.cx_land_next + float(rx1)
        z1 = float(rz1)
        # smoothstep transfer (bell-shaped velocity that rises and falls briskly at the ends, as a real swing
        # foot's does; a minimum-jerk profile would linger near its end points), plus two short tails: the
        # foot leaves the belt still moving back at belt speed
        # (decaying in ~25 ms), and lands moving back at ``retraction`` x belt speed (terminal-swing retraction:
        # the heel's most anterior point comes 20-40 ms before contact, as in real gait)
        u0 = (tw - step.t_to) / _TAIL_TO_S
        w1 = (step.t_hs_next - tw) / _TAIL_HS_S
        ax[sw] = (
            x0 + (x1 - x0) * s * s * (3.0 - 2.0 * s)
            - v * _TAIL_TO_S * u0 * np.exp(-u0)
            + step.retraction * v * _TAIL_HS_S * w1 * np.exp(-w1)
        )
        az[sw] = z0 + (z1 - z0) * _old_mj(s) + step.clearance * 16.0 * s * s * (1.0 - s) * (1.0 - s)
        phi[sw] = phi0 + (step.phi_hs_next - phi0) * _old_mj(s / 0.6)
        lat[sw] = step.circumduction * np.sin(np.pi * s) ** 2
    return ax, az, phi, lat


def _old_heel_marker_x(step: FootStep, t: float, v: float) -> float:
    ax, az, phi, _ = _old_foot_pose(step, np.array([t]), v)
    hx, _ = _old_rot(_HEEL_MARKER[0], _HEEL_MARKER[1], phi)
    return float(ax[0] + hx[0])


def _old_plan(self: HemipareticWalker, k: int, t0: float, x_land_p: float) -> StridePlan:
    p, rng = self.p, self.rng
    T = self.stride_s * (1.0 + p.stride_cv * float(np.clip(rng.normal(), -3, 3)))
    mean_sp, mean_sl = self.mean_asymmetry_pct()
    a_sp = float(np.clip(rng.normal(mean_sp, p.asym_sp_sd_pct), -70.0, 70.0)) / 100.0
    a_sl = float(np.clip(rng.normal(mean_sl, p.asym_sl_sd_pct), -80.0, 60.0)) / 100.0
    sp_n = p.swing_non_paretic_frac * T * (1.0 + 0.03 * float(rng.normal()))
    sp_p = sp_n / (1.0 - a_sp)
    min_ds = 0.12 * T
    if sp_n + sp_p > T - min_ds:  # infeasible: shrink both swings keeping their ratio
        scale = (T - min_ds) / (sp_n + sp_p)
        sp_n, sp_p = sp_n * scale, sp_p * scale
    ds = T - sp_n - sp_p
    d1 = ds * float(np.clip(0.5 + 0.05 * rng.normal(), 0.3, 0.7))
    L = self.v * T + 0.3 * (self._x_ref - x_land_p)
    sl_p = L / (2.0 - a_sl)
    sl_n = L - sl_p
    hs_pitch = math.radians(p.heel_strike_pitch_deg)
    hs_pitch_p = math.radians(p.paretic_heel_strike_pitch_deg)
    return StridePlan(
        index=k, t0=t0, t_to_n=t0 + d1, t_hs_n=t0 + d1 + sp_n, t_to_p=t0 + d1 + sp_n + (ds - d1),
        t1=t0 + T, sl_p=sl_p, sl_n=sl_n, target_asym_sp_pct=a_sp * 100, target_asym_sl_pct=a_sl * 100,
        phi_hs_p=hs_pitch_p * (1.0 + 0.15 * float(rng.normal())),
        phi_hs_n=hs_pitch * (1.0 + 0.1 * float(rng.normal())),
        retraction_p=p.retraction * float(rng.uniform(0.5, 1.5)),
        retraction_n=p.retraction * float(rng.uniform(0.5, 1.5)),
    )


def _old_drift_x(self: HemipareticWalker, t: np.ndarray) -> np.ndarray:
    return sum(a * np.sin(2 * np.pi * f * t + ph) for a, f, ph in self._drift)  # type: ignore[return-value]


def _old_pelvis(
    self: HemipareticWalker, t: np.ndarray, pl: StridePlan
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pelvis centre x, y, z and yaw (rad) over stride ``pl`` (treadmill frame)."""
    p = self.p
    s = (t - pl.t0) / (pl.t1 - pl.t0)
    s_hs_n = (pl.t_hs_n - pl.t0) / (pl.t1 - pl.t0)
    x = _old_drift_x(self, t) + p.pelvis_fore_aft_m * np.sin(4 * np.pi * s)
    sgn = 1.0 if self.paretic == "left" else -1.0
    y = sgn * 0.02 * np.cos(2 * np.pi * s)  # toward the stance (paretic) leg after its heel strike
    z = p.hip_height_m + 0.075 + 0.015 * np.cos(4 * np.pi * (s - 0.15))
    # the left ASIS is forward when the left leg is forward (left heel strike)
    s_left = 0.0 if self.paretic == "left" else s_hs_n
    yaw = -math.radians(p.pelvis_yaw_deg) * np.cos(2 * np.pi * (s - s_left))
    return x, y, z, yaw


def _old_render(self: HemipareticWalker, t: np.ndarray) -> dict[str, np.ndarray]:
    """Marker positions (treadmill frame, m) at times ``t`` inside the current stride: name -> ``(n, 3)``."""
    k = self.current_index()
    pl = self.plans[k]
    out: dict[str, np.ndarray] = {}
    px, py, pz, yaw = _old_pelvis(self, t, pl)
    cy, sy = np.cos(yaw), np.sin(yaw)

    def pelvis_point(ox: float, oy: float, oz: float) -> np.ndarray:
        return np.stack([px + cy * ox - sy * oy, py + sy * ox + cy * oy, pz + oz], axis=1)

    hw = self.p.pelvis_width_m / 2.0
    out["LASI"] = pelvis_point(0.07, hw, 0.03)
    out["RASI"] = pelvis_point(0.07, -hw, 0.03)
    out["LPSI"] = pelvis_point(-0.10, 0.045, 0.06)
    out["RPSI"] = pelvis_point(-0.10, -0.045, 0.06)
    hips = {"left": pelvis_point(0.0, 0.085, -0.075), "right": pelvis_point(0.0, -0.085, -0.075)}
    for side in ("left", "right"):
        is_p = side == self.paretic
        steps = self.p_steps if is_p else self.n_steps
        ax = np.empty_like(t)
        az = np.empty_like(t)
        phi = np.empty_like(t)
        lat = np.empty_like(t)
        if is_p:
            segs = [(steps[k], t >= -np.inf)]
        else:
            segs = [(steps[k - 1], t < pl.t_hs_n), (steps[k], t >= pl.t_hs_n)]
        for st, m in segs:
            if m.any():
                a, b, c, d = _old_foot_pose(st, t[m], self.v)
                ax[m], az[m], phi[m], lat[m] = a, b, c, d
        sgn = 1.0 if side == "left" else -1.0
        fy = sgn * (self.p.step_width_m / 2.0 + lat)
        L = side[0].upper()
        hx, hz = _old_rot(*_HEEL_MARKER, phi)
        tx, tz = _old_rot(*_TOE_MARKER, phi)
        out[f"{L}HEE"] = np.stack([ax + hx, fy, az + hz], axis=1)
        out[f"{L}TOE"] = np.stack([ax + tx, fy + sgn * 0.005, az + tz], axis=1)
        out[f"{L}ANK"] = np.stack([ax, fy + sgn * 0.035, az], axis=1)
        hip = hips[side]
        # two-link inverse kinematics in the leg's sagittal plane (knee flexes forward)
        dx, dz = ax - hip[:, 0], az - hip[:, 2]
        d = np.sqrt(dx * dx + dz * dz)
        l1, l2 = self.p.thigh_m, self.p.shank_m
        dc = np.minimum(d, l1 + l2 - 1e-6)
        cos_a = np.clip((l1 * l1 + dc * dc - l2 * l2) / (2 * l1 * dc), -1.0, 1.0)
        ang = np.arctan2(dz, dx) + np.arccos(cos_a)  # thigh direction, rotated forward of the hip-ankle line
        kx, kz = hip[:, 0] + l1 * np.cos(ang), hip[:, 2] + l1 * np.sin(ang)
        ky = hip[:, 1] + (fy - hip[:, 1]) * 0.5
        out[f"{L}KNE"] = np.stack([kx, ky + sgn * 0.05, kz], axis=1)
        out[f"{L}THI"] = np.stack(
            [hip[:, 0] + 0.6 * (kx - hip[:, 0]) + 0.01, hip[:, 1] + 0.6 * (ky - hip[:, 1]) + sgn * 0.08,
             hip[:, 2] + 0.6 * (kz - hip[:, 2])], axis=1)
        out[f"{L}TIB"] = np.stack(
            [kx + 0.6 * (ax - kx) + 0.01, ky + 0.6 * (fy - ky) + sgn * 0.07, kz + 0.6 * (az - kz)], axis=1)
    return out


def _old_render_current(self: NdtStation) -> None:
    """Render the current stride's mocap frames (noise, gaps, lab frame) and queue its true heel strikes."""
    pl = self.walker.stride()
    c = self.clock["mocap"]
    i0 = max(int(math.ceil((pl.t0 - c.t0) / c.period_s)), 0)
    i1 = int(math.ceil((pl.t1 - c.t0) / c.period_s))
    leg_p, leg_n = self.walker.paretic, self.walker.non_paretic
    for t_ev, leg in ((pl.t_hs_n, leg_n), (pl.t1, leg_p)):
        if t_ev > self._t:
            self._hs_queue.append((t_ev, leg))
    self._hs_queue.sort()
    if i1 <= i0:
        return
    idx = np.arange(i0, i1)
    t = c.t0 + idx * c.period_s
    markers = _old_render(self.walker, t)
    # ASIS fore-aft (treadmill x, mm) for the rope disturbance, relative to a running mean
    for n, i in enumerate(idx.tolist()):
        self._asis_x[i] = (float(markers["LASI"][n, 0] * 1000.0 - 70.0),
                           float(markers["RASI"][n, 0] * 1000.0 - 70.0))
    for old in [i for i in self._asis_x if i < i0 - 200]:
        del self._asis_x[old]
    rng = self._rng_mocap
    n = len(idx)
    block = np.empty((n, 3 * len(HELEN_HAYES_MARKERS)))
    sd = MOCAP_NOISE_RMS_MM / math.sqrt(3.0)
    for j, m in enumerate(HELEN_HAYES_MARKERS):
        lab = markers[m] * 1000.0 @ self.R_lab.T + self.origin_mm
        lab = lab + rng.normal(0.0, sd, size=lab.shape)
        lab = np.round(lab / MOCAP_RESOLUTION_MM) * MOCAP_RESOLUTION_MM
        lab[_old_occlusion_mask(self, m, n, rng)] = np.nan
        block[:, 3 * j : 3 * j + 3] = lab
    rows = block.tolist()
    for i, row in zip(idx.tolist(), rows):
        self._rows[i] = row

def _old_occlusion_mask(self: NdtStation, marker: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """Occlusions: a visible marker is lost with a small probability per frame for 2-12 frames (10 % of the
    time for 15-40 frames, longer than the analysis's gap filling); foot markers twice as often."""
    p = self.params
    mask = np.zeros(n, dtype=bool)
    left = self._occluded.get(marker, 0)
    prob = p.occlusion_p_per_frame * (2.0 if marker[1:] in ("HEE", "TOE", "ANK") else 1.0)
    i = 0
    while i < n:
        if left > 0:
            take = min(left, n - i)
            mask[i : i + take] = True
            left -= take
            i += take
            continue
        starts = np.flatnonzero(rng.random(n - i) < prob)
        if len(starts) == 0:
            break
        i += int(starts[0])
        long_gap = rng.random() < p.long_gap_fraction
        left = int(rng.integers(15, 41)) if long_gap else int(rng.integers(2, 13))
    self._occluded[marker] = left
    return mask


def _old_ensure_frame(self: NdtStation, i: int) -> bool:
    """ADAPTED (the station's reads now ask for a frame by this): with the old renderer a frame existed once its
    stride had been rendered."""
    return i in self._asis_x


# ---- tests -------------------------------------------------------------------------------------------------------
RATE_HZ = 250.0


Run = tuple[list[tuple[str, float, dict[str, float]]], dict[str, Any]]


def _run(preset: str, seed: int, seconds: float, rate_hz: float = RATE_HZ, restart_at: float | None = None) -> Run:
    """A session exercising every path: walking (A), the therapist's pulls (8-20 s), the rope motors (from 20 s);
    read at ``rate_hz``; ``restart_at``: the station is started again then (a new walker, the clocks restart)."""
    st = presets.get(preset).make_station(seed, {})
    st.start(0.0)
    out: list[tuple[str, float, dict[str, float]]] = []
    for k in range(1, int(seconds * rate_hz) + 1):
        t = k / rate_hz
        if k == int(8 * rate_hz):
            st.therapist.engage(t)
        if k == int(20 * rate_hz):
            st.therapist.release()
        if restart_at is not None and k == int(restart_at * rate_hz):
            st.start(t)
        if t > 20.0:
            u = 2.0 + 1.5 * math.sin(2 * math.pi * 0.7 * t)
            st.write(t, 1 / rate_hz, {"left_motor_rate_khz": u, "right_motor_rate_khz": 0.5 * u})
        out += [(s.stream, s.t_s, dict(s.values)) for s in st.read(t, 1 / rate_hz)]
    return out, st.truth()


def _run_old(preset: str, seed: int, seconds: float, monkeypatch: pytest.MonkeyPatch, **kw: Any) -> Run:
    with monkeypatch.context() as m:
        m.setattr(walker_mod, "heel_marker_x", _old_heel_marker_x)
        m.setattr(HemipareticWalker, "_plan", _old_plan)
        m.setattr(NdtStation, "_render_current", _old_render_current)
        m.setattr(NdtStation, "_occlusion_mask", _old_occlusion_mask)
        # the old renderer rendered a stride's frames at its start and drew nothing ahead
        m.setattr(NdtStation, "_ensure_frame", _old_ensure_frame)
        m.setattr(NdtStation, "_draw_ahead", lambda self: None)
        return _run(preset, seed, seconds, **kw)


def _assert_same_values(a: dict[str, float], b: dict[str, float]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if math.isnan(a[k]) or math.isnan(b[k]):
            assert math.isnan(a[k]) and math.isnan(b[k]), k  # the same occlusion gaps
        else:
            assert abs(a[k] - b[k]) <= 1e-12 * max(1.0, abs(a[k])), (k, a[k], b[k])


def _assert_same_runs(old_run: Run, new_run: Run) -> None:
    old, old_truth = old_run
    new, new_truth = new_run
    assert len(new) == len(old)
    for (s_o, t_o, v_o), (s_n, t_n, v_n) in zip(old, new):
        assert (s_n, t_n) == (s_o, t_o)
        _assert_same_values(v_o, v_n)
    assert len(new_truth["strides"]) == len(old_truth["strides"]) >= 5
    for a, b in zip(old_truth["strides"], new_truth["strides"]):
        _assert_same_values(a, b)
    assert new_truth["events"] == old_truth["events"] and new_truth["pull_scores"] == old_truth["pull_scores"]
    assert new_truth["learning"] == pytest.approx(old_truth["learning"], rel=1e-12, abs=0.0)


@pytest.mark.parametrize(("preset", "seed"), [("ndt_patient_1", 1), ("ndt_patient_2", 7)])
def test_station_samples_and_truth_match_the_old_renderer(preset: str, seed: int,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Every sample (mocap frames with their gaps, load cells) and every true stride of 30 s at 250 Hz."""
    new = _run(preset, seed, 30.0)
    assert sum(1 for s in new[0] if s[0] == "mocap") > 2900
    _assert_same_runs(_run_old(preset, seed, 30.0, monkeypatch), new)


@pytest.mark.parametrize("rate_hz", [1000.0, 7.0])
def test_other_read_rates_match_the_old_renderer(rate_hz: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """Faster and slower reads than the loop's (at 7 Hz a read spans several frames and a stride's end, and a
    stride may end before its random parts were drawn ahead)."""
    _assert_same_runs(_run_old("ndt_patient_1", 3, 24.0, monkeypatch, rate_hz=rate_hz),
                      _run("ndt_patient_1", 3, 24.0, rate_hz=rate_hz))


@pytest.mark.parametrize("restart_at", [0.5, 5.003])
def test_a_restart_matches_the_old_renderer(restart_at: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """``start`` again mid-session: the next stride's random parts drawn ahead are given back (the generator
    draws the new walker's first stride as the old renderer did)."""
    _assert_same_runs(_run_old("ndt_patient_2", 4, 24.0, monkeypatch, restart_at=restart_at),
                      _run("ndt_patient_2", 4, 24.0, restart_at=restart_at))


def _walkers(seed: int, paretic: str) -> tuple[HemipareticWalker, HemipareticWalker]:
    p = WalkerParams(paretic_side=paretic)  # type: ignore[arg-type]
    return (HemipareticWalker(p, np.random.default_rng(seed), 0.0),
            HemipareticWalker(p, np.random.default_rng(seed), 0.0))


@pytest.mark.parametrize("paretic", ["left", "right"])
def test_render_matches_the_old_render_stride_by_stride(paretic: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """25 strides: the marker positions at 100 Hz, at random times, and at times out of order."""
    old_w, new_w = _walkers(5, paretic)
    rng = np.random.default_rng(0)
    for _ in range(25):
        pl = new_w.stride()
        t_grid = np.arange(math.ceil(pl.t0 * 100.0), math.ceil(pl.t1 * 100.0)) / 100.0
        t_rand = rng.uniform(pl.t0, pl.t1, size=37)  # unsorted
        for t in (t_grid, np.sort(t_rand), t_rand, t_grid[:1]):
            ref = _old_render(old_w, t)
            got = new_w.render(t)
            assert list(got) == list(HELEN_HAYES_MARKERS)
            for m in HELEN_HAYES_MARKERS:
                np.testing.assert_allclose(got[m], ref[m], rtol=0.0, atol=1e-12)
            for ti, want in zip(t.tolist()[:5], np.stack([ref[m] for m in HELEN_HAYES_MARKERS], axis=1)):
                np.testing.assert_allclose(new_w.frame(ti), want.ravel(), rtol=0.0, atol=1e-12)
        with monkeypatch.context() as m:
            m.setattr(walker_mod, "heel_marker_x", _old_heel_marker_x)
            m.setattr(HemipareticWalker, "_plan", _old_plan)
            old_w.advance_stride()
        new_w.advance_stride()
        assert new_w.stride_log[-1] == old_w.stride_log[-1]


def test_foot_pose_and_heel_marker_x_match_the_old_ones() -> None:
    """Every foot step of 20 strides, at times across its stance and swing (sorted, unsorted, single)."""
    w, _ = _walkers(11, "left")
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        for st in (*w.p_steps.values(), *w.n_steps.values()):
            if not math.isfinite(st.t_hs_next):
                continue
            t = rng.uniform(st.t_hs - 0.05, st.t_hs_next + 0.05, size=64)
            for a, b in zip(_old_foot_pose(st, t, w.v), foot_pose(st, t, w.v)):
                np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-13)
            for ti in t[:16].tolist():
                assert abs(heel_marker_x(st, ti, w.v) - _old_heel_marker_x(st, ti, w.v)) <= 1e-13
            checked += 1
        w.advance_stride()
    assert checked > 40


def test_numbers_computed_by_the_code_before_the_change() -> None:
    """Pinned from the code before the change (not from the oracle above): a walker's markers after 12 strides,
    and a station's samples and truth, for two seeds and both paretic sides."""
    w = HemipareticWalker(WalkerParams(), np.random.default_rng(3), 0.0)
    for _ in range(12):
        w.advance_stride()
    pl = w.stride()
    assert (pl.t0, pl.t1) == (18.407501751008628, 20.149005275951218)
    m = w.render(np.array([pl.t0 + 0.1, 0.5 * (pl.t0 + pl.t1), pl.t1 - 0.05]))
    pinned = {
        "LHEE": [0.33208284078328343, 0.08, 0.029616493871493607, 0.04869418735280051, 0.08, 0.10401483772526326,
                 0.3545622826924815, 0.081592812928394, 0.029410500167858247],
        "RTOE": [0.29190478596691294, -0.085, 0.030431178103355383, 0.6203824117689234, -0.085,
                 0.05722341018660938, 0.3021410714244442, -0.085, 0.033989701926923015],
        "LKNE": [0.1904337164964171, 0.1417655484577913, 0.49595162975805995, 0.24257952027138982,
                 0.12239647213604253, 0.5352990397082085, 0.19084963171954608, 0.14303393819317667,
                 0.4901590306996464],
        "RTIB": [0.21748552181809105, -0.14722127589322742, 0.2903294667229726, 0.3799415329430681,
                 -0.15495858885441702, 0.24956259150695675, 0.20035156673401378, -0.14702483010415743,
                 0.2633866975578321],
        "LASI": [0.061307798358886494, 0.13388741849952193, 0.98094366091384, 0.03436522291023279,
                 0.10459063919326766, 0.970364745084376, 0.044789955574338375, 0.13458870641478207,
                 0.9656271244825644],
    }
    for name, values in pinned.items():
        np.testing.assert_allclose(m[name].ravel(), values, rtol=0.0, atol=1e-12)

    cases = {
        ("ndt_patient_1", 1): ((500, 5.016635085896475, {"LHEE_x_mm": -1267.71, "RTOE_y_mm": 151.815,
                                                         "LKNE_z_mm": 700.02, "RASI_x_mm": -1053.81}),
                               (700, 11.675321104554435, {"left_force_lb": 1.46, "right_force_lb": 10.37}),
                               969, 17, 43.917156770823155, 0.2625946286568406, 0.022058362290342564),
        ("ndt_patient_2", 7): ((2500, 25.06116697969041, {"LHEE_x_mm": 1288.35, "RTOE_y_mm": 202.29,
                                                          "LKNE_z_mm": 689.73, "RASI_x_mm": 1107.27}),
                               (1500, 25.04776497479884, {"left_force_lb": 14.61, "right_force_lb": 6.37}),
                               981, 20, 25.64347031087186, 0.3010771589912524, 0.02358918447572792),
    }
    for (preset, seed), (mc_pin, lc_pin, n_nan, n_strides, asym_sp_10, sl_p_10, learning) in cases.items():
        samples, truth = _run(preset, seed, 30.0)
        mocap = [s for s in samples if s[0] == "mocap"]
        cells = [s for s in samples if s[0] == "load_cells"]
        for stream, (i, t_s, values) in ((mocap, mc_pin), (cells, lc_pin)):
            assert stream[i][1] == t_s
            for k, v in values.items():
                assert stream[i][2][k] == pytest.approx(v, abs=1e-9)
        assert sum(1 for s in mocap for v in s[2].values() if math.isnan(v)) == n_nan
        assert len(truth["strides"]) == n_strides
        assert truth["strides"][10]["asym_sp_pct"] == pytest.approx(asym_sp_10, rel=1e-12)
        assert truth["strides"][10]["step_length_paretic_m"] == pytest.approx(sl_p_10, rel=1e-12)
        assert truth["learning"] == pytest.approx(learning, rel=1e-12)


def test_mocap_frames_are_python_floats_in_the_lab_frame() -> None:
    """The frames leave the station as plain floats on the 0.015 mm grid (rows are kept as arrays inside)."""
    st = presets.get("ndt_patient_1").make_station(2, {})
    st.start(0.0)
    frames = [s for k in range(1, 501) for s in st.read(k / RATE_HZ, 1 / RATE_HZ) if s.stream == "mocap"]
    assert len(frames) > 150
    for f in frames[:50]:
        for v in f.values.values():
            assert type(v) is float
            if not math.isnan(v):
                assert abs(v / MOCAP_RESOLUTION_MM - round(v / MOCAP_RESOLUTION_MM)) < 1e-6
