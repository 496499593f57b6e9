"""The FastAPI application: built by ``create_app`` around a store, a site and a live projector.

The projector follows the store in a background thread for the app's lifetime; the routes only
read from it. Workers write through the ingest router (``backend.api.ingest``), authorised by
the API tokens of ``tokens``; people sign in through ``backend.api.sessions`` as the users of
``users``; operators' commands go through ``backend.api.commands``; the log, workpiece histories
and crane trajectories through ``backend.api.history``; the live stream (SSE) through
``backend.api.live``; readiness and the Prometheus metrics through ``backend.api.operations``,
whose middleware also counts, times and logs every request. Every other route says which
permission it needs (``backend.api.roles``), and every response carries the security headers of
``backend.api.headers``. A store that cannot be reached answers 503 on every route,
so a worker knows to spool and retry. The built web app (``frontend/dist``, issue 7) is served
at ``/`` behind every API route, with ``index.html`` for any other page a browser asks for.
Nothing is built at import time.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Query, Request, status
from fastapi.responses import JSONResponse

from backend.api.analytics import analytics_router
from backend.api.cameras import cameras_router
from backend.api.commands import commands_router
from backend.api.contract import allow_every_method, document_shared_answers
from backend.api.evidence import evidence_router
from backend.api.exports import exports_router
from backend.api.headers import SecurityHeaders
from backend.api.history import history_router
from backend.api.ingest import ingest_item_schemas, ingest_router
from backend.api.live import LiveStream, live_router
from backend.api.login_limit import LoginLimiter
from backend.api.operations import RequestObserver, operations_router
from backend.api.query_types import Instant
from backend.api.roles import Permission, require
from backend.api.schemas import Health, SiteView, StateView
from backend.api.sessions import sessions_router
from backend.camera_board import CameraBoard
from backend.domain.fsm import ShopState
from backend.domain.projection import state_json
from backend.domain.site import Site
from backend.domain.timestamps import format_time, normalize
from backend.metrics import Metrics
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import SchemaNotReady, StoreUnavailable
from backend.store.evidence import EvidenceStore, evidence_beside
from backend.store.tokens import TokenRegistry
from backend.store.users import UserRegistry

RETRY_AFTER_S = 5
"""What a 503 asks a client to wait before it tries again."""
WEB_APP = Path(__file__).resolve().parents[2] / "frontend" / "dist"
"""Where ``npm run build`` (``make frontend/dist``) puts the web app."""


def create_app(
    store: EventStore,
    site: Site,
    snapshot_every: int = 1_000,
    tokens: TokenRegistry | None = None,
    users: UserRegistry | None = None,
    login_limiter: LoginLimiter | None = None,
    clock: Callable[[], datetime] | None = None,
    web_app: Path | None = WEB_APP,
    metrics: Metrics | None = None,
    evidence: EvidenceStore | None = None,
) -> FastAPI:
    """The API over ``store``.

    Without ``tokens`` no API token exists and ingest answers 401; without ``users`` nobody
    can sign in, and every route but health answers 401. ``login_limiter`` (default: the
    standard limits on the monotonic clock) counts failed logins; tests pass their own clock.
    ``clock`` (default: the system's UTC clock) times operators' commands. ``web_app`` is the
    built frontend served at ``/`` when it holds an ``index.html`` (None: serve no frontend).
    ``metrics`` (default: a fresh set) is what ``GET /metrics`` shows. ``evidence`` (default:
    the one in the store's database, on its engine) keeps the primitives' keyframes.
    """
    projector = LiveProjector(store, site, snapshot_every=snapshot_every)
    metrics = metrics or Metrics()
    stop = threading.Event()
    following = threading.Event()  # set while the follower runs: readiness checks it

    def follow() -> None:
        try:
            projector.follow(stop)
        finally:
            following.clear()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        projector.catch_up()
        follower = threading.Thread(target=follow, name="live-projection", daemon=True)
        # Set before the thread starts: a readiness check right after start-up is not refused.
        following.set()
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
    app.state.metrics = metrics
    app.add_middleware(SecurityHeaders)
    # Added last, so outermost: it times and logs every answer, security headers and errors too.
    app.add_middleware(RequestObserver, metrics=metrics)
    app.add_exception_handler(StoreUnavailable, _store_unavailable)
    app.add_exception_handler(SchemaNotReady, _store_unavailable)
    allow_every_method(app)
    document_shared_answers(app, ingest_item_schemas()[2])
    app.include_router(sessions_router(users, login_limiter or LoginLimiter()))
    app.include_router(ingest_router(store, tokens, projector=projector, metrics=metrics))
    app.include_router(commands_router(store, projector, site, clock or _utc_now, metrics))
    app.include_router(history_router(store, projector, site))
    live = LiveStream(store, projector, site)
    app.state.live = live  # a server shutting down ends its streams (backend.api.serving)
    app.include_router(live_router(store, live))
    app.include_router(operations_router(store, projector, metrics, following))
    metrics.gauge("forgetrace_log_head", "The event log's last position.", store.head)
    metrics.gauge(
        "forgetrace_projection_position",
        "The last log position the live projection folded.",
        lambda: projector.position,
    )
    metrics.gauge(
        "forgetrace_live_clients", "Live stream (SSE) clients connected.", lambda: live.clients
    )
    board = CameraBoard([camera.id for camera in site.cameras], _utc_now)
    app.state.cameras = board  # the demo's in-process feed reports here (backend.demo.twin)
    app.include_router(cameras_router(board, tokens))
    app.include_router(evidence_router(evidence or evidence_beside(store), site, tokens))
    metrics.labelled_gauge(
        "forgetrace_camera_fps", "Frames a second, as ingest last reported.", "camera", board.fps
    )
    metrics.labelled_gauge(
        "forgetrace_camera_up", "1 while ingest reports the camera live.", "camera", board.up
    )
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
            Instant | None,
            Query(description="An ISO 8601 instant with offset; omitted: the live state."),
        ] = None,
    ) -> StateView:
        if at is None:
            current, position = projector.view()
            view = _with_since(state_json(current, site), current)
            return StateView.model_validate({**view, "live": True, "position": position})
        try:
            moment = normalize(at)
        except ValueError as exc:
            raise HTTPException(status_code=422, detail=f"at: {exc}") from exc
        position = projector.position  # read first: the state shown folds at least this much
        past = projector.state_at(moment)
        view = _with_since(state_json(past, site), past)
        return StateView.model_validate({**view, "live": False, "position": position})

    @app.get("/api/site", response_model=SiteView, tags=["state"], dependencies=readers)
    def site_geometry() -> dict[str, Any]:
        """The site's floorplan, regions, furnace doors and cranes, for the map; camera
        sources are redacted."""
        return site.public_view()

    if web_app is not None and (web_app / "index.html").is_file():
        # Low priority: checked only when no API route matched; a page reload on any hash
        # route gets index.html.
        app.frontend("/", directory=web_app, fallback="index.html")

    return app


def _with_since(view: dict[str, Any], state: ShopState) -> dict[str, Any]:
    """``view`` (DESIGN.md's replay state) with when each crane and workpiece entered its
    state: the map shows how long a workpiece has rested where it lies."""
    for crane_id, crane in view["cranes"].items():
        since = state.crane(crane_id).since
        crane["since"] = None if since is None else format_time(since)
    for piece_id, piece in view["workpieces"].items():
        held = state.piece(piece_id)
        piece["since"] = None if held is None else format_time(held.since)
    return view


def _utc_now() -> datetime:
    return datetime.now(UTC)


async def _store_unavailable(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        content={"detail": f"the event store is unavailable: {exc}"},
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )
