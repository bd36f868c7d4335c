// Starts Swagger UI on the service's own OpenAPI description (a served file: the CSP allows no inline script).
"use strict";
window.ui = SwaggerUIBundle({url: "/openapi.json", dom_id: "#swagger-ui", deepLinking: true});
