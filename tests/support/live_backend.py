"""The real API under uvicorn on 127.0.0.1, in a thread, stopped and started again at will.

For the tests where a worker must survive the backend going away (the emitter's spool, the
ingest process): one port across restarts, so the worker's URL stays valid. Waits poll a
condition with a deadline.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import uvicorn
from fastapi import FastAPI

from backend.api.app import create_app
from backend.api.serving import ApiServer
from backend.domain.site import Site
from backend.store import EventStore
from backend.store.tokens import TokenRegistry, open_token_registry
from backend.store.users import UserRegistry
from tests.support.redis_server import free_port


def wait_until(condition: Callable[[], bool], what: str, deadline_s: float = 30.0) -> None:
    end = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"not within {deadline_s} s: {what}")
        time.sleep(0.02)


class LiveBackend:
    def __init__(
        self,
        store: EventStore,
        tokens: TokenRegistry | None,
        site: Site,
        users: UserRegistry | None = None,
    ) -> None:
        self.store, self.tokens, self.site, self.users = store, tokens, site, users
        self.app: FastAPI | None = None
        """The app being served, once started (tests tune its live stream)."""
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        app = create_app(
            self.store, self.site, snapshot_every=100, tokens=self.tokens, users=self.users
        )
        self.app = app
        config = uvicorn.Config(
            app,
            host="127.0.0.1",
            port=self.port,
            log_config=None,
            log_level="warning",
            ws="none",
            lifespan="on",
        )
        # ApiServer ends open live streams first: uvicorn would wait for them forever.
        server = ApiServer(config, app.state.live)
        self._server = server
        self._thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
        self._thread.start()
        wait_until(lambda: server.started, "uvicorn started")

    def stop(self) -> None:
        if self._server is None or self._thread is None:
            return
        self._server.should_exit = True
        self._thread.join(timeout=15)
        assert not self._thread.is_alive(), "uvicorn did not stop"
        self._server = self._thread = None


@contextmanager
def serving_with_token(
    store: EventStore, site: Site, database_url: str
) -> Iterator[tuple[LiveBackend, str]]:
    """The API started over ``store``, and the secret of an ``ingest`` token made for it."""
    with open_token_registry(database_url) as tokens:
        secret = tokens.create("site-perception", ["ingest"]).secret
        live = LiveBackend(store, tokens, site)
        live.start()
        try:
            yield live, secret
        finally:
            live.stop()
