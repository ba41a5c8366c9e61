"""Continuous-time VO2 kinetics fitted by output error to breath-by-breath data (issue 15).

Why: a first-order discrete model on 20 s averages cannot represent the response of pulmonary VO2 to a work-rate
change, which is a fast cardiodynamic phase I, a transport delay and the phase-II exponential of the muscle's
oxygen uptake (Whipp et al. 1982, J Appl Physiol 52:1506; Barstow & Mole 1991, J Appl Physiol 71:2099).  Fitted to
20 s averages, a first-order model reads the gain 7-16 % low and the time constant 17-32 % short even without noise
(docs/vo2.md, "The limit of a first-order model").  Here the physiological model itself is fitted, on the breaths'
own irregular times, so that its gain and phase-II time constant estimate the physiological ones:

    VO2(t) = y0 + K [ f x1(t) + (1 - f) x2(t) ] + c exp(-(t - t0) / tau2)

    tau1 x1' = u(t) - x1,    tau2 x2' = u(t - Td) - x2,

with ``u`` the known piecewise-constant input (the reference work rate, held over each averaging period), ``K``
the static gain, ``f`` the phase-I share with its time constant ``tau1``, ``Td`` the phase-II delay and ``c`` the
unknown initial condition of phase II at the start ``t0`` of the input record (the passive walking that preceded
it need not have settled).  This is the three-component model of Barstow & Mole (1991) with the phase-I delay
zero, written for an arbitrary input by superposition of its step responses (exact for a piecewise-constant
input).  A breath reports the mean VO2 over the breath; the model is evaluated at the breath's midpoint (the
previous breath's end and this breath's end).

Estimation: nonlinear least squares of the output error (``scipy.optimize.least_squares``, trust-region
reflective with bounds on the physiological ranges), after

- Lamarra et al. (1987, J Appl Physiol 62:2003) outlier removal: breaths further than 4 SD from the local mean
  (the mean of the neighbouring breaths) are dropped, the SD being a robust one (MAD);
- optionally, hyperventilation episodes detected on the ventilation the analyser records with each breath
  (``ve``): breaths whose VE is far above the local median of VE (a hyperventilating subject breathes more than
  the metabolic demand needs; Wasserman et al., Principles of Exercise Testing, ch. 4) are dropped, with the
  recovery that follows;
- a robust loss (``loss="soft_l1"``, ``f_scale`` the robust breath-noise SD) against what detection misses.

Hyperventilation (S_B, S_D): :func:`fit_with_excess_co2` adds the excess CO2 output ``VCO2 - R VO2`` as a
measured second input (a multi-input prediction-error model, Ljung 1999 sec. 4.2), kept when the Bayesian
information criterion (Schwarz 1978) says the data show it (docs/vo2.md, "Hyperventilation as a measured
disturbance").

Uncertainty: the residual is not white (the slow disturbance ``d(t)`` of thesis eq. 5.2), so the covariance is the
sandwich ``(J^T J)^-1 J^T Omega J (J^T J)^-1`` with ``Omega`` the residual autocovariance estimated with Bartlett
weights (Newey & West 1987, Econometrica 55:703), the bandwidth by Andrews' (1991, Econometrica 59:817) AR(1)
plug-in rule.  Intervals of the gain and time constant are the normal ones from that covariance.

Design model: the controller samples 20 s averages ``y(k)`` of ``[(k-1)T, kT)`` and holds ``u(k)`` over
``[kT, (k+1)T)`` (docs/vo2.md "Sample convention").  :func:`discretise` samples the fitted continuous model in
exactly that way: ``A = 1 - a q^-1`` with ``a = exp(-T / tau2)`` and ``B`` the few taps that make the sampled
impulse response exact (``b_j = h_j - a h_(j-1)``, phase I and the delay end within them), scaled so that
``B(1) / A(1) = K``.  Its parameters' covariance comes from the continuous one by the delta method (Ljung 1999,
eq. 9.56), so that the arming rule over the confidence region uses this model's uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares
from scipy.stats import norm

from backend.domain.runner.loop_guard import off_loop

__all__ = ["KineticsFit", "fit_vo2_kinetics", "discretise", "step_response", "lamarra_outliers",
           "hyperventilation_mask", "excess_gas_exchange", "lowpass_irregular", "PARAM_NAMES"]

#: parameter vector order
PARAM_NAMES = ("y0", "K", "tau2", "Td", "f", "tau1", "c")
#: physiological bounds (s for times): phase II 10-300 s, delay 0-45 s (Whipp 1982: 15-20 s from rest, shorter
#: from a working baseline), phase I share 0-60 %, tau1 1-30 s
_LO = (-np.inf, -np.inf, 10.0, 0.0, 0.0, 1.0, -np.inf)
_HI = (np.inf, np.inf, 300.0, 45.0, 0.6, 30.0, np.inf)
Z95 = float(norm.ppf(0.975))
#: the measured-disturbance parameters appended to theta (:func:`fit_vo2_kinetics`): gains ``g_1..g_m``, then
#: the filter's time constant ``tau_z`` (s), bounded to 1-120 s (an episode lasts tens of seconds)
DISTURBANCE_NAMES = ("g", "tau_z")
_TAU_Z0 = 10.0
_TAU_C0 = 20.0
_NOISE_KEYS = ("drift_sd_ml_min", "drift_tau_s", "breath_sd_ml_min")
_TAU_Z_BOUNDS = (1.0, 120.0)


@dataclass(frozen=True)
class KineticsFit:
    """The fitted model (``theta`` in :data:`PARAM_NAMES` order), its sandwich covariance and what was dropped."""

    theta: tuple[float, ...]
    covariance: tuple[tuple[float, ...], ...]
    t0_s: float
    sigma_ml_min: float
    n_used: int
    n_breaths: int
    n_outliers: int
    n_hyperventilation: int
    loss: str
    converged: bool
    bandwidth: int
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def param(self, name: str) -> float:
        return float(self.theta[PARAM_NAMES.index(name)])

    def sd(self, name: str) -> float:
        i = PARAM_NAMES.index(name)
        v = self.covariance[i][i]
        return math.sqrt(v) if v > 0 else math.nan

    @property
    def gain(self) -> float:
        return self.param("K")

    @property
    def tau2_s(self) -> float:
        return self.param("tau2")

    def ci(self, name: str) -> tuple[float, float]:
        x, s = self.param(name), self.sd(name)
        return (x - Z95 * s, x + Z95 * s)


def _first_order_sum(t: np.ndarray, switch_t: np.ndarray, du: np.ndarray, tau: float) -> np.ndarray:
    """Unit-gain first-order lag of a piecewise-constant input, by superposition: sum over the steps
    ``du_j`` at ``switch_t_j`` of ``du_j (1 - exp(-(t - s_j) / tau))`` for ``t > s_j``."""
    dt = t[:, None] - switch_t[None, :]
    resp = np.where(dt > 0.0, -np.expm1(-np.maximum(dt, 0.0) / tau), 0.0)
    return resp @ du


def model_output(theta: ArrayLike, t: np.ndarray, switch_t: np.ndarray, du: np.ndarray,
                 t0: float) -> np.ndarray:
    """VO2 of the model (module docstring) at times ``t``."""
    y0, K, tau2, Td, f, tau1, c = (float(x) for x in np.asarray(theta, dtype=float)[:7])
    x1 = _first_order_sum(t, switch_t, du, tau1)
    x2 = _first_order_sum(t, switch_t + Td, du, tau2)
    return y0 + K * (f * x1 + (1.0 - f) * x2) + c * np.exp(-np.maximum(t - t0, 0.0) / tau2)


def robust_sd(x: np.ndarray) -> float:
    """1.4826 MAD: the SD of a Gaussian sample, unmoved by a few outliers."""
    x = x[np.isfinite(x)]
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else math.nan


def lamarra_outliers(y: np.ndarray, half_window: int = 2, n_sd: float = 4.0) -> np.ndarray:
    """Lamarra et al. (1987): breaths further than ``n_sd`` SD from the local mean (the mean of the ``half_window``
    breaths on each side, the breath itself left out) are outliers.  The SD of the deviations is robust (MAD),
    so that the outliers do not widen it.  An artefact pulls its neighbours' local mean, so they may go too
    (a few good breaths lost per artefact).  Returns a boolean mask of outliers."""
    n = y.size
    if n < 2 * half_window + 1:
        return np.zeros(n, dtype=bool)
    pad = np.pad(y, half_window, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half_window + 1)
    local = (win.sum(axis=1) - y) / (2 * half_window)
    dev = y - local
    return np.abs(dev - np.median(dev)) > n_sd * robust_sd(dev)


def hyperventilation_mask(t: np.ndarray, ve: np.ndarray, window_s: float = 240.0, n_sd: float = 4.0,
                          recovery_s: float = 60.0) -> np.ndarray:
    """Breaths during a hyperventilation episode, from the ventilation: ``log VE`` more than ``n_sd`` robust SDs
    above its running median over ``window_s`` (longer than twice an episode, so that the median is the
    metabolic ventilation), widened to the episode's contiguous breaths above half that level, and followed by
    ``recovery_s`` of recovery (the O2 and CO2 stores refill after the episode).  Returns a boolean mask."""
    ok = np.isfinite(ve) & (ve > 0)
    mask = np.zeros(t.size, dtype=bool)
    if ok.sum() < 20:
        return mask
    lv = np.full(t.size, np.nan)
    lv[ok] = np.log(ve[ok])
    med = np.full(t.size, np.nan)
    idx = np.flatnonzero(ok)
    tt = t[idx]
    lo = np.searchsorted(tt, tt - 0.5 * window_s)
    hi = np.searchsorted(tt, tt + 0.5 * window_s)
    vals = lv[idx]
    for j, (a, b) in enumerate(zip(lo, hi)):
        med[idx[j]] = np.median(vals[a:b])
    dev = lv - med
    s = robust_sd(dev[ok])
    if not math.isfinite(s) or s <= 0:
        return mask
    core = ok & (dev > n_sd * s)
    if not core.any():
        return mask
    wide = ok & (dev > 0.5 * n_sd * s)
    # grow each core breath over its contiguous run of "wide" breaths
    flagged = core.copy()
    for i in np.flatnonzero(core):
        j = int(i) - 1
        while j >= 0 and wide[j] and not flagged[j]:
            flagged[j] = True
            j -= 1
        j = int(i) + 1
        while j < t.size and wide[j] and not flagged[j]:
            flagged[j] = True
            j += 1
    ends = t[flagged]
    for te in ends:
        mask |= (t >= te) & (t <= te + recovery_s)
    return mask | flagged


def lowpass_irregular(t: np.ndarray, z: np.ndarray, tau: float) -> np.ndarray:
    """First-order lag ``tau x' = z - x`` of a signal ``z`` sampled at the irregular times ``t``, ``z`` held over
    each interval (exact for a piecewise-constant input): ``x_i = a_i x_(i-1) + (1 - a_i) z_i`` with
    ``a_i = exp(-(t_i - t_(i-1)) / tau)``, ``x`` starting at 0 (no excess before the record)."""
    a = np.exp(-np.diff(t, prepend=t[0]) / tau).tolist()
    out = [0.0] * len(a)
    x = 0.0
    for i, zi in enumerate(z.tolist()):
        x = a[i] * x + (1.0 - a[i]) * zi
        out[i] = x
    return np.asarray(out)


def breath_midpoints(t: np.ndarray) -> np.ndarray:
    """The midpoint of each breath (a breath reports the mean over itself, from the previous breath's end)."""
    if t.size < 2:
        return t.copy()
    dur = np.clip(np.diff(t, prepend=t[0] - (t[1] - t[0])), 0.5, 10.0)
    return t - 0.5 * dur


def excess_gas_exchange(t_s: ArrayLike, vo2: ArrayLike, vco2: ArrayLike | None, ve: ArrayLike,
                        switch_t_s: ArrayLike, levels: ArrayLike, t0_s: float, *, kinds: Sequence[str] = ("ve",),
                        u_before: float = 0.0) -> tuple[np.ndarray, dict[str, Any]] | None:
    """Measured-disturbance regressors of a hyperventilation episode, from the gas exchange the analyser records
    with each breath; ``None`` when :func:`hyperventilation_mask` finds no episode, unless ``kinds`` is
    ``("exco2",)`` (that regressor needs no detection: :func:`fit_with_excess_co2` decides by BIC whether the
    data show episodes; VE's mask misses them when they fill most of the record).

    A hyperventilating subject breathes more than the metabolic demand needs: ventilation rises far above what
    the CO2 output of the muscles explains, the body's CO2 stores are washed out (VCO2 and RER rise), and VO2
    rises less (Wasserman et al., Principles of Exercise Testing and Interpretation, ch. 2 and 4).  So:

    - ``"ve"``: the excess ventilation, ``log VE`` minus its metabolic part;
    - ``"exco2"``: the excess CO2 output ``VCO2 - R VO2`` (Issekutz & Rodahl 1961, J Appl Physiol 16:606;
      Anderson & Rhodes 1989, Sports Med 8:134), ``R`` the median RER of the breaths outside the episodes,
      less its median there.  Its metabolic part (the CO2 stores' lag in a transient) depends on the kinetics
      and is taken out inside the fit (:func:`fit_vo2_kinetics`, ``co2_rer``): fitting it here on the breaths
      outside the detected episodes was spoiled by the episodes the mask misses.

    For ``"ve"`` the metabolic part is the work-rate response of the signal itself: the kinetics model of the
    module fitted to the signal on the breaths outside the detected episodes (output error, Lamarra outliers
    dropped), evaluated at every breath.  It must be removed: the metabolic ventilation follows the work rate,
    and a regressor that does would take part of the kinetics' gain.  Returns ``(Z, info)``, ``Z`` of shape
    ``(n, len(kinds))``."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(vo2, dtype=float)
    v = np.asarray(ve, dtype=float)
    st = np.asarray(switch_t_s, dtype=float)
    lev = np.asarray(levels, dtype=float)
    hv = hyperventilation_mask(t, v)
    if not hv.any() and list(kinds) != ["exco2"]:
        return None
    mid = breath_midpoints(t)
    du = np.diff(np.r_[u_before, lev])
    cols: list[np.ndarray] = []
    info: dict[str, Any] = {"kinds": list(kinds), "n_episode_breaths": int(hv.sum())}
    for kind in kinds:
        if kind == "ve":
            sig = np.where(np.isfinite(v) & (v > 0), np.log(np.maximum(v, 1e-9)), np.nan)
        elif kind == "exco2":
            if vco2 is None:
                raise ValueError("exco2 needs vco2")
            c = np.asarray(vco2, dtype=float)
            okr = np.isfinite(c) & np.isfinite(y) & (y > 0)
            if (okr & ~hv).sum() >= 20:  # else every breath (VE flagged nearly all: R is then read high)
                okr &= ~hv
            R = float(np.median(c[okr] / y[okr]))
            info["rer_outside_episodes"] = R
            sig = c - R * y
            cols.append(np.where(np.isfinite(sig), sig - float(np.median(sig[okr])), 0.0))
            continue
        else:
            raise ValueError(f"unknown disturbance kind {kind!r}")
        base_ok = np.isfinite(sig) & ~hv
        fit = fit_vo2_kinetics(t[base_ok], sig[base_ok], st, lev, t0_s, t0_s, u_before=u_before, loss="linear",
                               detect_hyperventilation=False, noise_model=False)
        z = sig - model_output(fit.theta, mid, st, du, t0_s)
        cols.append(np.where(np.isfinite(z), z, 0.0))
    return np.column_stack(cols), info


def _bartlett_bandwidth(r: np.ndarray) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth for Bartlett weights: ``1.1447 (alpha n)^(1/3)``,
    ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)``."""
    n = r.size
    rho = float(np.clip(np.dot(r[1:], r[:-1]) / max(np.dot(r[:-1], r[:-1]), 1e-300), -0.97, 0.97))
    alpha = 4 * rho * rho / ((1 - rho) ** 2 * (1 + rho) ** 2)
    return int(min(max(1, math.floor(1.1447 * (alpha * n) ** (1.0 / 3.0))), n // 3))


def sandwich_covariance(J: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, int]:
    """HAC (Newey-West) covariance of a least-squares estimate with autocorrelated residuals ``r``."""
    L = _bartlett_bandwidth(r)
    g = J * r[:, None]
    S = g.T @ g
    for lag in range(1, L + 1):
        w = 1.0 - lag / (L + 1.0)
        G = g[lag:].T @ g[:-lag]
        S += w * (G + G.T)
    H = np.linalg.pinv(J.T @ J)
    return H @ S @ H, L


def ou_sample_path(t_s: np.ndarray, sd: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """One path of the drift the noise model assumes, an Ornstein-Uhlenbeck process of stationary SD ``sd`` and
    correlation time ``tau_s``, at the (irregular) breath times ``t_s``, drawn exactly (its AR(1) transition over
    each interval) from its stationary start: for Monte Carlo checks of this estimator (tests, ``bench/``)."""
    out = np.empty(t_s.size)
    x = rng.normal() * sd
    for i in range(t_s.size):
        a = math.exp(-(t_s[i] - t_s[i - 1]) / tau_s) if i else 1.0
        x = a * x + sd * math.sqrt(1.0 - a * a) * rng.normal()
        out[i] = x
    return out


def ou_filter(t: np.ndarray, sd_drift: float, tau_drift: float, sd_white: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kalman filter of an Ornstein-Uhlenbeck drift (SD ``sd_drift``, correlation time ``tau_drift``) observed in
    white breath noise (SD ``sd_white``) at the irregular times ``t``: the ``d(t)`` of thesis eq. 5.2 and the
    breath noise of Lamarra et al. (1987).  The gains do not depend on the data, so the filter is returned as
    the recursion's coefficients: ``(alpha, gain, S)`` with the prediction ``m_i^- = alpha_i m_(i-1)``, the
    update ``m_i = m_i^- + gain_i nu_i`` and the innovation variance ``S_i`` (:func:`innovations`)."""
    n = t.size
    a = np.exp(-np.diff(t, prepend=t[0]) / tau_drift)
    q = sd_drift * sd_drift
    r = sd_white * sd_white
    alpha = a.tolist()
    gain = [0.0] * n
    S = [0.0] * n
    P = q
    for i in range(n):
        ai = alpha[i]
        Pm = ai * ai * P + q * (1.0 - ai * ai) if i else q
        Si = Pm + r
        Ki = Pm / Si
        P = (1.0 - Ki) * Pm
        gain[i] = Ki
        S[i] = Si
    return np.asarray(alpha), np.asarray(gain), np.asarray(S)


def innovations(e: np.ndarray, filt: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """The normalised innovations ``nu_i / sqrt(S_i)`` of the residual ``e`` under :func:`ou_filter`'s filter
    (white with unit variance when ``e`` is the drift plus breath noise): the prediction-error whitening."""
    alpha, gain, S = (x.tolist() for x in filt)
    out = [0.0] * len(alpha)
    m = 0.0
    for i, ei in enumerate(e.tolist()):
        mm = alpha[i] * m if i else 0.0
        nu = ei - mm
        m = mm + gain[i] * nu
        out[i] = nu
    return np.asarray(out) / np.sqrt(S)


def fit_noise_model(t: np.ndarray, r: np.ndarray, tau_bounds: tuple[float, float] = (5.0, 3000.0),
                    sd_white: float | None = None) -> tuple[float, float, float]:
    """Maximum-likelihood ``(sd_drift, tau_drift, sd_white)`` of residuals ``r`` at times ``t``: the Gaussian
    likelihood by the prediction-error decomposition of :func:`ou_filter` (Harvey 1989, ch. 3), bounded on a log
    scale.  ``sd_white`` given: the breath noise is held there and only the drift is fitted (with large
    hyperventilation excursions in ``r`` the free likelihood lets the white part collapse, and the whitening
    becomes a difference filter)."""
    from scipy.optimize import minimize

    r = r - np.mean(r)
    v = float(np.var(r)) or 1.0
    lo_t, hi_t = math.log(tau_bounds[0]), math.log(tau_bounds[1])

    def nll(x: np.ndarray) -> float:
        sw = math.exp(x[2]) if sd_white is None else sd_white
        filt = ou_filter(t, math.exp(x[0]), math.exp(x[1]), sw)
        z = innovations(r, filt)
        return float(0.5 * np.sum(np.log(filt[2])) + 0.5 * z @ z)

    best = None
    sd_lo, sd_hi = math.log(1e-3 * math.sqrt(v)), math.log(10 * math.sqrt(v))
    for frac in (0.2, 0.6):
        x0 = np.array([0.5 * math.log(frac * v), math.log(150.0), 0.5 * math.log((1 - frac) * v)])
        bounds = [(sd_lo, sd_hi), (lo_t, hi_t), (sd_lo, sd_hi)]
        if sd_white is not None:
            x0, bounds = x0[:2], bounds[:2]
        sol = minimize(lambda x: nll(np.r_[x, 0.0] if x.size == 2 else x), x0, method="L-BFGS-B", bounds=bounds)
        if best is None or sol.fun < best.fun:
            best = sol
    assert best is not None
    sw = math.exp(best.x[2]) if sd_white is None else sd_white
    return math.exp(best.x[0]), math.exp(best.x[1]), sw


@off_loop
def fit_vo2_kinetics(t_s: ArrayLike, vo2: ArrayLike, switch_t_s: ArrayLike, levels: ArrayLike, t0_s: float,
                     fit_from_s: float, *, ve: ArrayLike | None = None,
                     u_before: float = 0.0, loss: str = "soft_l1", detect_hyperventilation: bool = True,
                     reject_outliers: bool = True, noise_model: bool = True, iterations: int = 3,
                     disturbance: ArrayLike | None = None, co2_rer: float | None = None) -> KineticsFit:
    """Fit the module's model to the breaths ``(t_s, vo2)`` with ``t_s >= fit_from_s``.

    The input is ``u_before`` before ``switch_t_s[0]`` and ``levels[j]`` from ``switch_t_s[j]`` on (the first
    switch is usually ``t0_s``, the start of the input record).  ``ve``: the ventilation of each breath, for the
    hyperventilation detection.

    ``noise_model`` (default): after an output-error start, the residual's drift is fitted by maximum likelihood
    (:func:`fit_noise_model`; the white breath noise held at its robust estimate from successive differences,
    ``1.4826 MAD(diff y) / sqrt 2``, which the slow drift barely moves) and the kinetics refitted on the whitened
    residual (the normalised innovations of a Kalman filter of the drift, :func:`ou_filter`), ``iterations``
    times: the prediction-error (Box-Jenkins) estimate of a continuous-time model with an Ornstein-Uhlenbeck
    disturbance, the continuous-time analogue of Young's refined IV with its noise prefilter (Young 2011 ch. 8),
    whose innovations are white, so that the covariance ``s^2 (J^T J)^-1`` of the whitened problem is valid.
    Without it: output error with the HAC covariance.

    ``disturbance``: measured-disturbance regressors (one value per breath, shape ``(n,)`` or ``(n, m)``, e.g.
    :func:`excess_gas_exchange`).  The model then has a second input (Ljung 1999 sec. 4.2, multi-input models;
    the measured disturbance of a prediction-error fit):

        VO2(t) = kinetics(u)(t) + sum_j g_j x_j(t),    tau_z x_j' = z_j(t) - x_j

    with the gains ``g_j >= 0`` (an episode's excess ventilation and CO2 come with an excess VO2, not a deficit)
    and the one time constant ``tau_z`` (1-120 s) fitted with the kinetics, appended to
    ``theta`` after :data:`PARAM_NAMES` (:data:`DISTURBANCE_NAMES`).

    ``co2_rer``: the first regressor is the excess CO2 output ``VCO2 - R VO2`` with ``R = co2_rer``.  Its
    metabolic part is not zero in a transient: the CO2 stores make VCO2 follow VO2 with a further lag (Whipp
    1982; Wasserman ch. 2), ``VCO2_met = R lag(VO2_met)``, so that ``ExCO2_met = R (lag(m) - m)`` with ``m`` the
    kinetics' VO2.  It is taken out of the regressor inside the model (the lag's time constant ``tau_c``,
    1-120 s, fitted as the last parameter): else the regressor would carry the work-rate response into the
    kinetics' time constant.  Raises ValueError when too few breaths remain."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(vo2, dtype=float)
    st = np.asarray(switch_t_s, dtype=float)
    lev = np.asarray(levels, dtype=float)
    if st.size != lev.size or st.size == 0:
        raise ValueError("switch_t_s and levels must have the same non-zero length")
    # breath midpoints (a breath reports the mean over itself, from the previous breath's end)
    mid = breath_midpoints(t)
    n_all = int(np.sum(t >= fit_from_s))
    keep = np.isfinite(y) & (t >= fit_from_s)
    n_out = n_hv = 0
    if reject_outliers:
        sel = np.flatnonzero(np.isfinite(y))
        out = np.zeros(t.size, dtype=bool)
        out[sel] = lamarra_outliers(y[sel])
        n_out = int(np.sum(out & keep))
        keep &= ~out
    if detect_hyperventilation and ve is not None:
        hv = hyperventilation_mask(t, np.asarray(ve, dtype=float))
        n_hv = int(np.sum(hv & keep))
        keep &= ~hv
    tt, yy = mid[keep], y[keep]
    if tt.size < 40:
        raise ValueError(f"only {tt.size} usable breaths")
    zz = np.zeros((tt.size, 0))
    if disturbance is not None:
        Z = np.asarray(disturbance, dtype=float)
        Z = Z[:, None] if Z.ndim == 1 else Z
        if Z.shape[0] != t.size:
            raise ValueError("disturbance must have one row per breath")
        zz = np.where(np.isfinite(Z), Z, 0.0)[keep]
    nz = zz.shape[1]
    du = np.diff(np.r_[u_before, lev])
    scale_u = float(np.ptp(np.r_[u_before, lev])) or 1.0
    reg = _first_order_sum(tt, st + 10.0, du, 60.0)
    if nz:  # least squares on the approximate kinetics and the disturbances lagged by _TAU_Z0
        zf = np.column_stack([lowpass_irregular(tt, zz[:, j], _TAU_Z0) for j in range(nz)])
        coef = np.linalg.lstsq(np.column_stack([np.ones_like(reg), reg, zf]), yy, rcond=None)[0]
        K0 = float(coef[1])
        theta0 = np.r_[float(coef[0]), K0, 60.0, 10.0, 0.2, 8.0, 0.0, coef[2:], _TAU_Z0,
                       [_TAU_C0] * (co2_rer is not None)]
    else:
        K0 = float(np.polyfit(reg, yy, 1)[0])
        theta0 = np.array([float(np.mean(yy) - K0 * np.mean(reg)), K0, 60.0, 10.0, 0.2, 8.0, 0.0])
    nc = int(bool(nz) and co2_rer is not None)
    lo = np.r_[_LO, [0.0] * nz, [_TAU_Z_BOUNDS[0]] * (bool(nz) + nc)]
    hi = np.r_[_HI, [np.inf] * nz, [_TAU_Z_BOUNDS[1]] * (bool(nz) + nc)]
    theta0 = np.clip(theta0, lo + 1e-6, hi - 1e-6)
    noise = robust_sd(np.diff(yy)) / math.sqrt(2.0)
    f_scale = max(noise, 1e-6)
    z_sd = [float(np.std(zz[:, j])) or 1.0 for j in range(nz)]
    x_scale = np.r_[f_scale, abs(K0) + f_scale / scale_u, 30.0, 5.0, 0.1, 5.0, f_scale,
                    [f_scale / sd for sd in z_sd], [10.0] * (bool(nz) + nc)]

    def solve(fun: Any, starts: Sequence[np.ndarray], fs: float) -> Any:
        best = None
        for th0 in starts:
            sol = least_squares(fun, np.clip(th0, lo + 1e-6, hi - 1e-6), bounds=(lo, hi), loss=loss, f_scale=fs,
                                x_scale=x_scale, method="trf", max_nfev=400)
            if best is None or sol.cost < best.cost:
                best = sol
        return best

    def resid(th: np.ndarray) -> np.ndarray:
        m = model_output(th, tt, st, du, t0_s)
        out = m - yy
        for j in range(nz):
            z = zz[:, j]
            if j == 0 and co2_rer is not None:
                z = z - co2_rer * (lowpass_irregular(tt, m - m[0], th[8 + nz]) - (m - m[0]))
            out += th[7 + j] * lowpass_irregular(tt, z, th[7 + nz])
        return out

    # output error from two starts (phase II short and long): the delay/tau trade-off has local minima
    starts = []
    for tau_start in (40.0, 150.0):
        th0 = theta0.copy()
        th0[2] = tau_start
        starts.append(th0)
    best = solve(resid, starts, f_scale)
    noise_par: tuple[float, float, float] | None = None
    if noise_model:
        for _ in range(max(1, iterations)):
            noise_par = fit_noise_model(tt, resid(best.x), sd_white=noise)
            filt = ou_filter(tt, *noise_par)

            def wresid(th: np.ndarray, filt: Any = filt) -> np.ndarray:
                return innovations(resid(th), filt)

            prev = best.x.copy()
            best = solve(wresid, [best.x, *starts], 1.0)
            if np.allclose(prev, best.x, rtol=1e-4, atol=1e-6):
                break
    r = best.fun
    J = best.jac
    fs = 1.0 if noise_model else f_scale
    # the robust loss reweights: the covariance uses the IRLS weights of the solution (rho'(z) for soft_l1)
    if loss == "linear":
        w = np.ones_like(r)
    else:
        z = (r / fs) ** 2
        w = 1.0 / np.sqrt(1.0 + z) if loss == "soft_l1" else np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(z))
    sw = np.sqrt(w)
    if noise_model:
        Jw = J * sw[:, None]
        s2 = float(np.sum(w * r * r) / max(np.sum(w) - len(theta0), 1.0))
        cov = s2 * np.linalg.pinv(Jw.T @ Jw)
        L = 0
        sigma = noise_par[2] if noise_par else math.nan
    else:
        cov, L = sandwich_covariance(J * sw[:, None], r * sw)
        sigma = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w) - len(theta0), 1.0)))
    extra: dict[str, Any] = {}
    if noise_par is not None:
        filt = ou_filter(tt, *noise_par)
        nu = innovations(resid(best.x), filt)
        extra = {"drift_sd_ml_min": noise_par[0], "drift_tau_s": noise_par[1], "breath_sd_ml_min": noise_par[2],
                 "neg_log_likelihood": float(0.5 * np.sum(np.log(filt[2])) + 0.5 * nu @ nu),
                 "n_parameters": int(best.x.size)}
    if nz:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        extra["disturbance"] = {"gains": [float(x) for x in best.x[7:7 + nz]],
                                "gain_sds": [float(x) for x in sd[7:7 + nz]], "tau_z_s": float(best.x[7 + nz])}
        if nc:
            extra["disturbance"]["tau_co2_lag_s"] = float(best.x[8 + nz])
    return KineticsFit(theta=tuple(float(x) for x in best.x), covariance=tuple(tuple(float(v) for v in row)
                       for row in cov), t0_s=float(t0_s), sigma_ml_min=float(sigma), n_used=int(tt.size),
                       n_breaths=n_all, n_outliers=n_out, n_hyperventilation=n_hv, loss=loss,
                       converged=bool(best.success), bandwidth=L, message=str(best.message), extra=extra)


def fit_with_excess_co2(t_s: ArrayLike, vo2: ArrayLike, vco2: ArrayLike | None, ve: ArrayLike | None,
                        switch_t_s: ArrayLike, levels: ArrayLike, t0_s: float, fit_from_s: float,
                        regressor: tuple[np.ndarray, dict[str, Any]] | None = None,
                        **fit_kw: Any) -> tuple[KineticsFit, dict[str, Any]]:
    """The kinetics fit, with the excess CO2 output as a measured disturbance when the data show it.

    Two nested models are fitted by :func:`fit_vo2_kinetics` (with its noise model): the kinetics alone, and the
    kinetics with the excess CO2 output of :func:`excess_gas_exchange` as a second input (``co2_rer``: its
    metabolic lag modelled).  The second is kept when it lowers the Gaussian negative log-likelihood by more than
    Schwarz's (1978) penalty ``0.5 k ln n`` for its ``k`` extra parameters (``n`` breaths): the Bayesian
    information criterion, the order test of Ljung (1999) sec. 16.4.  Without hyperventilation the extra input
    explains almost nothing (its gain sits at its bound 0) and the first model is kept, unchanged.  ``vco2`` or
    ``ve`` missing: the first model only.  ``regressor``: :func:`excess_gas_exchange`'s result for these breaths
    when the caller has it already (else it is computed here).  Returns ``(fit, info)``."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(vo2, dtype=float)
    kw = {k: v for k, v in fit_kw.items() if k not in ("disturbance", "co2_rer")}
    base = fit_vo2_kinetics(t, y, switch_t_s, levels, t0_s, fit_from_s, ve=ve, **kw)
    info: dict[str, Any] = {"regressor": "excess CO2 output (VCO2 - R VO2)", "used": False}
    if vco2 is None or ve is None or not kw.get("noise_model", True):
        info["why"] = "no VCO2/VE, or no noise model" if vco2 is None or ve is None else "no noise model"
        return base, info
    ex = regressor if regressor is not None else excess_gas_exchange(
        t, y, vco2, ve, switch_t_s, levels, t0_s, kinds=("exco2",), u_before=float(kw.get("u_before", 0.0)))
    if ex is None:
        return base, info
    Z, zi = ex
    try:
        alt = fit_vo2_kinetics(t, y, switch_t_s, levels, t0_s, fit_from_s, ve=ve, disturbance=Z,
                               co2_rer=zi["rer_outside_episodes"], **kw)
    except (ValueError, np.linalg.LinAlgError) as exc:
        info["why"] = f"the fit with the regressor failed: {exc}"
        return base, info
    k = alt.extra["n_parameters"] - base.extra["n_parameters"]
    gain_ll = base.extra["neg_log_likelihood"] - alt.extra["neg_log_likelihood"]
    penalty = 0.5 * k * math.log(max(alt.n_used, 2))
    info.update({"rer": round(zi["rer_outside_episodes"], 4), "log_likelihood_gain": round(gain_ll, 2),
                 "bic_penalty": round(penalty, 2), "used": bool(gain_ll > penalty),
                 **{k2: round(v2, 4) for k2, v2 in (alt.extra.get("disturbance") or {}).items()
                    if isinstance(v2, float)},
                 "gain_ml_min_per_ml_min": [round(x, 4) for x in alt.extra["disturbance"]["gains"]],
                 "without_regressor": {"static_gain_ml_min_per_w": round(base.gain, 4),
                                       "time_constant_s": round(base.tau2_s, 1)}})
    return (alt if info["used"] else base), info


def step_response(theta: ArrayLike, ts: float, n: int = 40) -> np.ndarray:
    """The model's response, sampled as the controller samples it (``y(k)`` the mean over ``[(k-1)T, kT)``), to a
    unit step of ``u`` held from ``t = 0`` (``u(0)`` over ``[0, T)``): ``s[k]`` for ``k = 0..n-1``, baseline and
    initial-condition term left out."""
    th = np.array(theta, dtype=float)
    th[0] = 0.0
    th[6] = 0.0
    sub = 40
    tt = (np.arange(n * sub) + 0.5) * (ts / sub) - ts  # midpoints over [-T, (n-1)T)
    y = model_output(th, tt, np.array([0.0]), np.array([1.0]), 0.0)
    return y.reshape(n, sub).mean(axis=1)


def discretise(theta: ArrayLike, ts: float, nb: int = 4) -> tuple[list[float], list[float], int]:
    """``(A, B, k)``: the fitted model at the controller's sample time (module docstring).  ``k = 1`` (the
    averaging's sample), ``A = [1, -exp(-T / tau2)]``, ``B`` the first ``nb`` taps of ``A(q) H(q)`` with ``H`` the
    sampled impulse response, scaled to the static gain ``K``."""
    th = np.asarray(theta, dtype=float)
    tau2 = float(th[2])
    K = float(th[1])
    a = math.exp(-ts / tau2)
    s = step_response(th, ts, n=nb + 2)
    h = np.diff(np.r_[0.0, s])  # sampled impulse response h[0] = 0 (y(0) is before u(0))
    b = [float(h[j] - a * h[j - 1]) for j in range(1, nb + 1)]
    tot = sum(b)
    if abs(tot) > 1e-12:
        b = [x * K * (1.0 - a) / tot for x in b]
    return [1.0, -a], b, 1


def discrete_covariance(theta: Sequence[float], cov: Sequence[Sequence[float]], ts: float,
                        nb: int = 4) -> tuple[list[float], list[list[float]]]:
    """``(theta_d, P_d)`` of the discrete model's parameters ``(b_1..b_nb, a_1)`` (``A = 1 + a_1 q^-1``) by the
    delta method (Ljung 1999 eq. 9.56) with a central-difference Jacobian in the continuous parameters."""
    th = np.asarray(theta, dtype=float)
    P = np.asarray(cov, dtype=float)

    def vec(x: np.ndarray) -> np.ndarray:
        A, B, _ = discretise(x, ts, nb)
        return np.r_[B, A[1:]]

    v0 = vec(th)
    Jd = np.zeros((v0.size, th.size))
    for i in (1, 2, 3, 4, 5):  # K, tau2, Td, f, tau1 (y0 and c do not enter the dynamics)
        h = 1e-5 * max(abs(th[i]), 1e-3)
        lo = th.copy()
        hi = th.copy()
        lo[i] = max(th[i] - h, _LO[i])
        hi[i] = min(th[i] + h, _HI[i])
        Jd[:, i] = (vec(hi) - vec(lo)) / (hi[i] - lo[i])
    Pd = Jd @ P @ Jd.T
    return [float(x) for x in v0], [[float(x) for x in row] for row in 0.5 * (Pd + Pd.T)]


def sampled_output(theta: ArrayLike, k: np.ndarray, t0: float, ts: float, switch_t: np.ndarray,
                   du: np.ndarray, sub: int = 20) -> np.ndarray:
    """The model's ``T``-averages ``y(k)``, the mean over ``[t0 + (k-1)T, t0 + kT)`` (the controller's samples)."""
    off = (np.arange(sub) + 0.5) * (ts / sub)
    tt = (t0 + (k[:, None] - 1.0) * ts + off[None, :]).ravel()
    return model_output(theta, tt, switch_t, du, t0).reshape(k.size, sub).mean(axis=1)


def _fit_pct(y: np.ndarray, yhat: np.ndarray) -> float:
    """Thesis eq. 2.15: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``."""
    den = float(np.linalg.norm(y - y.mean()))
    return math.nan if den == 0 else 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / den)


@off_loop
def kinetics_design_model(t_s: ArrayLike, vo2: ArrayLike, ve: ArrayLike | None, levels: ArrayLike, t0_s: float,
                          ts: float, ks: Sequence[int], y_avg: Sequence[float], split: float, nb: int = 4,
                          vco2: ArrayLike | None = None, **fit_kw: Any) -> dict[str, Any]:
    """The design model of ``vo2_identification`` from the breaths (issue 15): the kinetics fitted on every breath
    of the input record (``levels[j]`` held over ``[t0 + jT, t0 + (j+1)T)``, 0 before), discretised at ``ts``
    (:func:`discretise`) with the covariance of its ``(b, a)`` (:func:`discrete_covariance`).

    ``fit_pct`` is the validation fit of eq. 2.15 on the controller's samples ``(ks, y_avg)``: the kinetics
    fitted on the breaths of the first ``split`` of the samples, scored on the rest (as Table 5.2 scores ARX).

    ``vco2`` given (with ``ve``): the excess CO2 output enters as a measured disturbance when the data show
    hyperventilation (:func:`fit_with_excess_co2`); the model chosen on the whole record is used for the first
    half too, and ``fit_pct`` scores the kinetics' work-rate response only."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(vo2, dtype=float)
    v = None if ve is None else np.asarray(ve, dtype=float)
    lev = np.asarray(levels, dtype=float)
    sw = t0_s + ts * np.arange(lev.size)
    du = np.diff(np.r_[0.0, lev])
    c = None if vco2 is None else np.asarray(vco2, dtype=float)
    # the regressor once, for the whole record's fit and for its first half's
    ex = None if c is None or v is None or not fit_kw.get("noise_model", True) else excess_gas_exchange(
        t, y, c, v, sw, lev, t0_s, kinds=("exco2",), u_before=float(fit_kw.get("u_before", 0.0)))
    fit, dist_info = fit_with_excess_co2(t, y, c, v, sw, lev, t0_s, t0_s, regressor=ex, **fit_kw)
    kk = np.asarray(ks, dtype=float)
    ya = np.asarray(y_avg, dtype=float)
    n_est = max(int(round(split * kk.size)), 1)
    t_split = t0_s + kk[n_est - 1] * ts
    half_kw = dict(fit_kw)
    if dist_info.get("used"):
        assert ex is not None
        half_kw.update(disturbance=ex[0][t < t_split], co2_rer=ex[1]["rer_outside_episodes"])
    fit_pct = math.nan
    try:
        first = fit_vo2_kinetics(t[t < t_split], y[t < t_split], sw, lev, t0_s, t0_s,
                                 ve=None if v is None else v[t < t_split], **half_kw)
        val = slice(n_est, kk.size)
        fit_pct = _fit_pct(ya[val], sampled_output(first.theta, kk[val], t0_s, ts, sw, du))
    except (ValueError, np.linalg.LinAlgError):
        pass
    A, B, k = discretise(fit.theta, ts, nb)
    theta_d, cov_d = discrete_covariance(fit.theta, fit.covariance, ts, nb)
    K, tau = fit.gain, fit.tau2_s
    gci, tci = fit.ci("K"), fit.ci("tau2")
    cont = {name: round(float(x), 4) for name, x in zip(PARAM_NAMES, fit.theta)}
    sds = {name: round(fit.sd(name), 4) for name in PARAM_NAMES}
    return {
        "method": "ct_kinetics", "estimator": "ct_kinetics", "name": f"ct_kinetics (phase I + delay + phase II), "
        f"discretised at {ts:g} s", "A": [round(x, 6) for x in A], "B": [round(x, 6) for x in B], "k": k,
        "fit_pct": None if not math.isfinite(fit_pct) else round(fit_pct, 2), "converged": fit.converged,
        "static_gain_ml_min_per_w": round(K, 4), "gain_ci": [round(gci[0], 4), round(gci[1], 4)],
        "time_constant_s": round(tau, 1), "time_constant_ci_s": [round(tci[0], 1), round(tci[1], 1)],
        "delay_s": round(fit.param("Td"), 2), "confidence_level": 0.95, "sample_time_s": ts,
        "stable": True, "rise_time_10_90_s": round(math.log(9.0) * tau, 1),
        "theta": theta_d, "covariance": cov_d, "covariance_kind": "whitened prediction error (Kalman, OU drift)"
        if fit_kw.get("noise_model", True) else "HAC sandwich (Newey-West)",
        "y0_ml_min": round(fit.param("y0"), 2), "u0_w": 0.0,
        "continuous": {"theta": cont, "sd": sds, "t0_s": round(t0_s, 3), "n_breaths_used": fit.n_used,
                       "n_breaths": fit.n_breaths, "n_outliers_removed": fit.n_outliers,
                       "n_hyperventilation_removed": fit.n_hyperventilation, "loss": fit.loss,
                       "measured_disturbance": dist_info,
                       "noise": {k2: round(v2, 3) for k2, v2 in fit.extra.items() if k2 in _NOISE_KEYS}},
        "order_choice": "physiological structure (Whipp 1982; Barstow & Mole 1991), fitted on the breaths; "
        f"k = 1 (the averaging's sample), B of {nb} taps covering the {fit.param('Td'):.1f} s delay and phase I",
        "note": "static gain and phase-II time constant with 95 % normal intervals of the continuous fit; "
        "theta/covariance: the discrete (b, a) by the delta method (Ljung 1999 eq. 9.56)",
    }
