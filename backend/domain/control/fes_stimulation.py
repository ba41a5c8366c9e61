"""FES-cycling stimulation: muscle windows by crank angle, ramps, advance, and the safety rules (thesis 3.2.2).

The thesis applies stimulation "sequentially to different muscle groups - the quadriceps, hamstrings and
gluteals ... based on the angle measured at the crank ... realised by a muscle selection algorithm" (Fig. 3.5),
the intensity set by the clinician's throttle.  This module is that algorithm as a runner control law
(:class:`StimulationLaw`, a pure step object) plus the limits every command path shares.

Crank angle convention (the station's, ``sim_devices/fes_trike``): 0 deg is the *left* crank at top dead
centre, increasing in the pedalling direction; the right leg's windows are the left's shifted by 180 deg
(mirrored legs, :func:`window_for`).

Rules, each with a test in ``tests/unit/control/test_fes_stimulation.py``:

1. **Windows.** A channel is stimulated only while the (advanced) crank angle is inside its muscle's window;
   outside, current and pulse width are exactly 0.  Inside, the current ramps linearly over ``ramp_deg`` at each
   edge (a trapezoid: no step of charge at the window edges).
2. **Advance.** The window is shifted earlier by ``cadence * advance_s`` (the electromechanical delay: muscle
   force follows stimulation by ~0.1 s, so at higher cadence stimulation must start earlier; the
   cadence-dependent shift of Schauer's and Hunt's FES-cycling controllers).
3. **Per-channel limits, clamped centrally.** The law clamps to its configured maxima, but the rule that holds
   is the runner's: every stimulator actuator declares its device range on its ``ActuatorSpec`` (the
   supervisor clamps every command path to it) and names its delivered-current / delivered-pulse-width channel
   as its patient channel with ``gain_per_unit = 1``, so the protocol's :func:`stim_patient_limits` (a
   :class:`PatientLimit` per channel) hard-caps whatever any law writes (a known FES-cycling code base stores
   per-channel values unclamped on one path; here no path reaches the station unclamped).
4. **Stale crank angle.** When the newest valid crank angle is older than ``stale_after_s`` (default 50 ms),
   every channel is 0 (the law); a *silent* encoder stream is also the supervisor's watchdog fault (all
   actuators safe).  With a 50 Hz control loop both act within 100 ms.
5. **Pause, fault, e-stop.** The stimulator actuators' safe value is 0: the runner writes safe values while
   paused or faulted and calls ``station.safe()`` at once on pause and e-stop.
6. **Stalled crank.** Below ``min_cadence_rpm`` (default 5 rpm) nothing is stimulated: a stopped crank would
   otherwise hold the muscle whose window it stopped in under stimulation, isometrically, for as long as it
   stays there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

from backend.domain.devices.base import ChannelSpec, PatientLimit, Sample, StreamSpec
from backend.domain.runner.components import ControlOutput

MUSCLES: tuple[str, ...] = ("quadriceps", "hamstrings", "gluteals")
LEG_SIDES: tuple[str, ...] = ("left", "right")
#: the stimulator's device ranges (RehaStim-class: 0-127 mA, 0-500 us; we keep 0-120 mA)
DEVICE_MAX_CURRENT_MA = 120.0
DEVICE_MAX_PULSE_WIDTH_US = 500.0
#: stimulation frequency the simulated stimulator uses (not a command)
STIM_FREQUENCY_HZ = 30.0
#: the governor's margin bands of :func:`stim_patient_limits`; the law stays below ``limit - band`` so that the
#: governor (a second line) never engages on a correct pattern
CURRENT_BAND_MA = 1.0
PULSE_WIDTH_BAND_US = 5.0


def current_actuator(muscle: str, side: str) -> str:
    return f"stim_{muscle}_{side}_ma"


def pulse_width_actuator(muscle: str, side: str) -> str:
    return f"stim_{muscle}_{side}_us"


def channels() -> list[tuple[str, str]]:
    """Every (muscle, side) stimulation channel, in a fixed order."""
    return [(m, s) for s in LEG_SIDES for m in MUSCLES]


def stim_actuators() -> list[str]:
    """Every stimulator actuator name (current and pulse width per channel)."""
    out = []
    for m, s in channels():
        out += [current_actuator(m, s), pulse_width_actuator(m, s)]
    return out


#: left-leg windows (start, end) in crank degrees, for the nominal child and trike of ``sim_devices/fes_trike``:
#: where the muscle's moment, mapped to the crank through the leg's kinematics, is positive (the "kinematic
#: effectiveness" rule of Bellman et al. 2016, IEEE TNSRE 24(12); checked against the rider model in the
#: tests).  Quadriceps while the knee extends, hamstrings while it flexes, gluteals while the hip extends (the
#: thigh drives the pedal away from the seat).
DEFAULT_WINDOWS_DEG: dict[str, tuple[float, float]] = {
    "quadriceps": (290.0, 60.0),
    "hamstrings": (110.0, 220.0),
    "gluteals": (320.0, 70.0),
}


def _wrap(deg: float) -> float:
    return deg % 360.0


def window_for(muscle: str, side: str, windows: Mapping[str, tuple[float, float]] = DEFAULT_WINDOWS_DEG
               ) -> tuple[float, float]:
    """The window of ``muscle`` on ``side``: the right leg's is the left's shifted by 180 deg (mirrored)."""
    a, b = windows[muscle]
    shift = 0.0 if side == "left" else 180.0
    return _wrap(a + shift), _wrap(b + shift)


def window_gain(angle_deg: float, start_deg: float, end_deg: float, ramp_deg: float) -> float:
    """The trapezoid of rule 1: 0 outside ``[start, end]`` (which may wrap through 0), rising linearly over
    ``ramp_deg`` from the start, falling over ``ramp_deg`` to the end, 1 in between."""
    width = _wrap(end_deg - start_deg)
    pos = _wrap(angle_deg - start_deg)
    if width <= 0.0 or pos >= width:
        return 0.0
    ramp = min(max(ramp_deg, 0.0), width / 2.0)
    if ramp <= 0.0:
        return 1.0
    return min(1.0, pos / ramp, (width - pos) / ramp)


@dataclass(frozen=True)
class StimulationSettings:
    """What the clinician sets (the thesis's second throttle) and the pattern's constants."""

    current_ma: Mapping[str, float]          # per muscle, both legs
    pulse_width_us: Mapping[str, float]      # per muscle, both legs
    max_current_ma: float
    max_pulse_width_us: float
    windows_deg: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_WINDOWS_DEG))
    ramp_deg: float = 15.0
    advance_s: float = 0.1
    stale_after_s: float = 0.05
    #: below this cadence the crank is taken as stalled and nothing is stimulated (rule 6)
    min_cadence_rpm: float = 5.0


@dataclass(frozen=True)
class CrankReading:
    """The newest valid crank angle, when it was measured, and the cadence then."""

    angle_deg: float
    cadence_rpm: float
    t_s: float


#: per channel: (current actuator, pulse-width actuator, window start, window width, ramp, current, pulse width)
_ChannelPlan = tuple[str, str, float, float, float, float, float]


def channel_plan(s: StimulationSettings) -> tuple[_ChannelPlan, ...]:
    """What :func:`stimulation_commands` needs of the settings per channel, computed once: the window (rule 1)
    and its ramp as :func:`window_gain` derives them, and the law's clamped current and pulse width (rule 3).
    The same numbers by the same operations as computing them on every call, so the commands are the same to
    the bit."""
    cur_max = max(s.max_current_ma - CURRENT_BAND_MA, 0.0)
    pw_max = max(s.max_pulse_width_us - PULSE_WIDTH_BAND_US, 0.0)
    out = []
    for m, side in channels():
        start, end = window_for(m, side, s.windows_deg)
        width = _wrap(end - start)
        ramp = min(max(s.ramp_deg, 0.0), width / 2.0)
        cur = min(max(s.current_ma.get(m, 0.0), 0.0), cur_max)
        pw = min(max(s.pulse_width_us.get(m, 0.0), 0.0), pw_max)
        out.append((current_actuator(m, side), pulse_width_actuator(m, side), start, width, ramp, cur, pw))
    return tuple(out)


def stimulation_commands(angle_deg: float, cadence_rpm: float, s: StimulationSettings,
                         intensity: float = 1.0, plan: tuple[_ChannelPlan, ...] | None = None) -> dict[str, float]:
    """Every stimulator actuator's command at this crank angle (rules 1-3, the law's own clamp); ``plan`` is
    :func:`channel_plan` of ``s`` when the caller keeps it (the law does: it runs at 50 Hz)."""
    advance = cadence_rpm * 6.0 * s.advance_s  # deg/s times s
    a = _wrap(angle_deg + max(advance, 0.0))
    k = min(max(intensity, 0.0), 1.0)
    out: dict[str, float] = {}
    for cur_name, pw_name, start, width, ramp, cur, pw in (plan or channel_plan(s)):
        pos = _wrap(a - start)  # window_gain(a, start, end, ramp_deg), its width and ramp from the plan
        if width <= 0.0 or pos >= width:
            gain = 0.0
        elif ramp <= 0.0:
            gain = 1.0
        else:
            gain = min(1.0, pos / ramp, (width - pos) / ramp)
        g = gain * k
        out[cur_name] = cur * g if g > 0.0 else 0.0
        out[pw_name] = pw if g > 0.0 else 0.0
    return out


def zero_commands() -> dict[str, float]:
    return {a: 0.0 for a in stim_actuators()}


class StimulationLaw:
    """The muscle-selection law (thesis Fig. 3.5) for a controller slot claiming :func:`stim_actuators`.

    ``crank()`` gives the newest valid crank reading (``None`` before the first); ``intensity()`` the
    clinician's throttle in [0, 1] (a fraction of the set currents).  The law clamps each channel to its
    maximum less the governor's band (rule 3: the governor is the central line, the law the first).  Terms:
    the crank angle, whether it was stale, and the total current."""

    def __init__(self, settings: StimulationSettings, crank: Callable[[], CrankReading | None],
                 intensity: Callable[[], float] = lambda: 1.0) -> None:
        self.s = settings
        self.crank = crank
        self.intensity = intensity
        self._plan = channel_plan(settings)
        self._current_names = [current_actuator(m, side) for m, side in channels()]

    def step(self, t_s: float) -> ControlOutput:
        c = self.crank()
        stale = c is None or not math.isfinite(c.angle_deg) or t_s - c.t_s > self.s.stale_after_s
        if stale or c is None:
            cmds = zero_commands()
            angle = math.nan
        elif not c.cadence_rpm >= self.s.min_cadence_rpm:  # stalled (or turning backwards): rule 6
            cmds = zero_commands()
            angle = c.angle_deg
        else:
            cmds = stimulation_commands(c.angle_deg, c.cadence_rpm, self.s, self.intensity(), self._plan)
            angle = c.angle_deg
        total = sum([cmds[name] for name in self._current_names])  # the channels' currents, in order
        return ControlOutput(cmds, {"crank_angle_deg": angle, "stale": 1.0 if stale else 0.0,
                                    "total_current_ma": total})


def stim_patient_limits(max_current_ma: float, max_pulse_width_us: float) -> Sequence[PatientLimit]:
    """Rule 3's central clamp: a :class:`PatientLimit` per stimulator actuator (delivered current and pulse
    width), with a narrow band (:data:`CURRENT_BAND_MA`, :data:`PULSE_WIDTH_BAND_US`): the governor hard-caps
    any command at the limit (``gain_per_unit = 1``) and shrinks it inside the band."""
    out: list[PatientLimit] = []
    for m, side in channels():
        out.append(PatientLimit(current_actuator(m, side), max_current_ma,
                                band=min(CURRENT_BAND_MA, max_current_ma)))
        out.append(PatientLimit(pulse_width_actuator(m, side), max_pulse_width_us,
                                band=min(PULSE_WIDTH_BAND_US, max_pulse_width_us)))
    return out


#: the derived stream of :class:`CrankEstimator` (an ``EstimatorSlot``'s stream)
CRANK_ESTIMATE = StreamSpec("crank_estimate", 50.0, (
    ChannelSpec("crank_angle_deg", "deg", 0.0, 360.0, role="estimate"),
    ChannelSpec("cadence_rpm", "rpm", -200.0, 200.0, role="estimate"),
    ChannelSpec("angle_t_s", "s", 0.0, 1e7, role="status"),
))


class CrankEstimator:
    """The newest *valid* crank angle of the station's ``crank`` stream, with the time it was measured.

    A sample whose angle is missing or NaN does not update the estimate, so its ``angle_t_s`` ages and
    :class:`StimulationLaw` stops stimulating (rule 4) even while the stream keeps delivering samples (which
    the supervisor's watchdog would not notice)."""

    def update(self, t_s: float, samples: Sequence[Sample]) -> Mapping[str, float] | None:
        out: Mapping[str, float] | None = None
        for smp in samples:
            if smp.stream != "crank":
                continue
            a = smp.values.get("crank_angle_deg")
            if a is None or not math.isfinite(a):
                continue
            out = {"crank_angle_deg": a, "cadence_rpm": smp.values.get("cadence_rpm", 0.0), "angle_t_s": smp.t_s}
        return out


def crank_reading(estimate: Mapping[str, float]) -> CrankReading | None:
    """A :class:`CrankReading` from :class:`CrankEstimator`'s newest output (``None`` before the first)."""
    if "angle_t_s" not in estimate:
        return None
    return CrankReading(estimate["crank_angle_deg"], estimate.get("cadence_rpm", 0.0), estimate["angle_t_s"])
