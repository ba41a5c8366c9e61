"""The expert database of NDT paper section III: therapist rope-force profiles, and the trainer's force reference.

Extraction (offline, numpy/scipy), per side, from a therapist session's rope forces and the gait events:

- segment the force by gait cycle (Fig. 3 plots the left-ASIS force against the gait cycle of the *right* heel:
  "the therapist applies forces on the opposite ASIS at about the time when the heel struck the ground"), so a
  side's force is cut at the *opposite* heel strikes;
- FFT dominant frequency (Fig. 4(b)); the two sides share it;
- ``F_max`` / ``F_min``: the averages of the per-cycle maxima and minima (the definitions under eq. 1);
- the timing of the pull: per cycle, when the pull peaks after the opposite heel strike (s, and % of the cycle),
  mean and SD, from the phase of the cycle's fundamental (robust to the rope's disturbance, see the code).

Generation (run in the control loop at >= 200 Hz: plain Python per step, no numpy):

- eq. (1) as printed, ``(F_max - F_min) sin(2 pi f t) + F_min``, swings between ``2 F_min - F_max`` and
  ``F_max``: below F_min, and negative whenever ``F_max > 2 F_min`` - but a rope can only pull.  **Choice:** the
  profile keeps eq. 1's shape, frequency and maximum and rescales its swing to ``[F_min, F_max]``:
  ``F(t) = F_min + (F_max - F_min) (1 + sin(2 pi f t + phi)) / 2`` (mean ``(F_max + F_min)/2``, swing
  ``F_max - F_min`` peak to peak, so the profile's extrema equal the therapist's averaged extrema, which is
  what eq. 1 intends by "F_max and F_min represent the average maximum and minimum").  ``F_min`` is floored at
  ``min_force_lb`` (>= 0) so the rope stays taut.  :func:`eq1_as_printed` keeps the printed form for comparison.
- the paper's fixed-frequency sinusoid (:class:`SinusoidProfile`) and, as an option, a profile phase-locked to
  the detected opposite heel strikes (:class:`PhaseLockedProfile`): the same raised sinusoid whose maximum falls
  ``pull_delay_s`` after each opposite heel strike, with the period re-estimated every stride.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, Field

from backend.domain.runner.loop_guard import off_loop

Side = Literal["left", "right"]
FloatArray = NDArray[np.float64]
#: a time series as given: a list of floats or a numpy array (each function takes ``np.asarray`` of it)
Series = Sequence[float] | FloatArray


class ForceProfile(BaseModel):
    """One side's entry of the expert database (NDT section III / eq. 1 parameters), stored per patient."""

    side: Side
    f_max_lb: float = Field(description="average of the per-cycle maxima (eq. 1 F_max)")
    f_min_lb: float = Field(description="average of the per-cycle minima (eq. 1 F_min)")
    frequency_hz: float = Field(gt=0, description="FFT dominant frequency (Fig. 4(b))")
    pull_delay_s: float = Field(description="mean time of the force maximum after the opposite heel strike")
    pull_delay_sd_s: float = 0.0
    pull_phase_pct: float = Field(description="the same delay in % of the opposite leg's gait cycle")
    n_cycles: int = 0


# ---------------------------------------------------------------------------------------------------------
# extraction
# ---------------------------------------------------------------------------------------------------------
def _clean(t_s: Series, force_lb: Series) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_lb, dtype=float)
    if t.shape != f.shape or t.ndim != 1:
        raise ValueError("t_s and force_lb must be 1-D and of the same length")
    ok = np.isfinite(t) & np.isfinite(f)
    return t[ok], f[ok]


@off_loop
def dominant_frequency_hz(
    t_s: Series, force_lb: Series, *, f_lo_hz: float = 0.2, f_hi_hz: float = 3.0
) -> float:
    """Dominant frequency of a force record by FFT (NDT Fig. 4(b)).

    The (possibly jittered, gappy) record is resampled on a uniform grid at its median rate, detrended,
    Hann-windowed and zero-padded 8x; the peak in ``[f_lo_hz, f_hi_hz]`` is refined by a parabola through the
    log-magnitudes of its three bins (quadratic interpolation of spectral peaks).
    """
    t, f = _clean(t_s, force_lb)
    if len(t) < 16:
        raise ValueError("too few force samples for a spectrum")
    fs = 1.0 / float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], 1.0 / fs)
    x = np.interp(grid, t, f)
    x = x - np.polyval(np.polyfit(grid - grid[0], x, 1), grid - grid[0])
    x = x * np.hanning(len(x))
    nfft = 1 << int(math.ceil(math.log2(8 * len(x))))
    spec = np.abs(np.fft.rfft(x, nfft))
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs)
    band = np.flatnonzero((freqs >= f_lo_hz) & (freqs <= f_hi_hz))
    if len(band) < 3:
        raise ValueError("the record is too short for the frequency band")
    k = int(band[np.argmax(spec[band])])
    if 0 < k < len(spec) - 1:
        a, b, c = np.log(spec[k - 1 : k + 2] + 1e-300)
        den = a - 2 * b + c
        delta = 0.5 * (a - c) / den if den != 0 else 0.0
    else:
        delta = 0.0
    return float((k + delta) * fs / nfft)


def segment_by_cycles(
    t_s: Series, force_lb: Series, boundaries_t_s: Series
) -> list[tuple[FloatArray, FloatArray]]:
    """The force cut into cycles ``[hs_k, hs_k+1)``: a list of ``(t - hs_k, force)`` pairs."""
    t, f = _clean(t_s, force_lb)
    out = []
    for a, b in zip(boundaries_t_s, list(boundaries_t_s)[1:]):
        m = (t >= a) & (t < b)
        if m.sum() >= 3:
            out.append((t[m] - a, f[m]))
    return out


@off_loop
def extract_profile(
    t_s: Series,
    force_lb: Series,
    opposite_hs_t_s: Series,
    side: Side,
    *,
    max_stride_ratio: float = 1.6,
) -> ForceProfile:
    """One side's profile from its rope force and the opposite leg's heel strikes (NDT section III)."""
    hs = sorted(float(x) for x in opposite_hs_t_s)
    if len(hs) < 3:
        raise ValueError("need at least three opposite heel strikes (two gait cycles)")
    strides = np.diff(hs)
    med = float(np.median(strides))
    segs = []
    for a, b in zip(hs, hs[1:]):
        if not (med / max_stride_ratio <= b - a <= med * max_stride_ratio):
            continue
        s = segment_by_cycles(t_s, force_lb, [a, b])
        if s:
            segs.append((b - a, s[0]))
    if len(segs) < 2:
        raise ValueError("fewer than two usable gait cycles in the force record")
    maxima = np.array([float(np.max(f)) for _, (_, f) in segs])
    minima = np.array([float(np.min(f)) for _, (_, f) in segs])
    periods = np.array([p for p, _ in segs])
    # timing of the pull: the phase of the cycle's fundamental (first Fourier coefficient over the cycle), not
    # the arg-max: a broad, flat-topped pull's arg-max wanders by a tenth of a second with the rope's
    # disturbance; the fundamental's peak is where a sinusoid (eq. 1) fitted to the cycle peaks
    phase = np.empty(len(segs))
    for i, (period, (tt, f)) in enumerate(segs):
        z = np.sum((f - f.mean()) * np.exp(-2j * np.pi * tt / period))
        phase[i] = (-np.angle(z) / (2.0 * np.pi)) % 1.0  # f ~ cos(w (t - d)) gives z ~ exp(-i w d)
    # a delay near the end of a cycle is the same pull as a small negative delay (the peak before the strike)
    wrapped = np.where(phase > 0.5, phase - 1.0, phase)
    delays_w = wrapped * periods
    return ForceProfile(
        side=side,
        f_max_lb=float(maxima.mean()),
        f_min_lb=float(minima.mean()),
        frequency_hz=dominant_frequency_hz(t_s, force_lb),
        pull_delay_s=float(delays_w.mean()),
        pull_delay_sd_s=float(delays_w.std(ddof=1)) if len(delays_w) > 1 else 0.0,
        pull_phase_pct=float(wrapped.mean() * 100.0),
        n_cycles=len(segs),
    )


@off_loop
def build_expert_profiles(
    t_s: Series,
    left_force_lb: Series,
    right_force_lb: Series,
    left_hs_t_s: Series,
    right_hs_t_s: Series,
) -> dict[str, ForceProfile]:
    """Both sides' profiles: the left rope against the right heel strikes and vice versa (section III)."""
    return {
        "left": extract_profile(t_s, left_force_lb, right_hs_t_s, "left"),
        "right": extract_profile(t_s, right_force_lb, left_hs_t_s, "right"),
    }


# ---------------------------------------------------------------------------------------------------------
# generation: step objects (plain Python per call)
# ---------------------------------------------------------------------------------------------------------
def eq1_as_printed(t_s: float, f_max_lb: float, f_min_lb: float, frequency_hz: float) -> float:
    """NDT eq. (1) exactly as printed: ``(F_max - F_min) sin(2 pi f t) + F_min`` (goes below F_min)."""
    return (f_max_lb - f_min_lb) * math.sin(2.0 * math.pi * frequency_hz * t_s) + f_min_lb


def _bounds(profile: ForceProfile, min_force_lb: float, max_force_lb: float | None) -> tuple[float, float]:
    lo = max(profile.f_min_lb, min_force_lb, 0.0)
    hi = max(profile.f_max_lb, lo)
    if max_force_lb is not None:
        hi = min(hi, max_force_lb)
        lo = min(lo, hi)
    return lo, hi


@dataclass
class SinusoidProfile:
    """The paper's fixed-frequency reference, kept inside ``[F_min, F_max]`` (see module docstring).

    ``phase_rad`` defaults to ``-pi/2`` so the reference starts at ``F_min`` (no step when the loop starts).
    ``max_force_lb`` (the patient's rope limit) caps the swing.
    """

    f_min_lb: float
    f_max_lb: float
    frequency_hz: float
    phase_rad: float = -math.pi / 2.0

    @classmethod
    def from_profile(
        cls, profile: ForceProfile, *, min_force_lb: float = 0.5, max_force_lb: float | None = None
    ) -> "SinusoidProfile":
        lo, hi = _bounds(profile, min_force_lb, max_force_lb)
        return cls(lo, hi, profile.frequency_hz)

    def __call__(self, t_s: float) -> float:
        s = math.sin(2.0 * math.pi * self.frequency_hz * t_s + self.phase_rad)
        return self.f_min_lb + (self.f_max_lb - self.f_min_lb) * 0.5 * (1.0 + s)


class PhaseLockedProfile:
    """The raised sinusoid re-timed at every detected opposite heel strike (optional trainer mode).

    Call :meth:`heel_strike` with the time of each detected heel strike of the *opposite* leg (as the analysis
    finds them in the loop), and ``profile(t_s)`` every control period.  Between strikes the phase advances
    with the last stride period (clamped to ``[0.6, 2.5]`` s, and to 0.7-1.4 times the previous estimate, so a
    missed or spurious strike cannot derail it).  The force maximum falls ``pull_delay_s`` after each strike.
    Without a strike for 1.5 estimated strides the profile fades to ``F_min`` (the patient stopped, or the
    detection failed); before the first strike it holds ``F_min``.
    """

    def __init__(
        self,
        f_min_lb: float,
        f_max_lb: float,
        pull_delay_s: float,
        initial_period_s: float,
    ) -> None:
        self.f_min_lb = f_min_lb
        self.f_max_lb = f_max_lb
        self.pull_delay_s = pull_delay_s
        self.period_s = min(max(initial_period_s, 0.6), 2.5)
        self.last_hs_t_s: float | None = None

    @classmethod
    def from_profile(
        cls, profile: ForceProfile, *, min_force_lb: float = 0.5, max_force_lb: float | None = None
    ) -> "PhaseLockedProfile":
        lo, hi = _bounds(profile, min_force_lb, max_force_lb)
        return cls(lo, hi, profile.pull_delay_s, 1.0 / profile.frequency_hz)

    def heel_strike(self, t_s: float) -> None:
        """A heel strike of the opposite leg was detected at ``t_s``."""
        if self.last_hs_t_s is not None:
            stride = t_s - self.last_hs_t_s
            if stride <= 0.3 * self.period_s:
                return  # a duplicate detection of the same strike
            if 0.6 <= stride <= 2.5:
                self.period_s = min(max(stride, 0.7 * self.period_s), 1.4 * self.period_s)
        self.last_hs_t_s = t_s

    def __call__(self, t_s: float) -> float:
        if self.last_hs_t_s is None:
            return self.f_min_lb
        since = t_s - self.last_hs_t_s
        if since < 0.0:
            since = 0.0
        # maximum (cos = 1) at since == pull_delay_s
        c = math.cos(2.0 * math.pi * (since - self.pull_delay_s) / self.period_s)
        f = self.f_min_lb + (self.f_max_lb - self.f_min_lb) * 0.5 * (1.0 + c)
        overdue = since - 1.5 * self.period_s
        if overdue > 0.0:  # fade out over one stride
            w = max(0.0, 1.0 - overdue / self.period_s)
            f = self.f_min_lb + (f - self.f_min_lb) * w
        return f
