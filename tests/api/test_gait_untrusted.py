"""POST /gait/analyze on hostile uploads (issue 11, finding 7): a CSV field over 128 KiB and a header of many long
marker names get a 422 with a short, clear message (they gave a 500 and a 1.7 MB message)."""

from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / "unit" / "analysis" / "data"


def _post(client, name: str, content: bytes):  # noqa: ANN001, ANN202
    return client.post("/api/v1/gait/analyze", files={"file": (name, content, "text/csv")},
                       data={"paretic_side": "left"})


def test_a_field_over_128_kib_is_a_422(researcher_client) -> None:  # noqa: ANN001
    header = "t_s,LHEE_x,LHEE_y,LHEE_z\n"
    rows = "".join(f"{i / 100},1,2,3\n" for i in range(10))
    content = (header + rows + "0.2,1,2," + "9" * (200 * 1024) + "\n").encode()
    r = _post(researcher_client, "x.csv", content)
    assert r.status_code == 422, r.text[:300]
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "file"]
    assert "longer than 128 KiB" in detail["msg"] and "line 12" in detail["msg"]
    assert len(r.content) < 1000


def test_missing_marker_message_is_bounded(researcher_client) -> None:  # noqa: ANN001
    names = [f"M{i:03d}_" + "X" * 200 for i in range(300)]
    header = "t_s," + ",".join(f"{n}_{a}" for n in names for a in "xyz")
    row = ",".join(["0.0"] + ["1"] * (3 * len(names)))
    r = _post(researcher_client, "many.csv", f"{header}\n{row}\n".encode())
    assert r.status_code == 422
    msg = r.json()["detail"][0]["msg"]
    assert "missing heel marker" in msg and "LHEE" in msg
    assert "and 280 more" in msg and "M000_" in msg
    assert len(msg) < 1200  # it was 1.7 MB for a large header


def test_non_numeric_cell_message_is_bounded(researcher_client) -> None:  # noqa: ANN001
    content = ("t_s,LHEE_x,LHEE_y,LHEE_z\n0.0,1,2," + "a" * 100_000 + "\n0.01,1,2,3\n").encode()
    r = _post(researcher_client, "x.csv", content)
    assert r.status_code == 422
    msg = r.json()["detail"][0]["msg"]
    assert "is not a number" in msg and "row 2" in msg and len(msg) < 200


def test_real_trial_still_analysed_from_the_spooled_file(researcher_client) -> None:  # noqa: ANN001
    r = _post(researcher_client, "trial.csv", (DATA / "gaitkit_parkinson_markers.csv").read_bytes())
    assert r.status_code == 200, r.text
    assert r.json()["n_frames"] == 671
