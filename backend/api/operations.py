"""What a plant's operations need from the API: readiness, metrics, and a log line per request.

    GET /api/ready   200 {"status": "ready", ...} or 503 {"status": "not ready", "reason": ...}
    GET /metrics     Prometheus text format (``backend.metrics``)

``/api/health`` (``backend.api.app``) says the process answers; ``/api/ready`` says it can do
its work: the store answers, its schema is at the revision this code needs, and the live
projection is running and has folded everything committed when the request arrived (within
``READY_WAIT_S``). A load balancer or compose healthcheck sends traffic only to a ready API.
It is public, like health, and says nothing secret (no URLs, no credentials).

``/metrics`` needs ``Permission.MONITOR``: an API token with the ``metrics`` scope
(``forgetrace users token create --name prometheus --scope metrics``; Prometheus sends it as
a bearer token) or a signed-in admin. It is not public because its labels describe the shop's
traffic; a token rather than a session because a scraper cannot sign in.

Both are left out of the OpenAPI schema: they are for machines that run the plant, not for the
web app, whose client is generated from that schema.

``RequestObserver`` (plain ASGI, so the live stream passes unbuffered) counts and times every
request by route template and writes one log line per request with the method, route, status
and duration. It never logs the query string, the headers or the body: tokens travel in
headers, passwords in bodies, and a route's parameters are the route's business.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

from fastapi import APIRouter, Depends, Response, status
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.api.roles import Permission, require
from backend.metrics import CONTENT_TYPE, UNMATCHED_ROUTE, Metrics
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import StoreError

request_log = logging.getLogger("forgetrace.request")

READY_WAIT_S = 2.0
"""How long readiness waits for the projection to fold what was committed when it was asked:
under a steady ingest the head moves all the time, and a healthy follower folds it in
milliseconds."""
READY_POLL_S = 0.02


class Ready(BaseModel):
    status: Literal["ready"] = "ready"
    head: int = Field(description="The log's last position.")
    folded: int = Field(description="The last position the live projection folded.")


class NotReady(BaseModel):
    status: Literal["not ready"] = "not ready"
    reason: str = Field(description="What is not ready, and what to do about it.")


def operations_router(
    store: EventStore,
    projector: LiveProjector,
    metrics: Metrics,
    following: threading.Event,
) -> APIRouter:
    """``following`` is set while the projection's follower thread runs."""
    router = APIRouter(tags=["system"])
    monitors = [Depends(require(Permission.MONITOR))]

    @router.get("/api/ready", response_model=Ready, include_in_schema=False)
    def ready() -> Ready | JSONResponse:
        try:
            store.check_schema()
            head = store.head()
        except StoreError as exc:
            return _not_ready(f"the event store is not ready: {exc}")
        if not following.is_set():
            return _not_ready("the live projection is not running: see the API's log")
        deadline = time.monotonic() + READY_WAIT_S
        while projector.position < head and time.monotonic() < deadline:
            time.sleep(READY_POLL_S)
        folded = projector.position
        if folded < head:
            return _not_ready(
                f"the live projection has folded up to position {folded} of {head} "
                f"after {READY_WAIT_S:g} s: it is still catching up"
            )
        return Ready(head=head, folded=folded)

    @router.get("/metrics", include_in_schema=False, dependencies=monitors)
    def metrics_text() -> Response:
        return Response(content=metrics.exposition(), media_type=CONTENT_TYPE)

    return router


def _not_ready(reason: str) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        content=NotReady(reason=reason).model_dump(),
        headers={"Retry-After": "5"},
    )


def route_template(scope: Scope) -> str:
    """The path template of the route that answered (``/api/cranes/{crane}/trajectory``)."""
    route = scope.get("route")
    path = getattr(route, "path_format", None) or getattr(route, "path", None)
    return path if isinstance(path, str) else UNMATCHED_ROUTE


class RequestObserver:
    """Counts, times and logs each HTTP request (see the module)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        answered = {"status": 500}

        async def send_observed(message: Message) -> None:
            if message["type"] == "http.response.start":
                answered["status"] = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_observed)
        finally:
            seconds = time.perf_counter() - started
            method = str(scope.get("method", ""))
            route = route_template(scope)
            code = answered["status"]
            self.metrics.request(method, route, code, seconds)
            # 503 is the store or readiness saying "not now", which a healthcheck repeats.
            level = logging.INFO
            if code >= 500:
                level = logging.ERROR if code == 500 else logging.WARNING
            request_log.log(
                level,
                "%s %s %d %.1f ms",
                method,
                route,
                code,
                seconds * 1000,
                extra={
                    "method": method,
                    "route": route,
                    "status": code,
                    "duration_ms": round(seconds * 1000, 3),
                },
            )
