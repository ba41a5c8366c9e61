"""Heel strike and toe off from foot-marker speeds, as validated against force plates (the ``/gait/analyze`` detector).

Method: the speed-threshold rules of Bonci et al. (2022), *An algorithm for accurate marker-based gait event
detection in healthy and pathological populations during complex motor tasks*, Front. Bioeng. Biotechnol.
10:868928, doi:10.3389/fbioe.2022.868928 (their method M7; thresholds after Ghoussayni et al. 2004 and Bruening &
Ridge 2014, scaled by the walking speed so that they hold for slow pathological gait):

- **heel strike** (initial contact): the first foot marker to stop, i.e. the instant the heel's 3D speed falls
  below ``0.5 x walking speed`` (rearfoot contact) or a forefoot marker's (toe, MT1, MT2, MT5) falls below it
  (forefoot contact), whichever comes first;
- **toe off** (final contact): the instant the last forefoot marker's 3D speed rises above ``0.8 x walking
  speed`` (with the heel already moving: faster than ``0.5 x walking speed``).

Speeds are taken relative to the floor: overground the lab frame, on a treadmill the belt (the median velocity
of the heels while they are low, as :func:`backend.domain.analysis.gait_events.find_axes` finds the belt).  Which
of the two it is follows from what moves faster, the stance heels (a belt) or the pelvis: a short walkway pass
whose pelvis travels less than a treadmill's threshold is still overground.  The walking speed is the pelvis's
horizontal speed (overground; the median over the frames where it moves faster than half its 95th percentile,
so that standing at the start or end of a walkway pass does not count) or the belt's.

Why this and not Zeni's coordinate method (:mod:`backend.domain.analysis.gait_events`): on the six development
trials with force plates, Zeni's heel strike comes 24-65 ms early (a bias of the method: the heel's most anterior
point precedes contact); the speed rule needs no pelvis, no stride period and no second stride, so it gives the
events of a one-step walkway pass.  Zeni's extrema are still computed near each event as a corroboration (part of
the confidence).

**Bias model.**  A kinematic rule marks a marker's motion, not the force plate's 20 N threshold: the toe marker
(usually on the second metatarsal head) starts to move before the tip of the shoe leaves the ground.  A constant
offset per event kind (:data:`PLATE_BIAS_S`) is added to the detected times; it is the median error of the raw
rule against the plates of the development set, and its value is validated by leave-one-lab-out
(``python -m bench.bench_gait_forceplate``: the offset is re-fitted without the held-out lab, then applied to it).

**Confidence** per event (0-1, a heuristic, not a probability; documented in docs/gait_analysis.md): the product
of 0.5 if a marker used was missing (gap-filled) within 50 ms of the event, 0.7 if the event is within 0.1 s of
the trial's border, and 0.6 if no Zeni extremum corroborates it within the window where it is expected.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Literal, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis.gait_events import GaitAxes, GaitEvents, fill_gaps, find_axes, lowpass
from backend.domain.runner.loop_guard import off_loop

FloatArray = NDArray[np.float64]
Kind = Literal["hs", "to"]
SIDES = ("left", "right")
PREFIX = {"left": "L", "right": "R"}

#: Bonci et al. (2022) thresholds, as fractions of the walking speed
HS_SPEED_FRACTION = 0.5
TO_SPEED_FRACTION = 0.8
#: a swing is a real step only if the heel moves at least this fast (fraction of walking speed) and this long
MIN_SWING_PEAK_FRACTION = 1.2
MIN_SWING_S = 0.1
MIN_STANCE_S = 0.1
#: constant offsets (s) added to the raw rule's times: the median error against the force plates of the six
#: development trials (4 labs: +4.7 ms and +8.8 ms, rounded to the ms), see the module docstring and
#: ``python -m bench.bench_gait_forceplate`` (which re-fits them leave-one-lab-out)
PLATE_BIAS_S: dict[str, float] = {"hs": 0.005, "to": 0.009}
#: window around an event where a missing marker sample lowers its confidence
GAP_WINDOW_S = 0.05
BORDER_S = 0.1


@dataclass(frozen=True)
class EventDetail:
    """One detected event with how it was found."""

    kind: Kind
    side: str
    t_s: float
    confidence: float
    marker: str  # the marker whose speed crossed the threshold
    zeni_t_s: float | None  # Zeni et al.'s extremum near the event, when there is one
    gap_filled: bool  # a marker used was missing (and filled) within GAP_WINDOW_S

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class FootSpeedEvents:
    """Events in the contract's shape (:class:`GaitEvents`) plus per-event details and what the detector saw."""

    events: GaitEvents
    details: tuple[EventDetail, ...]
    walking_speed_mm_s: float
    forefoot_markers: dict[str, list[str]]
    warnings: list[str] = field(default_factory=list)
    #: the floor's velocity the speeds are relative to (the belt on a treadmill, zero overground), mm/s
    floor_velocity_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _speed(xyz: FloatArray, t: FloatArray, floor_velocity: FloatArray) -> FloatArray:
    v = np.gradient(xyz, t, axis=0) - floor_velocity
    return np.asarray(np.linalg.norm(v, axis=1), dtype=float)


def _cross_time(t: FloatArray, y: FloatArray, i: int, level: float) -> float:
    """Time between samples i-1 and i where ``y`` crosses ``level`` (linear interpolation)."""
    a, b = float(y[i - 1]), float(y[i])
    if not (math.isfinite(a) and math.isfinite(b)) or a == b:
        return float(t[i])
    frac = min(max((level - a) / (b - a), 0.0), 1.0)
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _walking_speed(pelvis: FloatArray, t: FloatArray, vertical: FloatArray, mode: str,
                   belt: FloatArray) -> float:
    if mode == "treadmill":
        return float(np.linalg.norm(belt))
    v = np.gradient(pelvis, t, axis=0)
    v = v - np.outer(v @ vertical, vertical)
    s = np.linalg.norm(v, axis=1)
    s = s[np.isfinite(s)]
    if len(s) < 5:
        return math.nan
    moving = s[s >= 0.5 * np.percentile(s, 95)]
    return float(np.median(moving))


def _belt_velocity(heels: Sequence[FloatArray], t: FloatArray, vertical: FloatArray) -> FloatArray:
    """Median horizontal velocity of the heels in their lowest 30 % of samples (the belt, on a treadmill)."""
    vels = []
    for heel in heels:
        v = np.gradient(heel, t, axis=0)
        up = heel @ vertical
        ok = np.isfinite(up) & np.isfinite(v).all(axis=1)
        if ok.sum() < 10:
            continue
        low = ok & (up <= np.percentile(up[ok], 30))
        vels.append(v[low] - np.outer(v[low] @ vertical, vertical))
    if not vels:
        return np.zeros(3)
    return np.asarray(np.median(np.concatenate(vels), axis=0), dtype=float)


def _near_extremum(t: FloatArray, y: FloatArray, lo: float, hi: float, kind: Literal["max", "min"]) -> float | None:
    """Time of an interior extremum of ``y`` in ``[lo, hi]`` (None when the extreme value is at the window's edge)."""
    idx = np.flatnonzero((t >= lo) & (t <= hi))
    if len(idx) < 3:
        return None
    seg = y[idx] if kind == "max" else -y[idx]
    if not np.isfinite(seg).all():
        return None
    k = int(np.argmax(seg))
    if k == 0 or k == len(seg) - 1:
        return None
    return float(t[idx[k]])


def _phases(t: FloatArray, heel_sp: FloatArray, fore_sp: Sequence[FloatArray], fore_names: Sequence[str],
            heel_name: str, v: float) -> list[tuple[Kind, float, str, int]]:
    """Swing/stance state machine over the frames; returns ``(kind, t, marker, frame)`` transitions."""
    hs_lvl, to_lvl = HS_SPEED_FRACTION * v, TO_SPEED_FRACTION * v
    n = len(t)
    fore = np.stack(fore_sp) if fore_sp else np.empty((0, n))
    # a frame counts when the heel and at least one forefoot marker are seen (a missing MT5 does not hide events)
    valid = np.isfinite(heel_sp) & (np.isfinite(fore).any(axis=0) if len(fore) else True)
    with np.errstate(invalid="ignore"):
        fore_min = np.nanmin(np.where(np.isfinite(fore), fore, np.inf), axis=0) if len(fore) else np.full(n, np.inf)
    fore = np.where(np.isfinite(fore), fore, np.inf)
    state: str | None = None
    out: list[tuple[Kind, float, str, int]] = []
    for i in range(n):
        if not valid[i]:
            state = None  # a gap: the state must be seen again before an event is reported
            continue
        h, fmin = heel_sp[i], fore_min[i]
        fast_all = h > to_lvl and (fmin > to_lvl if len(fore) else True)
        if state is None:
            if h < hs_lvl and fmin < hs_lvl:
                state = "stance"
            elif h > v and (fmin > v if len(fore) else True):
                state = "swing"
            continue
        if not valid[i - 1]:
            continue
        if state == "swing" and (h < hs_lvl or fmin < hs_lvl):
            # the first marker to stop: interpolate on the one that crossed (heel unless only a forefoot did)
            if h < hs_lvl and (fmin >= hs_lvl or heel_sp[i - 1] < fore_min[i - 1]):
                out.append(("hs", _cross_time(t, heel_sp, i, hs_lvl), heel_name, i))
            else:
                j = int(np.argmin(fore[:, i]))
                out.append(("hs", _cross_time(t, fore[j], i, hs_lvl), fore_names[j], i))
            state = "stance"
        elif state == "stance":
            if len(fore):
                if fmin > to_lvl and h > hs_lvl:
                    j = int(np.argmin(fore[:, i - 1]))  # the last forefoot marker to move
                    crossed_fore = fore_min[i - 1] <= to_lvl
                    tt = (_cross_time(t, fore[j], i, to_lvl) if crossed_fore
                          else _cross_time(t, heel_sp, i, hs_lvl))
                    out.append(("to", tt, fore_names[j] if crossed_fore else heel_name, i))
                    state = "swing"
            elif fast_all:
                out.append(("to", _cross_time(t, heel_sp, i, to_lvl), heel_name, i))
                state = "swing"
    return _plausible(out, t, heel_sp, v)


def _plausible(tr: list[tuple[Kind, float, str, int]], t: FloatArray, heel_sp: FloatArray,
               v: float) -> list[tuple[Kind, float, str, int]]:
    """Drop swings that are no step (heel never fast, or shorter than MIN_SWING_S) and too-short stances."""
    changed = True
    out = list(tr)
    while changed:
        changed = False
        for k in range(len(out) - 1):
            a, b = out[k], out[k + 1]
            if a[0] == "to" and b[0] == "hs":
                peak = float(np.nanmax(heel_sp[a[3]:b[3] + 1])) if b[3] > a[3] else 0.0
                if b[1] - a[1] < MIN_SWING_S or peak < MIN_SWING_PEAK_FRACTION * v:
                    del out[k:k + 2]
                    changed = True
                    break
            if a[0] == "hs" and b[0] == "to" and b[1] - a[1] < MIN_STANCE_S:
                del out[k:k + 2]
                changed = True
                break
    return out


@off_loop
def detect_foot_speed_events(
    t_s: Sequence[float] | FloatArray,
    markers: Mapping[str, FloatArray],
    *,
    max_gap_s: float = 0.1,
    cutoff_hz: float = 10.0,
    bias_s: Mapping[str, float] | None = None,
) -> FootSpeedEvents:
    """Bonci et al. (2022) speed-threshold events, corrected by :data:`PLATE_BIAS_S` (or ``bias_s``).

    ``markers``: standard names (``LHEE``/``RHEE`` required; ``LTOE``, ``LMT1/2/5`` and the right ones used
    when present; pelvis markers as :mod:`gait_events` names them) -> ``(n, 3)`` in mm, NaN for a gap.  Times
    are returned in the time base of ``t_s``.  Raises ``ValueError`` with a reason when nothing can be detected.
    """
    bias = dict(PLATE_BIAS_S if bias_s is None else bias_s)
    t = np.asarray(t_s, dtype=float)
    n = len(t)
    missing = [m for m in ("LHEE", "RHEE") if m not in markers]
    if missing:
        raise ValueError(f"missing heel marker(s): {', '.join(missing)}")
    if n < 10:
        raise ValueError("the trial has fewer than 10 frames")
    if not np.all(np.diff(t) > 0):
        raise ValueError("time stamps must increase strictly")
    rate_hz = 1.0 / float(np.median(np.diff(t)))
    max_gap = int(round(max_gap_s * rate_hz))
    raw_missing: dict[str, NDArray[np.bool_]] = {}
    clean: dict[str, FloatArray] = {}
    for name, xyz in markers.items():
        arr = np.asarray(xyz, dtype=float)
        if arr.shape != (n, 3):
            raise ValueError(f"marker {name} has shape {arr.shape}, expected ({n}, 3)")
        raw_missing[name] = ~np.isfinite(arr).all(axis=1)
        clean[name] = lowpass(fill_gaps(t, arr, max_gap), rate_hz, cutoff_hz)
    for m in ("LHEE", "RHEE"):
        if np.isfinite(clean[m]).all(axis=1).sum() < 10:
            raise ValueError(f"heel marker {m} is missing in almost every frame")
    vertical, direction, mode, pelvis, ref_name = find_axes(clean, rate_hz)
    # treadmill or overground from what moves: the belt under the stance heels, or the pelvis (find_axes decides by
    # the pelvis's travel, which a short walkway pass may not have)
    belt = _belt_velocity([clean["LHEE"], clean["RHEE"]], t, vertical)
    v_pelvis = _walking_speed(pelvis, t, vertical, "overground", belt)
    if float(np.linalg.norm(belt)) > v_pelvis:
        if mode != "treadmill":
            direction = np.tile(-belt / float(np.linalg.norm(belt)), (n, 1))
        mode = "treadmill"
    else:
        if mode != "overground":
            mv = np.nanmean(np.gradient(pelvis, t, axis=0), axis=0)
            mv = mv - (mv @ vertical) * vertical
            direction = np.tile(mv / float(np.linalg.norm(mv)), (n, 1))
        mode, belt = "overground", np.zeros(3)
    v = _walking_speed(pelvis, t, vertical, mode, belt)
    if not math.isfinite(v) or v < 100.0:
        raise ValueError("no walking found: the pelvis (or belt) moves slower than 0.1 m/s")
    warnings: list[str] = []

    def ap(x: FloatArray) -> FloatArray:
        return np.einsum("ij,ij->i", x, direction)

    found: dict[str, list[float]] = {}
    details: list[EventDetail] = []
    fore_used: dict[str, list[str]] = {}
    for side in SIDES:
        p = PREFIX[side]
        heel = f"{p}HEE"
        fore_names = [f"{p}{s}" for s in ("TOE", "MT2", "MT1", "MT5") if f"{p}{s}" in clean
                      and np.isfinite(clean[f"{p}{s}"]).all(axis=1).sum() >= 10]
        fore_used[side] = fore_names
        if not fore_names:
            warnings.append(f"no {side} toe/MT1/MT2/MT5 marker: {side} toe-off is taken from the heel (early)")
        heel_sp = _speed(clean[heel], t, belt)
        fore_sp = [_speed(clean[m], t, belt) for m in fore_names]
        heel_ap = ap(clean[heel] - pelvis)
        toe_ap = ap(clean[fore_names[0]] - pelvis) if fore_names else ap(clean[heel] - pelvis)
        found[f"{side}_hs"], found[f"{side}_to"] = [], []
        for kind, tt, marker, _ in _phases(t, heel_sp, fore_sp, fore_names, heel, v):
            te = tt + bias.get(kind, 0.0)
            if kind == "hs":
                zeni = _near_extremum(t, heel_ap, tt - 0.25, tt + 0.1, "max")
            else:
                zeni = _near_extremum(t, toe_ap, tt - 0.15, tt + 0.15, "min")
            used = [heel] + (fore_names if kind == "to" or marker != heel else [])
            near = (t >= tt - GAP_WINDOW_S) & (t <= tt + GAP_WINDOW_S)
            filled = bool(any(raw_missing[m][near].any() for m in used))
            conf = (0.5 if filled else 1.0) * (0.6 if zeni is None else 1.0)
            if tt - t[0] < BORDER_S or t[-1] - tt < BORDER_S:
                conf *= 0.7
            found[f"{side}_{kind}"].append(te)
            details.append(EventDetail(kind, side, te, round(conf, 2), marker, zeni, filled))

    inter_heel = ap(clean["LHEE"] - clean["RHEE"])

    def step(times: list[float], sign: float) -> tuple[float, ...]:
        return tuple(float(sign * x / 1000.0) for x in np.interp(times, t, inter_heel)) if times else ()

    strides = [b - a for s in SIDES for a, b in zip(found[f"{s}_hs"], found[f"{s}_hs"][1:])]
    stride = float(np.median(strides)) if strides else math.nan
    mean_dir = np.nanmean(direction, axis=0)
    mean_dir = mean_dir / float(np.linalg.norm(mean_dir))
    events = GaitEvents(
        left_hs=tuple(found["left_hs"]), right_hs=tuple(found["right_hs"]),
        left_to=tuple(found["left_to"]), right_to=tuple(found["right_to"]),
        left_step_length_m=step(found["left_hs"], 1.0), right_step_length_m=step(found["right_hs"], -1.0),
        axes=GaitAxes(vertical=tuple(float(x) for x in vertical),  # type: ignore[arg-type]
                      walking=tuple(float(x) for x in mean_dir),  # type: ignore[arg-type]
                      mode=mode, pelvis_reference=ref_name),
        stride_period_s=stride,
        toe_marker={s: (fore_used[s][0] if fore_used[s] else f"{PREFIX[s]}HEE") for s in SIDES},
    )
    details.sort(key=lambda d: d.t_s)
    return FootSpeedEvents(events, tuple(details), v, fore_used, warnings,
                           (float(belt[0]), float(belt[1]), float(belt[2])))
