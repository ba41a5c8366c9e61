// The API reference page (/api/v1/redoc): ReDoc from this server's own copy (vendor/redoc, the standalone bundle
// of npm redoc), on the OpenAPI document of this server.  No CDN, no inline script.  Search is off: ReDoc's
// search index runs in a worker made from a blob: URL, which the page's Content-Security-Policy does not allow.
window.Redoc.init("/api/v1/openapi.json", { disableSearch: true, hideDownloadButton: false },
  document.getElementById("redoc"));
