"""Schemathesis over the whole OpenAPI document against the ASGI app (in process, no network), as an admin.

A short stateless run (a few hundred cases, valid and invalid) and a short stateful one (calls chained along
the links Schemathesis infers); the long runs are ``bench/bench_fuzz.py``.  No server error, no answer that
violates its documented schema, no undocumented status code or content type.  What it still finds and is
accepted, by design:

- "Schema-valid request rejected" on ``POST /sessions``: ``params`` is protocol-specific and checked against
  the protocol's own model, the patient must exist, the preset must offer the protocol, and a dry run refuses
  what only the run can check (a maximal work rate, a controller's vector margin); JSON Schema cannot say
  that, so a schema-valid body is often a 422 with the reason.
- "Schema-violating request accepted" on ``GET /patients``: an object generated for ``q`` is serialised as
  other query keys (form style, exploded), which leaves ``q`` out: the request the server sees is valid.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.bench_fuzz import make_app, run_fuzz, run_stateful

MUST_BE_ZERO = ("Server error", "Response violates schema", "Undocumented status code",
                "Undocumented Content-Type",
                "Missing Content-Type header", "JSON deserialization error", "Allow header mismatch",
                "Wrong response to undeclared method")


@pytest.mark.slow
def test_stateless_fuzz_finds_no_server_error_or_schema_violation(tmp_path: Path) -> None:
    app, headers = make_app(tmp_path)
    try:
        counts = run_fuzz(app, headers, examples=10, seed=1)
        me = app.state.fuzz_client.get("/api/v1/users/me", headers=headers)
        assert me.status_code == 200, "the fuzz locked its admin out: the counts mean little"
    finally:
        app.state.manager.estop(None)
        app.state.fuzz_client.__exit__(None, None, None)
    print(counts.report())
    assert counts.cases >= 300 and counts.operations >= 35
    assert counts.server_errors == 0, counts.report()
    for title in MUST_BE_ZERO:
        assert counts.count(title) == 0, f"{title}\n{counts.report()}"


@pytest.mark.slow
def test_stateful_fuzz_finds_no_server_error_or_schema_violation(tmp_path: Path) -> None:
    app, headers = make_app(tmp_path)
    try:
        counts = run_stateful(app, headers, scenarios=12, steps=6)
        me = app.state.fuzz_client.get("/api/v1/users/me", headers=headers)
        assert me.status_code == 200, "the fuzz locked its admin out: the counts mean little"
    finally:
        app.state.manager.estop(None)
        app.state.fuzz_client.__exit__(None, None, None)
    print(counts.report())
    assert counts.cases >= 50
    assert counts.server_errors == 0, counts.report()
    for title in MUST_BE_ZERO:
        assert counts.count(title) == 0, f"{title}\n{counts.report()}"
