"""The design model of a VO2 identification: a Box-Jenkins model of the order Table 5.2's ARX table chose, with
its uncertainty, and the other estimators beside it (issue 15).

Why a prediction-error model for the design model: least squares (thesis eq. 2.14) is biased when the
disturbance is coloured (``prediction_error`` module docstring).  OE and BJ are consistent for any noise colour
as long as the input is independent of the noise (an open-loop PRBS experiment, thesis 5.3.4); BJ also models
the noise (first-order ARMA: the drift and breath noise of eq. 5.2's ``d(t)``), which makes it more efficient
and its white-residual covariance valid.  OE (sandwich covariance, Ljung eq. 9.42) is the fallback when BJ
does not converge.  LS, OE, ARMAX and refined IV (SRIV, RIV) of the same orders are computed on the same data
and reported (``estimators``) as independent checks: they share no code path with BJ's minimisation.

Software: no maintained Python package does these prediction-error estimators with parameter covariance for
this use: ``sysidentpy`` fits NARMAX polynomial models (FROLS, extended least squares for the noise terms) and
reports no covariance of a transfer function's gain; ``python-control`` and ``harold`` have no identification;
``statsmodels`` fits regression with ARMA errors (SARIMAX), which is not an OE/BJ transfer function; the
``sippy`` on PyPI is a SIP telephony stack (the identification toolbox ``SIPPY`` is not packaged there).  So the
estimators are written on ``scipy.optimize.least_squares`` and ``scipy.signal.lfilter``.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from backend.domain.design.arx import estimate_arx, remove_operating_point
from backend.domain.design.prediction_error import (
    Z95,
    PolyModel,
    estimate_armax,
    estimate_bj,
    estimate_oe,
    gain_tau_ci,
    identify_oe,
    static_gain_and_time_constant,
    validation_fit,
)
from backend.domain.design.refined_iv import estimate_riv, estimate_sriv
from backend.domain.runner.loop_guard import off_loop

__all__ = ["DESIGN_ESTIMATOR", "unbiased_design_model", "model_summary", "ls_summary"]

#: the estimator the controller is designed from (test_design_prediction_error.py fails if it is least squares)
DESIGN_ESTIMATOR = "bj"


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def model_summary(m: PolyModel, ts: float) -> dict[str, Any]:
    """A model's polynomials, static gain and time constant with their 95 % intervals (delta method)."""
    ci = gain_tau_ci(m, ts)
    tau = ci["time_constant_s"]
    gci = ci["gain_ci"]
    tci = ci["time_constant_ci_s"]
    assert isinstance(gci, list)
    return {
        "method": m.method, "name": m.name, "A": [round(x, 6) for x in m.plant_den], "B": [round(x, 6) for x in m.B],
        "k": m.k, "C": [round(x, 6) for x in m.C], "D": [round(x, 6) for x in m.D],
        "fit_pct": _r(m.fit_pct, 2), "converged": m.converged,
        "static_gain_ml_min_per_w": _r(float(ci["static_gain"])),  # type: ignore[arg-type]
        "gain_ci": [_r(gci[0]), _r(gci[1])],
        "time_constant_s": _r(tau, 1) if isinstance(tau, float) else None,
        "time_constant_ci_s": [_r(tci[0], 1), _r(tci[1], 1)] if isinstance(tci, list) else None,
        "confidence_level": 0.95,
    }


def ls_summary(u: np.ndarray, y: np.ndarray, nf: int, nb1: int, k: int, ts: float) -> dict[str, Any]:
    """Least-squares ARX of the same orders with its textbook covariance ``sigma^2 (Phi^T Phi)^-1`` (eq. 2.14;
    valid only for white equation error, which is why its interval misses the truth here)."""
    from backend.domain.design.arx import _regressors

    m = estimate_arx(u, y, nf, nb1, k)
    phi, target, _ = _regressors(u, y, nf, nb1, k)
    theta = np.r_[m.B, m.A[1:]]
    r = target - phi @ theta
    s2 = float(r @ r) / max(r.size - theta.size, 1)
    cov = s2 * np.linalg.pinv(phi.T @ phi)
    pm = PolyModel("ls", k, m.B, m.A, theta=tuple(theta), covariance=tuple(tuple(x) for x in cov), sigma2=s2,
                   n_estimation=int(u.size))
    return model_summary(pm, ts)


@off_loop
def unbiased_design_model(u: Sequence[float], y: Sequence[float], orders: Sequence[Sequence[int]], split: float,
                          ts: float, structure: tuple[int, int, int] | None = None) -> dict[str, Any]:
    """``design_model``, ``oe_order_table`` and ``estimators`` (LS, OE, BJ, ARMAX, SRIV, RIV of the design
    model's orders on all samples, with their 95 % intervals).

    Orders: ``structure = (na, nb1, k)`` is the order the ARX table of thesis Table 5.2 chose by validation fit
    (``arx.choose_model``), read as ``(nf, nb1, k)``; without it, the OE table's own choice.  The design model is
    Box-Jenkins of that structure with a first-order ARMA noise model (``C/D``, the drift plus breath noise of
    eq. 5.2's ``d(t)``), estimated on all samples: consistent as OE is, and more efficient (in the Monte Carlo
    of tests/unit/design/test_design_prediction_error.py its gain scatters 16 % against OE's 21 %).  If BJ does
    not converge to a stable model, OE (sandwich covariance) is the design model, said so in ``note``.
    """
    du, dy, u0, y0 = remove_operating_point(u, y)
    ident = identify_oe(du, dy, orders, split=split)
    if structure is not None:
        nf, nb1, k = (max(int(structure[0]), 1), int(structure[1]), int(structure[2]))
        choice = ("the order arx.choose_model picked from the Table 5.2 ARX table (validation fit - "
                  f"{ident.penalty_pct_per_parameter:g} points per parameter), its A read as F")
    else:
        nf, nb1, k = ident.chosen.nf, ident.chosen.nb1, ident.chosen.k
        choice = (f"the OE order of maximal validation fit - {ident.penalty_pct_per_parameter:g} points per "
                  "parameter")
    f: PolyModel | None = None
    note = ""
    try:
        bj = estimate_bj(du, dy, nb1, 1, 1, nf, k)
        if bj.converged:
            f = bj
    except (ValueError, np.linalg.LinAlgError) as exc:
        note = f"Box-Jenkins failed ({exc}); "
    if f is None:
        f = estimate_oe(du, dy, nb1, nf, k)
        note += "Box-Jenkins did not converge to a stable model: output error instead"
    fit = validation_fit(estimate_bj(du[: ident.split_index], dy[: ident.split_index], nb1, 1, 1, nf, k)
                         if f.method == "bj" else estimate_oe(du[: ident.split_index], dy[: ident.split_index],
                                                             nb1, nf, k), du, dy, ident.split_index)
    f = f.with_fit(fit)
    dm = model_summary(f, ts)
    g, tau = static_gain_and_time_constant(f.B, f.plant_den, ts)
    dm.update({
        "sample_time_s": ts, "u0_w": round(u0, 3), "y0_ml_min": round(y0, 2),
        "stable": bool(np.all(np.abs(np.roots(f.plant_den)) < 1.0)) if len(f.plant_den) > 1 else True,
        "rise_time_10_90_s": _r(math.log(9.0) * tau, 1) if tau else None,
        "theta": [float(x) for x in f.theta[: f.nb1 + f.nf]],
        "covariance": [[float(x) for x in row[: f.nb1 + f.nf]] for row in f.covariance[: f.nb1 + f.nf]],
        "covariance_kind": f.covariance_kind, "n_samples": int(du.size), "estimator": f.method,
        "order_choice": choice + "; estimated on all samples (fit_pct: the same estimator on the first part, "
        "scored on the rest, eq. 2.15)",
        "note": (note + "; " if note else "") + "static gain and time constant with 95 % normal intervals "
        "(delta method, Ljung eq. 9.56)",
    })
    if not math.isfinite(g):
        dm["static_gain_ml_min_per_w"] = None
    table = {m.name: _r(m.fit_pct, 1) for m in ident.models}
    est: list[dict[str, Any]] = [ls_summary(du, dy, nf, nb1, k, ts)]
    for fn in (lambda: estimate_oe(du, dy, nb1, nf, k), lambda: f if f.method == "bj" else
               estimate_bj(du, dy, nb1, 1, 1, nf, k), lambda: estimate_armax(du, dy, nf, nb1, 1, k),
               lambda: estimate_sriv(du, dy, nb1, nf, k), lambda: estimate_riv(du, dy, nb1, nf, k)):
        try:
            m = fn()
        except (ValueError, np.linalg.LinAlgError) as exc:  # an estimator that fails is reported, not fatal
            est.append({"error": str(exc)})
            continue
        est.append(model_summary(m, ts))
    return {"design_model": dm, "oe_order_table": table, "estimators": est, "z": Z95}


def dm_row(dm: dict[str, Any]) -> dict[str, Any]:
    keys = ("method", "name", "A", "B", "k", "C", "D", "fit_pct", "converged", "static_gain_ml_min_per_w",
            "gain_ci", "time_constant_s", "time_constant_ci_s", "confidence_level")
    return {k: dm[k] for k in keys if k in dm}
