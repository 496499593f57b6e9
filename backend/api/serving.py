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


def api_server(app: FastAPI, host: str, port: int, log_level: str = "info") -> ApiServer:
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level=log_level,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    live: LiveStream | None = getattr(app.state, "live", None)
    return ApiServer(config, live)


def serve(app: FastAPI, host: str, port: int, log_level: str = "info") -> None:
    """``uvicorn.run`` for the forgetrace app: blocks until the server stops."""
    api_server(app, host, port, log_level).run()
