"""Issue 18, found 14: the API docs are served from this server (no CDN) at /api/v1/docs and /docs, document the
WebSocket's messages, and the live stream ends with an ``end`` message (no polling needed)."""

from __future__ import annotations

import re

from tests.api.test_sessions import create


def test_docs_page_is_local_and_documents_the_websocket(client) -> None:  # noqa: ANN001
    for path in ("/api/v1/docs", "/docs"):
        r = client.get(path)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), (path, r.status_code)
        assert "/static/vendor/swagger-ui/swagger-ui-bundle.js" in r.text and "cdn" not in r.text.lower()
        csp = r.headers["content-security-policy"]
        assert not re.search(r"https?://", csp) and "script-src 'self';" in csp, csp
    assert client.get("/static/vendor/swagger-ui/swagger-ui-bundle.js").status_code == 200
    assert client.get("/redoc").status_code == 404  # FastAPI's CDN-loaded ReDoc is off
    doc = client.get("/api/v1/openapi.json").json()
    desc = doc["info"]["description"]
    assert "/api/v1/ws/sessions/{session_id}" in desc and '"type": "end"' in desc and "heartbeat" in desc


def test_redoc_page_is_local(client) -> None:  # noqa: ANN001
    """ReDoc at /api/v1/redoc: the standalone bundle from this server, an origin-only CSP (before: 404)."""
    r = client.get("/api/v1/redoc")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), r.status_code
    assert "/static/vendor/redoc/redoc.standalone.js" in r.text and not re.search(r"https?://", r.text)
    csp = r.headers["content-security-policy"]
    assert not re.search(r"https?://", csp) and "script-src 'self';" in csp and "frame-ancestors 'none'" in csp, csp
    assert client.get("/static/vendor/redoc/redoc.standalone.js").status_code == 200
    assert client.get("/static/js/redoc_page.js").status_code == 200


def test_live_stream_sends_end_after_the_final_frame(client, login, patient_id) -> None:  # noqa: ANN001
    h = login("clinician")
    token = h["Authorization"].split()[1]
    s = create(client, h, patient_id, clock="realtime", params={"tare_s": 0.5, "duration_s": 1})
    with client.websocket_connect(f"/api/v1/ws/sessions/{s['id']}?token={token}") as ws:
        client.post(f"/api/v1/sessions/{s['id']}/start", headers=h)
        kinds = []
        while True:
            msg = ws.receive_json()
            kinds.append((msg["type"], msg.get("state")))
            if msg["type"] == "end":
                break
    assert kinds[-2] == ("frame", "completed"), kinds[-3:]  # right after the final frame, once
    assert msg == {"type": "end", "session_id": s["id"], "state": "completed", "reason": msg["reason"],
                   "results": f"/api/v1/sessions/{s['id']}/results"}
    assert sum(1 for k, _ in kinds if k == "end") == 1
