"""POST /gait/analyze with a marker map and POST /gait/export (issue 14): new fields inside the contract."""

from __future__ import annotations

import json
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / "unit" / "analysis" / "data"


def _renamed_trial() -> bytes:
    """The force-plate trial with its heels renamed to names no convention knows."""
    text = (DATA / "ktk_walk_forceplate.csv").read_text()
    head, rest = text.split("\n", 1)
    return (head.replace("LHEE_", "MarkerA_").replace("RHEE_", "MarkerB_") + "\n" + rest).encode()


def test_marker_map_and_new_fields(researcher_client) -> None:  # noqa: ANN001
    post = lambda **data: researcher_client.post(  # noqa: E731
        "/api/v1/gait/analyze", files={"file": ("walk.csv", _renamed_trial(), "text/csv")},
        data={"paretic_side": "left", **data})
    r = post()
    assert r.status_code == 422 and "MarkerA" in r.json()["detail"][0]["msg"]
    r = post(marker_map=json.dumps({"MarkerA": "LHEE", "MarkerB": "RHEE"}))
    assert r.status_code == 200, r.text
    body = r.json()
    assert {"events", "cycles", "summary"} <= set(body)  # the contract
    assert body["marker_mapping"]["mapping"]["MarkerA"] == "LHEE"
    assert body["marker_mapping"]["user_mapped"] == ["MarkerA", "MarkerB"]
    assert body["events"]["left_hs"] and body["trial_indices"]["n"]["swings_paretic"] >= 1
    assert {"t_s", "LHEE", "LTOE"} <= set(body["trajectories"])
    r = post(marker_map=json.dumps({"Nope": "LHEE"}))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "marker_map"]
    r = post(marker_map="{not json")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "marker_map"]
    r = post(gap_fill_limit_s="0.6")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "gap_fill_limit_s"]


def test_export_csv_and_c3d(researcher_client, tmp_path) -> None:  # noqa: ANN001
    trial = (DATA / "ktk_walk_forceplate.csv").read_bytes()
    r = researcher_client.post("/api/v1/gait/export", files={"file": ("walk.csv", trial, "text/csv")},
                               data={"paretic_side": "left", "format": "csv"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv") and "walk_events.csv" in r.headers["content-disposition"]
    assert r.text.startswith("record,side,kind,t_s") and "\nevent,left,hs," in r.text
    r = researcher_client.post("/api/v1/gait/export", files={"file": ("walk.csv", trial, "text/csv")},
                               data={"paretic_side": "left", "format": "c3d"})
    assert r.status_code == 200 and r.content[1] == 0x50  # a C3D
    from backend.domain.analysis.marker_io import read_trial

    p = tmp_path / "walk.c3d"
    p.write_bytes(r.content)
    assert read_trial(p).annotated_events["left_hs"]


def test_upload_limit_fits_a_12_minute_export() -> None:
    """Issue 18 item 12: a 12-minute RehabLoop export is 27.8 MB (the old limit was 20 MB); the limit itself is
    enforced while spooling (tests/api/test_gait_untrusted.py)."""
    from backend.api.routes.gait import MAX_TRIAL_BYTES

    assert MAX_TRIAL_BYTES > 27.8e6 * 1.5


def test_an_upload_over_the_limit_is_refused_while_spooling(researcher_client, monkeypatch) -> None:  # noqa: ANN001
    import backend.api.routes.gait as gait

    monkeypatch.setattr(gait, "MAX_TRIAL_BYTES", 1000)
    r = researcher_client.post("/api/v1/gait/analyze", files={"file": ("x.csv", b"t_s\n" + b"0\n" * 1000,
                                                                        "text/csv")},
                               data={"paretic_side": "left"})
    assert r.status_code == 422 and "larger than" in r.json()["detail"][0]["msg"]
