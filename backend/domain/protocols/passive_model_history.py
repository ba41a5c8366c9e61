"""The passive force models stored on the patient, and the Table 4.2 cross-validation of a new session.

Thesis 4.4.2 asks "whether the Fourier series parameters need be determined anew before each active testing
session": Table 4.2 fits each session's passive data with the models of the other sessions and finds that
another day's model fits much worse (the straps are fitted anew every day), so 4.5 recommends a new passive
model before every active test.  We keep the last :data:`HISTORY_LENGTH` sessions' passive models on the
patient
record (``patient["models"]["passive_force_model"]``, written through ``results["patient_updates"]`` and
merged
by the recorder) and, at the end of every Lokomat session, fit *this* session's validation data with each of
them: one row of Table 4.2 (the other rows would need the earlier sessions' data, which the protocol does not
see).  The cells are the fit of eq. 2.15 per drive; Table 4.2 itself uses the lower (knee) drive of the left
leg.

Stored per model: the fitted maps (``PassiveForceModel.to_dict``), its own validation fit, the offset of eq.
4.41,
the protocol and session.  The maps of one model are a few kB to a few tens of kB of JSON.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from backend.domain.analysis.passive_force_model import PassiveCalibration, PassiveForceModel, cross_fit_pct

#: patient["models"] key
PATIENT_MODEL_KEY = "passive_force_model"
#: models kept (Table 4.2 compares four sessions)
HISTORY_LENGTH = 4
#: Table 4.2's drive
TABLE_4_2_CHANNEL = "left_knee_force_n"
#: a stored model whose fit on today's data is this many points below today's own model is not reused
RECALIBRATE_DROP_PCT = 10.0


def stored_entries(patient: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Earlier sessions' passive models on the patient record, oldest first (may be empty)."""
    models = patient.get("models") or {}
    rec = models.get(PATIENT_MODEL_KEY) if isinstance(models, Mapping) else None
    if not isinstance(rec, Mapping):
        return []
    out = [dict(e) for e in rec.get("history", []) if isinstance(e, Mapping) and "model" in e]
    cur = rec.get("current")
    if isinstance(cur, Mapping) and "model" in cur:
        entry = dict(cur)
        entry.setdefault("session_id", rec.get("session_id"))
        entry.setdefault("at", rec.get("at"))
        out.append(entry)
    return out


def entry_label(entry: Mapping[str, Any]) -> str:
    sid = entry.get("session_id")
    return (
        f"{entry.get('protocol', 'session')} #{sid}"
        if sid is not None
        else str(entry.get("protocol", "stored"))
    )


def patient_record_update(
    patient: Mapping[str, Any], cal: PassiveCalibration, protocol: str, session_id: int
) -> dict[str, Any]:
    """The new ``models["passive_force_model"]`` value: this session's model as ``current``, the previous
    ones (with their session ids) in ``history``, at most :data:`HISTORY_LENGTH` in all."""
    previous = stored_entries(patient)
    current = {
        "protocol": protocol,
        "model": cal.model.to_dict(),
        "summary": cal.summary(),
        "offset_w": cal.offset_w,
        "fit_pct": cal.fit_pct,
    }
    history = previous[-(HISTORY_LENGTH - 1) :] if HISTORY_LENGTH > 1 else []
    return {"current": current, "history": history, "own_session_id": session_id}


def cross_validation(
    entries: list[dict[str, Any]], cal: PassiveCalibration, validation_data: Mapping[str, Any], own_label: str
) -> dict[str, Any]:
    """One row of Table 4.2: this session's validation data under every stored model and its own.

    Returns ``{"channel", "rows": [{"model", "fit_pct" (Table 4.2's drive), "mean_fit_pct" (four drives),
    "per_drive"}], "own_fit_pct", "recommendation": {"recalibrate", "reasons"}}``.
    """
    rows = []
    own = cross_fit_pct(cal.model, validation_data)
    own_mean = float(np.mean(list(own.values())))
    rows.append(_row(own_label, own, own=True))
    reasons: list[str] = []
    worse = []
    for e in entries:
        try:
            model = PassiveForceModel.from_dict(e["model"])
            fits = cross_fit_pct(model, validation_data)
        except (KeyError, ValueError, TypeError) as exc:
            rows.append({"model": entry_label(e), "error": f"stored model unusable: {exc}"})
            continue
        row = _row(entry_label(e), fits, own=False)
        rows.append(row)
        mean = row["mean_fit_pct"]
        if mean is None or mean < own_mean - RECALIBRATE_DROP_PCT:
            worse.append((entry_label(e), mean))
    if worse:
        reasons.append(
            "an earlier session's passive model fits today's passive walking much worse ("
            + ", ".join(f"{lab}: {'n/a' if m is None else f'{m:.1f}'} %" for lab, m in worse)
            + f" vs {own_mean:.1f} % for today's model): calibrate a new passive model before every active test "
            "(thesis 4.4.2, 4.5)"
        )
    if not entries:
        reasons.append(
            "no earlier passive model on the patient record to compare with; thesis 4.5 recommends a "
            "new passive model before every active test"
        )
    if cal.fit_pct < 70.0:
        reasons.append(
            f"today's passive model fits only {cal.fit_pct:.1f} % (Table 4.3: 53-89 %): check the strap "
            "fitting and spasticity before trusting the estimate"
        )
    recalibrate = bool(worse) or not entries or cal.fit_pct < 70.0
    reusable = [
        r["model"]
        for r in rows[1:]
        if r.get("mean_fit_pct") is not None and r["mean_fit_pct"] >= own_mean - RECALIBRATE_DROP_PCT
    ]
    return {
        "channel": TABLE_4_2_CHANNEL,
        "data": own_label,
        "rows": rows,
        "own_fit_pct": round(own_mean, 2),
        "recommendation": {
            "recalibrate": recalibrate,
            "reasons": reasons,
            "reusable_models": reusable,
            "drop_threshold_pct": RECALIBRATE_DROP_PCT,
        },
    }


def _row(label: str, fits: Mapping[str, float], own: bool) -> dict[str, Any]:
    vals = [v for v in fits.values() if math.isfinite(v)]
    chan = fits.get(TABLE_4_2_CHANNEL)
    return {
        "model": label,
        "own": own,
        "fit_pct": None if chan is None or not math.isfinite(chan) else round(float(chan), 2),
        "mean_fit_pct": round(float(np.mean(vals)), 2) if vals else None,
        "per_drive": {k: (round(float(v), 2) if math.isfinite(v) else None) for k, v in fits.items()},
    }
