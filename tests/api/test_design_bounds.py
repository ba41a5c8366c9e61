"""/design/* input bounds (issue 11, finding 3) and the sandbox's 503 answers through HTTP."""

from __future__ import annotations

import threading
import time
from typing import Iterator

import pytest

from backend.api.routes import design as design_routes
from backend.services.sandbox import Sandbox, SandboxLimits

TD04AD = {"plant": {"num": [1e308], "den": [1e-308, 1]}, "weight": {"num": [1e308], "den": [1, 1]}}
G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}


def _locs(r) -> list[list]:  # noqa: ANN001
    return [e["loc"] for e in r.json()["detail"]]


def test_the_td04ad_request_is_refused_with_field_messages(researcher_client) -> None:  # noqa: ANN001
    t0 = time.monotonic()
    r = researcher_client.post("/api/v1/design/loopshaping", json=TD04AD)
    assert r.status_code == 422, r.text
    assert time.monotonic() - t0 < 5
    locs = _locs(r)
    assert ["body", "plant", "num"] in locs and ["body", "weight", "num"] in locs
    assert any("1e+12" in e["msg"] for e in r.json()["detail"])
    # the service keeps answering, and the documented NDT design still works
    ok = researcher_client.post("/api/v1/design/loopshaping", json={"plant": G0, "weight": W})
    assert ok.status_code == 200 and ok.json()["b_opt"] == pytest.approx(0.2579, abs=5e-4)


def test_coefficient_bounds(researcher_client) -> None:  # noqa: ANN001
    post = lambda body: researcher_client.post("/api/v1/design/loopshaping", json=body)  # noqa: E731
    r = post({"plant": {"num": [1.0], "den": [1e-9, 1, 1e4]}, "weight": W})  # 13 decades
    assert r.status_code == 422 and _locs(r) == [["body", "plant", "den"]]
    assert "decades" in r.json()["detail"][0]["msg"]
    r = post({"plant": {"num": [1.0], "den": [0, 1, 2]}, "weight": W})
    assert r.status_code == 422 and _locs(r) == [["body", "plant", "den"]]
    assert "leading denominator" in r.json()["detail"][0]["msg"]
    r = post({"plant": {"num": [1.0] * 22, "den": [1.0] * 22}, "weight": W})
    assert r.status_code == 422 and ["body", "plant", "num"] in _locs(r)
    # RST polynomials too (ascending powers of q^-1)
    rst = {"A": [1.0, -0.8602], "B": [1e13], "delay": 1, "Am": [1.0, -1.5283, 0.5933],
           "Ao": [1.0, -0.6160, 0.1239], "sample_time_s": 20.0}
    r = researcher_client.post("/api/v1/design/rst", json=rst)
    assert r.status_code == 422 and _locs(r) == [["body", "B"]]


def test_arx_bounds(researcher_client) -> None:  # noqa: ANN001
    big = [0.0] * 200_000  # 200 000 samples x 100 orders took 67 s of CPU
    r = researcher_client.post("/api/v1/design/arx", json={"u": big, "y": big, "orders": [[20, 20, 1]] * 100})
    assert r.status_code == 422 and ["body", "u"] in _locs(r) and ["body", "y"] in _locs(r)
    sig = [float(i % 7) for i in range(50_000)]
    r = researcher_client.post("/api/v1/design/arx", json={"u": sig, "y": sig, "orders": [[20, 20, 1]] * 20})
    assert r.status_code == 422 and _locs(r) == [["body", "orders"]] and "too much work" in r.text
    r = researcher_client.post("/api/v1/design/arx", json={"u": [0.0] * 20, "y": [0.0] * 19, "orders": [[1, 1, 1]]})
    assert r.status_code == 422 and _locs(r) == [["body", "y"]]
    r = researcher_client.post("/api/v1/design/arx", json={"u": [1e13] * 20, "y": [0.0] * 20, "orders": [[1, 1, 1]]})
    assert r.status_code == 422 and _locs(r) == [["body", "u"]]


def test_nu_gap_family_bounds(researcher_client) -> None:  # noqa: ANN001
    plant = {"num": [1.0] * 63, "den": [1.0] * 64}  # 50 x 64 coefficients took 41 s
    r = researcher_client.post("/api/v1/design/nu-gap", json={"family": [plant] * 50})
    assert r.status_code == 422 and ["body", "family"] in _locs(r)
    r = researcher_client.post("/api/v1/design/nu-gap", json={"family": [G0] * 20})
    assert r.status_code == 200, r.text


@pytest.fixture
def own_sandbox(app) -> Iterator[Sandbox]:  # noqa: ANN001
    sb = Sandbox(SandboxLimits(workers=1, max_queued=0, retry_after_s=9))
    app.state.sandbox = sb
    yield sb
    sb.close()


def test_timeout_is_503_with_retry_after(researcher_client, own_sandbox, monkeypatch) -> None:  # noqa: ANN001
    assert researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": G0}).status_code == 200
    monkeypatch.setattr(design_routes, "DESIGN_TIMEOUT_S", 0.001)  # no design finishes in 1 ms
    r = researcher_client.post("/api/v1/design/loopshaping", json={"plant": G0, "weight": W})
    assert r.status_code == 503 and r.headers["Retry-After"] == "9"
    assert "longer than" in r.json()["detail"]
    monkeypatch.setattr(design_routes, "DESIGN_TIMEOUT_S", 15.0)
    assert researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": G0}).status_code == 200


def test_all_workers_busy_is_503(researcher_client, own_sandbox) -> None:  # noqa: ANN001
    own_sandbox.run(pow, 1, 1)
    busy = threading.Thread(target=own_sandbox.run, args=(time.sleep, 3.0))
    busy.start()
    time.sleep(0.3)
    r = researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": G0})
    assert r.status_code == 503 and r.headers["Retry-After"] == "9"
    busy.join()
    assert researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": G0}).status_code == 200
