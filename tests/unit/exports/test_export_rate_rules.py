"""The exports and the cart import share the per-client limits of the CSV export (before issue 20 the study export
and the import matched no rule)."""

from __future__ import annotations

from backend.api.load_control import rate_rules


def _rule(method: str, path: str) -> str | None:
    for r in rate_rules("/api/v1", "30/minute", "10/minute"):
        if method in r.methods and r.pattern.match(path):
            return r.name
    return None


def test_every_export_and_the_import_are_rate_limited() -> None:
    for path in ("/api/v1/sessions/3/samples.csv", "/api/v1/sessions/3/report.pdf", "/api/v1/sessions/3/export/c3d",
                 "/api/v1/sessions/3/export/bids", "/api/v1/sessions/3/export/fhir", "/api/v1/export/bids"):
        assert _rule("GET", path) == "export", path
    assert _rule("POST", "/api/v1/sessions/3/import/cart") == "import"
    assert _rule("GET", "/api/v1/sessions/3/results") is None
    assert _rule("GET", "/api/v1/export/bidsx") is None
