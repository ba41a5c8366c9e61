"""The simulated NDT rope trainer (NDT paper section II, Fig. 1, Table I): a Station for the runner.

Hardware modelled:

- two rope drives (left/right ASIS): stepper motor -> rope -> load cell, each a plant drawn from the family
  around G0 (:mod:`sim_devices.ndt.rope_drive`), commanded in kHz of step pulses (actuators
  ``left_motor_rate_khz``, ``right_motor_rate_khz``: +-10 kHz, at most 200 kHz/s change, safe value 0).  Each
  acts on the patient through its load cell (``patient_channels``): the runner's force governor keeps the rope
  force below the patient's limit, with the command's contribution capped at limit / 5.43 lb per kHz (the
  largest DC gain of the plant family, whose step responses do not overshoot it) and a device ceiling of 40 lb
  (``ROPE_FORCE_CEILING_LB``);
- two DPM-3 load cells (Table I): read at 60 Hz, resolution +-0.02 % of full scale (0.01 lb), white noise
  (0.02 lb SD, chosen: Table I gives no noise figure), a tare offset from the rope's preload, slow drift;
  50 lb full scale: the reading clips at +-50 lb and the channel ``<side>_overload`` reads 1 while it does.
  That channel's valid range is [0, 0], so the runner's safety supervisor trips an ``out_of_range`` fault
  on clipping (the alarm) and releases the ropes;
- a VZ 4000 motion-capture stream at 100 Hz with the 16 Helen Hayes markers (``<MARKER>_{x,y,z}_mm``), 0.5 mm
  RMS noise, 0.015 mm resolution, occlusion gaps (NaN) of 20-120 ms and occasionally longer, in the tracker's
  own frame (vertical +y, a random heading and origin per session, 1 degree tilt: the analysis must find its axes);
- the patient (:class:`sim_devices.ndt.walker.HemipareticWalker`) on the treadmill, whose pelvis motion
  disturbs the rope tension (rope stiffness x ASIS fore-aft motion), and the therapist
  (:class:`sim_devices.ndt.therapist.VirtualTherapist`) whose hands hold the ropes while engaged.

Extras for protocols and tests (not part of the Station Protocol):
``therapist`` (``engage(t_s)``, ``release()``, ``pull_lb(t_s)``), ``rest(duration_s)``, ``inject_fault(stream,
kind)`` / ``clear_fault(stream)``, ``truth()`` (ground truth: plants, true events, per-stride true asymmetry,
learning state, clipping counts), ``marker_names``.

Integration: ``read(t_s)`` advances everything to ``t_s`` in exact steps between breakpoints (load-cell samples,
true heel strikes, stride ends): plain Python per step.  Motion-capture frames are rendered one at a time when
first needed (the rope disturbance reads the ASIS of the frames around ``t``; a frame is rendered at the latest
when it is delivered), ~20 us each in plain Python, and the next stride's random parts (noise, occlusions) are
drawn a marker per ``read`` during the stride before, so no 250 Hz tick renders a whole stride (that took 1-3 ms
in the loop, issue 12).  A seed gives the same samples as the whole-stride renderer did.
"""

from __future__ import annotations

import math
import operator
import threading
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, Field

from backend.domain.devices.base import (
    AXES,
    ActuatorSpec,
    ChannelSpec,
    Sample,
    Side,
    StationInfo,
    StreamSpec,
    marker_side,
)
from backend.domain.devices.sim_hooks import SimHooks
from sim_devices.ndt.rope_drive import (
    FAMILY_SD,
    FAMILY_TRUNCATE_SD,
    G0_GAIN,
    RopeDrive,
    RopePlant,
    sample_plant,
)
from sim_devices.ndt.therapist import TherapistParams, VirtualTherapist
from sim_devices.ndt.walker import (
    BY_LEG_ORDER,
    HELEN_HAYES_MARKERS,
    HemipareticWalker,
    StridePlan,
    StrideRenderer,
    WalkerParams,
)

SIDES: tuple[Side, ...] = ("left", "right")
LOAD_CELL_FULL_SCALE_LB = 50.0
LOAD_CELL_RESOLUTION_LB = 0.0002 * LOAD_CELL_FULL_SCALE_LB  # +-0.02 % of full scale (Table I)
LOAD_CELL_NOISE_SD_LB = 0.02
LOAD_CELL_RATE_HZ = 60.0
MOCAP_RATE_HZ = 100.0
MOCAP_NOISE_RMS_MM = 0.5  # Table I: accuracy 0.5 mm RMS (3-D)
MOCAP_RESOLUTION_MM = 0.015
MOTOR_LIMIT_KHZ = 10.0
MOTOR_RATE_LIMIT_KHZ_S = 200.0
FAULT_KINDS = ("silent", "stuck", "out_of_range")
#: motion-capture frames rendered together (their lab-frame reading with numpy at once), see _render_frame:
#: more costs a rendering tick more (~10 us a frame), fewer costs more per frame (numpy's per-call overhead)
RENDER_CHUNK_FRAMES = 10
RENDER_FIRST_CHUNK_FRAMES = 4
_BY_LEG_ORDER = np.array(BY_LEG_ORDER)
_N_MARKERS = len(HELEN_HAYES_MARKERS)
_CELL_NOISE_BLOCK = 256  # load-cell noise values drawn at once (128 samples)
_sample_time = operator.attrgetter("t_s")
_exp, _isfinite, _floor = math.exp, math.isfinite, math.floor
#: the rope drive's own ceiling of the force on the patient (the governor's limit if no protocol declares one)
ROPE_FORCE_CEILING_LB = 40.0
#: the largest steady-state rope force per kHz over the plant family (gain at +2.5 SD)
ROPE_GAIN_MAX_LB_PER_KHZ = G0_GAIN * math.exp(FAMILY_TRUNCATE_SD * FAMILY_SD)

#: SD of both streams' time stamps about their sample instants (declared in their specs for the watchdog)
TIMESTAMP_JITTER_S = 0.0005

LOAD_CELLS = StreamSpec(
    "load_cells",
    LOAD_CELL_RATE_HZ,
    tuple(
        ChannelSpec(f"{side}_force_lb", "lb", -5.0, 55.0, noise_sd_max=0.05, offset_max=0.1, tareable=True,
                    side=side, role="force", part="rope")
        for side in SIDES
    )
    + tuple(ChannelSpec(f"{side}_overload", "flag", 0.0, 0.0, side=side, role="flag", part="rope")
            for side in SIDES),
    timestamp_jitter_s=TIMESTAMP_JITTER_S,
)
MOCAP = StreamSpec(
    "mocap",
    MOCAP_RATE_HZ,
    tuple(
        ChannelSpec(f"{m}_{ax}_mm", "mm", -5000.0, 5000.0, noise_sd_max=1.0, side=marker_side(m),
                    role="marker", part=m, axis=ax)
        for m in HELEN_HAYES_MARKERS
        for ax in AXES
    ),
    max_dropout_fraction=0.03,
    timestamp_jitter_s=TIMESTAMP_JITTER_S,
)
ACTUATORS = tuple(
    ActuatorSpec(f"{side}_motor_rate_khz", "kHz", -MOTOR_LIMIT_KHZ, MOTOR_LIMIT_KHZ, 0.0,
                 MOTOR_RATE_LIMIT_KHZ_S,
                 patient_channels=(f"load_cells.{side}_force_lb",), patient_limit=ROPE_FORCE_CEILING_LB,
                 gain_per_unit=ROPE_GAIN_MAX_LB_PER_KHZ, one_sided=True, side=side)
    for side in SIDES
)
NDT_INFO = StationInfo("ndt", "NDT rope trainer (2 rope drives, 2 load cells, motion capture)",
                       (LOAD_CELLS, MOCAP), ACTUATORS)


class NdtStationParams(BaseModel):
    """Everything a virtual NDT session is made of (presets fill it from Table II)."""

    walker: WalkerParams = Field(default_factory=WalkerParams)
    therapist: TherapistParams = Field(default_factory=TherapistParams)
    plant_family_sd: float = FAMILY_SD
    rope_stiffness_lb_per_mm: float = 0.02
    hand_disturbance_factor: float = 0.3  # a hand is compliant: less of the pelvis motion reaches the cell
    hand_time_constant_s: float = 0.06
    load_cell_dropout_p: float = 0.002
    mocap_dropout_p: float = 0.003
    jitter_s: float = TIMESTAMP_JITTER_S
    occlusion_p_per_frame: float = 0.0005
    long_gap_fraction: float = 0.1


class _FrameClock:
    """Nominal sample instants ``t0 + i * period`` (crystal drift), timestamp jitter, isolated dropouts, faults."""

    def __init__(self, rate_hz: float, rng: np.random.Generator, dropout_p: float, jitter_s: float) -> None:
        self.period_s = 1.0 / (rate_hz * (1.0 + float(rng.normal(0.0, 20e-6))))
        self.rng = rng
        self.dropout_p = dropout_p
        self.jitter_s = jitter_s
        self.t0 = 0.0
        self.next_i = 0
        #: the nominal instant of sample ``next_i`` (``t0 + next_i * period``): most ticks have none due
        self.next_t = 0.0
        self.fault: str | None = None
        self._dropped_last = False
        self.emitted = 0
        self.dropped = 0

    def start(self, t_s: float) -> None:
        self.t0 = t_s + float(self.rng.uniform(0.0, self.period_s))
        self.next_i = 0
        self.next_t = self.t0 + 0 * self.period_s

    def nominal(self, i: int) -> float:
        return self.t0 + i * self.period_s

    def due(self, t_s: float) -> list[tuple[int, float, float, bool]]:
        """``(index, nominal instant, timestamp, delivered)`` of every sample instant up to ``t_s`` not yet
        handled."""
        nominal = self.next_t
        if nominal > t_s:
            return []  # most control ticks: no sample instant (a 250 Hz loop, 100 Hz mocap, 60 Hz load cells)
        out: list[tuple[int, float, float, bool]] = []
        rng = self.rng
        t0, period = self.t0, self.period_s
        while nominal <= t_s:
            i = self.next_i
            self.next_i = i + 1
            deliver = self.fault != "silent"
            if deliver and not self._dropped_last and self.dropout_p > 0 and rng.random() < self.dropout_p:
                self._dropped_last = True
                self.dropped += 1
                deliver = False
            elif deliver:
                self._dropped_last = False
                self.emitted += 1
            # normal(0, sd) is 0 + sd * standard_normal() bit for bit, without normal's argument handling
            jitter = 0.0 + self.jitter_s * rng.standard_normal() if self.jitter_s > 0 else 0.0
            out.append((i, nominal, min(nominal + jitter, t_s), deliver))
            nominal = t0 + (i + 1) * period
        self.next_t = nominal
        return out


@dataclass
class _StrideDraws:
    """A stride's random motion-capture parts, drawn a marker at a time ahead of the stride; the generator's
    state and the occlusions carried over from before the first draw undo them if that stride does not come."""

    frames: tuple[int, int]  # the stride's frame indices [i0, i1)
    rng_state_before: Mapping[str, Any]
    occluded_before: dict[str, int]
    noise: np.ndarray  # (n, 16, 3), mm
    occluded: np.ndarray  # (n, 16), bool
    next_marker: int = 0


def _lab_frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Rotation treadmill->tracker and tracker origin (mm): tracker y up, random heading, ~1 degree tilt."""
    heading = float(rng.uniform(0, 2 * np.pi))
    tilt_x, tilt_z = (math.radians(float(v)) for v in rng.normal(0.0, 0.7, size=2))
    # treadmill (x fwd, y left, z up) -> tracker axes with +y up
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    ch, sh = math.cos(heading), math.sin(heading)
    yaw = np.array([[ch, 0.0, sh], [0.0, 1.0, 0.0], [-sh, 0.0, ch]])
    rx = np.array([[1, 0, 0], [0, math.cos(tilt_x), -math.sin(tilt_x)], [0, math.sin(tilt_x), math.cos(tilt_x)]])
    rz = np.array([[math.cos(tilt_z), -math.sin(tilt_z), 0], [math.sin(tilt_z), math.cos(tilt_z), 0], [0, 0, 1]])
    R = rz @ rx @ yaw @ base
    origin = rng.uniform(-1500.0, 1500.0, size=3)
    origin[1] = float(rng.uniform(-200.0, 200.0))
    return R, origin


def _tracker_reading(block: list[list[float]], r_cols: tuple[np.ndarray, ...], origin_col: np.ndarray,
                     noise: np.ndarray, occluded: np.ndarray) -> list[list[float]]:
    """The tracker's reading of a chunk of frames: ``round((R_lab @ (1000 p) + origin + noise) / resolution)
    * resolution`` per coordinate (mm), NaN where a marker is occluded.

    ``block``: the frames' marker positions (treadmill frame, m) as :meth:`StrideRenderer.frame_by_leg` gives
    them; ``r_cols``: ``R_lab``'s columns (3 x 1); ``origin_col``: the origin (3 x 1, mm); ``noise``:
    ``(n, 16, 3)`` mm; ``occluded``: ``(n, 16)``.  Rows of 48 floats in :data:`HELEN_HAYES_MARKERS` order.

    Numpy adds and multiplies element by element, rounding each result as Python does, and the products and
    sums are taken in the order the per-value Python took them (``x * r0 + y * r1 + z * r2 + o + n``);
    ``np.rint`` rounds half to even as ``round`` does, and ``+ 0.0`` turns its ``-0.0`` (a coordinate in
    ``(-resolution / 2, 0)``) into the ``0.0`` that ``round``'s integer 0 gives.  So the values are bit for bit
    those of the per-value code, for a fraction of its cost (a chunk of 20 frames: ~30 us against ~200 us)."""
    n = len(block)
    p = np.array(block)[:, _BY_LEG_ORDER]  # markers in HELEN_HAYES_MARKERS order
    p *= 1000.0
    pt = p.reshape(n * _N_MARKERS, 3).T  # x, y, z rows (a view): numpy's loops run along the markers
    c0, c1, c2 = r_cols
    lab = c0 * pt[0]
    lab += c1 * pt[1]
    lab += c2 * pt[2]
    lab += origin_col
    lab += noise.reshape(n * _N_MARKERS, 3).T
    lab /= MOCAP_RESOLUTION_MM
    np.rint(lab, out=lab)
    lab += 0.0
    lab *= MOCAP_RESOLUTION_MM
    out = lab.T.reshape(n, 3 * _N_MARKERS)  # (a copy: frames in rows again)
    if occluded.any():
        out.reshape(n, _N_MARKERS, 3)[occluded] = math.nan
    rows: list[list[float]] = out.tolist()
    return rows


class NdtStation:
    """Seeded simulated NDT trainer.  See the module docstring for what it models and what it offers."""

    info = NDT_INFO

    def __init__(self, seed: int, params: NdtStationParams | None = None) -> None:
        self.params = p = params or NdtStationParams()
        self.seed = seed
        root = np.random.default_rng(seed)
        # independent streams of randomness per part (adding a draw in one part leaves the others unchanged)
        r_plant, r_walk, r_ther, r_cell, r_mocap, r_frame, r_lc_clock, r_mc_clock = root.spawn(8)
        self.plants: dict[str, RopePlant] = {s: sample_plant(r_plant, p.plant_family_sd) for s in SIDES}
        self.drives = {s: RopeDrive(self.plants[s]) for s in SIDES}
        self._walker_rng = r_walk
        self.walker = HemipareticWalker(p.walker, r_walk, 0.0)
        self.therapist = VirtualTherapist(self.walker, r_ther, p.therapist)
        self._rng_cell = r_cell
        self._rng_mocap = r_mocap
        self.tare_offset_lb = {s: float(r_cell.uniform(-1.0, 1.0)) for s in SIDES}
        self.drift_lb_per_s = {s: float(r_cell.normal(0.0, 0.01 / 60.0)) for s in SIDES}
        self.R_lab, self.origin_mm = _lab_frame(r_frame)
        self.clock = {
            "load_cells": _FrameClock(LOAD_CELL_RATE_HZ, r_lc_clock, p.load_cell_dropout_p, p.jitter_s),
            "mocap": _FrameClock(MOCAP_RATE_HZ, r_mc_clock, p.mocap_dropout_p, p.jitter_s),
        }
        self.marker_names = HELEN_HAYES_MARKERS
        self._mocap_channels = [f"{m}_{ax}_mm" for m in HELEN_HAYES_MARKERS for ax in "xyz"]
        self._lock = threading.RLock()
        self._t = 0.0
        self._started = False
        self._hand = {s: 0.0 for s in SIDES}
        self._force_true = {s: 0.0 for s in SIDES}
        self._stuck: dict[str, dict[str, float]] = {}
        self._rows: dict[int, list[float]] = {}  # mocap frame index -> its 48 values, rendered, not yet emitted
        self._asis_x: dict[int, tuple[float, float]] = {}  # mocap frame index -> left, right ASIS fore-aft (mm)
        self._stride_frames = (0, 0)  # the current stride's frame indices [i0, i1)
        self._next_frame = 0  # the current stride's next frame to render
        self._noise = np.empty((0, len(HELEN_HAYES_MARKERS), 3))  # the current stride's noise (mm) ...
        self._occlusions = np.empty((0, len(HELEN_HAYES_MARKERS)), dtype=bool)  # ... and gaps, per frame
        self._draws_ahead: _StrideDraws | None = None  # the next stride's random parts, being drawn
        self._occluded: dict[str, int] = {}  # marker -> frames of occlusion left
        self._hs_queue: list[tuple[float, str]] = []  # (t, leg) true heel strikes not yet processed
        self.clipped_samples = {s: 0 for s in SIDES}
        self.safe_calls = 0
        self.commands: dict[str, float] = {a.name: a.safe_value for a in ACTUATORS}
        #: what a protocol reaches as ``ctx.sim``: the truth at the end, the virtual therapist, the patient's rest
        self.sim = SimHooks(truth=self.truth, therapist=self.therapist, rest=self.rest)
        # the hot path's look-ups, made once
        self._lc_clock, self._mc_clock = self.clock["load_cells"], self.clock["mocap"]
        self._drive_l, self._drive_r = self.drives["left"], self.drives["right"]
        self._rope_k = p.rope_stiffness_lb_per_mm
        self._mc_t0, self._mc_period = self._mc_clock.t0, self._mc_clock.period_s
        #: the frame pair the rope disturbance last interpolated between: index of the first, and the two ASIS
        #: fore-aft values and their differences (a0, b0 - a0, a1, b1 - a1)
        self._dist_i = -(2**62)
        self._dist_ab = (0.0, 0.0, 0.0, 0.0)
        self._R_cols = tuple(self.R_lab[:, j : j + 1].copy() for j in range(3))  # R_lab's columns (3 x 1)
        self._origin_col = self.origin_mm.reshape(3, 1).copy()
        self._stride_t1 = self.walker.stride().t1  # the current stride's end
        self._renderer: StrideRenderer | None = None  # the current stride's marker kinematics
        self._cell_noise: list[float] = []  # load-cell noise drawn ahead (lb), used from _cell_noise_next on
        self._cell_noise_next = 0

    # -- Station protocol --------------------------------------------------------------------------------
    def start(self, t_s: float) -> None:
        with self._lock:
            # a second start: the stride under way is rendered to its end first (its frames stay, as they did
            # when a stride was rendered whole at its start)
            self._ensure_frame(self._stride_frames[1] - 1)
            self._t = t_s
            self.walker = HemipareticWalker(self.params.walker, self._walker_rng, t_s)
            self.therapist.walker = self.walker
            for c in self.clock.values():
                c.start(t_s)
            self._mc_t0, self._mc_period = self._mc_clock.t0, self._mc_clock.period_s
            self._dist_i = -(2**62)  # no cached frame pair (a new run renders the same indices anew)
            self._started = True
            self._render_current()
            self._stride_t1 = self.walker.stride().t1

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
        with self._lock:
            if not self._started:
                self.start(t_s - period_s)
            out: list[Sample] = []
            hs = self._hs_queue
            if self._lc_clock.next_t > t_s and self._stride_t1 > t_s and (not hs or hs[0][0] >= t_s):
                self._integrate(t_s)  # most ticks: no load-cell sample, heel strike or stride end before t_s
                new_stride = False
            else:
                new_stride = self._advance_to(t_s, out)
            mc = self._mc_clock
            if mc.next_t <= t_s:
                for i, _nominal, ts, deliver in mc.due(t_s):
                    row = self._rows.pop(i, None) if self._ensure_frame(i) else None
                    if deliver and row is not None:
                        values = dict(zip(self._mocap_channels, row))
                        out.append(Sample("mocap", ts, values) if mc.fault is None else self._emit("mocap", ts, values))
            if not new_stride:
                draws = self._draws_ahead
                if draws is None or draws.next_marker < _N_MARKERS:
                    self._draw_ahead()
            if len(out) > 1:
                out.sort(key=_sample_time)
            return out

    def _advance_to(self, t_s: float, out: list[Sample]) -> bool:
        """Integrate to ``t_s`` in exact steps between the breakpoints before it (load-cell samples, true heel
        strikes, the stride's end), handling each; whether a stride began."""
        new_stride = False
        lc_clock = self._lc_clock
        lc = lc_clock.due(t_s)
        n_lc = len(lc)
        j = 0
        hs = self._hs_queue
        while True:
            # next breakpoint: a load-cell sample, a true heel strike, the stride's end, or t_s
            t_next = t_s
            kind = "end"
            if j < n_lc:
                t_lc = lc[j][1]
                if t_lc <= t_next:
                    t_next, kind = t_lc, "lc"
            if hs and hs[0][0] < t_next:
                t_next, kind = hs[0][0], "hs"
            t1 = self._stride_t1
            if t1 <= t_next:
                t_next, kind = t1, "stride"
            self._integrate(t_next)
            if kind == "lc":
                _i, _nominal, ts, deliver = lc[j]
                j += 1
                values = self._load_cell_values(ts)
                if deliver:
                    out.append(Sample("load_cells", ts, values) if lc_clock.fault is None
                               else self._emit("load_cells", ts, values))
            elif kind == "hs":
                t_hs, leg = hs.pop(0)
                rope = "right" if leg == "left" else "left"
                self.walker.opposite_heel_strike(rope, t_hs)
            elif kind == "stride":
                self._ensure_frame(self._stride_frames[1] - 1)  # the ending stride's last frames, if not yet
                self.walker.advance_stride()
                self._render_current()
                self._stride_t1 = self.walker.stride().t1
                new_stride = True
            else:
                return new_stride

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
        with self._lock:
            own = self.commands
            for name, value in commands.items():
                if name not in own:
                    raise ValueError(f"unknown actuator {name!r} for station ndt")
                v = float(value)
                # not finite: 0; then the driver's own limit (min(max(v, -limit), limit), without the calls)
                own[name] = (0.0 if not _isfinite(v) else -MOTOR_LIMIT_KHZ if -MOTOR_LIMIT_KHZ > v
                             else MOTOR_LIMIT_KHZ if MOTOR_LIMIT_KHZ < v else v)
            self._drive_l.u_khz = own["left_motor_rate_khz"]
            self._drive_r.u_khz = own["right_motor_rate_khz"]

    def safe(self) -> None:
        """Release the ropes now: motors stop, the drive's clutch opens (tension gone), the therapist lets go."""
        with self._lock:
            self.safe_calls += 1
            for side in SIDES:
                self.commands[f"{side}_motor_rate_khz"] = 0.0
                self.drives[side].u_khz = 0.0
                self.drives[side].reset()
                self._hand[side] = 0.0
            self.therapist.release()

    def stop(self) -> None:
        self.safe()

    # -- extras ---------------------------------------------------------------------------------------------
    def rest(self, duration_s: float) -> None:
        """The patient rested ``duration_s`` (e.g. the paper's 30 min between the two A-B-A); no time passes here."""
        with self._lock:
            self.walker.rest(duration_s)

    def inject_fault(self, stream: str, kind: str | None) -> None:
        if stream not in self.clock:
            raise KeyError(f"unknown stream {stream!r}; one of {sorted(self.clock)}")
        if kind is not None and kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; one of {FAULT_KINDS}")
        with self._lock:
            self.clock[stream].fault = kind
            self._stuck.pop(stream, None)

    def clear_fault(self, stream: str) -> None:
        self.inject_fault(stream, None)

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests and honest comparison (never a measured channel)."""
        with self._lock:
            w = self.walker.truth()
            return {
                "plants": {s: self.plants[s].tf() for s in SIDES},
                "paretic_side": self.walker.paretic,
                "events": w["events"],
                "strides": w["strides"],
                "mean_asym_pct": w["mean_asym_pct"],
                "guidance": w["guidance"],
                "learning": w["learning"],
                "pull_scores": w["pull_scores"],
                "rope_force_lb": dict(self._force_true),
                "clipped_samples": dict(self.clipped_samples),
                "tare_offset_lb": dict(self.tare_offset_lb),
                "load_cell_noise_sd_lb": LOAD_CELL_NOISE_SD_LB,
                "marker_noise_rms_mm": MOCAP_NOISE_RMS_MM,
                "lab_rotation": self.R_lab.tolist(),
                "lab_origin_mm": self.origin_mm.tolist(),
                "therapist": self.therapist.truth(),
                "emitted": {k: c.emitted for k, c in self.clock.items()},
                "dropped": {k: c.dropped for k, c in self.clock.items()},
            }

    # -- physics ---------------------------------------------------------------------------------------------
    def _disturbance_lb(self, t: float) -> tuple[float, float]:
        """Rope tension change (left, right) from each ASIS moving toward (slackening) or away from its motor."""
        c = self._mc_clock
        x = (t - c.t0) / c.period_s
        i = math.floor(x)
        if not (self._ensure_frame(i) and self._ensure_frame(i + 1)):
            return 0.0, 0.0
        a, b = self._asis_x[i], self._asis_x[i + 1]
        frac = x - i
        k = self.params.rope_stiffness_lb_per_mm
        # mm, fore-aft relative to the ASIS's mean, interpolated between the two frames
        return -k * (a[0] + (b[0] - a[0]) * frac), -k * (a[1] + (b[1] - a[1]) * frac)

    def _integrate(self, t_next: float) -> None:
        """Advance the ropes (motor drives, or the therapist's hands while engaged) to ``t_next``: the rope force
        on each side, with the patient's disturbance (:meth:`_disturbance_lb`), shown to the walker.

        The hottest path of the simulator (a step per tick and per breakpoint): the disturbance's common case
        (both frames around ``t_next`` rendered) and the two sides are written out here, the same operations
        in the same order as :meth:`_disturbance_lb` and :meth:`RopeDrive.step`."""
        h = t_next - self._t
        if h <= 0.0:
            return
        # the rope disturbance (see _disturbance_lb), without its calls and look-ups while t_next stays between
        # the same two rendered frames (2-3 steps a frame)
        x = (t_next - self._mc_t0) / self._mc_period
        i = _floor(x)
        if i != self._dist_i:
            a = b = None
            if i + 1 < self._next_frame:
                a = self._asis_x.get(i)
                b = self._asis_x.get(i + 1)
            if a is not None and b is not None:
                self._dist_i = i
                self._dist_ab = (a[0], b[0] - a[0], a[1], b[1] - a[1])
        if i == self._dist_i:
            a0, da0, a1, da1 = self._dist_ab
            frac = x - i
            k = self._rope_k
            dl, dr = -k * (a0 + da0 * frac), -k * (a1 + da1 * frac)
        else:
            dl, dr = self._disturbance_lb(t_next)
        th = self.therapist
        if th.engaged:
            pl, pr = th.pull_lb(t_next)
            a_h = 1.0 - _exp(-h / self.params.hand_time_constant_s)
            hand = self._hand
            hl = hand["left"]
            hl += (pl - hl) * a_h
            hand["left"] = hl
            hr = hand["right"]
            hr += (pr - hr) * a_h
            hand["right"] = hr
            hdf = self.params.hand_disturbance_factor
            fl = hl + hdf * dl
            fl = fl if fl > 0.0 else 0.0
            fr = hr + hdf * dr
            fr = fr if fr > 0.0 else 0.0
        else:
            fl = self._drive_l.step(h, dl)
            fr = self._drive_r.step(h, dr)
        ft = self._force_true
        ft["left"] = fl
        ft["right"] = fr
        self.walker.observe_forces(t_next, fl, fr)
        self._t = t_next

    def _load_cell_values(self, ts: float) -> dict[str, float]:
        """One load-cell sample of both sides: the true rope force, tare offset, drift, white noise (drawn a
        block at a time: the same numbers as one draw per value), clipping at full scale, resolution."""
        ft, tare, drift = self._force_true, self.tare_offset_lb, self.drift_lb_per_s
        noise = self._cell_noise
        j = self._cell_noise_next
        if j + 2 > len(noise):
            noise = self._cell_noise = noise[j:] + self._rng_cell.normal(0.0, LOAD_CELL_NOISE_SD_LB,
                                                                         size=_CELL_NOISE_BLOCK).tolist()
            j = 0
        self._cell_noise_next = j + 2
        fl = ft["left"] + tare["left"] + drift["left"] * ts
        fl += noise[j]
        if abs(fl) > LOAD_CELL_FULL_SCALE_LB:
            self.clipped_samples["left"] += 1
            fl = math.copysign(LOAD_CELL_FULL_SCALE_LB, fl)
        fl = round(fl / LOAD_CELL_RESOLUTION_LB) * LOAD_CELL_RESOLUTION_LB
        fr = ft["right"] + tare["right"] + drift["right"] * ts
        fr += noise[j + 1]
        if abs(fr) > LOAD_CELL_FULL_SCALE_LB:
            self.clipped_samples["right"] += 1
            fr = math.copysign(LOAD_CELL_FULL_SCALE_LB, fr)
        fr = round(fr / LOAD_CELL_RESOLUTION_LB) * LOAD_CELL_RESOLUTION_LB
        return {"left_force_lb": fl, "right_force_lb": fr,
                "left_overload": 1.0 if abs(fl) >= LOAD_CELL_FULL_SCALE_LB else 0.0,
                "right_overload": 1.0 if abs(fr) >= LOAD_CELL_FULL_SCALE_LB else 0.0}

    def _emit(self, stream: str, ts: float, values: dict[str, float]) -> Sample:
        fault = self.clock[stream].fault
        if fault == "stuck":
            values = dict(self._stuck.setdefault(stream, values))
        elif fault == "out_of_range":
            name = next(iter(values))
            values = {**values, name: 1e6}
        return Sample(stream, ts, values)

    def _render_current(self) -> None:
        """Start the current stride's mocap frames and queue its true heel strikes.

        The frames are rendered a few at a time when the loop first needs them (:meth:`_ensure_frame`), as the
        tracker delivers them; their random parts (each marker's noise, then its occlusions, over the stride)
        were drawn ahead, a marker per ``read`` during the previous stride (:meth:`_draw_ahead`), in the order
        the whole-stride renderer drew them, so a seed gives the same frames.
        """
        pl = self.walker.stride()
        i0, i1 = self._frame_range(pl)
        leg_p, leg_n = self.walker.paretic, self.walker.non_paretic
        for t_ev, leg in ((pl.t_hs_n, leg_n), (pl.t1, leg_p)):
            if t_ev > self._t:
                self._hs_queue.append((t_ev, leg))
        self._hs_queue.sort()
        self._stride_frames = (i0, i1)
        self._next_frame = i0
        self._renderer = self.walker.renderer()
        if i1 <= i0:
            return
        draws = self._draws_ahead
        self._draws_ahead = None
        if draws is None or draws.frames != (i0, i1):
            if draws is not None:  # drawn for a stride that did not come (a restart): as if never drawn
                self._rng_mocap.bit_generator.state = draws.rng_state_before
                self._occluded = draws.occluded_before
            draws = self._begin_draws(i0, i1)
        while draws.next_marker < len(HELEN_HAYES_MARKERS):
            self._draw_marker(draws)
        self._noise, self._occlusions = draws.noise, draws.occluded
        for old in [i for i in self._asis_x if i < i0 - 200]:
            del self._asis_x[old]

    def _frame_range(self, pl: StridePlan) -> tuple[int, int]:
        """The mocap frame indices ``[i0, i1)`` whose nominal instants fall in stride ``pl``."""
        c = self.clock["mocap"]
        return max(int(math.ceil((pl.t0 - c.t0) / c.period_s)), 0), int(math.ceil((pl.t1 - c.t0) / c.period_s))

    def _begin_draws(self, i0: int, i1: int) -> _StrideDraws:
        n = i1 - i0
        return _StrideDraws((i0, i1), self._rng_mocap.bit_generator.state, dict(self._occluded),
                            np.empty((n, len(HELEN_HAYES_MARKERS), 3)), np.empty((n, len(HELEN_HAYES_MARKERS)), bool))

    def _draw_marker(self, draws: _StrideDraws) -> None:
        """One marker's random parts over a stride: its noise (n x 3), then its occlusions."""
        j = draws.next_marker
        n = draws.noise.shape[0]
        draws.noise[:, j, :] = self._rng_mocap.normal(0.0, MOCAP_NOISE_RMS_MM / math.sqrt(3.0), size=(n, 3))
        draws.occluded[:, j] = self._occlusion_mask(HELEN_HAYES_MARKERS[j], n, self._rng_mocap)
        draws.next_marker = j + 1

    def _draw_ahead(self) -> None:
        """A marker's random parts for the next stride (~15 us), so no tick draws a whole stride's (~0.3 ms)."""
        draws = self._draws_ahead
        if draws is None:
            nxt = self.walker.plans.get(self.walker.current_index() + 1)
            if nxt is None:
                return
            i0, i1 = self._frame_range(nxt)
            if i1 <= i0:
                return
            draws = self._draws_ahead = self._begin_draws(i0, i1)
        if draws.next_marker < len(HELEN_HAYES_MARKERS):
            self._draw_marker(draws)

    def _ensure_frame(self, i: int) -> bool:
        """Render the current stride's frames up to ``i`` (in order) if not yet done; whether frame ``i`` exists
        (a frame of a stride not begun yet does not: the rope disturbance reads 0 there, as it always did; after a
        second ``start`` the previous run's frames with the same index are still found, as they always were)."""
        if i < self._next_frame or i >= self._stride_frames[1]:
            return i in self._asis_x
        while self._next_frame <= i:
            self._render_frame(self._next_frame)
        return True

    def _render_frame(self, i: int) -> None:
        """Frame ``i`` of the current stride and the next ones, up to :data:`RENDER_CHUNK_FRAMES` and the
        stride's end: the walker's markers (:class:`~sim_devices.ndt.walker.StrideRenderer`, plain Python per
        frame, ~4 us), the ASIS fore-aft for the rope disturbance, and the tracker's reading of the chunk at
        once with numpy (:func:`_tracker_reading`, the same values as frame by frame in Python).  Rendering a
        little ahead is safe: a frame depends only on the current stride's plan, fixed once it began.  A tick
        that renders a chunk does ~0.1 ms of it (bench/bench_tick_phase_changes.py); a tick at a stride's end
        first renders what is left of the ending stride."""
        i0, i1 = self._stride_frames
        # a stride's first chunk is short: its tick also ends the previous stride and plans the next one
        j1 = min(i + (RENDER_FIRST_CHUNK_FRAMES if i == i0 else RENDER_CHUNK_FRAMES), i1)
        c = self._mc_clock
        t0, period = c.t0, c.period_s
        frame = self._renderer.frame_by_leg  # type: ignore[union-attr]
        asis = self._asis_x
        block = []
        for f in range(i, j1):
            pos = frame(t0 + f * period)  # treadmill frame, m (LASI and RASI first)
            # ASIS fore-aft (treadmill x, mm) for the rope disturbance, relative to a running mean
            asis[f] = (pos[0] * 1000.0 - 70.0, pos[3] * 1000.0 - 70.0)
            block.append(pos)
        self._next_frame = j1
        rows = self._rows
        lab = _tracker_reading(block, self._R_cols, self._origin_col, self._noise[i - i0 : j1 - i0],
                               self._occlusions[i - i0 : j1 - i0])
        for f, row in zip(range(i, j1), lab):
            rows[f] = row

    def _occlusion_mask(self, marker: str, n: int, rng: np.random.Generator) -> np.ndarray:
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
            hits = rng.random(n - i) < prob
            first = int(hits.argmax())  # the first frame lost (argmax of booleans), if any is
            if not hits[first]:
                break
            i += first
            long_gap = rng.random() < p.long_gap_fraction
            left = int(rng.integers(15, 41)) if long_gap else int(rng.integers(2, 13))
        self._occluded[marker] = left
        return mask
