"""The FHIR Bundle of a hand-made record against JSON checked by hand (fixtures/fhir_bundle_expected.json: VO2
peak 1500 of the averages 1000/1500/1200 mL/min, 1500 / 80 kg = 18.75 mL/min/kg, heart rate (100 + 110 + 120 +
130) / 4 = 115 /min, the results' A1 asymmetry; the results' maximal work rate is an input of vo2_control, not
an observation); only the UUIDs are taken from the code."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from backend.services.exports.common import SessionMeta
from backend.services.exports.fhir_export import _urn, session_bundle
from tests.unit.exports.records import vo2_record

EXPECTED = Path(__file__).parent / "fixtures" / "fhir_bundle_expected.json"
META = dict(session_id=7, protocol="vo2_control", state="completed", software_version="0.1.0", operator="clinician",
            started_at="2026-12-01T10:00:00+00:00", ended_at="2026-12-01T10:30:00+00:00",
            results={"max_work_rate_w": 98.5, "max_work_rate_source": "patient record", "guide": "trainer",
                     "phases": {"A1": {"asym_sp_pct": {"mean": 41.5, "sd": 5.25, "n": 12}}}})


def _fill(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _fill(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_fill(v) for v in x]
    if isinstance(x, str) and x.startswith("{") and x.endswith("}"):
        return _urn(7, x[1:-1])
    return x


def test_bundle_equals_the_hand_checked_json() -> None:
    from fhir.resources.R4B.bundle import Bundle

    got = session_bundle(vo2_record(), SessionMeta(**META))
    want = _fill(json.loads(EXPECTED.read_text()))
    assert got == want
    parsed = Bundle.model_validate(got)
    assert len(parsed.entry or []) == 6
    assert len({e["fullUrl"] for e in got["entry"]}) == 6  # every resource its own id


def test_max_effort_gives_the_measured_maximal_work_rate() -> None:
    rec = vo2_record()
    rec = type(rec)(**{**rec.__dict__, "protocol": "max_effort"})
    got = session_bundle(rec, SessionMeta(**{**META, "protocol": "max_effort"}))
    mwr = [e["resource"] for e in got["entry"]
           if e["resource"].get("code", {}).get("coding", [{}])[0].get("code") == "max-work-rate"]
    assert len(mwr) == 1 and mwr[0]["valueQuantity"] == {"value": 98.5, "unit": "W",
                                                         "system": "http://unitsofmeasure.org", "code": "W"}


def test_no_body_mass_no_per_kg_and_an_aborted_session_is_preliminary() -> None:
    rec = vo2_record()
    rec.patient.pop("body_mass_kg")
    got = session_bundle(rec, SessionMeta(**{**META, "state": "aborted", "results": {}}))
    codes = [e["resource"]["code"]["coding"][0]["code"] for e in got["entry"][2:]]
    assert codes == ["60842-2", "8867-4"]
    assert {e["resource"]["status"] for e in got["entry"][2:]} == {"preliminary"}
    assert got["entry"][1]["resource"]["status"] == "stopped"


def test_a_bundle_that_does_not_validate_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="does not validate"):
        session_bundle(vo2_record(), SessionMeta(**{**META, "started_at": "yesterday"}))
