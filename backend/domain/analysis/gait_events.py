"""Heel strike and toe off from marker trajectories: the coordinate-based method of Zeni et al. (2008).

Zeni JA, Richards JG, Higginson JS (2008). *Two simple methods for determining gait events during treadmill and
overground walking using kinematic data.* Gait & Posture 27(4):710-714, doi:10.1016/j.gaitpost.2007.07.007.

The method ("coordinate-based", Zeni's first method): project the heel and toe markers, *relative to the pelvis
(sacrum)*, on the direction of progression.  Heel strike (HS) is a local maximum of the heel's anterior position,
toe off (TO) a local minimum of the toe's.  It needs no force plate and works on a treadmill (markers oscillate
around the pelvis) and overground alike (the pelvis moves with the subject, so the relative signal oscillates
too).  The NDT paper (section V) needs HS and TO for the swing times of eq. 12 and HS for the step lengths of
eq. 13.

What this module adds around the published method, and why:

- **Gaps.**  Occluded markers (NaN) are filled by a cubic spline only for gaps up to ``max_gap_s`` (default
  0.1 s = 10 frames at 100 Hz; longer gaps stay gaps), as commercial software does ("fill gaps up to N frames").
  An extremum at the border of a gap is never reported: the true extremum may be inside the gap.
- **Filtering.**  4th-order zero-lag Butterworth low-pass at ``cutoff_hz`` on each contiguous run of samples
  (scipy ``sosfiltfilt``).  10 Hz, not the customary 6 Hz: with 0.5 mm marker noise the noise needs little
  filtering, while a 6 Hz filter moves the extremum of a long, asymmetric paretic swing by ~10 ms (measured on
  the simulated walker: paretic HS error -43 ms at 6 Hz vs -34 ms at 10 Hz; the real trial is unchanged).
- **Axes from the data**, never assumed: the vertical is the normal of the floor (or belt) plane fitted to the
  foot markers' stance samples, starting from the mean heel-to-pelvis direction (without pelvis markers: from the
  heels' sagittal plane and their velocities); the direction of progression is the pelvis's horizontal velocity
  when the pelvis travels (overground; followed sample by sample, so a curved path is fine) or, when it stays in
  place (treadmill), opposite to the belt's motion under the stance foot.
- **Peak picking.**  The stride period is estimated from the autocorrelation of the heel signal; extrema must
  be at least 0.6 stride apart and have a prominence of at least 20 % of the signal's range; the extremum time is
  refined by a parabola through the three samples around it (sub-frame timing at 100 Hz).

Without pelvis markers the centroid of the four foot markers stands in for the pelvis (it moves with the
subject over a stride); this is a documented deviation from Zeni et al. that makes HS the instant of largest
inter-heel distance, and it is only used when a trial has no pelvis marker at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.signal import butter, fftconvolve, find_peaks, sosfiltfilt

from backend.domain.runner.loop_guard import off_loop

FloatArray = NDArray[np.float64]

#: pelvis reference markers in order of preference (Helen Hayes names; hip joint centres as a last resort)
PELVIS_MARKER_SETS: tuple[tuple[str, ...], ...] = (
    ("SACR",),
    ("LPSI", "RPSI"),
    ("LASI", "RASI", "LPSI", "RPSI"),
    ("LASI", "RASI"),
    ("LHJC", "RHJC"),
    ("LGTR", "RGTR"),  # greater trochanters: thigh markers, but they move little relative to the pelvis
)
HEEL = {"left": "LHEE", "right": "RHEE"}
TOE = {"left": "LTOE", "right": "RTOE"}

#: a pelvis that moves less than this along its main horizontal axis (5th-95th percentile) is on a treadmill
TREADMILL_MAX_TRAVEL_MM = 600.0


@dataclass(frozen=True)
class GaitAxes:
    """Axes found from the data (unit vectors in the lab frame of the trial)."""

    vertical: tuple[float, float, float]
    #: mean direction of progression (overground: the per-sample direction is used for the events)
    walking: tuple[float, float, float]
    mode: Literal["treadmill", "overground"]
    pelvis_reference: str  # which markers served as the pelvis (e.g. "SACR", "LASI+RASI+LPSI+RPSI", "feet")


@dataclass(frozen=True)
class GaitEvents:
    """Detected events (times in s) and the step length at each heel strike (m).

    ``left_step_length_m[i]`` belongs to ``left_hs[i]``: the distance between the heels along the direction of
    progression when the left (fore) heel strikes (NDT paper section V, definition under eq. 13); NaN when a heel
    marker is missing at that instant.
    """

    left_hs: tuple[float, ...]
    right_hs: tuple[float, ...]
    left_to: tuple[float, ...]
    right_to: tuple[float, ...]
    left_step_length_m: tuple[float, ...]
    right_step_length_m: tuple[float, ...]
    axes: GaitAxes
    stride_period_s: float
    toe_marker: dict[str, str] = field(default_factory=dict)  # side -> marker used for TO (toe or heel fallback)

    def hs(self, side: str) -> tuple[float, ...]:
        return self.left_hs if side == "left" else self.right_hs

    def to(self, side: str) -> tuple[float, ...]:
        return self.left_to if side == "left" else self.right_to

    def step_length_m(self, side: str) -> tuple[float, ...]:
        return self.left_step_length_m if side == "left" else self.right_step_length_m

    def as_dict(self) -> dict[str, list[float]]:
        """The ``events`` object of the ``/gait/analyze`` contract."""
        return {
            "left_hs": list(self.left_hs),
            "right_hs": list(self.right_hs),
            "left_to": list(self.left_to),
            "right_to": list(self.right_to),
        }


# ---------------------------------------------------------------------------------------------------------
# gaps and filtering
# ---------------------------------------------------------------------------------------------------------
def _nan_runs(bad: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Runs ``[start, stop)`` of True values."""
    if not bad.any():
        return []
    d = np.diff(np.concatenate(([0], bad.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def fill_gaps(t_s: FloatArray, xyz: FloatArray, max_gap_samples: int) -> FloatArray:
    """Fill NaN gaps of at most ``max_gap_samples`` samples by a cubic spline through the valid samples.

    Gaps at the start or end of the trial and longer gaps stay NaN (an extrapolated or long-interpolated marker
    would invent events).  ``xyz`` is ``(n, 3)``; a sample is a gap when any coordinate is NaN.
    """
    out = np.array(xyz, dtype=float, copy=True)
    bad = ~np.isfinite(out).all(axis=1)
    out[bad] = np.nan
    good = ~bad
    if good.sum() < 4:
        return out
    runs = [(a, b) for a, b in _nan_runs(bad) if a > 0 and b < len(out) and b - a <= max_gap_samples]
    if not runs:
        return out
    spline = CubicSpline(t_s[good], out[good], axis=0)
    for a, b in runs:
        out[a:b] = spline(t_s[a:b])
    return out


def lowpass(xyz: FloatArray, rate_hz: float, cutoff_hz: float = 6.0) -> FloatArray:
    """4th-order zero-lag Butterworth low-pass on each contiguous run of valid samples (NaN runs kept)."""
    sos = butter(2, cutoff_hz, fs=rate_hz, output="sos")  # 2nd order, run forwards and backwards: 4th order
    out = np.array(xyz, dtype=float, copy=True)
    bad = ~np.isfinite(out).all(axis=1)
    padlen = 3 * (2 * len(sos) + 1)
    start = 0
    for a, b in _nan_runs(bad) + [(len(out), len(out))]:
        if a - start > padlen:
            out[start:a] = sosfiltfilt(sos, out[start:a], axis=0)
        start = b
    return out


# ---------------------------------------------------------------------------------------------------------
# axes
# ---------------------------------------------------------------------------------------------------------
def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError("degenerate direction")
    return v / n


def _pelvis(markers: Mapping[str, FloatArray]) -> tuple[FloatArray | None, str]:
    for names in PELVIS_MARKER_SETS:
        if all(n in markers for n in names):
            stack = np.stack([markers[n] for n in names])
            with np.errstate(invalid="ignore"):
                p = np.nanmean(stack, axis=0) if len(names) > 1 else stack[0]
            # a mean over a partially occluded set would jump: use it only where all are seen
            p = np.where(np.asarray(np.isfinite(stack).all(axis=(0, 2)))[:, None], p, np.nan)
            if np.isfinite(p).all(axis=1).mean() > 0.5:
                return p, "+".join(names)
    return None, "feet"


def _vertical_from_heels(heels: Sequence[FloatArray]) -> FloatArray:
    """Vertical without a pelvis, from the heels alone.

    A heel moves in a sagittal plane: its smallest principal axis (each heel about its own mean, so the step
    width does not count) is lateral.  The direction of progression is the heels' mean velocity when the subject
    travels (overground), or opposite to their median velocity on a treadmill (the heel spends most of the cycle
    on the belt, moving backwards at belt speed).  The vertical is the in-plane axis perpendicular to it, pointing
    to where the heel is during swing (the samples that move forward faster than the median)."""
    pos, vel = [], []
    for heel in heels:
        ok = np.isfinite(heel).all(axis=1)
        h = heel[ok]
        pos.append(h - h.mean(axis=0))
        v = np.gradient(heel, axis=0)
        vel.append(v[np.isfinite(v).all(axis=1)])
    p, v = np.concatenate(pos), np.concatenate(vel)
    _, _, vt = np.linalg.svd(p, full_matrices=False)
    lateral = vt[2]
    mean_v, median_v = v.mean(axis=0), np.median(v, axis=0)
    fwd = mean_v if np.linalg.norm(mean_v) > 0.5 * np.linalg.norm(median_v) else -median_v
    fwd = _unit(fwd - (fwd @ lateral) * lateral)
    up = np.cross(lateral, fwd)
    vv = np.concatenate([heel - np.nanmean(heel, axis=0) for heel in heels])
    vv_v = np.concatenate([np.gradient(heel, axis=0) for heel in heels])
    ok = np.isfinite(vv).all(axis=1) & np.isfinite(vv_v).all(axis=1)
    swing = ok & (((vv_v - median_v) @ fwd) > np.nanpercentile(((vv_v - median_v) @ fwd)[ok], 70))
    if float(np.mean(vv[swing] @ up)) < float(np.mean(vv[ok & ~swing] @ up)):
        up = -up
    return up


def _floor_normal(feet: Sequence[FloatArray], coarse: FloatArray, iterations: int = 3) -> FloatArray:
    """The vertical as the normal of the floor (or belt) plane: a plane fitted (SVD) to the foot markers' stance
    samples, i.e. each marker's lowest 30 % along the current estimate of the vertical; two refinements.

    The mean heel-to-pelvis direction alone is tilted forward by the mean fore-aft offset of the feet (about 6
    degrees on real overground data), which would leak heel lift into the anterior signal.
    """
    vertical = coarse
    for _ in range(iterations):
        pts = []
        for m in feet:
            ok = np.isfinite(m).all(axis=1)
            if ok.sum() < 10:
                continue
            h = m[ok] @ vertical
            pts.append(m[ok][h <= np.percentile(h, 30)])
        if not pts:
            return coarse
        p = np.concatenate(pts)
        p = p - p.mean(axis=0)
        _, sv, vt = np.linalg.svd(p, full_matrices=False)
        normal = vt[2]
        if sv[1] < 1e-6 * max(sv[0], 1e-12):  # points on a line: the plane is undetermined
            return coarse
        if float(normal @ coarse) < 0:
            normal = -normal
        if float(normal @ coarse) < np.cos(np.radians(30)):  # implausible: keep the coarse estimate
            return coarse
        vertical = normal
    return vertical


def _belt_direction(
    lh: FloatArray, rh: FloatArray, pelvis: FloatArray, vertical: FloatArray, rate_hz: float, horizontal: object
) -> FloatArray:
    """Direction of progression on a treadmill: opposite to the belt, i.e. to the horizontal velocity of the
    heels in the lab frame while they are on the belt (each heel's lowest 30 % of samples).  If the heels do
    not move while low (no belt: walking on the spot), the principal horizontal axis of the heels' motion
    relative to the pelvis, signed by the same rule."""
    hor = horizontal
    vels = []
    for heel in (lh, rh):
        v = np.gradient(heel, axis=0) * rate_hz
        up = heel @ vertical
        ok = np.isfinite(up) & np.isfinite(v).all(axis=1)
        if ok.sum() < 10:
            continue
        low = ok & (up <= np.percentile(up[ok], 30))
        vels.append(hor(v[low]))  # type: ignore[operator]
    if vels:
        vv = np.concatenate(vels)
        med = np.median(vv, axis=0)
        if float(np.linalg.norm(med)) > 50.0:  # mm/s: a belt is moving under the stance foot
            return -_unit(med)
    rel = np.concatenate([hor(lh - pelvis), hor(rh - pelvis)])  # type: ignore[operator]
    rel = rel[np.isfinite(rel).all(axis=1)]
    rel = rel - rel.mean(axis=0)
    _, _, vt = np.linalg.svd(rel, full_matrices=False)
    axis = vt[0]
    signs = []
    for heel in (lh, rh):
        rel_h = heel - pelvis
        up = rel_h @ vertical
        v = np.gradient(rel_h @ axis) * rate_hz
        ok = np.isfinite(up) & np.isfinite(v)
        if ok.sum() < 10:
            continue
        low = ok & (up <= np.percentile(up[ok], 30))
        signs.append(float(np.median(v[low])))
    return -axis if signs and np.mean(signs) > 0 else axis


@off_loop
def find_axes(
    markers: Mapping[str, FloatArray], rate_hz: float
) -> tuple[FloatArray, FloatArray, Literal["treadmill", "overground"], FloatArray, str]:
    """Vertical unit vector, per-sample progression direction ``(n, 3)``, mode, pelvis reference ``(n, 3)``.

    See the module docstring for the rules; every direction is estimated from the trial itself.
    """
    lh, rh = markers["LHEE"], markers["RHEE"]
    pelvis, ref_name = _pelvis(markers)
    feet = [markers[m] for m in ("LHEE", "RHEE", "LTOE", "RTOE") if m in markers]
    if pelvis is None:
        with np.errstate(invalid="ignore"):
            pelvis = np.nanmean(np.stack(feet), axis=0)
        pelvis = np.where(np.asarray(np.isfinite(np.stack(feet)).all(axis=(0, 2)))[:, None], pelvis, np.nan)
        coarse = _vertical_from_heels([lh, rh])
    else:
        with np.errstate(invalid="ignore"):
            d = pelvis - 0.5 * (lh + rh)
        coarse = _unit(np.nanmean(d[np.isfinite(d).all(axis=1)], axis=0))
    vertical = _floor_normal(feet, coarse)

    def horizontal(x: FloatArray) -> FloatArray:
        return x - np.outer(x @ vertical, vertical)

    ph = horizontal(pelvis)
    ok = np.isfinite(ph).all(axis=1)
    if ok.sum() < 10:
        raise ValueError("the pelvis (or foot) reference is missing in almost every frame")
    centred = ph[ok] - ph[ok].mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    main = vt[0]
    along = centred @ main
    travel = float(np.percentile(along, 95) - np.percentile(along, 5))
    n = len(pelvis)
    if travel > TREADMILL_MAX_TRAVEL_MM:
        mode: Literal["treadmill", "overground"] = "overground"
        # per-sample direction of travel: the pelvis's horizontal velocity, smoothed at 0.5 Hz (one stride)
        filled = ph.copy()
        idx = np.arange(n)
        for j in range(3):
            filled[:, j] = np.interp(idx, idx[ok], ph[ok, j])
        vel = np.gradient(lowpass(filled, rate_hz, cutoff_hz=min(0.5, 0.2 * rate_hz)), axis=0)
        speed = np.linalg.norm(vel, axis=1)
        slow = speed < 1e-9
        direction = vel / np.where(slow, 1.0, speed)[:, None]
        if slow.any():
            mean_dir = _unit(np.sum(vel, axis=0))
            direction[slow] = mean_dir
    else:
        mode = "treadmill"
        direction = np.tile(_belt_direction(lh, rh, pelvis, vertical, rate_hz, horizontal), (n, 1))
    return vertical, direction, mode, pelvis, ref_name


# ---------------------------------------------------------------------------------------------------------
# extrema
# ---------------------------------------------------------------------------------------------------------
def estimate_stride_period_s(signal: FloatArray, rate_hz: float, lo_s: float = 0.6, hi_s: float = 3.0) -> float:
    """Stride period from the autocorrelation of the longest gap-free stretch of the heel signal: the first
    peak in ``[lo_s, hi_s]`` at least 70 % as high as the highest there."""
    x = np.asarray(signal, dtype=float)
    ok = np.isfinite(x)
    runs = _nan_runs(ok)
    a, b = max(runs, key=lambda r: r[1] - r[0]) if runs else (0, 0)
    seg = x[a:b] - np.mean(x[a:b]) if b - a > 0 else np.zeros(0)
    lo, hi = int(lo_s * rate_hz), int(min(hi_s * rate_hz, len(seg) - 1))
    if hi <= lo + 2:
        raise ValueError("the trial is too short or too gappy to find a gait cycle")
    # FFT autocorrelation: O(n log n); the direct np.correlate is O(n^2) and took minutes on a 20 MB trial
    ac = fftconvolve(seg, seg[::-1], mode="full")[len(seg) - 1 :]
    ac = ac / ac[0]
    peaks, _ = find_peaks(ac[lo : hi + 1])
    if len(peaks) == 0:
        raise ValueError("no periodic heel motion found: is this a walking trial?")
    # the first peak that is nearly as high as the highest (multiples of the stride correlate as well)
    heights = ac[lo + peaks]
    first = int(np.flatnonzero(heights >= 0.7 * heights.max())[0])
    k = lo + int(peaks[first])
    return k / rate_hz


def _refine(t_s: FloatArray, y: FloatArray, i: int) -> float:
    """Time of the extremum near sample ``i`` from the parabola through samples i-1, i, i+1."""
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    den = y0 - 2.0 * y1 + y2
    frac = 0.0 if den == 0 else 0.5 * (y0 - y2) / den
    frac = min(max(frac, -0.5), 0.5)
    return float(t_s[i] + frac * (t_s[i + 1] - t_s[i - 1]) / 2.0)


def find_maxima(t_s: FloatArray, y: FloatArray, min_distance_s: float, rate_hz: float) -> list[float]:
    """Times of the prominent local maxima of ``y``, never at the border of a gap or of the trial."""
    finite = np.isfinite(y)
    if finite.sum() < 5:
        return []
    rng = float(np.percentile(y[finite], 95) - np.percentile(y[finite], 5))
    if rng <= 0:
        return []
    yy = np.where(finite, y, -np.inf)
    peaks, _ = find_peaks(
        np.where(finite, y, np.nanmin(y) - rng),
        distance=max(1, int(min_distance_s * rate_hz)),
        prominence=0.2 * rng,
    )
    out = []
    for i in peaks:
        if i < 1 or i > len(y) - 2 or not (np.isfinite(yy[i - 1]) and np.isfinite(yy[i + 1])):
            continue
        # an extremum next to a gap may be an artefact of the gap: require two valid samples either side
        if i < 2 or i > len(y) - 3 or not (finite[i - 2] and finite[i + 2]):
            continue
        out.append(_refine(t_s, y, int(i)))
    return out


# ---------------------------------------------------------------------------------------------------------
# the detector
# ---------------------------------------------------------------------------------------------------------
@off_loop
def detect_gait_events(
    t_s: Sequence[float] | FloatArray,
    markers: Mapping[str, FloatArray],
    *,
    max_gap_s: float = 0.1,
    cutoff_hz: float = 10.0,
) -> GaitEvents:
    """Zeni et al. (2008) coordinate-based HS/TO detection.  ``markers``: name -> ``(n, 3)`` positions in mm.

    Required: ``LHEE`` and ``RHEE``.  ``LTOE``/``RTOE`` give toe off (without them the heel's posterior extreme
    is used, which is earlier than true toe off; ``toe_marker`` in the result says which was used).  A pelvis
    reference (``SACR``, ``LPSI``/``RPSI``, ``LASI``/``RASI``, hip joint centres or trochanters) is used when present.
    Raises ``ValueError`` with a reason when the trial cannot be analysed.
    """
    t = np.asarray(t_s, dtype=float)
    n = len(t)
    missing = [m for m in ("LHEE", "RHEE") if m not in markers]
    if missing:
        raise ValueError(f"missing heel marker(s): {', '.join(missing)}")
    if n < 10:
        raise ValueError("the trial has fewer than 10 frames")
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise ValueError("time stamps must increase strictly")
    rate_hz = 1.0 / float(np.median(dt))
    max_gap = int(round(max_gap_s * rate_hz))

    clean: dict[str, FloatArray] = {}
    for name, xyz in markers.items():
        arr = np.asarray(xyz, dtype=float)
        if arr.shape != (n, 3):
            raise ValueError(f"marker {name} has shape {arr.shape}, expected ({n}, 3)")
        clean[name] = lowpass(fill_gaps(t, arr, max_gap), rate_hz, cutoff_hz)
    for m in ("LHEE", "RHEE"):
        if np.isfinite(clean[m]).all(axis=1).mean() < 0.5:
            raise ValueError(f"heel marker {m} is missing in more than half of the frames")

    vertical, direction, mode, pelvis, ref_name = find_axes(clean, rate_hz)

    def ap(x: FloatArray) -> FloatArray:
        """Anterior coordinate (mm) along the per-sample direction of progression."""
        return np.einsum("ij,ij->i", x, direction)

    heel_ap = {side: ap(clean[HEEL[side]] - pelvis) for side in ("left", "right")}
    stride_s = float(
        np.median([estimate_stride_period_s(heel_ap[s], rate_hz) for s in ("left", "right")])
    )
    min_dist_s = 0.6 * stride_s

    hs: dict[str, list[float]] = {}
    to: dict[str, list[float]] = {}
    toe_used: dict[str, str] = {}
    for side in ("left", "right"):
        hs[side] = find_maxima(t, heel_ap[side], min_dist_s, rate_hz)
        toe_name = TOE[side] if TOE[side] in clean else HEEL[side]
        toe_used[side] = toe_name
        toe_ap = ap(clean[toe_name] - pelvis)
        to[side] = find_maxima(t, -toe_ap, min_dist_s, rate_hz)

    # step length at each heel strike: heel-to-heel distance along the progression at that instant
    inter_heel = ap(clean["LHEE"] - clean["RHEE"])  # mm, positive when the left heel is in front

    def at(times: list[float], sign: float) -> tuple[float, ...]:
        finite_inter_heel = np.where(np.isfinite(inter_heel), inter_heel, np.nan)
        vals: FloatArray | list[float] = np.interp(times, t, finite_inter_heel) if times else []
        return tuple(float(sign * v / 1000.0) for v in vals)

    mean_dir = np.nanmean(direction, axis=0)
    return GaitEvents(
        left_hs=tuple(hs["left"]),
        right_hs=tuple(hs["right"]),
        left_to=tuple(to["left"]),
        right_to=tuple(to["right"]),
        left_step_length_m=at(hs["left"], 1.0),
        right_step_length_m=at(hs["right"], -1.0),
        axes=GaitAxes(
            vertical=tuple(float(v) for v in vertical),  # type: ignore[arg-type]
            walking=tuple(float(v) for v in _unit(mean_dir)),  # type: ignore[arg-type]
            mode=mode,
            pelvis_reference=ref_name,
        ),
        stride_period_s=stride_s,
        toe_marker=toe_used,
    )
