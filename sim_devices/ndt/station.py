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
from sim_devices.ndt.walker import HELEN_HAYES_MARKERS, HemipareticWalker, StridePlan, WalkerParams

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
#: the rope drive's own ceiling of the force on the patient (the governor's limit if no protocol declares one)
ROPE_FORCE_CEILING_LB = 40.0
#: the largest steady-state rope force per kHz over the plant family (gain at +2.5 SD)
ROPE_GAIN_MAX_LB_PER_KHZ = G0_GAIN * math.exp(FAMILY_TRUNCATE_SD * FAMILY_SD)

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
    jitter_s: float = 0.0005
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
        self.fault: str | None = None
        self._dropped_last = False
        self.emitted = 0
        self.dropped = 0

    def start(self, t_s: float) -> None:
        self.t0 = t_s + float(self.rng.uniform(0.0, self.period_s))
        self.next_i = 0

    def nominal(self, i: int) -> float:
        return self.t0 + i * self.period_s

    def due(self, t_s: float) -> list[tuple[int, float, bool]]:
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
        self._R_rows = tuple(tuple(r) for r in self.R_lab.tolist())
        self._origin = tuple(self.origin_mm.tolist())
        self._occluded: dict[str, int] = {}  # marker -> frames of occlusion left
        self._hs_queue: list[tuple[float, str]] = []  # (t, leg) true heel strikes not yet processed
        self.clipped_samples = {s: 0 for s in SIDES}
        self.safe_calls = 0
        self.commands: dict[str, float] = {a.name: a.safe_value for a in ACTUATORS}
        #: what a protocol reaches as ``ctx.sim``: the truth at the end, the virtual therapist, the patient's rest
        self.sim = SimHooks(truth=self.truth, therapist=self.therapist, rest=self.rest)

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
            self._started = True
            self._render_current()

    def read(self, t_s: float, period_s: float) -> Sequence[Sample]:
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

    def write(self, t_s: float, period_s: float, commands: Mapping[str, float]) -> None:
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

    def _integrate(self, t_next: float) -> None:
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

    def _load_cell_values(self, ts: float) -> dict[str, float]:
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

        The frames are rendered one at a time when the loop first needs them (:meth:`_ensure_frame`), as the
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
            self._next_frame += 1
        return True

    def _render_frame(self, i: int) -> None:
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
