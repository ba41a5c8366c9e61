// The API docs page (/api/v1/docs): Swagger UI from this server's own copy (vendor/swagger-ui, from npm
// swagger-ui-dist), on the OpenAPI document of this server.  No CDN, no inline script.
window.__apiDocs = window.SwaggerUIBundle({
  url: "/api/v1/openapi.json",
  dom_id: "#swagger-ui",
  deepLinking: true,
  withCredentials: true,
});
