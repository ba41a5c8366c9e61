"""Issue 18, found 14: /api/v1/docs renders offline: Swagger UI from this server, no request to another origin, no
Content-Security-Policy violation (before: /docs was blank offline, Swagger UI came from a CDN; /api/v1/docs 404)."""

from __future__ import annotations

from urllib.parse import urlparse

import pytest
from playwright.sync_api import Page, Route, expect

from tests.browser.conftest import audit
from tests.browser.live_server import LiveServer

pytestmark = pytest.mark.browser


def _offline(page: Page) -> tuple[list[str], list[str]]:
    """Block every other origin; collect the blocked URLs and the console errors."""
    outside: list[str] = []

    def only_here(route: Route) -> None:
        if urlparse(route.request.url).hostname not in ("127.0.0.1", "localhost"):
            outside.append(route.request.url)
            route.abort()
        else:
            route.continue_()

    page.route("**/*", only_here)
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text) if m.type == "error" else None)
    return outside, console


def test_api_docs_render_offline(page: Page, server: LiveServer) -> None:
    outside, console = _offline(page)
    page.goto(f"{server.url}/api/v1/docs")
    expect(page.locator(".opblock").first).to_be_visible(timeout=20_000)
    assert page.locator(".opblock").count() > 30
    expect(page.locator(".info")).to_contain_text("Live stream (WebSocket)")
    assert not outside, outside
    assert not [c for c in console if "Content Security Policy" in c], console
    audit(page, "63_api_docs_offline", a11y=False)


def test_redoc_renders_offline(page: Page, server: LiveServer) -> None:
    """ReDoc at /api/v1/redoc renders the operations and the WebSocket section with every other origin blocked."""
    outside, console = _offline(page)
    page.goto(f"{server.url}/api/v1/redoc")
    expect(page.locator(".api-content")).to_contain_text("Live stream (WebSocket)", timeout=20_000)
    assert page.locator("[data-section-id^='operation/']").count() > 30
    assert not outside, outside
    # ReDoc's sidebar always asks for its vendor's logo from cdn.redoc.ly: the CSP refuses it (no request leaves the
    # machine, the bundle then drops the image); nothing else may be refused
    refused = [c for c in console if "Content Security Policy" in c]
    assert all("https://cdn.redoc.ly/redoc/logo-mini.svg" in c and "img-src" in c for c in refused), refused
