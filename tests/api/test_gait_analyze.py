"""POST /gait/analyze: a recorded trial (CSV, C3D) -> events, cycles, summary; unreadable trials -> 422 with a
reason."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "unit" / "analysis" / "data"


def test_real_trial_csv(researcher_client) -> None:  # noqa: ANN001
    csv = (DATA / "gaitkit_parkinson_markers.csv").read_bytes()
    truth = json.loads((DATA / "gaitkit_parkinson_events.json").read_text())
    r = researcher_client.post("/api/v1/gait/analyze", files={"file": ("trial.csv", csv, "text/csv")},
                               data={"paretic_side": "left"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body["events"]) == {"left_hs", "right_hs", "left_to", "right_to"}
    rate = truth["rate_hz"]
    for key, frames in truth["frames"].items():
        ref = np.array(frames) / rate
        got = np.array(body["events"][key])
        # every annotated event found: the reference is Visual3D's Zeni variant, whose heel strikes come ~40 ms
        # before the force plates' (docs/gait_analysis.md), so heel strikes differ more than toe-offs here
        tol = 0.1 if key.endswith("hs") else 0.06
        assert all(np.min(np.abs(got - t)) < tol for t in ref), key
    assert body["summary"]["asym_sp_pct"]["n"] >= 1
    assert {"mean", "sd", "n"} <= set(body["summary"]["asym_sl_pct"])


def test_c3d_upload(researcher_client, tmp_path) -> None:  # noqa: ANN001
    import ezc3d

    from tests.unit.analysis.ndt_synthetic_gait import walker_trial

    trial = walker_trial(seed=3, duration_s=20.0)
    t, markers = trial[0], trial[1]
    names = sorted(markers)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = names
    pts = np.ones((4, len(names), len(t)))
    for i, m in enumerate(names):
        pts[:3, i, :] = np.nan_to_num(np.asarray(markers[m]).T, nan=0.0)
    c3d["data"]["points"] = pts
    path = tmp_path / "walk.c3d"
    c3d.write(str(path))
    r = researcher_client.post("/api/v1/gait/analyze", files={"file": ("walk.c3d", path.read_bytes(),
                                                                      "application/octet-stream")},
                               data={"paretic_side": "left"})
    assert r.status_code == 200, r.text
    assert len(r.json()["cycles"]) >= 5


def test_bad_trials_get_reasons(researcher_client) -> None:  # noqa: ANN001
    post = lambda name, content, side="left": researcher_client.post(  # noqa: E731
        "/api/v1/gait/analyze", files={"file": (name, content, "text/csv")}, data={"paretic_side": side})
    r = post("x.csv", b"\x00\x01garbage")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "file"]
    no_heel = "t_s,LTOE_x,LTOE_y,LTOE_z\n" + "".join(f"{i / 100},1,2,3\n" for i in range(300))
    r = post("x.csv", no_heel.encode())
    assert r.status_code == 422 and "heel" in r.json()["detail"][0]["msg"]
    short = io.BytesIO()
    header = "t_s," + ",".join(f"{m}_{a}" for m in ("LHEE", "RHEE", "LTOE", "RTOE") for a in "xyz")
    short.write((header + "\n" + "".join(f"{i / 100}," + ",".join(["1.0"] * 12) + "\n" for i in range(50))).encode())
    r = post("x.csv", short.getvalue())
    assert r.status_code == 422
    r = post("x.csv", b"t_s\n", side="middle")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "paretic_side"
    r = post("x.csv", b"")
    assert r.status_code == 422


def test_gait_needs_login(client) -> None:  # noqa: ANN001
    r = client.post("/api/v1/gait/analyze", files={"file": ("x.csv", b"t_s\n", "text/csv")},
                    data={"paretic_side": "left"})
    assert r.status_code == 401
