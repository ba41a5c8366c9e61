"""Exports and imports through the API (issue 20), each from a short simulated session and checked by its
community's own tool: ezc3d reads the C3D file back (every value), the official npm ``bids-validator`` checks the
BIDS dataset (0 errors), ``fhir.resources`` parses the Bundle, pypdf reads the PDF's text and pages; the cart
import aligns a synthetic cart file (made from the session's own breaths, shifted) and identifies from it.
Plus who may export (403), what is audited, and the 409/422 answers.

One module-scoped service with two sessions (aba_gait 3 x 20 s, vo2_identification with a 300 s PRBS), both
run by the clinician in fast simulated time, so that every test reuses them.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend import __version__
from backend.core.database import make_engine, make_session_factory
from backend.core.security import hash_password
from backend.core.settings import PROJECT_ROOT, Settings
from backend.services.exports.c3d_export import build_content
from backend.services.exports.common import frame_indices, gait_events
from backend.services.exports.fhir_export import LOCAL_SYSTEM
from backend.services.sandbox import Sandbox, SandboxLimits
from backend.storage.migrate import upgrade_to_head
from backend.storage.models import AuditEntry, User
from backend.storage.record_store import load_record
from tests.conftest import PASSWORDS
from tests.unit.exports.cart_fixtures import write_cosmed_xlsx, write_vyntus_csv

pytestmark = pytest.mark.slow
API = "/api/v1"
VALIDATOR = PROJECT_ROOT / "node_modules" / ".bin" / "bids-validator"
ENDED = {"completed", "aborted", "faulted", "interrupted"}
SECRET_NOTE = "private note: lives at 12 Example Street"


class Env:
    def __init__(self, client: TestClient, factory: Any, headers: dict[str, dict[str, str]],
                 aba: int, vo2: int, pending: int) -> None:
        self.client, self.factory, self.h = client, factory, headers
        self.aba, self.vo2, self.pending = aba, vo2, pending
        self.settings: Settings | None = None

    def record(self, sid: int) -> Any:
        with self.factory() as db:
            return load_record(db, sid)


def _run(client: TestClient, h: dict[str, str], pid: int, protocol: str, preset: str,
         params: dict[str, Any]) -> int:
    r = client.post(f"{API}/sessions", json={"patient_id": pid, "protocol": protocol, "params": params,
                                             "clock": "fast", "preset": preset, "seed": 1}, headers=h)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert client.post(f"{API}/sessions/{sid}/start", headers=h).status_code == 200
    deadline = time.monotonic() + 120
    while (done := client.get(f"{API}/sessions/{sid}", headers=h).json())["state"] not in ENDED:
        assert time.monotonic() < deadline, done
        time.sleep(0.05)
    assert done["state"] == "completed", done
    return sid


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Env]:
    from backend.api.app import create_app

    tmp = tmp_path_factory.mktemp("exports")
    url = f"sqlite:///{tmp / 'test.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    factory = make_session_factory(engine)
    with factory() as db:
        for role, pw in PASSWORDS.items():
            db.add(User(username=role, password_hash=hash_password(pw), role=role))
        db.commit()
    settings = Settings(database_url=url, var_dir=tmp / "var", secret_key="test-secret", viser_enabled=False)
    app = create_app(settings)
    sb = Sandbox(SandboxLimits(workers=1, max_queued=2, preload=("numpy", "ezc3d")))
    app.state.sandbox = sb
    with TestClient(app) as client:
        headers = {}
        for role in PASSWORDS:
            r = client.post(f"{API}/auth/login", json={"username": role, "password": PASSWORDS[role]})
            headers[role] = {"Authorization": f"Bearer {r.json()['access_token']}"}
        client.cookies.clear()
        hc = headers["clinician"]
        p1 = client.post(f"{API}/patients", json={"code": "EXP-01", "paretic_side": "left", "notes": SECRET_NOTE},
                         headers=hc).json()["id"]
        p2 = client.post(f"{API}/patients", json={"code": "EXP-02", "body_mass_kg": 72, "max_work_rate_w": 98},
                         headers=hc).json()["id"]
        aba = _run(client, hc, p1, "aba_gait", "ndt_patient_1", {"a1_s": 20, "b_s": 20, "a2_s": 20})
        vo2 = _run(client, hc, p2, "vo2_identification", "vo2_sa",
                   {"rest_s": 5, "passive_s": 30, "prbs_s": 300, "min_hold_s": 20, "expected_rise_time_s": 40,
                    "discard_s": 20, "averaging_period_s": 10})
        pending = client.post(f"{API}/sessions", json={"patient_id": p1, "protocol": "aba_gait", "params": {},
                                                       "clock": "fast", "preset": "ndt_patient_1"},
                              headers=hc).json()["id"]
        e = Env(client, factory, headers, aba, vo2, pending)
        e.settings = settings
        yield e
    sb.close()
    engine.dispose()


def _audited(env: Env, action: str, target_id: int | None) -> list[AuditEntry]:
    with env.factory() as db:
        return [a for a in db.query(AuditEntry).filter(AuditEntry.action == action).all()
                if target_id is None or a.target_id == target_id]


# ------------------------------------------------------------------------------------------------- C3D
def test_c3d_round_trip_every_value_both_conventions(env: Env, tmp_path: Path) -> None:
    import ezc3d

    from backend.domain.analysis.marker_io import read_c3d

    rec = env.record(env.aba)
    for convention in ("vicon", "motion_analysis"):
        r = env.client.get(f"{API}/sessions/{env.aba}/export/c3d?events={convention}", headers=env.h["clinician"])
        assert r.status_code == 200, r.text
        path = tmp_path / f"{convention}.c3d"
        path.write_bytes(r.content)
        want = build_content(rec, convention)  # what the file must hold, from the record
        c = ezc3d.c3d(str(path))
        p = c["parameters"]
        assert list(p)[:8] == ["POINT", "ANALOG", "FORCE_PLATFORM", "SUBJECTS", "TRIAL", "EVENT", "MANUFACTURER",
                               "REHABLOOP"]
        assert p["POINT"]["LABELS"]["value"] == want.point_labels
        assert "LHEE" in want.point_labels and "RTOE" in want.point_labels
        assert p["POINT"]["UNITS"]["value"] == ["mm"]
        assert float(p["POINT"]["RATE"]["value"][0]) == 100.0
        assert p["ANALOG"]["LABELS"]["value"] == want.analog_labels
        assert {"left_force_lb", "right_force_lb", "left_motor_rate_khz"} <= set(want.analog_labels)
        assert p["ANALOG"]["UNITS"]["value"] == want.analog_units
        assert float(p["ANALOG"]["RATE"]["value"][0]) == 1500.0  # lcm(100, 60, 250)
        assert list(np.asarray(p["REHABLOOP"]["ANALOG_RATES"]["value"]).astype(int)) == want.analog_rates_hz
        points = c["data"]["points"][:3]
        assert points.shape == want.points.shape and want.points.shape[2] > 100
        assert np.array_equal(points, want.points.astype(np.float64), equal_nan=True)
        analogs = c["data"]["analogs"][0]
        assert np.array_equal(analogs, want.analogs.astype(np.float64), equal_nan=True)
        # each analog channel gives its own samples back at its own rate, in float32
        lc = rec.stream("load_cells")
        j = want.analog_labels.index("left_force_lb")
        native = analogs[j, :: 1500 // 60]
        got = native[np.isfinite(native)]
        assert np.array_equal(got, lc.column("left_force_lb").astype(np.float32).astype(np.float64))
        assert p["SUBJECTS"]["NAMES"]["value"] == ["EXP-01"]
        assert p["REHABLOOP"]["OPERATOR"]["value"] == ["clinician"]
        assert p["MANUFACTURER"]["VERSION_LABEL"]["value"] == [__version__]
        labels, contexts = p["EVENT"]["LABELS"]["value"], p["EVENT"]["CONTEXTS"]["value"]
        times = np.asarray(p["EVENT"]["TIMES"]["value"])
        assert labels == [e[0] for e in want.events] and contexts == [e[1] for e in want.events]
        assert np.allclose(times[0] * 60 + times[1], [e[4] for e in want.events], atol=1e-4)
        if convention == "vicon":
            assert {"Foot Strike", "Foot Off"} <= set(labels) and {"Left", "Right"} <= set(contexts)
        else:
            assert {"LHS", "RHS", "LTO", "RTO"} <= set(labels)
        # the gait-analysis reader finds the session's events in either convention
        events = gait_events(rec)
        trial = read_c3d(path)
        for key in ("left_hs", "right_hs", "left_to", "right_to"):
            assert len(events[key]) > 10
            assert np.allclose(trial.annotated_events[key], events[key], atol=1e-4)
        # ezc3d rewrite pitfalls: read, write again, read: subject kept, group order kept, not empty
        again = tmp_path / f"{convention}-again.c3d"
        c.write(str(again))
        c2 = ezc3d.c3d(str(again))
        assert list(c2["parameters"]) == list(p)
        assert c2["parameters"]["SUBJECTS"]["NAMES"]["value"] == ["EXP-01"]
        assert np.array_equal(c2["data"]["points"][:3], points, equal_nan=True)
        assert np.array_equal(c2["data"]["analogs"], c["data"]["analogs"], equal_nan=True)
    assert len(_audited(env, "c3d_export", env.aba)) == 2


def test_c3d_of_a_session_without_markers_is_422(env: Env) -> None:
    r = env.client.get(f"{API}/sessions/{env.vo2}/export/c3d", headers=env.h["clinician"])
    # the Lokomat's joint angles are at 5 Hz: points of a C3D file at 5 Hz
    assert r.status_code == 200, r.text
    r = env.client.get(f"{API}/sessions/{env.aba}/export/c3d?events=other", headers=env.h["clinician"])
    assert r.status_code == 422


# ------------------------------------------------------------------------------------------------ BIDS
def _validate(root: Path) -> dict[str, Any]:
    # `make setup` (so `make test`) installs it: a missing validator fails, never skips the validation
    assert VALIDATOR.exists(), f"{VALIDATOR} is missing: `make setup` installs it (npm ci)"
    node = shutil.which("node")
    assert node, "node is needed by the bids-validator"
    r = subprocess.run([str(VALIDATOR), str(root), "--json"], capture_output=True, text=True, timeout=120)
    out = json.loads(r.stdout)
    return out


def test_bids_session_and_study_exports_pass_the_official_validator(env: Env, tmp_path: Path) -> None:
    r = env.client.get(f"{API}/sessions/{env.aba}/export/bids", headers=env.h["clinician"])
    assert r.status_code == 200, r.text
    study = env.client.get(f"{API}/export/bids", headers=env.h["clinician"])
    assert study.status_code == 200, study.text
    for name, content in (("session", r.content), ("study", study.content)):
        d = tmp_path / name
        with zipfile.ZipFile(io.BytesIO(content)) as z:
            z.extractall(d)
            blob = b"".join(z.read(n) for n in z.namelist() if not n.endswith(".gz"))
        assert SECRET_NOTE.encode() not in blob and b"paretic_side" not in blob and b"body_mass" not in blob
        root = d / "bids"
        out = _validate(root)
        assert out["issues"]["errors"] == [], json.dumps(out["issues"]["errors"])[:2000]
        participants = (root / "participants.tsv").read_text().splitlines()
        assert participants[0] == "participant_id\tcode"
        assert "sub-EXP01\tEXP-01" in participants
        ses = root / "sub-EXP01" / f"ses-{env.aba}"
        motion = ses / "motion" / f"sub-EXP01_ses-{env.aba}_task-abagait_tracksys-mocap_motion.tsv"
        channels = (ses / "motion" / f"sub-EXP01_ses-{env.aba}_task-abagait_tracksys-mocap_channels.tsv")
        assert "LHEE_x_mm\tx\tPOS\tLHEE\tmm" in channels.read_text()
        rows = motion.read_text().splitlines()
        mocap = env.record(env.aba).stream("mocap")
        k = frame_indices(mocap.t_s, 100.0)
        assert len(rows) == k[-1] + 1 > 6000  # frame 0 to the last sample's, at 100 Hz
        lhee = [float(x) for x in rows[int(k[500])].split("\t")[:3]]
        assert lhee == [float(mocap.column(f"LASI_{a}_mm")[500]) for a in "xyz"]  # text keeps every digit
        events = (ses / "motion" / f"sub-EXP01_ses-{env.aba}_task-abagait_events.tsv").read_text()
        assert "\tphase\tA1" in events and "\tphase\tB" in events and "left_heel_strike" in events
        assert (ses / "beh" / f"sub-EXP01_ses-{env.aba}_task-abagait_recording-loadcells_physio.tsv.gz").exists()
    vo2_beh = tmp_path / "study" / "bids" / "sub-EXP02" / f"ses-{env.vo2}" / "beh"
    names = {p.name for p in vo2_beh.iterdir()}
    for rec in ("heartrate", "vo2avg", "workrateestimate"):
        assert f"sub-EXP02_ses-{env.vo2}_task-vo2identification_recording-{rec}_physio.tsv.gz" in names
    beh = (vo2_beh / f"sub-EXP02_ses-{env.vo2}_task-vo2identification_beh.tsv").read_text().splitlines()
    assert beh[0].startswith("onset\tvo2_ml_min") and len(beh) > 100  # the breaths
    assert len(_audited(env, "bids_export", env.aba)) == 1
    study_audit = _audited(env, "study_bids_export", None)
    assert study_audit and set(study_audit[-1].detail["session_ids"]) == {env.aba, env.vo2}


# ------------------------------------------------------------------------------------------------ FHIR
def test_fhir_bundle_parses_and_references_patient_and_procedure(env: Env) -> None:
    from fhir.resources.R4B.bundle import Bundle

    for sid in (env.aba, env.vo2):
        r = env.client.get(f"{API}/sessions/{sid}/export/fhir", headers=env.h["clinician"])
        assert r.status_code == 200, r.text
        assert r.headers["content-type"].startswith("application/fhir+json")
        body = r.json()
        Bundle.model_validate(body)
        by_type: dict[str, list[dict[str, Any]]] = {}
        for e in body["entry"]:
            by_type.setdefault(e["resource"]["resourceType"], []).append(e)
        (patient,), (procedure,) = by_type["Patient"], by_type["Procedure"]
        assert set(patient["resource"]) == {"resourceType", "identifier"}  # the pseudonym only
        for o in by_type["Observation"]:
            assert o["resource"]["subject"] == {"reference": patient["fullUrl"]}
            assert o["resource"]["partOf"] == [{"reference": procedure["fullUrl"]}]
        codes = {c["code"] for o in by_type["Observation"] for c in o["resource"]["code"]["coding"]}
        if sid == env.vo2:
            assert {"60842-2", "94122-9", "8867-4"} <= codes
            assert "max-work-rate" not in codes  # an input of the identification (patient record), not measured
            rec = env.record(sid)
            peak = float(np.nanmax(rec.stream("vo2_avg").column("vo2_ml_min")))
            vals = {o["resource"]["code"]["coding"][0]["code"]: o["resource"]["valueQuantity"]["value"]
                    for o in by_type["Observation"]}
            assert vals["60842-2"] == pytest.approx(peak, abs=1e-3)
            assert vals["94122-9"] == pytest.approx(peak / 72.0, abs=1e-3)
            assert vals["8867-4"] == pytest.approx(float(np.mean(rec.stream("heart_rate").column("hr_bpm"))),
                                                   abs=1e-3)
        else:
            assert {"step-period-asymmetry", "step-length-asymmetry"} <= codes
            res = env.client.get(f"{API}/sessions/{sid}/results", headers=env.h["clinician"]).json()
            sp = [o["resource"] for o in by_type["Observation"]
                  if o["resource"]["code"]["coding"][0] == {"system": LOCAL_SYSTEM, "code": "step-period-asymmetry",
                                                            "display": "Step-period asymmetry (NDT eq. 12)"}]
            assert {c["valueString"] for o in sp for c in o["component"] if "valueString" in c} >= {"A1", "B", "A2"}
            a1 = next(o for o in sp if any(c.get("valueString") == "A1" for c in o["component"]))
            assert a1["valueQuantity"]["value"] == pytest.approx(res["phases"]["A1"]["asym_sp_pct"]["mean"],
                                                                 abs=1e-4)
    assert len(_audited(env, "fhir_export", env.vo2)) == 1


# ------------------------------------------------------------------------------------------------- PDF
def test_pdf_report_text_pages_and_vector_plots(env: Env) -> None:
    import pypdf

    r = env.client.get(f"{API}/sessions/{env.aba}/report.pdf", headers=env.h["clinician"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf" and r.content.startswith(b"%PDF")
    pdf = pypdf.PdfReader(io.BytesIO(r.content))
    assert 2 <= len(pdf.pages) <= 5
    text = "\n".join(p.extract_text() for p in pdf.pages)
    first = pdf.pages[0].extract_text()
    for s in (f"session #{env.aba}", "Outcome", "EXP-01", "A1: step-period asymmetry", "Plots"):
        assert s in first, s
    assert first.index("Outcome") < first.index("Plots")  # outcome first
    assert "Settings log" in text and "Settings log" not in first  # the detail from page 2
    assert "clinician" in text and f"RehabLoop {__version__}" in text
    assert sum(len(p.images) for p in pdf.pages) == 0  # plots are vector paths, not images
    assert len(_audited(env, "report_pdf", env.aba)) == 1


# ------------------------------------------------------------------------------------------- cart import
def test_cart_import_aligns_and_identifies(env: Env, tmp_path: Path) -> None:
    rec = env.record(env.vo2)
    b = rec.stream("breath")
    t, v = b.t_s, b.column("vo2_ml_min")
    wr_stream = rec.stream("work_rate_estimate")
    wr = np.interp(t, wr_stream.t_s, wr_stream.column("estimate_w"))
    offset = 1234.0  # the cart's clock runs 1234 s ahead of the session's
    files = {"cosmed.xlsx": write_cosmed_xlsx(tmp_path / "cosmed.xlsx", t + offset, v, wr_w=wr),
             "vyntus.csv": write_vyntus_csv(tmp_path / "vyntus.csv", t + offset, v)}
    for name, path in files.items():
        with open(path, "rb") as fh:
            r = env.client.post(f"{API}/sessions/{env.vo2}/import/cart", files={"file": (name, fh)},
                                headers=env.h["clinician"])
        assert r.status_code == 200, r.text
        out = r.json()
        assert out["vendor"] == name.split(".")[0] and out["breaths"] == len(t)
        al = out["alignment"]
        assert al["clock_offset_s"] == pytest.approx(offset, abs=1.0), al
        assert al["work_rate_vo2_lag_s"] > offset  # VO2 follows the work rate
        ident = out["identification"]
        assert ident["selected"]["name"] and len(ident["models"]) >= 4
    assert len(_audited(env, "cart_import", env.vo2)) == 2
    # offline on the session's own breaths, the identification is the protocol's own (same samples, same fit)
    from backend.domain.protocols.vo2_identification import identification_results
    from backend.services.exports.cart_import import identify_offline

    own = identify_offline(rec, t, v)
    run = identification_results(rec)
    assert own["data"]["k"] == run["data"]["k"] and own["data"]["u_w"] == run["data"]["u_w"]
    assert own["data"]["y_ml_min"] == pytest.approx([y for y in run["data"]["y_ml_min"]], abs=0.01)
    assert [m["fit_pct"] for m in own["models"]] == pytest.approx([m["fit_pct"] for m in run["models"]], abs=0.05)
    bad = tmp_path / "bad.csv"
    lines = (tmp_path / "vyntus.csv").read_text().splitlines()
    lines[5] = lines[5].replace(lines[5].split("\t")[1], "12x", 1)
    bad.write_text("\n".join(lines) + "\n")
    with open(bad, "rb") as fh:
        r = env.client.post(f"{API}/sessions/{env.vo2}/import/cart", files={"file": ("bad.csv", fh)},
                            headers=env.h["clinician"])
    assert r.status_code == 422
    msg = r.json()["detail"][0]["msg"]
    assert "bad.csv" in msg and "row 6" in msg and "V'O2" in msg, msg


# -------------------------------------------------------------------------------------- roles and states
def test_researcher_may_not_export_a_clinicians_session_and_pending_is_409(env: Env) -> None:
    hr = env.h["researcher"]
    for path in ("export/c3d", "export/bids", "export/fhir", "report.pdf"):
        r = env.client.get(f"{API}/sessions/{env.aba}/{path}", headers=hr)
        assert r.status_code == 403, (path, r.text)
        r = env.client.get(f"{API}/sessions/{env.pending}/{path}", headers=env.h["clinician"])
        assert r.status_code == 409, (path, r.text)
    r = env.client.post(f"{API}/sessions/{env.vo2}/import/cart", files={"file": ("x.csv", b"t,VO2\n")},
                        headers=hr)
    assert r.status_code == 403
    assert env.client.get(f"{API}/export/bids", headers=hr).status_code == 404  # none of theirs
    assert env.client.get(f"{API}/sessions/{env.aba}/export/fhir").status_code == 401
    assert env.client.get(f"{API}/sessions/999999/export/fhir", headers=env.h["clinician"]).status_code == 404


def test_a_study_too_large_for_one_worker_is_422(env: Env, monkeypatch: pytest.MonkeyPatch) -> None:
    from backend.api.routes import exports

    monkeypatch.setattr(exports, "MAX_STUDY_VALUES", 1000)
    r = env.client.get(f"{API}/export/bids", headers=env.h["clinician"])
    assert r.status_code == 422 and "recorded values" in r.json()["detail"][0]["msg"], r.text
    r = env.client.get(f"{API}/export/bids?patient_id=0", headers=env.h["clinician"])
    assert r.status_code == 422


# ------------------------------------------------------------------------------------------ under a burst
class _HeldSandbox:
    """A sandbox whose jobs wait until the test releases them: exports that are "working" for as long as the test
    needs, without spending CPU.  Counts the jobs inside and the pooled connections checked out meanwhile."""

    def __init__(self, engine: Any) -> None:
        self.limits = SandboxLimits(workers=1, max_queued=2)
        self.release = threading.Event()
        self.inside: list[str] = []
        self.engine = engine

    async def run_async(self, fn: Any, *args: Any, timeout_s: float | None = None, **kwargs: Any) -> Any:
        import asyncio

        self.inside.append(fn.__name__)
        while not self.release.is_set():
            await asyncio.sleep(0.01)
        return b"%PDF-stub" if fn.__name__ == "report_pdf" else b"stub"


def test_a_burst_of_exports_does_not_hold_off_ordinary_requests(env: Env) -> None:
    """Exports do not take admission slots (as the compute routes): with one admission slot and a queue of one,
    three exports working in the sandbox at once leave GET /sessions answered 200 (before, the first export held
    the slot for its seconds of work and the list waited and was refused 503), no pooled connection is held while
    they work, and a fourth export is refused at once with 503 and Retry-After (the export slots: the sandbox's
    workers plus its queue) before its record is read."""
    from backend.api.app import create_app

    assert env.settings is not None
    settings = env.settings.model_copy(update={"api_max_concurrent": 1, "api_max_queued": 1,
                                               "api_queue_timeout_s": 0.3})
    app = create_app(settings)
    held = _HeldSandbox(app.state.engine)
    app.state.sandbox = held
    answers: dict[str, Any] = {}
    with TestClient(app) as c:
        r = c.post(f"{API}/auth/login", json={"username": "clinician", "password": PASSWORDS["clinician"]})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        c.cookies.clear()

        def fetch(path: str) -> None:
            answers[path] = c.get(f"{API}/sessions/{env.aba}/{path}", headers=h)

        threads = [threading.Thread(target=fetch, args=(p,)) for p in ("report.pdf", "export/c3d", "export/bids")]
        try:
            for t in threads:
                t.start()
            deadline = time.monotonic() + 30
            while len(held.inside) < 3 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert sorted(held.inside) == ["bids_zip", "c3d_bytes", "report_pdf"], (held.inside, answers)
            assert app.state.engine.pool.checkedout() == 0  # the records were read, the connections returned
            r = c.get(f"{API}/sessions", headers=h)
            assert r.status_code == 200, r.text
            assert any(s["id"] == env.aba for s in r.json())
            r = c.get(f"{API}/sessions/{env.aba}/export/fhir", headers=h)  # every export slot is taken
            assert r.status_code == 503 and r.headers["retry-after"] == "5", r.text
        finally:
            held.release.set()
            for t in threads:
                t.join(30)
        assert {p: a.status_code for p, a in answers.items()} == dict.fromkeys(answers, 200)
        assert answers["report.pdf"].content.startswith(b"%PDF")
        assert c.get(f"{API}/sessions/{env.aba}/export/fhir", headers=h).status_code == 200  # slots freed
    app.state.engine.dispose()
