"""Running the API under uvicorn so that a shutdown does not wait on the live streams.

uvicorn stops by waiting for every open response to finish before it runs the app's lifespan
shutdown, and a Server-Sent Events stream never finishes by itself: a plain ``uvicorn.run``
with a wall screen connected would hang on Ctrl-C. ``ApiServer`` ends the streams first
(``LiveStream.close_soon``; each client reconnects elsewhere with its ``Last-Event-ID``), then
shuts down as uvicorn does.
"""

from __future__ import annotations

import socket

import uvicorn
from fastapi import FastAPI
from uvicorn.config import LOGGING_CONFIG

from backend.api.live import LiveStream

GRACEFUL_SHUTDOWN_S = 10
"""How long open requests may take to finish at shutdown before they are cancelled."""


class ApiServer(uvicorn.Server):
    def __init__(self, config: uvicorn.Config, live: LiveStream | None) -> None:
        super().__init__(config)
        self.live = live

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if self.live is not None:
            self.live.close_soon()
        await super().shutdown(sockets)


def api_server(
    app: FastAPI, host: str, port: int, log_level: str = "info", own_logging: bool = False
) -> ApiServer:
    """``own_logging``: the caller configured logging (``backend.logs``); uvicorn must not
    replace it, and its access log stays off: it writes each request's query string, and the
    app's own request log (``backend.api.operations``) already writes one line per request."""
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level=log_level,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_config=None if own_logging else LOGGING_CONFIG,
        access_log=not own_logging,
    )
    live: LiveStream | None = getattr(app.state, "live", None)
    return ApiServer(config, live)


def serve(
    app: FastAPI, host: str, port: int, log_level: str = "info", own_logging: bool = False
) -> None:
    """``uvicorn.run`` for the forgetrace app: blocks until the server stops."""
    api_server(app, host, port, log_level, own_logging).run()
