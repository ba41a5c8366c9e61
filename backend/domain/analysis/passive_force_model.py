"""Passive force model of the Lokomat's four drives, and its calibration (thesis 4.3.5-4.3.8, 4.4.1-4.4.3).

At the end of the primary passive phase the protocol calls :func:`calibrate_passive_model` with that
phase's orthosis samples.  It

1. splits them in time into two halves; the first fits, the second validates (section 4.3.5);
2. fits every candidate structure and order (Fourier eq. 4.25, interpolation I/II eq. 4.29, polynomial
   eq. 4.31; :mod:`backend.domain.design.static_maps`) to each of the four drive forces and scores it
   with the fit criterion of eq. 2.15 on the validation half;
3. chooses the structure and order with the best validation fit (section 4.5 recommends choosing per
   session).  **Our choice:** by default one structure and order for all four drives, by their mean
   validation fit, so that the session reports one ``{"type", "order", "fit_pct"}``; ``per_channel=True``
   chooses each drive's best separately (reported as type ``"mixed"``).  The chosen maps are the ones
   fitted on the first half (so the reported fit is an honest out-of-sample fit of the model in use);
4. runs the estimation scheme over the *validation* half and takes the mean apparent work rate as the
   offset of eq. 4.41 (the thesis says "the N passive data samples"; on the training half the residuals,
   and so the offset, would be optimistically small), each segment's share of it (mean ``|W|``, for
   the rectification-corrected estimate) and the sd of each segment's apparent power (used by
   :func:`~backend.domain.analysis.work_rate.expected_estimate_bias_w`).
5. learns the gait loop and the passive drive forces as functions of gait phase for the signed estimate
   (:func:`~backend.domain.analysis.active_power.calibrate_active_power`, docs/work_rate.md eq. WR.7).

The result serialises to a plain dict (stored with the session, reused for the cross-validation of
Table 4.2 by :func:`cross_validation_table`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from backend.domain.analysis.active_power import ActivePowerCalibration, calibrate_active_power
from backend.domain.analysis.lokomat_geometry import LOKOMAT_GEOMETRY, LokomatGeometry
from backend.domain.analysis.work_rate import (
    FILTER_BANDWIDTH_RAD_S,
    FORCE_CHANNELS,
    LEGS,
    ORTHOSIS_STREAM,
    SEGMENTS,
    WorkRateEstimator,
    passive_offset_w,
    segment_powers_offline,
)
from backend.domain.design.static_maps import (
    KIND_TITLES,
    AnyMap,
    Candidate,
    best_by_kind,
    evaluate_candidates,
    fit_pct,
    map_from_dict,
    split_index,
)
from backend.domain.devices.base import Sample
from backend.domain.runner.loop_guard import off_loop


def samples_to_arrays(
    samples: Iterable[Sample], stream: str = ORTHOSIS_STREAM, channels: Sequence[str] | None = None
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """Collect one stream's samples into ``(t_s, {channel: values})``; a missing channel value is NaN."""
    names = tuple(channels) if channels is not None else tuple(
        c for leg in LEGS for c in (leg.hip_angle, leg.knee_angle, leg.hip_force, leg.knee_force)
    )
    rows = [s for s in samples if s.stream == stream]
    t = np.array([s.t_s for s in rows], dtype=float)
    values = {c: np.array([s.values.get(c, math.nan) for s in rows], dtype=float) for c in names}
    return t, values


@dataclass(frozen=True)
class PassiveForceModel:
    """Passive force ``F^P(theta_h, theta_k)`` per drive (force channel -> static map), thesis 4.3.5.

    Usable directly as the ``passive_maps`` mapping of the estimator (``model[channel](th, tk)``).
    ``fit_pct`` holds each map's validation fit (eq. 2.15) on the session it was fitted on.
    """

    maps: Mapping[str, AnyMap]
    fit_pct: Mapping[str, float] = field(default_factory=dict)

    def __getitem__(self, channel: str) -> AnyMap:
        return self.maps[channel]

    def __contains__(self, channel: object) -> bool:
        return channel in self.maps

    def keys(self) -> Iterable[str]:
        return self.maps.keys()

    @property
    def kind(self) -> str:
        kinds = {m.kind for m in self.maps.values()}
        return kinds.pop() if len(kinds) == 1 else "mixed"

    @property
    def order(self) -> int | None:
        orders = {m.order for m in self.maps.values()}
        return orders.pop() if len(orders) == 1 else None

    def forces_n(self, values: Mapping[str, float]) -> dict[str, float]:
        """Predicted passive drive forces at one sample's angles."""
        out = {}
        for leg in LEGS:
            th, tk = values[leg.hip_angle], values[leg.knee_angle]
            out[leg.hip_force] = self.maps[leg.hip_force](th, tk)
            out[leg.knee_force] = self.maps[leg.knee_force](th, tk)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "order": self.order,
            "maps": {c: m.to_dict() for c, m in self.maps.items()},
            "fit_pct": dict(self.fit_pct),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PassiveForceModel":
        return cls(
            maps={c: map_from_dict(m) for c, m in d["maps"].items()},
            fit_pct={c: float(v) for c, v in d.get("fit_pct", {}).items()},
        )


@dataclass(frozen=True)
class PassiveCalibration:
    """Outcome of :func:`calibrate_passive_model`.

    ``table[channel][kind] = (order, fit_pct)``: each structure's best validation fit per drive (one
    column set of thesis Table 4.3 per drive).  ``candidates`` lists every (kind, order) tried with its
    mean validation fit over the four drives (None if it could not be fitted for some drive).
    """

    model: PassiveForceModel
    offset_w: float
    segment_residual_sd_w: tuple[float, float, float, float]
    segment_mean_abs_w: tuple[float, float, float, float]
    fit_pct: float
    table: Mapping[str, Mapping[str, tuple[int, float]]]
    candidates: tuple[tuple[str, int, float | None], ...]
    n_train: int
    n_valid: int
    #: the signed, gait-phase-resolved estimate's calibration (:mod:`.active_power`, docs/work_rate.md eq. WR.7);
    #: None for a record stored before it existed or when the phase could not be learned
    active: ActivePowerCalibration | None = None

    def summary(self) -> dict[str, Any]:
        """``{"type", "order", "fit_pct"}`` as the results contract wants (``fit_pct``: mean over drives)."""
        return {"type": self.model.kind, "order": self.model.order, "fit_pct": self.fit_pct}

    def estimator(
        self, bandwidth_rad_s: float = FILTER_BANDWIDTH_RAD_S, geometry: LokomatGeometry = LOKOMAT_GEOMETRY
    ) -> WorkRateEstimator:
        """A fresh runtime estimator using this model, offset and per-segment passive levels."""
        return WorkRateEstimator(
            self.model.maps, self.offset_w, bandwidth_rad_s, geometry, segment_noise_w=self.segment_mean_abs_w
        )

    def table_rows(self) -> list[dict[str, Any]]:
        """Table 4.3 as rows ``{"channel", "Fourier": fit, "Interp. I": ..., ...}`` (fits in %)."""
        rows = []
        for ch, per_kind in self.table.items():
            row: dict[str, Any] = {"channel": ch}
            for kind, (order, fit) in per_kind.items():
                row[KIND_TITLES.get(kind, kind)] = {"order": order, "fit_pct": fit}
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model.to_dict(),
            "offset_w": self.offset_w,
            "segment_residual_sd_w": dict(zip(SEGMENTS, self.segment_residual_sd_w)),
            "segment_mean_abs_w": dict(zip(SEGMENTS, self.segment_mean_abs_w)),
            "fit_pct": self.fit_pct,
            "table": {c: {k: list(v) for k, v in t.items()} for c, t in self.table.items()},
            "candidates": [list(c) for c in self.candidates],
            "n_train": self.n_train,
            "n_valid": self.n_valid,
            "active": None if self.active is None else self.active.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PassiveCalibration":
        sd = d["segment_residual_sd_w"]
        ma = d["segment_mean_abs_w"]
        return cls(
            model=PassiveForceModel.from_dict(d["model"]),
            offset_w=float(d["offset_w"]),
            segment_residual_sd_w=tuple(float(sd[s]) for s in SEGMENTS),  # type: ignore[arg-type]
            segment_mean_abs_w=tuple(float(ma[s]) for s in SEGMENTS),  # type: ignore[arg-type]
            fit_pct=float(d["fit_pct"]),
            table={c: {k: (int(v[0]), float(v[1])) for k, v in t.items()} for c, t in d["table"].items()},
            candidates=tuple((str(c[0]), int(c[1]), None if c[2] is None else float(c[2])) for c in d["candidates"]),
            n_train=int(d["n_train"]),
            n_valid=int(d["n_valid"]),
            active=ActivePowerCalibration.from_dict(d["active"]) if d.get("active") else None,
        )


@off_loop
def calibrate_passive_model(
    t_s: Sequence[float] | NDArray[np.float64],
    values: Mapping[str, Sequence[float] | NDArray[np.float64]],
    candidates: Sequence[Candidate] | None = None,
    split: float = 0.5,
    per_channel: bool = False,
    geometry: LokomatGeometry = LOKOMAT_GEOMETRY,
    max_gap_s: float = 1.0,
) -> PassiveCalibration:
    """Fit, validate and choose the passive force model from a passive phase (see the module docstring).

    ``t_s``/``values`` are the passive phase's orthosis samples in time order (:func:`samples_to_arrays`).
    Samples with any non-finite channel are left out of the fits.
    """
    t = np.asarray(t_s, dtype=float)
    v = {c: np.asarray(a, dtype=float) for c, a in values.items()}
    order_idx = np.argsort(t, kind="stable")
    t = t[order_idx]
    v = {c: a[order_idx] for c, a in v.items()}
    k = split_index(t.size, split)
    ok = np.isfinite(t)
    for leg in LEGS:
        for c in (leg.hip_angle, leg.knee_angle, leg.hip_force, leg.knee_force):
            ok &= np.isfinite(v[c])
    results: dict[str, list] = {}
    fit_split = float(np.count_nonzero(ok[:k])) / max(1, int(np.count_nonzero(ok)))
    for leg in LEGS:
        th, tk = v[leg.hip_angle][ok], v[leg.knee_angle][ok]
        for c in (leg.hip_force, leg.knee_force):
            results[c] = evaluate_candidates(th, tk, v[c][ok], candidates, fit_split)
    n_cand = len(next(iter(results.values())))
    mean_fits: list[tuple[str, int, float | None]] = []
    for i in range(n_cand):
        rs = [results[c][i] for c in FORCE_CHANNELS]
        fits = [r.fit_pct for r in rs]
        mean = None if any(f is None for f in fits) else float(np.mean(fits))
        mean_fits.append((rs[0].kind, rs[0].order, mean))

    chosen: dict[str, AnyMap] = {}
    chosen_fit: dict[str, float] = {}
    if per_channel:
        for c in FORCE_CHANNELS:
            ok_r = [r for r in results[c] if r.fit_pct is not None and r.model is not None]
            if not ok_r:
                raise ValueError(f"no passive model could be fitted for {c}")
            best = max(ok_r, key=lambda r: r.fit_pct)
            chosen[c], chosen_fit[c] = best.model, best.fit_pct
    else:
        valid = [(i, m) for i, (_, _, m) in enumerate(mean_fits) if m is not None]
        if not valid:
            raise ValueError("no candidate passive model could be fitted for all four drives")
        i_best = max(valid, key=lambda im: im[1])[0]
        for c in FORCE_CHANNELS:
            r = results[c][i_best]
            chosen[c], chosen_fit[c] = r.model, r.fit_pct

    model = PassiveForceModel(maps=chosen, fit_pct=chosen_fit)
    # offset (eq. 4.41) and residual spread on the validation half
    t_val = t[k:]
    v_val = {c: a[k:] for c, a in v.items()}
    _, _, seg = segment_powers_offline(model, t_val, v_val, geometry, max_gap_s)
    if seg.shape[0] < 2:
        raise ValueError("validation half too short to compute the passive offset")
    offset = passive_offset_w(np.abs(seg).sum(axis=1))
    sd = tuple(float(x) for x in seg.std(axis=0, ddof=1))
    mean_abs = tuple(float(x) for x in np.abs(seg).mean(axis=0))
    table = {c: best_by_kind(results[c]) for c in FORCE_CHANNELS}
    try:
        active: ActivePowerCalibration | None = calibrate_active_power(t[ok], {c: a[ok] for c, a in v.items()})
    except ValueError:  # too few cycles to learn the gait loop: the thesis's estimates still work
        active = None
    return PassiveCalibration(
        model=model,
        offset_w=offset,
        segment_residual_sd_w=sd,  # type: ignore[arg-type]
        segment_mean_abs_w=mean_abs,  # type: ignore[arg-type]
        fit_pct=float(np.mean([chosen_fit[c] for c in FORCE_CHANNELS])),
        table=table,
        candidates=tuple(mean_fits),
        n_train=int(np.count_nonzero(ok[:k])),
        n_valid=int(np.count_nonzero(ok[k:])),
        active=active,
    )


def cross_fit_pct(
    model: PassiveForceModel, values: Mapping[str, Sequence[float] | NDArray[np.float64]]
) -> dict[str, float]:
    """Fit (eq. 2.15) of a stored passive model on another session's passive data, per drive (Table 4.2)."""
    out = {}
    for leg in LEGS:
        th = np.asarray(values[leg.hip_angle], dtype=float)
        tk = np.asarray(values[leg.knee_angle], dtype=float)
        for c in (leg.hip_force, leg.knee_force):
            y = np.asarray(values[c], dtype=float)
            ok = np.isfinite(th) & np.isfinite(tk) & np.isfinite(y)
            out[c] = fit_pct(y[ok], model[c].predict(th[ok], tk[ok]))
    return out


@off_loop
def cross_validation_table(
    models: Mapping[str, PassiveForceModel],
    datasets: Mapping[str, Mapping[str, Sequence[float] | NDArray[np.float64]]],
    channel: str | None = None,
) -> dict[str, dict[str, float] | dict[str, dict[str, float]]]:
    """Thesis Table 4.2: ``table[data_label][model_label]`` = fit of that model on that data set.

    With ``channel`` (Table 4.2 uses the left knee drive, ``"left_knee_force_n"``) each cell is one
    number, else a dict per drive.  Pass the validation half of the own session's data so that the
    diagonal is an out-of-sample fit, as in the thesis.
    """
    table: dict[str, Any] = {}
    for dlabel, data in datasets.items():
        row: dict[str, Any] = {}
        for mlabel, model in models.items():
            fits = cross_fit_pct(model, data)
            row[mlabel] = fits[channel] if channel is not None else fits
        table[dlabel] = row
    return table


def validation_half(
    t_s: Sequence[float] | NDArray[np.float64],
    values: Mapping[str, Sequence[float] | NDArray[np.float64]],
    split: float = 0.5,
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """The second (validation) part of a passive phase, as :func:`calibrate_passive_model` splits it."""
    t = np.asarray(t_s, dtype=float)
    k = split_index(t.size, split)
    return t[k:], {c: np.asarray(a, dtype=float)[k:] for c, a in values.items()}

