"""Which VO2 model the controller is designed from, the RST design, the arming rule and the cross-subject
check.

Thesis 5.3.5: the control polynomials come from pole placement (chapter 2) on an identified ARX model, with
A_m
of rise time 200 s and damping 0.9, A_o of 50 s and 0.9, the sampling time set by the 20 s averaging, integral
action and anti-windup (2.3.7-2.3.8); 5.5 suggests a pre-filter (2.3.10) for the noise.  The vector margin
(2.3.11) must be at least 0.5 [9] (thesis 5.4.3: 0.84 in the text, 0.80 in Table 5.3; the toolbox computes
0.802
for eq. 5.2 with eqs. 5.3-5.4, docs/control_toolbox.md).

Model sources (``design_model``):

* ``"patient"``: the model ``vo2_identification`` stored on the patient (``patient["models"]["vo2_model"]``);
* ``"thesis_eq_5_2"``: the thesis's own S_A model, eq. (5.2), ``0.01127 q^-1 / (1 - 0.8602 q^-1)``, which the
  thesis used for *all* its subjects (5.3.5: "R, S and T were always the same polynomials based on a single
  model").  Its units are read as W -> ml/kg/min (docs/vo2.md), so for our ml/min signals B is multiplied by
  the
  patient's body mass (72 kg, S_A's, when the record has none);
* ``"reference:<preset>"``: the model our ``vo2_identification`` identified on a simulated preset
  (:mod:`.vo2_reference_models`);
* ``"custom"``: ``custom_model`` ``{"A", "B", "k"}`` given with the session;
* ``"auto"`` (default): the patient's model when it is usable for control (stable, positive static gain,
  validation fit at least ``min_model_fit_pct``), otherwise eq. (5.2), said so in the results.

Arming rule: a design whose vector margin is below ``min_vector_margin`` (0.5) is refused at ``create_run``
(a 422 through the API, :mod:`.refusal`) unless ``vector_margin_override_reason`` is given; that parameter is
clinician-only (the API answers 403 to anybody else) and the session's creation event records it with the
user.

Cross-subject check (thesis 5.4.3, Fig. 5.7): the designed R, S, T closed around other subjects' models -- the
closed loop's poles (stable when all inside the unit circle) and its vector margin.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from backend.domain.design import polynomials as qp
from backend.domain.design.rst_design import RSTDesign, design_rst, vector_margin

#: thesis eq. (5.2), S_A's arx111 at Ts = 20 s, W -> ml/kg/min
THESIS_EQ_5_2: dict[str, Any] = {"A": [1.0, -0.8602], "B": [0.01127], "k": 1, "sample_time_s": 20.0}
THESIS_SA_MASS_KG = 72.0
#: patient["models"] key written by vo2_identification
VO2_MODEL_KEY = "vo2_model"


def model_static_gain(A: qp.Poly, B: qp.Poly) -> float:
    a1 = qp.value_at_one(A)
    return math.inf if abs(a1) < 1e-12 else qp.value_at_one(B) / a1


def model_is_stable(A: qp.Poly) -> bool:
    a = qp.trim(qp.as_poly(A))
    return a.size == 1 or bool(np.all(np.abs(qp.roots_z(a)) < 1.0))


def model_time_constant_s(A: qp.Poly, sample_time_s: float) -> float | None:
    """Continuous time constant of a first-order A (``-Ts / ln(pole)``), ``None`` otherwise."""
    a = qp.trim(qp.as_poly(A))
    if a.size != 2 or not 0.0 < -a[1] < 1.0:
        return None
    return -sample_time_s / math.log(-a[1])


def thesis_model(body_mass_kg: float | None) -> dict[str, Any]:
    mass = float(body_mass_kg) if body_mass_kg else THESIS_SA_MASS_KG
    return {
        "A": list(THESIS_EQ_5_2["A"]),
        "B": [THESIS_EQ_5_2["B"][0] * mass],
        "k": 1,
        "sample_time_s": 20.0,
        "units": "W -> ml/min",
        "source": f"thesis eq. 5.2 (S_A, ml/kg/min) x {mass:g} kg"
        + ("" if body_mass_kg else " (S_A's mass: the patient record has none)"),
    }


def usability(model: Mapping[str, Any], min_fit_pct: float) -> list[str]:
    """Why a stored model cannot design the controller (empty: usable)."""
    why = []
    try:
        A, B = [float(x) for x in model["A"]], [float(x) for x in model["B"]]
        k = int(model["k"])
    except (KeyError, TypeError, ValueError):
        return ["the stored model lacks A, B or k"]
    if k < 1:
        why.append("its delay k < 1")
    if not model_is_stable(A):
        why.append("its A is unstable")
    g = model_static_gain(A, B)
    if not (math.isfinite(g) and g > 0.0):
        why.append(f"its static gain {g:.3g} is not positive")
    fit = model.get("fit_pct")
    if fit is None or not float(fit) >= min_fit_pct:
        why.append(
            f"its validation fit {fit} % is below {min_fit_pct:g} % (thesis 5.4.1: S_B, S_D's fits were "
            "'mostly negative')"
        )
    return why


def choose_design_model(
    source: str,
    patient: Mapping[str, Any],
    custom: Mapping[str, Any] | None,
    min_fit_pct: float,
    reference_models: Mapping[str, Mapping[str, Any]],
) -> tuple[dict[str, Any], list[str]]:
    """``(model, notes)`` for ``design_model = source`` (module docstring); ValueError with a reason if none."""
    notes: list[str] = []
    stored = (patient.get("models") or {}).get(VO2_MODEL_KEY)
    if source == "custom":
        if not custom:
            raise ValueError("design_model 'custom' needs custom_model {'A', 'B', 'k'}")
        m = {**dict(custom), "source": "custom_model parameter"}
    elif source == "patient":
        if not isinstance(stored, Mapping):
            raise ValueError("the patient has no VO2 model on record: run vo2_identification first")
        why = usability(stored, min_fit_pct)
        if why:
            raise ValueError("the patient's VO2 model is not usable for control: " + "; ".join(why))
        m = {
            **dict(stored),
            "source": f"patient record (vo2_identification session {stored.get('session_id')})",
        }
    elif source == "thesis_eq_5_2":
        m = thesis_model(patient.get("body_mass_kg"))
    elif source.startswith("reference:"):
        key = source.split(":", 1)[1]
        if key not in reference_models:
            raise ValueError(f"no reference model {key!r}; known: {sorted(reference_models)}")
        m = {**dict(reference_models[key]), "source": f"reference model of {key} (vo2_reference_models)"}
    elif source == "auto":
        why = usability(stored, min_fit_pct) if isinstance(stored, Mapping) else ["none on record"]
        if isinstance(stored, Mapping) and not why:
            m = {
                **dict(stored),
                "source": f"patient record (vo2_identification session {stored.get('session_id')})",
            }
        else:
            m = thesis_model(patient.get("body_mass_kg"))
            notes.append(
                "the patient's VO2 model was not used (" + "; ".join(why) + "): designed from thesis eq. 5.2 "
                "as the thesis did for every subject (5.3.5)"
            )
    else:
        raise ValueError(f"unknown design_model {source!r}")
    for key in ("A", "B", "k"):
        if key not in m:
            raise ValueError(f"the model lacks {key}")
    m["A"] = [float(x) for x in m["A"]]
    m["B"] = [float(x) for x in m["B"]]
    m["k"] = int(m["k"])
    return m, notes


def design_controller(
    model: Mapping[str, Any],
    *,
    sample_time_s: float,
    am_rise_time_s: float,
    am_damping: float,
    ao_rise_time_s: float,
    ao_damping: float,
    prefilter: tuple[float, float] | None,
) -> RSTDesign:
    """Pole placement with integral action (thesis 2.3.4-2.3.10, 5.3.5)."""
    ts = float(model.get("sample_time_s", sample_time_s))
    if abs(ts - sample_time_s) > 1e-9:
        raise ValueError(
            f"the model was identified at Ts = {ts:g} s, the averaging period is {sample_time_s:g} s"
        )
    af = None if prefilter is None else {"rise_time_s": prefilter[0], "damping": prefilter[1]}
    return design_rst(
        model["A"],
        model["B"],
        int(model["k"]),
        {"rise_time_s": am_rise_time_s, "damping": am_damping},
        {"rise_time_s": ao_rise_time_s, "damping": ao_damping},
        sample_time_s,
        integral=True,
        Af=af,
    )


def closed_loop_check(design: RSTDesign, A: qp.Poly, B: qp.Poly, k: int) -> dict[str, Any]:
    """The designed R, S closed around plant ``(A, B, k)``: poles of ``A R + q^-k B S`` and the vector margin."""
    a, b = qp.as_poly(A), qp.as_poly(B)
    char = qp.padd(qp.pmul(a, design.R), qp.pmul(qp.delay(b, int(k)), design.S))
    roots = qp.roots_z(qp.trim(char))
    radius = float(np.max(np.abs(roots))) if roots.size else 0.0
    stable = radius < 1.0
    vm = None
    if stable:
        vm, _ = vector_margin(a, b, int(k), design.R, design.S, design.sample_time_s, n_grid=4000)
    return {
        "stable": stable,
        "max_pole_radius": round(radius, 4),
        "vector_margin": None if vm is None else round(float(vm), 4),
        "static_gain_ml_min_per_w": round(model_static_gain(a, b), 4),
    }


def cross_subject_check(
    design: RSTDesign, models: Sequence[tuple[str, Mapping[str, Any]]]
) -> list[dict[str, Any]]:
    """Thesis 5.4.3 / Fig. 5.7 for each ``(label, {"A", "B", "k"})``."""
    out: list[dict[str, Any]] = []
    for label, m in models:
        try:
            row = closed_loop_check(design, m["A"], m["B"], int(m["k"]))
        except (KeyError, TypeError, ValueError) as exc:
            out.append({"model": label, "error": str(exc)})
            continue
        out.append(
            {
                "model": label,
                "A": [round(float(x), 5) for x in m["A"]],
                "B": [round(float(x), 5) for x in m["B"]],
                "k": int(m["k"]),
                **row,
                **({"fit_pct": m["fit_pct"]} if m.get("fit_pct") is not None else {}),
            }
        )
    return out


# ---------------------------------------------------------------------------------------------- uncertainty


def closed_loop_rise_time_s(design: RSTDesign, A: qp.Poly, B: qp.Poly, k: int, prefilter: bool = False,
                            n: int = 200) -> float | None:
    """10-90 % rise time of the designed loop's step response on plant ``(A, B, k)``:
    ``y/r = F q^-k B T / (A R + q^-k B S)`` (thesis eq. 2.20; ``F = lambda_f A_m / A_f`` with the pre-filter,
    eq. 2.45), on the sample grid with linear interpolation (as ``vo2_results.rise_times``).  None if the step
    response never reaches 90 % of its final value in ``n`` samples."""
    from scipy.signal import lfilter

    a, b = qp.as_poly(A), qp.as_poly(B)
    num = qp.pmul(qp.delay(b, int(k)), design.T)
    den = qp.padd(qp.pmul(a, design.R), qp.pmul(qp.delay(b, int(k)), design.S))
    if prefilter and design.prefilter_num and design.prefilter_den:
        num = qp.pmul(num, design.prefilter_num)
        den = qp.pmul(den, design.prefilter_den)
    step = lfilter(num, den, np.ones(n))
    final = float(qp.value_at_one(num)) / float(qp.value_at_one(den))
    if not math.isfinite(final) or abs(final) < 1e-12:
        return None
    z = step / final
    ts = design.sample_time_s

    def cross(level: float) -> float | None:
        for j, v in enumerate(z):
            if v >= level:
                if j == 0:
                    return 0.0
                return (j - 1 + (level - z[j - 1]) / (v - z[j - 1])) * ts
        return None

    t10, t90 = cross(0.1), cross(0.9)
    return None if t10 is None or t90 is None else float(t90 - t10)


def confidence_region_points(theta: Sequence[float], cov: Sequence[Sequence[float]], level: float = 0.95,
                             ring: int = 16) -> list[np.ndarray]:
    """Points on the boundary of the ``level`` confidence ellipsoid ``(th - theta)^T P^-1 (th - theta) <= chi2_p``
    (Ljung 1999 eq. 9.56's normal approximation): both ends of each principal axis, and for two parameters a
    ring of ``ring`` points (the whole boundary of the ellipse, so that no direction is missed)."""
    from scipy.stats import chi2

    th = np.asarray(theta, dtype=float)
    P = np.asarray(cov, dtype=float).reshape(th.size, th.size)
    P = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(P)
    w = np.clip(w, 0.0, None)
    r = math.sqrt(float(chi2.ppf(level, th.size)))
    L = V @ np.diag(np.sqrt(w))
    pts = []
    for i in range(th.size):
        for s in (-1.0, 1.0):
            e = np.zeros(th.size)
            e[i] = s * r
            pts.append(th + L @ e)
    if th.size == 2:
        for j in range(ring):
            ang = 2 * math.pi * (j + 0.5) / ring
            pts.append(th + L @ (r * np.array([math.cos(ang), math.sin(ang)])))
    return pts


def uncertainty_check(design: RSTDesign, model: Mapping[str, Any], band: float, prefilter: bool = False,
                      level: float = 0.95) -> dict[str, Any]:
    """The arming rule's robustness part (issue 15): over the model's confidence region the designed loop must
    be stable and its 10-90 % rise time within ``band`` (a fraction) of the nominal loop's.

    The region is the ``level`` ellipsoid of the stored parameters ``theta = (b_0.., f_1..)`` with their
    covariance (``design/unbiased.py``); the loop is checked at its boundary points (an ellipse of 16 points for
    a first-order model, the principal-axis ends otherwise) and at the nominal model.  A model without a
    covariance (thesis eq. 5.2, a reference or custom model) cannot be checked: ``checked`` is False.
    """
    theta, cov = model.get("theta"), model.get("covariance")
    nominal = closed_loop_rise_time_s(design, design.A, design.B, design.delay, prefilter)
    out: dict[str, Any] = {"checked": False, "band_fraction": band, "level": level,
                           "nominal_rise_time_s": None if nominal is None else round(nominal, 1)}
    if not theta or not cov:
        out["passed"] = True
        out["reason"] = "the design model has no parameter covariance (only an identified model has one)"
        return out
    nb1 = len(model["B"])
    k = int(model["k"])
    pts = confidence_region_points(theta, cov, level)
    worst_radius, rises, n_unstable = 0.0, [], 0
    for th in pts:
        B, A = th[:nb1], np.r_[1.0, th[nb1:]]
        char = qp.padd(qp.pmul(A, design.R), qp.pmul(qp.delay(B, k), design.S))
        radius = float(np.max(np.abs(qp.roots_z(qp.trim(char)))))
        worst_radius = max(worst_radius, radius)
        if radius >= 1.0:
            n_unstable += 1
            continue
        rt = closed_loop_rise_time_s(design, A, B, k, prefilter)
        rises.append(math.inf if rt is None else float(rt))
    lo = (1.0 - band) * float(nominal) if nominal else None
    hi = (1.0 + band) * float(nominal) if nominal else None
    fin = [r for r in rises if math.isfinite(r)]
    in_band = nominal is not None and len(fin) == len(rises) and all(lo <= r <= hi for r in fin)  # type: ignore[operator]
    out.update({
        "checked": True, "n_points": len(pts), "n_unstable": n_unstable,
        "max_pole_radius": round(worst_radius, 4),
        "rise_time_range_s": [round(min(fin), 1), round(max(fin), 1)] if fin else None,
        "rise_time_band_s": [round(lo, 1), round(hi, 1)] if lo is not None and hi is not None else None,
        "passed": bool(n_unstable == 0 and in_band),
    })
    if not out["passed"]:
        why = []
        if n_unstable:
            why.append(f"{n_unstable} of {len(pts)} models of the {level:.0%} confidence region make the loop "
                       "unstable")
        if not in_band:
            why.append(f"the rise time over the region ({out['rise_time_range_s']} s) leaves the band "
                       f"{out['rise_time_band_s']} s (nominal {out['nominal_rise_time_s']} s +-{band:.0%})")
        out["reason"] = "; ".join(why)
    return out
