"""The FastAPI application: built by ``create_app`` around a store, a site and a live projector.

The projector follows the store in a background thread for the app's lifetime; the routes only
read from it. Workers write through the ingest router (``backend.api.ingest``), authorised by
the API tokens of ``tokens``; people sign in through ``backend.api.sessions`` as the users of
``users``; operators' commands go through ``backend.api.commands``; the log, workpiece histories
and crane trajectories through ``backend.api.history``; the live stream (SSE) through
``backend.api.live``. Every other route says which permission it needs
(``backend.api.roles``), and every response carries the security headers of
``backend.api.headers``. A store that cannot be reached answers 503 on every route,
so a worker knows to spool and retry. Nothing is built at import time.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from typing import Annotated

from fastapi import Depends, FastAPI, HTTPException, Query, Request, status
from fastapi.responses import JSONResponse

from backend.api.analytics import analytics_router
from backend.api.commands import commands_router
from backend.api.exports import exports_router
from backend.api.headers import SecurityHeaders
from backend.api.history import history_router
from backend.api.ingest import ingest_router
from backend.api.live import LiveStream, live_router
from backend.api.login_limit import LoginLimiter
from backend.api.roles import Permission, require
from backend.api.schemas import Health, StateView
from backend.api.sessions import sessions_router
from backend.domain.projection import state_json
from backend.domain.site import Site
from backend.domain.timestamps import normalize
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import SchemaNotReady, StoreUnavailable
from backend.store.tokens import TokenRegistry
from backend.store.users import UserRegistry

RETRY_AFTER_S = 5
"""What a 503 asks a client to wait before it tries again."""


def create_app(
    store: EventStore,
    site: Site,
    snapshot_every: int = 1_000,
    tokens: TokenRegistry | None = None,
    users: UserRegistry | None = None,
    login_limiter: LoginLimiter | None = None,
    clock: Callable[[], datetime] | None = None,
) -> FastAPI:
    """The API over ``store``.

    Without ``tokens`` no API token exists and ingest answers 401; without ``users`` nobody
    can sign in, and every route but health answers 401. ``login_limiter`` (default: the
    standard limits on the monotonic clock) counts failed logins; tests pass their own clock.
    ``clock`` (default: the system's UTC clock) times operators' commands.
    """
    projector = LiveProjector(store, site, snapshot_every=snapshot_every)
    stop = threading.Event()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        projector.catch_up()
        follower = threading.Thread(
            target=projector.follow, args=(stop,), name="live-projection", daemon=True
        )
        follower.start()
        try:
            yield
        finally:
            stop.set()
            store.wake_waiters()
            follower.join(timeout=5)

    # No Swagger UI: its page loads scripts from a CDN, and forgetrace talks to loopback only.
    app = FastAPI(
        title="forgetrace", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None
    )
    app.state.projector = projector
    app.state.store = store
    app.state.tokens = tokens
    app.state.users = users  # read by backend.api.roles.require
    app.add_middleware(SecurityHeaders)
    app.add_exception_handler(StoreUnavailable, _store_unavailable)
    app.add_exception_handler(SchemaNotReady, _store_unavailable)
    app.include_router(sessions_router(users, login_limiter or LoginLimiter()))
    app.include_router(ingest_router(store, tokens))
    app.include_router(commands_router(store, projector, site, clock or _utc_now))
    app.include_router(history_router(store, projector, site))
    live = LiveStream(store, projector, site)
    app.state.live = live  # a server shutting down ends its streams (backend.api.serving)
    app.include_router(live_router(store, live))
    app.include_router(analytics_router(store, projector, site, clock or _utc_now))
    app.include_router(exports_router(store, projector, site, clock or _utc_now))
    readers = [Depends(require(Permission.READ))]

    @app.get("/api/health", response_model=Health, tags=["system"])
    def health() -> Health:
        engine = "postgresql" if store.url.startswith("postgresql") else "sqlite"
        return Health(status="ok", store=engine, head=store.head(), folded=projector.position)

    @app.get("/api/state", response_model=StateView, tags=["state"], dependencies=readers)
    def state(
        at: Annotated[
            datetime | None,
            Query(description="An ISO 8601 instant with offset; omitted: the live state."),
        ] = None,
    ) -> StateView:
        if at is None:
            current, position = projector.view()
            view = state_json(current, site)
            return StateView.model_validate({**view, "live": True, "position": position})
        try:
            moment = normalize(at)
        except ValueError as exc:
            raise HTTPException(status_code=422, detail=f"at: {exc}") from exc
        position = projector.position  # read first: the state shown folds at least this much
        view = state_json(projector.state_at(moment), site)
        return StateView.model_validate({**view, "live": False, "position": position})

    return app


def _utc_now() -> datetime:
    return datetime.now(UTC)


async def _store_unavailable(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        content={"detail": f"the event store is unavailable: {exc}"},
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )
