"""Benchmark (issue 15): the bias of the VO2 design model and the closed loop designed on it, against the simulator.

For each preset S_A..S_E and each seed: a ``vo2_identification`` session, then a ``vo2_control`` session designed
on the model it stored (``design_model = "patient"``), both through ``rehabloop simulate``'s code path (the real
runner, the composite Lokomat + gas-analyser station, a temporary SQLite database).  Printed per run and as
medians per preset:

- the design model's (the continuous-time kinetics fitted on the breaths, ``design/vo2_kinetics_fit.py``; the
  discrete Box-Jenkins model of ``design/unbiased.py`` beside it) static gain and time constant against the
  simulator's truth: the gain a reference-input model should have (kinetics gain x the inner loop's true W per
  reference W, ``sim_truth.expected_model_static_gain_ml_min_per_w``) and the subject's phase-II ``tau2``;
- least squares (arx111, thesis eq. 2.14) beside it, and whether the 95 % intervals contain the truth;
- the composite-station check: OE with the *true* work rate as input against the kinetics gain;
- the closed loop's measured 10-90 % rise time against the design (``rise_time_s.designed``);
- whether the design model took the excess CO2 output as a measured disturbance (hyperventilation, S_B/S_D), and
  its gain and time constant without it (the fit before).

The rise time is given three ways: the first 10 % / 90 % crossings (``rise_time_s.measured``), the fitted step
response (``measured_fit``, ``analysis/step_response_fit.py``; for S_B/S_D the disturbance-corrected one), and, for
diagnosis, the first crossings on the window means of the breaths' noise-free kinetics VO2.  A loop that never
reaches 90 % counts as the slowest in the medians, not as missing.

``--no-control`` runs the identification only (enough for the gain and time constant).

``--truth-rise`` (S_B/S_D, issue 15): beside the raw rise time and the results' ``disturbance_corrected`` one,
two figures from the simulator's truth, for diagnosis only (never an input of the protocol):

- ``truth``: the measured 20 s VO2 less the loop's response to ``d``, ``d`` the window means of the VO2 the
  episodes really added to each breath (``Breath.hyperventilation_vo2_ml_min``, logged from the simulated
  breaths), the response computed as the results compute it from their estimate (the nominal loop through the
  controller's limits, ``vo2_control_results.corrected_rows``; ``truth_linear``: ``S_yp(q) d`` alone);
- ``no episodes``: a second control session with the same controller, seed and subject but no episodes (the
  episode rate set to 0 in the bench process): the loop itself, without the disturbance, on another noise draw.

    .venv/bin/python -m bench.bench_vo2_identification_bias [--seeds 5] [--presets vo2_sa,vo2_sb] [--json out.json]
    .venv/bin/python -m bench.bench_vo2_identification_bias --from-json out.json   # table from saved runs
    .venv/bin/python -m bench.bench_vo2_identification_bias --structural   # noise-free structural check (~10 s)
    .venv/bin/python -m bench.bench_vo2_identification_bias --monte-carlo 16   # the estimator's spread (~2 min)
    .venv/bin/python -m bench.bench_vo2_identification_bias --presets vo2_sb --truth-rise   # issue 15's rise times
    .venv/bin/python -m bench.bench_vo2_identification_bias --no-control --noise none   # no VO2 noise at all

Wall time: about 30 s per preset and seed on one core (a 2600 s identification and a 2200 s control session).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from bench.bench_vo2_visit import PRESETS, _settings
from backend.domain.design.prediction_error import estimate_oe, gain_tau_ci
from backend.domain.protocols.vo2_control_results import corrected_rows, design_from_event, window_means
from backend.domain.protocols.vo2_results import rise_times
from backend.services.simulate import simulate_session
from sim_devices.vo2.breathing import Breath, BreathingPattern


def _pct(x: float | None, ref: float | None) -> float | None:
    if x is None or ref is None or ref == 0:
        return None
    return 100.0 * (x / ref - 1.0)


def true_input_oe(res: dict[str, Any]) -> dict[str, Any] | None:
    """OE(1,1,1) with the simulator's true work rate per period as input (the composite-station check)."""
    st = res.get("sim_truth") or res.get("simulator_truth") or {}
    tw = st.get("true_work_rate_w")
    y = (res.get("data") or {}).get("y_ml_min")
    if not tw or not y:
        return None
    n = min(len(tw), len(y))
    yy = np.array([np.nan if v is None else v for v in y[:n]], dtype=float)
    uu = np.asarray(tw[:n], dtype=float)
    ok = np.isfinite(yy)
    if ok.sum() < 30 or not ok.all():
        return None
    m = estimate_oe(uu - uu.mean(), yy - yy.mean(), 1, 1, 1)
    ci = gain_tau_ci(m, 20.0)
    return {"gain": ci["static_gain"], "tau": ci["time_constant_s"]}


@contextmanager
def breath_truth_log() -> Iterator[list[tuple[float, float, float, float]]]:
    """Log ``(t, measured VO2, the episodes' true VO2, the kinetics' noise-free VO2)`` of every simulated breath
    while inside (diagnosis only: the fast-clock station runs in this process)."""
    log: list[tuple[float, float, float, float]] = []
    orig = BreathingPattern._finish_breath

    def finish(self: BreathingPattern, t_end: float, kin: Any) -> Breath:
        b = orig(self, t_end, kin)
        log.append((b.t_s, b.vo2_ml_min, b.hyperventilation_vo2_ml_min, b.vo2_true_ml_min))
        return b

    BreathingPattern._finish_breath = finish  # type: ignore[method-assign]
    try:
        yield log
    finally:
        BreathingPattern._finish_breath = orig  # type: ignore[method-assign]


@contextmanager
def no_episodes() -> Iterator[None]:
    """No hyperventilation episode starts while inside (the episode rate 0 in this process)."""
    orig = BreathingPattern.episode_rate_per_min
    BreathingPattern.episode_rate_per_min = lambda self, walking, walking_time_s: 0.0  # type: ignore[method-assign]
    try:
        yield
    finally:
        BreathingPattern.episode_rate_per_min = orig  # type: ignore[method-assign]


#: ``--noise``: which of the simulator's VO2 noise sources stay on (diagnosis: where the per-run scatter and the
#: median's offset come from); the follower's effort, the breath timing and the episodes stay as they are
NOISE_KINDS = ("all", "none", "drift", "breath")


@contextmanager
def noise_sources(kind: str) -> Iterator[None]:
    """While inside, the simulated subjects have only the noise ``kind`` names: ``drift`` keeps the slow
    disturbance d(t) of the kinetics (``drift_sd_ml_min``), ``breath`` keeps the breath-by-breath noise, artefacts
    and dropouts (``BreathingParams``), ``none`` neither, ``all`` both (nothing patched)."""
    from dataclasses import replace
    from unittest.mock import patch

    from sim_devices.vo2.kinetics import Vo2Kinetics

    if kind == "all":
        yield
        return
    k_init, b_init = Vo2Kinetics.__init__, BreathingPattern.__init__

    def kinetics_init(self: Vo2Kinetics, params: Any, rng: Any = None) -> None:
        k_init(self, params if kind == "drift" else replace(params, drift_sd_ml_min=0.0), rng)

    def breathing_init(self: BreathingPattern, params: Any, rng: Any) -> None:
        quiet = replace(params, vo2_noise_sd_ml_min=0.0, vo2_noise_cv=0.0, artefact_probability=0.0,
                        dropout_probability=0.0)
        b_init(self, params if kind == "breath" else quiet, rng)

    with patch.object(Vo2Kinetics, "__init__", kinetics_init), patch.object(BreathingPattern, "__init__",
                                                                             breathing_init):
        yield


def window_rows(c: dict[str, Any]) -> list[dict[str, Any]]:
    """The control results' windows as the rows ``rise_times`` reads."""
    w = c.get("windows") or {}
    return [dict(zip(w, vals)) for vals in zip(*w.values())]


def noise_free_rise(c: dict[str, Any], log: list[tuple[float, float, float, float]], ts: float = 20.0) -> float | None:
    """The control session's 10-90 % rise time (first crossings, as ``rise_times`` reads them) on the window means
    of the breaths' noise-free kinetics VO2 (``Breath.vo2_true_ml_min``): the loop's own rise, without the breath
    noise that biases the first crossings early (diagnosis only; the episodes are not in it either)."""
    rows = window_rows(c)
    if not rows or not log:
        return None
    t = np.array([x[0] for x in log])
    clean = window_means(t, np.array([x[3] for x in log]), [r["t_s"] for r in rows], ts)
    rows_clean = [dict(r, vo2_ml_min=None if r["vo2_ml_min"] is None else v) for r, v in zip(rows, clean)]
    designed = (c.get("rise_time_s") or {}).get("designed", 200.0)
    return rise_times(rows_clean, ts, designed, fit=False)["measured"]


def truth_rise(c: dict[str, Any], log: list[tuple[float, float, float, float]], ts: float = 20.0) -> dict[str, Any]:
    """Rise times of a control session from the simulator's breath truth (module docstring): ``truth`` (the
    measured VO2 less the nominal loop's response to the true episode VO2, through the controller's limits as
    ``disturbance_corrected.measured``), ``truth_linear`` (less ``S_yp`` of it, no saturation), ``minus_d`` (less the
    true episode VO2 itself, without
    the loop's reaction to it: the wrong correction, for comparison); and the RMS difference between the window
    means of the logged breaths and the recorded windows (the log's times match the record's)."""
    rows = window_rows(c)
    if not rows or not log:
        return {}
    dm, des = c.get("design_model") or {}, c.get("design")
    if not des:
        return {}
    d = design_from_event({"A": dm["A"], "B": dm["B"], "design": des})
    t = np.array([x[0] for x in log])
    x_true = window_means(t, np.array([x[2] for x in log]), [r["t_s"] for r in rows], ts)
    y_log = window_means(t, np.array([x[1] for x in log]), [r["t_s"] for r in rows], ts)
    loop = [i for i, r in enumerate(rows) if r["phase"] in ("armed", "active") and r["vo2_ml_min"] is not None]
    check = float(np.sqrt(np.mean([(rows[i]["vo2_ml_min"] - y_log[i]) ** 2 for i in loop]))) if loop else None
    minus = [dict(r, vo2_ml_min=None if r["vo2_ml_min"] is None else r["vo2_ml_min"] - (
        x if r["phase"] in ("armed", "active") else 0.0)) for r, x in zip(rows, x_true)]
    designed = (c.get("rise_time_s") or {}).get("designed", 200.0)
    ctl = c.get("controller") or {}
    lim = ctl.get("limits_w") or [0.0, float("inf")]
    sat = corrected_rows(rows, x_true, d, (float(lim[0]), float(lim[1])), bool(ctl.get("anti_windup", True)),
                         bool(ctl.get("prefilter", False)))
    return {"truth": rise_times(sat, ts, designed, fit=False)["measured"],
            "truth_linear": rise_times(corrected_rows(rows, x_true, d), ts, designed, fit=False)["measured"],
            "minus_d": rise_times(minus, ts, designed, fit=False)["measured"],
            "episode_vo2_max_ml_min": round(max(x_true[i] for i in loop), 1) if loop else None,
            "log_vs_record_rms_ml_min": None if check is None else round(check, 2)}


def one(settings: Any, preset: str, seed: int, control: bool, params: dict[str, Any] | None = None,
        truth: bool = False) -> dict[str, Any]:
    t0 = time.perf_counter()
    ident = simulate_session(settings, "vo2_identification", preset=preset, seed=seed, params=params)["results"]
    st = ident.get("sim_truth") or ident.get("simulator_truth") or {}
    dm = ident.get("design_model") or {}
    ls: dict[str, Any] = next((e for e in ident.get("estimators", []) if e.get("method") == "ls"), {})
    row: dict[str, Any] = {
        "preset": preset, "seed": seed,
        "true_gain": st.get("expected_model_static_gain_ml_min_per_w"), "true_tau": st.get("tau2_s"),
        "kinetics_gain": st.get("vo2_gain_ml_min_per_w"),
        "inner_loop": st.get("inner_loop_gain_true_w_per_reference_w"),
        "feedback_estimate": ident.get("feedback_estimate"),
        "design": dm.get("name"), "gain": dm.get("static_gain_ml_min_per_w"), "gain_ci": dm.get("gain_ci"),
        "tau": dm.get("time_constant_s"), "tau_ci": dm.get("time_constant_ci_s"), "fit": dm.get("fit_pct"),
        "ls_gain": ls.get("static_gain_ml_min_per_w"), "ls_tau": ls.get("time_constant_s"),
        "bj_gain": (dm.get("bj_design_model") or {}).get("static_gain_ml_min_per_w"),
        "bj_tau": (dm.get("bj_design_model") or {}).get("time_constant_s"),
        "tau_sd_ci": dm.get("time_constant_ci_s"), "continuous": dm.get("continuous"),
        "excess_co2": ((dm.get("continuous") or {}).get("measured_disturbance") or {}),
        "estimators": {e.get("method"): e.get("static_gain_ml_min_per_w") for e in ident.get("estimators", [])},
        "true_input": true_input_oe(ident),
        "raw": {"u_w": (ident.get("data") or {}).get("u_w"), "y_ml_min": (ident.get("data") or {}).get("y_ml_min"),
                "true_w": st.get("true_work_rate_w"), "sim_truth": {k: v for k, v in st.items()
                                                                     if k != "true_work_rate_w"}},
    }
    if control and dm:
        cparams = {"design_model": "patient", "min_model_fit_pct": -100.0,
                  "robustness_override_reason": "bench: measure every preset's loop"}
        if params and "feedback_estimate" in params:
            cparams["feedback_estimate"] = params["feedback_estimate"]
        try:
            with breath_truth_log() as log:
                out = simulate_session(settings, "vo2_control", preset=preset, seed=seed, params=cparams)
        except ValueError as exc:  # refused at creation (a 422 through the API): no usable model
            row.update({"control_state": f"refused: {exc}"[:300], "wall_s": round(time.perf_counter() - t0, 1)})
            return row
        c = out["results"]
        rt = c.get("rise_time_s") or {}
        dc = rt.get("disturbance_corrected") or {}
        row.update({"control_state": out["state"], "rise_measured": rt.get("measured"),
                    "rise_designed": rt.get("designed"), "rise_ideal": rt.get("ideal"),
                    "rise_fit": rt.get("measured_fit"), "rise_noise_free": noise_free_rise(c, log),
                    "corrected": bool(dc), "rise_corrected": dc.get("measured"),
                    "rise_corrected_fit": dc.get("measured_fit"), "rise_corrected_linear": dc.get("measured_linear"),
                    "saturation": (c.get("saturation") or {}).get("fraction_of_active_periods"),
                    "overshoot": (c.get("tracking") or {}).get("overshoot_pct"),
                    "arming": (c.get("arming") or {}).get("uncertainty", {}).get("passed")})
        if truth:
            row["rise_truth"] = truth_rise(c, log)
            with no_episodes():
                c0 = simulate_session(settings, "vo2_control", preset=preset, seed=seed, params=cparams)["results"]
            rt0 = c0.get("rise_time_s") or {}
            row["rise_no_episodes"] = rt0.get("measured")
            row["rise_no_episodes_corrected"] = (rt0.get("disturbance_corrected") or {}).get("measured")
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    return row


def structural_limit() -> None:
    """Noise-free: the presets' kinetics (no drift, no breaths, true work rate = the PRBS) averaged over 20 s,
    and prediction-error fits of several structures (with an output offset, exact for a true first-order plant):
    the bias a model structure has before any noise (phase I's fast 20 %, the 10 s delay)."""
    from dataclasses import replace

    from sim_devices.vo2.kinetics import Vo2Kinetics
    from sim_devices.vo2.subjects import SUBJECTS

    print("\nnoise-free structural check: gain / time-constant error of each structure (nf, nb1, k) against the "
          "kinetics gain and tau2 (thesis PRBS: holds 40-200 s, 25/50 % of the maximum, 90 samples, 3 sequences)")
    structures = ((1, 1, 1), (1, 2, 1), (2, 2, 1), (2, 3, 1))
    print("| preset | " + " | ".join(f"oe{nb}{nf}{k}" for nf, nb, k in structures) + " |")
    print("|---|" + "---|" * len(structures))
    for sid, subj in SUBJECTS.items():
        p = replace(subj.kinetics, drift_sd_ml_min=0.0)
        cells = []
        for nf, nb, k in structures:
            ge, te = [], []
            for seq in range(3):
                rng = np.random.default_rng(seq)
                lev: list[int] = []
                level = int(rng.integers(2))
                while len(lev) < 100:
                    lev += [level] * int(rng.integers(2, 11))
                    level = 1 - level
                u = np.where(np.array(lev[:100]) == 1, 0.5, 0.25) * subj.max_work_rate_w
                kin = Vo2Kinetics(p)
                kin.reset(0.0, float(u[0]), True)
                ys = []
                for uk in u:
                    acc = 0.0
                    for _ in range(40):
                        kin.step(0.5, float(uk), True)
                        acc += kin.vo2_ml_min * 0.5
                    ys.append(acc / 20.0)
                uu, yy = u[10:99], np.array(ys[9:98])  # y(k): the mean over the period before u(k)
                m = estimate_oe(uu - uu.mean(), yy - yy.mean(), nb, nf, k, offset=True)
                ci = gain_tau_ci(m, 20.0)
                ge.append(_pct(float(ci["static_gain"]), p.gain_ml_min_per_w))  # type: ignore[arg-type]
                tau = ci["time_constant_s"]
                te.append(_pct(float(tau), p.tau2_s) if isinstance(tau, float) else None)
            cells.append(f"{_fmt(_med(ge), 0)} / {_fmt(_med(te), 0)} %")
        print(f"| {sid} | " + " | ".join(cells) + " |")


def monte_carlo(runs: int) -> None:
    """The kinetics estimator on synthetic breaths of its own structure (S_A's parameters, a thesis PRBS, breaths
    every ~3.1 s, an Ornstein-Uhlenbeck drift of SD 12 ml/min and 150 s, white breath noise 17 ml/min): its bias,
    its spread per run and the SD it reports, with and without the noise model (what one record allows)."""
    from backend.domain.design import vo2_kinetics_fit as vk

    truth = (450.0, 5.7, 132.0, 10.0, 0.2, 8.0, 0.0)
    t0, T = 600.0, 20.0
    rng0 = np.random.default_rng(0)
    lev: list[int] = []
    level = 0
    while len(lev) < 100:
        lev += [level] * int(rng0.integers(2, 11))
        level = 1 - level
    u = np.where(np.array(lev[:100]) == 1, 49.0, 24.5)
    sw = t0 + T * np.arange(u.size)
    tb = t0 + np.cumsum(rng0.gamma(25.0, 3.1 / 25.0, size=700))
    tb = tb[tb < t0 + 2000.0]
    clean = vk.model_output(truth, tb - 1.55, sw, np.diff(np.r_[0.0, u]), t0)
    print(f"\nMonte Carlo, {runs} runs: | estimator | gain error median | gain SD | tau error median | tau SD | "
          "reported SD gain / tau |")
    for nm in (True, False):
        res = []
        c0 = time.process_time()
        for rep in range(runs):
            rng = np.random.default_rng(rep)
            d = vk.ou_sample_path(tb, 12.0, 150.0, rng)
            f = vk.fit_vo2_kinetics(tb, clean + d + 17.0 * rng.normal(size=tb.size), sw, u, t0, t0,
                                    noise_model=nm, detect_hyperventilation=False)
            res.append((100 * (f.gain / 5.7 - 1), 100 * (f.tau2_s / 132 - 1), 100 * f.sd("K") / 5.7,
                        100 * f.sd("tau2") / 132))
        r = np.array(res)
        print(f"| {'noise model' if nm else 'output error'} | {np.median(r[:, 0]):+.1f} % | {r[:, 0].std():.1f} % | "
              f"{np.median(r[:, 1]):+.1f} % | {r[:, 1].std():.1f} % | {r[:, 2].mean():.1f} / {r[:, 3].mean():.1f} % "
              f"| ({time.process_time() - c0:.0f} s CPU)")


def _excess_co2(x: dict[str, Any]) -> str:
    """Whether the design model took the excess CO2 output as a measured disturbance (BIC), and without it."""
    if not x:
        return "-"
    wo = x.get("without_regressor") or {}
    return (f"{'used' if x.get('used') else 'not used'} (log-likelihood gain {x.get('log_likelihood_gain')} vs "
            f"penalty {x.get('bic_penalty')}; without it gain {wo.get('static_gain_ml_min_per_w')}, tau "
            f"{wo.get('time_constant_s')})")


def _rise_err(r: dict[str, Any], key: str) -> float | None:
    """A run's rise-time error vs the design, %; ``inf`` when its control session ran but never reached 90 % (a
    loop too slow to measure counts as the slowest, not as missing); ``None`` without a control session."""
    if r.get("rise_designed") is None or key not in r:
        return None
    v = r.get(key)
    return math.inf if v is None else _pct(v, r["rise_designed"])


def _n_loops(xs: list[float | None]) -> str:
    v = [x for x in xs if x is not None]
    return f"{len(v)} loops, {sum(1 for x in v if math.isinf(x))} never at 90 %"


def _group(r: dict[str, Any]) -> str:
    """A table row's label: the preset, and the noise sources kept when not all (``--noise``)."""
    noise = r.get("noise", "all")
    return r["preset"] if noise == "all" else f"{r['preset']} (noise: {noise})"


def _med(xs: list[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return statistics.median(v) if v else None


def _fmt(x: float | None, nd: int = 1, sign: bool = True) -> str:
    if x is None:
        return "-"
    return f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}"


def table(rows: list[dict[str, Any]]) -> None:
    print("\nper run: gain (OE design model) vs truth, tau vs tau2, LS gain error, rise time measured/designed")
    for r in rows:
        ti = r.get("true_input") or {}
        print(f"  {r['preset']} seed {r['seed']}: {r.get('design')} gain {_fmt(r['gain'], 3, False)} "
              f"CI {r['gain_ci']} truth {r['true_gain']} ({_fmt(_pct(r['gain'], r['true_gain']))} %), tau "
              f"{r['tau']} CI {r['tau_ci']} tau2 {r['true_tau']} ({_fmt(_pct(r['tau'], r['true_tau']))} %); LS "
              f"{_fmt(_pct(r['ls_gain'], r['true_gain']))} %; true-input OE gain "
              f"{_fmt(_pct(ti.get('gain'), r['kinetics_gain']))} % of kinetics gain; rise "
              f"{r.get('rise_measured')} / {r.get('rise_designed')} s; excess-CO2 input "
              f"{_excess_co2(r.get('excess_co2') or (r.get('continuous') or {}).get('measured_disturbance') or {})}")
    truth_table(rows)
    print("\n| preset | runs | design-model gain error (median) | design-model tau error (median) | gain CI covers "
          "truth | tau CI covers tau2 | BJ (20 s) gain / tau error (median) | LS gain error (median) | true-input OE "
          "gain vs kinetics gain | rise time error vs design (median; first crossings) | rise time error, fitted "
          "step response (median; corrected where the model has the episodes; not reached = slowest) | rise time "
          "error on the noise-free VO2 (first crossings; diagnosis) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    allg, allt, allr, allf = [], [], [], []
    for p in sorted({_group(r) for r in rows}):
        rs = [r for r in rows if _group(r) == p]
        ge = [_pct(r["gain"], r["true_gain"]) for r in rs]
        te = [_pct(r["tau"], r["true_tau"]) for r in rs]
        le = [_pct(r["ls_gain"], r["true_gain"]) for r in rs]
        ti = [_pct((r.get("true_input") or {}).get("gain"), r["kinetics_gain"]) for r in rs]
        re = [_pct(r.get("rise_measured"), r.get("rise_designed")) for r in rs]
        rf = [_rise_err(r, "rise_corrected_fit" if r.get("corrected") else "rise_fit") for r in rs]
        rn = [_rise_err(r, "rise_noise_free") for r in rs]
        cover = sum(1 for r in rs if r["gain_ci"] and r["true_gain"] is not None
                    and r["gain_ci"][0] <= r["true_gain"] <= r["gain_ci"][1])
        tcover = sum(1 for r in rs if r.get("tau_ci") and r["true_tau"] is not None
                     and r["tau_ci"][0] <= r["true_tau"] <= r["tau_ci"][1])
        bg = [_pct(r.get("bj_gain"), r["true_gain"]) for r in rs]
        bt = [_pct(r.get("bj_tau"), r["true_tau"]) for r in rs]
        allg += ge
        allt += te
        allr += re
        allf += rf
        print(f"| {p} | {len(rs)} | {_fmt(_med(ge))} % | {_fmt(_med(te))} % | {cover}/{len(rs)} | "
              f"{tcover}/{len(rs)} | {_fmt(_med(bg))} / {_fmt(_med(bt))} % | {_fmt(_med(le))} % | "
              f"{_fmt(_med(ti))} % | {_fmt(_med(re))} % | {_fmt(_med(rf))} % ({_n_loops(rf)}) | "
              f"{_fmt(_med(rn))} % ({_n_loops(rn)}) |")
    print(f"| all | {len(rows)} | {_fmt(_med(allg))} % | {_fmt(_med(allt))} % | | | | | | {_fmt(_med(allr))} % | "
          f"{_fmt(_med(allf))} % | |")
    spread_table(rows)


def median_ci(xs: list[float | None], level: float = 0.95) -> tuple[float, float] | None:
    """The percentile bootstrap interval of the median (``scipy.stats.bootstrap``, 4000 resamples, seeded)."""
    from scipy.stats import bootstrap

    v = np.array([x for x in xs if x is not None and math.isfinite(x)], dtype=float)
    if v.size < 5:
        return None
    ci = bootstrap((v,), np.median, confidence_level=level, n_resamples=4000, method="percentile",
                   random_state=0).confidence_interval
    return float(ci.low), float(ci.high)


def spread_table(rows: list[dict[str, Any]]) -> None:
    """The design model's errors per preset as a distribution: the median with its bootstrap 95 % interval (is a
    median outside issue 15's 10 % bound further than its own uncertainty?), the mean and the SD per run.  The time
    constant's distribution is skewed to the right (a long time constant is harder to pin down than a short one),
    so its median reads below its mean."""
    print("\n| preset | runs | gain error: median [95 % CI of the median] | mean | SD | tau error: median [95 % CI "
          "of the median] | mean | SD |")
    print("|---|---|---|---|---|---|---|---|")
    for p in sorted({_group(r) for r in rows}):
        rs = [r for r in rows if _group(r) == p]
        cells = []
        for key, truth in (("gain", "true_gain"), ("tau", "true_tau")):
            e = [x for x in (_pct(r[key], r[truth]) for r in rs) if x is not None]
            ci = median_ci(list(e))
            cells.append(f"{_fmt(_med(list(e)))} % [{_fmt(ci[0]) if ci else '-'}, {_fmt(ci[1]) if ci else '-'}] | "
                         f"{_fmt(statistics.fmean(e)) if e else '-'} % | "
                         f"{_fmt(statistics.stdev(e), sign=False) if len(e) > 1 else '-'} %")
        print(f"| {p} | {len(rs)} | " + " | ".join(cells) + " |")


def truth_table(rows: list[dict[str, Any]]) -> None:
    """Issue 15's rise times per run (``--truth-rise``): raw, corrected, the two truth-based ones, designed."""
    rs = [r for r in rows if r.get("rise_truth") is not None]
    if not rs:
        return
    print("\nrise time (s) per run: raw | disturbance-corrected (through the limits / linear S_yp) | truth-based "
          "(the same with the true episode VO2) | y - d_true | no episodes | designed | saturated fraction | "
          "episodes' max window VO2 | log-vs-record RMS")
    print("| run | raw | corrected | corrected, linear | truth | truth, linear | y - d | no episodes | designed | "
          "saturated | max d (ml/min) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    cols: dict[str, list[float | None]] = {k: [] for k in ("raw", "corr", "corr_lin", "truth", "truth_lin",
                                                             "minus", "none")}
    for r in rs:
        tr = r["rise_truth"]
        vals = {"raw": r.get("rise_measured"), "corr": r.get("rise_corrected"),
                "corr_lin": r.get("rise_corrected_linear"), "truth": tr.get("truth"),
                "truth_lin": tr.get("truth_linear"), "minus": tr.get("minus_d"), "none": r.get("rise_no_episodes")}
        for k, v in vals.items():
            cols[k].append(v)
        print(f"| {r['preset']} {r['seed']} | " + " | ".join(_fmt(vals[k], 0, False) for k in cols) +
              f" | {r.get('rise_designed')} | {r.get('saturation')} | {tr.get('episode_vo2_max_ml_min')} |"
              f"  (log vs record {tr.get('log_vs_record_rms_ml_min')} ml/min; no episodes, corrected "
              f"{r.get('rise_no_episodes_corrected')})")
    des = rs[0].get("rise_designed") or 200.0
    print("| median | " + " | ".join(_fmt(_med(v), 0, False) for v in cols.values()) + f" | {des} | | |")
    print("| median error vs design | " + " | ".join(_fmt(_pct(_med(v), des), 0) + " %" for v in cols.values())
          + " | | | |")
    pairs = [(a, b) for a, b in zip(cols["corr"], cols["truth"]) if a is not None and b is not None]
    if pairs:
        dev = [_pct(a, b) or 0.0 for a, b in pairs]
        print(f"corrected vs truth-based per run: median {_fmt(_med(list(dev)))} %, range {_fmt(min(dev))} to "
              f"{_fmt(max(dev))} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--no-control", action="store_true")
    ap.add_argument("--truth-rise", action="store_true", help="the rise time from the simulator's truth too, and "
                    "a control session without episodes (issue 15, S_B/S_D)")
    ap.add_argument("--json", type=Path, default=None, help="save the runs here (appended as they finish)")
    ap.add_argument("--from-json", type=Path, nargs="*", default=None, help="print the table of saved runs and stop")
    ap.add_argument("--structural", action="store_true", help="the noise-free structural check only")
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                    help="the kinetics estimator on N synthetic records of its own structure, then stop")
    ap.add_argument("--noise", choices=NOISE_KINDS, default="all", help="keep only these of the simulator's VO2 "
                    "noise sources (diagnosis): none, drift (d(t)), breath (breath noise, artefacts, dropouts)")
    ap.add_argument("--params", type=json.loads, default=None, help="identification params (JSON), e.g. "
                    "'{\"feedback_estimate\": \"corrected\"}'")
    a = ap.parse_args()
    if a.structural:
        structural_limit()
        return
    if a.monte_carlo:
        monte_carlo(a.monte_carlo)
        return
    if a.from_json:
        table([r for f in a.from_json for r in json.loads(f.read_text())])
        return
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for p in a.presets.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            s = _settings(tmp)
            for seed in range(a.first_seed, a.first_seed + a.seeds):
                with noise_sources(a.noise):
                    r = one(s, p, seed, not a.no_control, a.params, a.truth_rise)
                r["noise"] = a.noise
                rows.append(r)
                print(f"{p} seed {seed}: gain {r['gain']} (truth {r['true_gain']}), tau {r['tau']} (tau2 "
                      f"{r['true_tau']}), rise {r.get('rise_measured')} (corrected {r.get('rise_corrected')}, truth "
                      f"{(r.get('rise_truth') or {}).get('truth')}, no episodes {r.get('rise_no_episodes')}) / "
                      f"{r.get('rise_designed')} s, "
                      f"{r['wall_s']} s wall", flush=True)
                if a.json:
                    a.json.write_text(json.dumps(rows))
    table(rows)
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
