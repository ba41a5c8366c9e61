"""The NDT station's cheaper per-tick path (issue 19) gives bit for bit what the code before it gave.

Issue 19 made the simulated NDT station about 2.5x cheaper per simulated second (bench/bench_ndt_station.py):
per-stride constants of the walker's kinematics computed once (``StrideRenderer``), the tracker's reading of a
chunk of frames with numpy (``_tracker_reading``), the load-cell noise drawn a block at a time, breakpoint-free
ticks integrated without the breakpoint loop, the therapist's schedule checked before it is run.  None of that
may change a recorded value for a seed (``python -m bench.session_hashes`` before and after).  The routines
replaced are kept below verbatim from the code before the change (only renamed to ``_prev_*`` and made
functions) as the reference oracle, and whole sessions of both are compared value by value with ``repr`` (exact
floats, the sign of a zero and NaN gaps included), not within a tolerance.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
import pytest

from backend.domain.devices.base import Sample
from sim_devices import presets
from sim_devices.ndt.station import (
    LOAD_CELL_FULL_SCALE_LB,
    LOAD_CELL_NOISE_SD_LB,
    LOAD_CELL_RESOLUTION_LB,
    MOCAP_RESOLUTION_MM,
    MOTOR_LIMIT_KHZ,
    SIDES,
    NdtStation,
    _FrameClock,
    _tracker_reading,
)
from sim_devices.ndt.therapist import VirtualTherapist
from sim_devices.ndt.walker import (
    _HEEL_MARKER,
    _TOE_MARKER,
    BY_LEG_ORDER,
    HemipareticWalker,
    WalkerParams,
    foot_pose_at,
)

# ---- the reference oracle: the code before the change (verbatim, renamed) ---------------------------------------

def _prev_frame(self: Any, t: float) -> list[float]:
    """The 16 markers' positions (treadmill frame, m) at one time ``t`` inside the current stride: x, y, z of
    each marker in :data:`HELEN_HAYES_MARKERS` order (48 numbers).

    Plain Python on one time (about 300 float operations): the station renders each motion-capture frame
    when the 250 Hz loop first needs it, instead of a whole stride's ~170 frames with numpy in one tick
    (1-3 ms a stride, most of it numpy's per-call overhead, in the tick that crossed the stride's end).
    """
    p = self.p
    k = self.current_index()
    pl = self.plans[k]
    px, py, pz, yaw = self.pelvis(t, pl)
    cy, sy = math.cos(yaw), math.sin(yaw)
    hw = p.pelvis_width_m / 2.0
    out = [
        px + cy * 0.07 - sy * hw, py + sy * 0.07 + cy * hw, pz + 0.03,  # LASI
        px + cy * 0.07 - sy * -hw, py + sy * 0.07 + cy * -hw, pz + 0.03,  # RASI
        px + cy * -0.10 - sy * 0.045, py + sy * -0.10 + cy * 0.045, pz + 0.06,  # LPSI
        px + cy * -0.10 - sy * -0.045, py + sy * -0.10 + cy * -0.045, pz + 0.06,  # RPSI
    ]
    out.extend([0.0] * 36)
    l1, l2 = p.thigh_m, p.shank_m
    half_width = p.step_width_m / 2.0
    hmx, hmz = _HEEL_MARKER
    tmx, tmz = _TOE_MARKER
    for side, sgn, hip_oy, col in (("left", 1.0, 0.085, 12), ("right", -1.0, -0.085, 15)):
        if side == self.paretic:
            step = self.p_steps[k]
        else:
            step = self.n_steps[k - 1] if t < pl.t_hs_n else self.n_steps[k]
        ax, az, phi, lat = foot_pose_at(step, t, self.v)
        hip_x = px + cy * 0.0 - sy * hip_oy  # hip joint centre
        hip_y = py + sy * 0.0 + cy * hip_oy
        hip_z = pz + -0.075
        fy = sgn * (half_width + lat)
        cp, sp = math.cos(phi), math.sin(phi)
        # two-link inverse kinematics in the leg's sagittal plane (knee flexes forward)
        dx, dz = ax - hip_x, az - hip_z
        d = math.sqrt(dx * dx + dz * dz)
        dc = min(d, l1 + l2 - 1e-6)
        cos_a = min(max((l1 * l1 + dc * dc - l2 * l2) / (2 * l1 * dc), -1.0), 1.0)
        ang = math.atan2(dz, dx) + math.acos(cos_a)  # thigh direction, rotated forward of the hip-ankle line
        kx, kz = hip_x + l1 * math.cos(ang), hip_z + l1 * math.sin(ang)
        ky = hip_y + (fy - hip_y) * 0.5
        # THI, KNE, TIB, ANK, TOE, HEE of this side: columns col + 6 * i (left and right alternate)
        out[col : col + 3] = [hip_x + 0.6 * (kx - hip_x) + 0.01, hip_y + 0.6 * (ky - hip_y) + sgn * 0.08,
                              hip_z + 0.6 * (kz - hip_z)]
        out[col + 6 : col + 9] = [kx, ky + sgn * 0.05, kz]
        out[col + 12 : col + 15] = [kx + 0.6 * (ax - kx) + 0.01, ky + 0.6 * (fy - ky) + sgn * 0.07,
                                    kz + 0.6 * (az - kz)]
        out[col + 18 : col + 21] = [ax, fy + sgn * 0.035, az]
        out[col + 24 : col + 27] = [ax + (cp * tmx - sp * tmz), fy + sgn * 0.005, az + (sp * tmx + cp * tmz)]
        out[col + 30 : col + 33] = [ax + (cp * hmx - sp * hmz), fy, az + (sp * hmx + cp * hmz)]
    return out


def _prev_disturbance_lb(self: Any, t: float) -> tuple[float, float]:
    """Rope tension change (left, right) from each ASIS moving toward (slackening) or away from its motor."""
    c = self.clock["mocap"]
    x = (t - c.t0) / c.period_s
    i = int(math.floor(x))
    if not (self._ensure_frame(i) and self._ensure_frame(i + 1)):
        return 0.0, 0.0
    a, b = self._asis_x[i], self._asis_x[i + 1]
    frac = x - i
    k = self.params.rope_stiffness_lb_per_mm
    # mm, fore-aft relative to the ASIS's mean, interpolated between the two frames
    return -k * (a[0] + (b[0] - a[0]) * frac), -k * (a[1] + (b[1] - a[1]) * frac)

def _prev_integrate(self: Any, t_next: float) -> None:
    h = t_next - self._t
    if h <= 0.0:
        return
    engaged = self.therapist.engaged
    if engaged:
        pull = self.therapist.pull_lb(t_next)
        a = 1.0 - math.exp(-h / self.params.hand_time_constant_s)
    disturbance = self._disturbance_lb(t_next)
    for k, side in enumerate(SIDES):
        d = disturbance[k]
        if engaged:
            self._hand[side] += (pull[k] - self._hand[side]) * a
            f = self._hand[side] + self.params.hand_disturbance_factor * d
            f = f if f > 0.0 else 0.0
        else:
            drive = self.drives[side]
            drive.advance(h)
            f = drive.force_lb(d)
        self._force_true[side] = f
        self.walker.observe_force(side, t_next, f)
    self._t = t_next

def _prev_load_cell_values(self: Any, ts: float) -> dict[str, float]:
    out: dict[str, float] = {}
    rng = self._rng_cell
    for side in SIDES:
        f = self._force_true[side] + self.tare_offset_lb[side] + self.drift_lb_per_s[side] * ts
        f += float(rng.normal(0.0, LOAD_CELL_NOISE_SD_LB))
        clipped = abs(f) > LOAD_CELL_FULL_SCALE_LB
        if clipped:
            self.clipped_samples[side] += 1
            f = math.copysign(LOAD_CELL_FULL_SCALE_LB, f)
        out[f"{side}_force_lb"] = round(f / LOAD_CELL_RESOLUTION_LB) * LOAD_CELL_RESOLUTION_LB
    for side in SIDES:
        out[f"{side}_overload"] = 1.0 if abs(out[f"{side}_force_lb"]) >= LOAD_CELL_FULL_SCALE_LB else 0.0
    return out


def _prev_render_frame(self: Any, i: int) -> None:
    """Frame ``i`` of the current stride: the walker's markers, the ASIS fore-aft for the rope disturbance,
    and the tracker's reading (lab frame, noise, resolution, gaps); plain Python, a few tens of us."""
    c = self.clock["mocap"]
    pos = self.walker.frame(c.t0 + i * c.period_s)  # treadmill frame, m
    # ASIS fore-aft (treadmill x, mm) for the rope disturbance, relative to a running mean
    self._asis_x[i] = (pos[0] * 1000.0 - 70.0, pos[3] * 1000.0 - 70.0)
    local = i - self._stride_frames[0]
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R_rows
    o0, o1, o2 = self._origin
    res = MOCAP_RESOLUTION_MM
    nan = math.nan
    xyz = iter(pos)
    noise = iter(self._noise[local].ravel().tolist())
    row: list[float] = []
    put = row.append
    for occluded, x, y, z, n0, n1, n2 in zip(self._occlusions[local].tolist(), xyz, xyz, xyz,
                                             noise, noise, noise):
        if occluded:
            put(nan)
            put(nan)
            put(nan)
            continue
        x, y, z = x * 1000.0, y * 1000.0, z * 1000.0
        # R_lab @ p + origin, then the noise and the tracker's resolution
        put(round((x * r00 + y * r01 + z * r02 + o0 + n0) / res) * res)
        put(round((x * r10 + y * r11 + z * r12 + o1 + n1) / res) * res)
        put(round((x * r20 + y * r21 + z * r22 + o2 + n2) / res) * res)
    self._rows[i] = row


def _prev_due(self: Any, t_s: float) -> list[tuple[int, float, bool]]:
    """``(index, timestamp, delivered)`` of every sample instant up to ``t_s`` not yet handled."""
    if self.t0 + self.next_i * self.period_s > t_s:
        return []  # most control ticks: no sample instant (a 250 Hz loop, 100 Hz mocap, 60 Hz load cells)
    out: list[tuple[int, float, bool]] = []
    while True:
        nominal = self.t0 + self.next_i * self.period_s
        if nominal > t_s:
            return out
        i = self.next_i
        self.next_i += 1
        deliver = self.fault != "silent"
        if deliver and not self._dropped_last and self.dropout_p > 0 and self.rng.random() < self.dropout_p:
            self._dropped_last = True
            self.dropped += 1
            deliver = False
        elif deliver:
            self._dropped_last = False
            self.emitted += 1
        jitter = float(self.rng.normal(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0
        out.append((i, min(nominal + jitter, t_s), deliver))


def _prev_read(self: Any, t_s: float, period_s: float) -> Sequence[Sample]:
    with self._lock:
        if not self._started:
            self.start(t_s - period_s)
        out: list[Sample] = []
        new_stride = False
        lc_clock = self.clock["load_cells"]
        lc = lc_clock.due(t_s)
        n_lc = len(lc)
        j = 0
        while True:
            # next breakpoint: a load-cell sample, a true heel strike, the stride's end, or t_s
            t_next = t_s
            kind = "end"
            if j < n_lc:
                t_lc = lc_clock.nominal(lc[j][0])
                if t_lc <= t_next:
                    t_next, kind = t_lc, "lc"
            if self._hs_queue and self._hs_queue[0][0] < t_next:
                t_next, kind = self._hs_queue[0][0], "hs"
            t1 = self.walker.stride().t1
            if t1 <= t_next:
                t_next, kind = t1, "stride"
            self._integrate(t_next)
            if kind == "lc":
                i, ts, deliver = lc[j]
                j += 1
                values = self._load_cell_values(ts)
                if deliver:
                    out.append(self._emit("load_cells", ts, values))
            elif kind == "hs":
                t_hs, leg = self._hs_queue.pop(0)
                rope = "right" if leg == "left" else "left"
                self.walker.opposite_heel_strike(rope, t_hs)
            elif kind == "stride":
                self._ensure_frame(self._stride_frames[1] - 1)  # the ending stride's last frames, if not yet
                self.walker.advance_stride()
                self._render_current()
                new_stride = True
            else:
                break
        for i, ts, deliver in self.clock["mocap"].due(t_s):
            row = self._rows.pop(i, None) if self._ensure_frame(i) else None
            if deliver and row is not None:
                out.append(self._emit("mocap", ts, dict(zip(self._mocap_channels, row))))
        if not new_stride:
            self._draw_ahead()
        if len(out) > 1:
            out.sort(key=lambda s: s.t_s)
        return out

def _prev_write(self: Any, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
    with self._lock:
        for name, value in commands.items():
            if name not in self.commands:
                raise ValueError(f"unknown actuator {name!r} for station ndt")
            v = float(value)
            if not math.isfinite(v):
                v = 0.0
            self.commands[name] = min(max(v, -MOTOR_LIMIT_KHZ), MOTOR_LIMIT_KHZ)  # the driver's own limit
        for side in SIDES:
            self.drives[side].u_khz = self.commands[f"{side}_motor_rate_khz"]


def _prev_force(self: Any, side: str, t_s: float) -> float:
    f = self.p.hold_lb
    best = 0.0
    for t_peak, amp, width in self._pulses[side]:
        d = t_s - t_peak
        if -0.5 * width < d < 0.5 * width:
            best = max(best, amp * 0.5 * (1.0 + math.cos(2.0 * math.pi * d / width)))
    return f + best

def _prev_pull_lb(self: Any, t_s: float) -> tuple[float, float]:
    """Intended hand forces ``(left_lb, right_lb)`` at ``t_s`` (0 when not engaged)."""
    if not self.engaged:
        return 0.0, 0.0
    self._schedule("left", t_s)
    self._schedule("right", t_s)
    return _prev_force(self, "left", t_s), _prev_force(self, "right", t_s)


def _prev_ensure_frame(self: Any, i: int) -> bool:
    """Render the current stride's frames up to ``i`` (in order) if not yet done; whether frame ``i`` exists
    (a frame of a stride not begun yet does not: the rope disturbance reads 0 there, as it always did; after a
    second ``start`` the previous run's frames with the same index are still found, as they always were)."""
    if i < self._next_frame or i >= self._stride_frames[1]:
        return i in self._asis_x
    while self._next_frame <= i:
        self._render_frame(self._next_frame)
        self._next_frame += 1
    return True


# ---- tests -------------------------------------------------------------------------------------------------------
def _prev_station(preset: str, seed: int, monkeypatch: pytest.MonkeyPatch) -> Any:
    """A station running the code before the change (the oracle's routines patched in)."""
    for name, f in (("read", _prev_read), ("write", _prev_write), ("_integrate", _prev_integrate),
                    ("_disturbance_lb", _prev_disturbance_lb), ("_load_cell_values", _prev_load_cell_values),
                    ("_render_frame", _prev_render_frame), ("_ensure_frame", _prev_ensure_frame)):
        monkeypatch.setattr(NdtStation, name, f)
    monkeypatch.setattr(_FrameClock, "due", _prev_due)
    monkeypatch.setattr(HemipareticWalker, "frame", _prev_frame)
    monkeypatch.setattr(VirtualTherapist, "pull_lb", _prev_pull_lb)
    st: Any = presets.get(preset).make_station(seed, {})
    st._R_rows = tuple(tuple(r) for r in st.R_lab.tolist())  # what the oracle's _render_frame reads
    st._origin = tuple(st.origin_mm.tolist())
    return st


def _session(st: Any, seconds: float, rate_hz: float, restart_at: float | None = None) -> list[str]:
    """Every sample of a session touching every path, as exact text: walking, the therapist's pulls (6-14 s, the
    protocol asking for them per load-cell sample as aba_gait does), the motors (from 14 s, past the driver's
    limit and with a NaN command now and then), a restart, and the truth at the end."""
    out: list[str] = []
    st.start(0.0)
    for k in range(1, int(seconds * rate_hz) + 1):
        t = k / rate_hz
        if k == int(6 * rate_hz):
            st.therapist.engage(t)
        if k == int(14 * rate_hz):
            st.therapist.release()
        if restart_at is not None and k == int(restart_at * rate_hz):
            st.start(t)
        if t > 14.0:
            u = 2.0 + 11.0 * math.sin(2 * math.pi * 0.7 * t)
            st.write(t, 1 / rate_hz, {"left_motor_rate_khz": u if k % 97 else math.nan,
                                      "right_motor_rate_khz": -0.5 * u})
        for s in st.read(t, 1 / rate_hz):
            out.append(f"{s.stream} {s.t_s!r} {list(s.values.items())!r}")
            if s.stream == "load_cells" and st.therapist.engaged:
                out.append(repr(st.therapist.pull_lb(s.t_s)))
    out.append(repr(st.truth()))
    return out


def _assert_same(old: list[str], new: list[str]) -> None:
    assert len(new) == len(old) > 1000
    for i, (a, b) in enumerate(zip(old, new)):
        assert a == b, f"line {i}:\nold {a[:300]}\nnew {b[:300]}"


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "seed", "rate_hz", "restart_at"),
                         [("ndt_patient_1", 2, 250.0, None), ("ndt_patient_2", 5, 250.0, 9.003),
                          ("ndt_patient_1", 3, 7.0, None)])
def test_station_matches_the_code_before_the_change(preset: str, seed: int, rate_hz: float,
                                                     restart_at: float | None,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """22 s sessions, value by value: at the loop's 250 Hz, with a restart, and at 7 Hz (a read spanning several
    frames, load-cell samples and a stride's end)."""
    new = _session(presets.get(preset).make_station(seed, {}), 22.0, rate_hz, restart_at)
    with monkeypatch.context() as m:
        old = _session(_prev_station(preset, seed, m), 22.0, rate_hz, restart_at)
    _assert_same(old, new)


def _prev_tracker_reading(pos: list[float], R: np.ndarray, origin: np.ndarray, noise: list[float],
                          occluded: list[bool]) -> list[float]:
    """The per-value tracker reading of the code before the change (from its ``_render_frame``)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    o0, o1, o2 = origin.tolist()
    res = MOCAP_RESOLUTION_MM
    xyz, nz = iter(pos), iter(noise)
    row: list[float] = []
    for occ, x, y, z, n0, n1, n2 in zip(occluded, xyz, xyz, xyz, nz, nz, nz):
        if occ:
            row += [math.nan] * 3
            continue
        x, y, z = x * 1000.0, y * 1000.0, z * 1000.0
        row += [round((x * r00 + y * r01 + z * r02 + o0 + n0) / res) * res,
                round((x * r10 + y * r11 + z * r12 + o1 + n1) / res) * res,
                round((x * r20 + y * r21 + z * r22 + o2 + n2) / res) * res]
    return row


def test_tracker_reading_is_the_per_value_python_bit_for_bit() -> None:
    """Random chunks with coordinates near 0 from both sides (``np.rint`` gives -0.0 there, ``round`` 0.0),
    exact halves of the resolution, and occlusions."""
    rng = np.random.default_rng(4)
    st = NdtStation(1)
    R, origin = st.R_lab, st.origin_mm
    r_cols = tuple(R[:, j : j + 1].copy() for j in range(3))
    zeros = 0
    for trial in range(30):
        n = int(rng.integers(1, 25))
        by_leg = rng.uniform(-1.5, 1.5, size=(n, 48))
        noise = rng.normal(0.0, 0.3, size=(n, 16, 3))
        if trial % 3 == 0:  # put the tracker's readings within a resolution of 0 (and on exact halves)
            noise = -(np.einsum("ij,nmj->nmi", R, by_leg[:, BY_LEG_ORDER].reshape(n, 16, 3) * 1000.0) + origin)
            noise += rng.choice([-0.4, -0.5, 0.0, 0.5, 0.4], size=noise.shape) * MOCAP_RESOLUTION_MM
        occluded = rng.random((n, 16)) < 0.1
        got = _tracker_reading(by_leg.tolist(), r_cols, origin.reshape(3, 1), noise, occluded)
        for f in range(n):
            pos = [by_leg[f, k] for k in BY_LEG_ORDER]
            want = _prev_tracker_reading(pos, R, origin, noise[f].ravel().tolist(), occluded[f].tolist())
            assert repr(got[f]) == repr(want)
            zeros += sum(1 for v in want if v == 0.0)
    assert zeros > 100  # the signed-zero case was exercised


@pytest.mark.parametrize("paretic", ["left", "right"])
def test_stride_renderer_is_the_per_frame_walker_bit_for_bit(paretic: str) -> None:
    """20 strides, at 100 Hz and at random times (outside the stride too), every coordinate exact."""
    w = HemipareticWalker(WalkerParams(paretic_side=paretic), np.random.default_rng(8), 0.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        pl = w.stride()
        times = [pl.t0 + 0.01 * j for j in range(int((pl.t1 - pl.t0) / 0.01))]
        times += rng.uniform(pl.t0 - 0.2, pl.t1 + 0.2, size=25).tolist()
        for t in times:
            assert repr(w.frame(t)) == repr(_prev_frame(w, t))
        w.advance_stride()


def test_load_cell_noise_drawn_in_blocks_is_the_one_by_one_draws() -> None:
    """What the block draw relies on: ``normal(0, sd, size=n)`` gives the numbers n scalar draws give."""
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    one_by_one = [float(a.normal(0.0, LOAD_CELL_NOISE_SD_LB)) for _ in range(700)]
    blocks = [v for _ in range(3) for v in b.normal(0.0, LOAD_CELL_NOISE_SD_LB, size=256).tolist()][:700]
    assert repr(one_by_one) == repr(blocks)


def test_jitter_from_standard_normal_is_normals_bit_for_bit() -> None:
    """What the clocks' jitter relies on: ``0.0 + sd * standard_normal()`` is ``normal(0.0, sd)``."""
    a, b = np.random.default_rng(6), np.random.default_rng(6)
    for k in range(3000):
        if k % 4 == 0:
            assert a.random() == b.random()
        assert repr(float(a.normal(0.0, 0.0005))) == repr(0.0 + 0.0005 * b.standard_normal())
