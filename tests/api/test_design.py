"""/design/* endpoints: the documents' numbers through HTTP, validation (422 with reasons), auth."""

from __future__ import annotations

import numpy as np
import pytest

G0 = {"num": [-21.39, 339.4], "den": [1, 39.09, 64.89]}
W = {"num": [4, 0.8], "den": [0.1225, 0.7, 1]}
VO2 = {"A": [1.0, -0.8602], "B": [0.01127], "delay": 1, "Am": [1.0, -1.5283, 0.5933], "Ao": [1.0, -0.6160, 0.1239],
       "sample_time_s": 20.0, "integral": True}


def test_rst_vo2_reproduces_thesis(researcher_client) -> None:  # noqa: ANN001
    r = researcher_client.post("/api/v1/design/rst", json=VO2)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["vector_margin"] == pytest.approx(0.80, abs=0.005)  # thesis Table 5.3
    # closed-loop poles are the roots of Am Ao (independent check with numpy)
    poles = [complex(p["re"], p["im"]) for p in d["closed_loop_poles"]]
    expected = np.roots(np.polymul(VO2["Am"], VO2["Ao"]))
    for p in expected:
        assert min(abs(p - q) for q in poles) < 1e-6
    assert {"R", "S", "T", "Am", "Ao", "nyquist"} <= set(d)


def test_rst_from_rise_time_spec(researcher_client) -> None:  # noqa: ANN001
    body = {**VO2, "Am": {"rise_time_s": 200, "damping": 0.9}, "Ao": {"rise_time_s": 50, "damping": 0.9}}
    d = researcher_client.post("/api/v1/design/rst", json=body).json()
    np.testing.assert_allclose(d["Am"], VO2["Am"], atol=3e-3)


def test_rst_invalid_422(researcher_client) -> None:  # noqa: ANN001
    r = researcher_client.post("/api/v1/design/rst", json={**VO2, "Am": [1.0, -2.5, 1.6]})  # unstable Am
    assert r.status_code == 422 and "stable" in r.json()["detail"][0]["msg"]
    r = researcher_client.post("/api/v1/design/rst", json={**VO2, "A": [2.0, -0.5]})
    assert r.status_code == 422 and "monic" in r.json()["detail"][0]["msg"]
    r = researcher_client.post("/api/v1/design/rst", json={**VO2, "delay": 0})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "delay"]


def test_loopshaping_ndt_bopt(researcher_client) -> None:  # noqa: ANN001
    r = researcher_client.post("/api/v1/design/loopshaping", json={"plant": G0, "weight": W, "gamma_factor": 1.1})
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["b_opt"] == pytest.approx(0.2579, abs=5e-4)
    assert d["b_achieved"] <= d["b_opt"] + 1e-9
    assert d["b_achieved"] >= 1 / (1.1 / d["b_opt"]) - 1e-3  # the central controller guarantees b >= 1/gamma
    assert set(d["final_controller"]) == {"num", "den"}


def test_loopshaping_improper_422(researcher_client) -> None:  # noqa: ANN001
    r = researcher_client.post("/api/v1/design/loopshaping",
                               json={"plant": {"num": [1, 0, 0], "den": [1, 1]}, "weight": W})
    assert r.status_code == 422 and "improper" in r.json()["detail"][0]["msg"]


def test_nu_gap_pair_and_family(researcher_client) -> None:  # noqa: ANN001
    same = researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": G0}).json()
    assert same["nu_gap"] == pytest.approx(0.0, abs=1e-6)
    g2 = {"num": [-21.39, 339.4 * 1.05], "den": [1, 39.09, 64.89]}
    a = researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0, "g2": g2}).json()["nu_gap"]
    b = researcher_client.post("/api/v1/design/nu-gap", json={"g1": g2, "g2": G0}).json()["nu_gap"]
    assert 0 < a < 1 and a == pytest.approx(b, abs=1e-9)
    fam = researcher_client.post("/api/v1/design/nu-gap", json={"family": [g2, G0, {**G0, "num": [-21.39, 330]}]})
    assert fam.status_code == 200 and fam.json()["nominal_index"] == 1
    assert researcher_client.post("/api/v1/design/nu-gap", json={"g1": G0}).status_code == 422


def test_fopi_sckafo(researcher_client) -> None:  # noqa: ANN001
    body = {"plant": {"gain": 3.58, "time_constant": 0.01}, "crossover_rad_s": 100, "phase_margin_deg": 40,
            "lambda": 0.68}
    d = researcher_client.post("/api/v1/design/fopi", json=body).json()
    assert d["kp"] == pytest.approx(37.5, abs=0.1)
    assert d["achieved"]["crossover_rad_s"] == pytest.approx(100, rel=1e-3)
    assert d["achieved"]["phase_margin_deg"] == pytest.approx(40, abs=0.1)
    assert researcher_client.post("/api/v1/design/fopi", json={**body, "lambda": 1.5}).status_code == 422


def test_arx_recovers_known_system(researcher_client) -> None:  # noqa: ANN001
    rng = np.random.default_rng(3)
    u = np.repeat(rng.choice([0.0, 1.0], 120), 5)
    y = np.zeros_like(u)
    for k in range(2, len(u)):
        y[k] = 0.8 * y[k - 1] + 0.5 * u[k - 1] + rng.normal(0, 0.01)
    r = researcher_client.post("/api/v1/design/arx", json={"u": u.tolist(), "y": y.tolist(),
                                                          "orders": [[1, 1, 1], [2, 2, 1], [1, 1, 2]]})
    assert r.status_code == 200, r.text
    d = r.json()
    best = d["best"]
    assert (best["na"], best["nb1"], best["k"]) == (1, 1, 1)
    assert best["A"][1] == pytest.approx(-0.8, abs=0.02) and best["B"][0] == pytest.approx(0.5, abs=0.02)
    assert best["fit_pct"] > 90
    r = researcher_client.post("/api/v1/design/arx", json={"u": [0.0] * 20, "y": [0.0] * 19, "orders": [[1, 1, 1]]})
    assert r.status_code == 422


def test_design_needs_login(client) -> None:  # noqa: ANN001
    assert client.post("/api/v1/design/rst", json=VO2).status_code == 401
