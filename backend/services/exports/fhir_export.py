"""FHIR Bundle of a session's Observations (issue 20, item 3), validated with the ``fhir.resources`` models.

Version: the Bundle is FHIR R4B (4.3.0), built and validated with ``fhir.resources.R4B``; ``fhir.resources`` 8
ships R5 as its default and has no R4 (4.0.1), which is only in the 6.x releases that need pydantic 1.  For the
elements written here R4 and R4B define the same names, types, cardinalities, required flags and codes (compared
element by element, ``docs/exports.md``); the one difference, R4B's wider ``Observation.subject`` targets, does
not apply to a Patient subject.  So the Bundle also reads as R4.

One ``collection`` Bundle per session:

- **Patient**: only ``identifier`` (system :data:`PATIENT_ID_SYSTEM`, value = the pseudonymous code); no name,
  birth date or other personal data.
- **Procedure**: the session (status completed / stopped, ``code`` in the local protocol code system, the
  period, the operator as ``performer.actor.display``).
- **Observations**, each with ``subject`` -> the Patient and ``partOf`` -> the Procedure:

  ============================  =========================================  ===================================
  what                          code                                       value
  ============================  =========================================  ===================================
  VO2                           LOINC 60842-2 (oxygen consumption)          highest 20 s average, mL/min
  VO2 peak per kg               LOINC 94122-9                               that average / body mass, mL/min/kg
  heart rate                    LOINC 8867-4                                mean over the session, /min
  maximal work rate             local ``max-work-rate``                     max_effort's measured maximum, W
  step-period asymmetry         local ``step-period-asymmetry``             per phase: mean %, sd, n (NDT eq. 12)
  step-length asymmetry         local ``step-length-asymmetry``             per phase: mean %, sd, n (NDT eq. 13)
  ============================  =========================================  ===================================

  The local code system (:data:`LOCAL_SYSTEM`) is documented in ``docs/exports.md``.  Asymmetry observations
  carry the phase (``A1``, ``B``, ``A2``) and guide as components, sd and n as components.

Identifiers are UUID 5 of the session id (``urn:uuid:``), so the same session gives the same Bundle.  The LOINC
codings carry no ``display`` except heart rate's ("Heart rate"): the others' LOINC display names were not at hand
to check, and a wrong display is worse than none (the ``text`` says what the value is).
"""

from __future__ import annotations

import math
import uuid
from typing import Any, Mapping

import numpy as np

from backend.domain.runner.record import RunRecord
from backend.services.exports.common import SessionMeta, finite_or_none, patient_code

LOINC = "http://loinc.org"
UCUM = "http://unitsofmeasure.org"
#: the local code system of RehabLoop's observation codes (documented in docs/exports.md)
LOCAL_SYSTEM = "urn:rehabloop:fhir:CodeSystem:observation"
PROTOCOL_SYSTEM = "urn:rehabloop:fhir:CodeSystem:protocol"
PATIENT_ID_SYSTEM = "urn:rehabloop:patient-code"
CATEGORY_SYSTEM = "http://terminology.hl7.org/CodeSystem/observation-category"
FHIR_VERSION = "4.3.0"
_NS = uuid.UUID("6f1e3c2a-5b7d-4e0f-9a8b-2c4d6e8f0a1b")
#: the VO2 streams, first found wins: (stream, channel) of the 20 s averages
VO2_AVERAGES = (("vo2_avg", "vo2_ml_min"), ("vo2_loop", "vo2_avg_ml_min"))
HR_CHANNEL = ("heart_rate", "hr_bpm")
#: the protocols whose ``max_work_rate_w`` is measured in the session; the others' is an input (a parameter or
#: the patient record, whatever ``max_work_rate_source`` says), not an observation of that session
MEASURES_MAX_WORK_RATE = frozenset({"max_effort"})
ASYMMETRY = {"asym_sp_pct": ("step-period-asymmetry", "Step-period asymmetry (NDT eq. 12)"),
             "asym_sl_pct": ("step-length-asymmetry", "Step-length asymmetry (NDT eq. 13)")}


def _urn(session_id: int, what: str) -> str:
    return f"urn:uuid:{uuid.uuid5(_NS, f'session:{session_id}:{what}')}"


def _quantity(value: float, unit: str, code: str) -> dict[str, Any]:
    return {"value": round(float(value), 4), "unit": unit, "system": UCUM, "code": code}


def _category(code: str) -> list[dict[str, Any]]:
    return [{"coding": [{"system": CATEGORY_SYSTEM, "code": code}]}]


def _column(record: RunRecord, stream: str, channel: str) -> np.ndarray | None:
    st = record.streams.get(stream)
    if st is None or not len(st) or channel not in st.names:
        return None
    v = st.column(channel)
    v = v[np.isfinite(v)]
    return v if v.size else None


def observations(record: RunRecord, meta: SessionMeta) -> list[tuple[str, dict[str, Any]]]:
    """``(key, Observation resource without its references)`` of a session (see the module docstring)."""
    out: list[tuple[str, dict[str, Any]]] = []
    status = "final" if meta.state == "completed" else "preliminary"
    vo2 = next((v for v in (_column(record, s, c) for s, c in VO2_AVERAGES) if v is not None), None)
    if vo2 is not None:
        peak = float(np.max(vo2))
        out.append(("vo2", {
            "status": status, "category": _category("activity"),
            "code": {"coding": [{"system": LOINC, "code": "60842-2"}],
                     "text": "VO2, highest 20 s average"},
            "method": {"text": "highest of the session's 20 s breath-by-breath averages (thesis Fig. 5.2)"},
            "valueQuantity": _quantity(peak, "mL/min", "mL/min")}))
        mass = finite_or_none(record.patient.get("body_mass_kg"))
        if mass is not None and mass > 0:
            out.append(("vo2_peak_per_kg", {
                "status": status, "category": _category("activity"),
                "code": {"coding": [{"system": LOINC, "code": "94122-9"}],
                         "text": "VO2 peak per kg"},
                "method": {"text": "highest 20 s average VO2 / body mass in the patient record at the start"},
                "valueQuantity": _quantity(peak / mass, "mL/min/kg", "mL/min/kg")}))
    hr = _column(record, *HR_CHANNEL)
    if hr is not None:
        out.append(("heart_rate", {
            "status": status, "category": _category("vital-signs"),
            "code": {"coding": [{"system": LOINC, "code": "8867-4", "display": "Heart rate"}],
                     "text": "Heart rate, session mean"},
            "method": {"text": "mean of the session's heart-rate samples"},
            "valueQuantity": _quantity(float(np.mean(hr)), "/min", "/min")}))
    results = meta.results or {}
    mwr = finite_or_none(results.get("max_work_rate_w"))
    if mwr is not None and record.protocol in MEASURES_MAX_WORK_RATE:
        out.append(("max_work_rate", {
            "status": status, "category": _category("activity"),
            "code": {"coding": [{"system": LOCAL_SYSTEM, "code": "max-work-rate", "display": "Maximal work rate"}],
                     "text": "Maximal work rate"},
            "method": {"text": "the best bout's mean work rate (max_effort, thesis ch. 4)"},
            "valueQuantity": _quantity(mwr, "W", "W")}))
    phases = results.get("phases")
    if isinstance(phases, Mapping):
        guide = str(results.get("guide") or "n/a")
        for phase, block in phases.items():
            if not isinstance(block, Mapping):
                continue
            for key, (code, display) in ASYMMETRY.items():
                stats = block.get(key)
                if not isinstance(stats, Mapping) or finite_or_none(stats.get("mean")) is None:
                    continue
                comps: list[dict[str, Any]] = [
                    {"code": {"coding": [{"system": LOCAL_SYSTEM, "code": "phase", "display": "Protocol phase"}]},
                     "valueString": str(phase)},
                    {"code": {"coding": [{"system": LOCAL_SYSTEM, "code": "guide", "display": "Guide"}]},
                     "valueString": guide},
                ]
                sd = finite_or_none(stats.get("sd"))
                if sd is not None:
                    comps.append({"code": {"coding": [{"system": LOCAL_SYSTEM, "code": "sd",
                                                       "display": "Standard deviation over cycles"}]},
                                  "valueQuantity": _quantity(sd, "%", "%")})
                n = stats.get("n")
                if isinstance(n, int) and not isinstance(n, bool):
                    comps.append({"code": {"coding": [{"system": LOCAL_SYSTEM, "code": "n",
                                                       "display": "Gait cycles"}]},
                                  "valueInteger": n})
                out.append((f"{key}:{phase}", {
                    "status": status, "category": _category("exam"),
                    "code": {"coding": [{"system": LOCAL_SYSTEM, "code": code, "display": display}],
                             "text": f"{display}, phase {phase}"},
                    "method": {"text": "mean over the phase's gait cycles (Zeni et al. 2008 events)"},
                    "valueQuantity": _quantity(float(stats["mean"]), "%", "%"),
                    "component": comps}))
    return out


def session_bundle(record: RunRecord, meta: SessionMeta) -> dict[str, Any]:
    """The session's Bundle as JSON-ready dict, validated by the ``fhir.resources`` R4B models (ValueError
    when a resource does not validate)."""
    from fhir.resources.R4B.bundle import Bundle

    sid = meta.session_id
    patient_url, procedure_url = _urn(sid, "patient"), _urn(sid, "procedure")
    patient = {"resourceType": "Patient", "identifier": [{"system": PATIENT_ID_SYSTEM,
                                                          "value": patient_code(record)}]}
    period = {k: v for k, v in (("start", meta.started_at), ("end", meta.ended_at)) if v}
    procedure: dict[str, Any] = {
        "resourceType": "Procedure",
        "identifier": [{"system": "urn:rehabloop:session", "value": str(sid)}],
        "status": "completed" if meta.state == "completed" else "stopped",
        "code": {"coding": [{"system": PROTOCOL_SYSTEM, "code": record.protocol}],
                 "text": f"RehabLoop protocol {record.protocol}"},
        "subject": {"reference": patient_url},
    }
    if period:
        procedure["performedPeriod"] = period
    if meta.operator:
        procedure["performer"] = [{"actor": {"display": meta.operator}}]
    entries: list[dict[str, Any]] = [{"fullUrl": patient_url, "resource": patient},
                                     {"fullUrl": procedure_url, "resource": procedure}]
    for key, obs in observations(record, meta):
        resource = {"resourceType": "Observation", **obs, "subject": {"reference": patient_url},
                    "partOf": [{"reference": procedure_url}]}
        if period:
            resource["effectivePeriod"] = period
        entries.append({"fullUrl": _urn(sid, f"observation:{key}"), "resource": resource})
    bundle: dict[str, Any] = {"resourceType": "Bundle", "type": "collection",
                              "meta": {"tag": [{"system": "urn:rehabloop:fhir-version", "code": FHIR_VERSION}]},
                              "entry": entries}
    if meta.ended_at:
        bundle["timestamp"] = meta.ended_at
    try:
        Bundle.model_validate(bundle)
    except Exception as exc:  # pydantic's ValidationError, said as a ValueError
        raise ValueError(f"the FHIR Bundle does not validate: {exc}") from exc
    return _clean(bundle)


def _clean(x: Any) -> Any:
    """The dict with no NaN or infinity left (JSON has none)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
