"""The answers every route shares, kept true in the OpenAPI description and on the wire.

Some answers come from layers all routes share rather than from a route's own code, so a route
would have to repeat them to be described truly, and a new route would forget:

- 401 and 403 from ``backend.api.roles.require`` (or the ingest token check) on every
  operation that names a security scheme: not signed in / no token, and not allowed;
- 400 from FastAPI itself on every operation with a request body, when the body is not JSON at
  all (422 is for JSON of the wrong shape);
- 405 on a path that exists for other methods. FastAPI makes one route per method, and
  Starlette's answer names only the methods of the first route at the path in its ``Allow``
  header; ``allow_every_method`` names all of them, as RFC 9110 asks.

``tests/integration/test_api_schema.py`` (Schemathesis) holds the API to its description.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.routing import iter_route_contexts
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.routing import compile_path

PROBLEM = {"$ref": "#/components/schemas/Problem"}
SHARED_ANSWERS = {
    "401": "Not signed in (no session cookie or API token, or one that has ended).",
    "403": "Signed in, but this role or token scope may not do this; or a cookie without its "
    "CSRF token.",
}
NOT_JSON = "The request body is not JSON."


def document_shared_answers(app: FastAPI, components: Mapping[str, Any] | None = None) -> None:
    """Make ``app.openapi()`` list the shared answers (module docstring) on every operation,
    with ``components``: schemas that bodies parsed by hand refer to (``backend.api.ingest``)."""

    build = app.openapi  # FastAPI's own: caches its result in app.openapi_schema

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()  # now also app.openapi_schema: the additions below are cached with it
        known = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, component in (components or {}).items():
            if known.setdefault(name, component) != component:
                raise ValueError(f"two different OpenAPI schemas are named {name!r}")
        for operations in schema.get("paths", {}).values():
            for operation in operations.values():
                _add_shared_answers(operation)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _add_shared_answers(operation: dict[str, Any]) -> None:
    answers = operation.setdefault("responses", {})
    problem = {"application/json": {"schema": PROBLEM}}
    if operation.get("security"):
        for code, description in SHARED_ANSWERS.items():
            answers.setdefault(code, {"description": description, "content": problem})
    if "requestBody" in operation:
        answers.setdefault("400", {"description": NOT_JSON, "content": problem})


def allow_every_method(app: FastAPI) -> None:
    """Answer 405 with every method the path has in ``Allow`` (module docstring)."""

    async def method_not_allowed(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code == 405:
            path = request.url.path
            methods = {
                method
                for route in iter_route_contexts(app.routes)
                if route.path is not None and compile_path(route.path)[0].fullmatch(path)
                for method in route.methods or ()
            }
            if methods:
                exc.headers = {**(exc.headers or {}), "Allow": ", ".join(sorted(methods))}
        return await http_exception_handler(request, exc)

    app.add_exception_handler(StarletteHTTPException, method_not_allowed)
