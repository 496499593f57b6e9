"""The live stream: one Server-Sent Events stream for wall screens (issue 6, item 8).

    GET /api/live[?after=N]        a reconnect sends ``Last-Event-ID: N`` instead

Needs ``read``. The stream carries, as SSE events:

- ``state`` (``id:`` the log position): each appended fact, the events it derives (Table 1),
  and the new state of every crane and workpiece it concerns, as ``GET /api/state`` shows
  them (``{"position", "fact", "derived", "cranes", "workpieces", "folded"}``);
- ``telemetry``: a crane's newest position (x, y, z, quality, region, the workpiece it holds),
  at most one per crane per ``telemetry_interval_s`` (1 s);
- a ``: heartbeat`` comment after ``heartbeat_s`` (15 s) without anything else, so proxies
  and the browser keep the connection open.

Resuming: the cursor is the log position. A client starts with ``after`` = the ``position``
of the ``GET /api/state`` it drew (default: the head, live only); the browser's reconnect sends
the last ``id:`` it saw as ``Last-Event-ID`` (it wins over ``after``), and the stream replays
every fact after it from the store, then goes on live: no gap, no duplicate. Telemetry is not
replayed (a wall screen wants where a crane is, not where it was): a ``telemetry`` event
carries as ``id:`` the position of the last ``state`` event sent, so resuming from it is
resuming from that fact. The ``cranes``/``workpieces`` of a replayed ``state`` event are the
state when it is sent, not when the fact was appended: the screen shows the present.

How it runs: one thread per app (``LiveStream``) follows the store's head (the store's live
wake-ups: LISTEN/NOTIFY on PostgreSQL) and polls telemetry once a second, builds each message
once, and hands it to every connected client's queue on the event loop. Clients are asyncio
tasks, not threads; reading a replay from the store runs in the thread pool, a chunk at a time.
A client whose queue overflows (a slow link) drops it and catches up from the store instead,
so the follower never waits for anyone. Streams end when the app shuts down (the router's
lifespan) and after ``max_stream_s`` (10 min): the browser then reconnects with its
``Last-Event-ID``, which also re-checks that its session still holds.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoints' annotations at run
# time.

import asyncio
import json
import logging
import threading
import time
from collections.abc import AsyncIterator, Iterable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Header, HTTPException, Query, status
from fastapi.responses import StreamingResponse

from backend.api.query_types import LAST_POSITION
from backend.api.roles import Permission, require
from backend.api.schemas import Problem
from backend.domain.events import CranePosition
from backend.domain.fsm import ShopState
from backend.domain.history import subjects
from backend.domain.projection import crane_json, workpiece_json
from backend.domain.site import Site
from backend.domain.timestamps import format_time, to_ms
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import StoreClosed, StoreError

log = logging.getLogger(__name__)

RETRY_MS = 2_000
"""How long the browser waits before it reconnects (the stream's ``retry:`` field)."""


@dataclass(frozen=True, slots=True)
class _FactMessage:
    position: int
    text: str


@dataclass(frozen=True, slots=True)
class _TelemetryMessage:
    data: str

    def text(self, cursor: int) -> str:
        return f"event: telemetry\nid: {cursor}\ndata: {self.data}\n\n"


class _Signal:
    def __init__(self, name: str) -> None:
        self.name = name


_RESYNC = _Signal("resync")
"""The client's queue overflowed and was dropped: catch up from the store."""
_CLOSE = _Signal("close")
"""The app is shutting down."""

_Item = _FactMessage | _TelemetryMessage | _Signal


class _Client:
    def __init__(self, capacity: int) -> None:
        self.queue: asyncio.Queue[_Item] = asyncio.Queue(capacity)

    def offer(self, item: _Item) -> None:
        """Queue ``item`` without waiting (called on the event loop); on overflow, drop the
        backlog and leave one ``_RESYNC`` (or ``_CLOSE``) in its place."""
        try:
            self.queue.put_nowait(item)
        except asyncio.QueueFull:
            while not self.queue.empty():
                self.queue.get_nowait()
            self.queue.put_nowait(item if item is _CLOSE else _RESYNC)


class LiveStream:
    """The app's one follower of the log and telemetry, fanning out to SSE clients."""

    def __init__(
        self,
        store: EventStore,
        projector: LiveProjector,
        site: Site,
        heartbeat_s: float = 15.0,
        telemetry_interval_s: float = 1.0,
        max_stream_s: float = 600.0,
        queue_size: int = 1_000,
        replay_chunk: int = 500,
    ) -> None:
        self.store, self.projector, self.site = store, projector, site
        self.heartbeat_s = heartbeat_s
        """Quiet seconds before a heartbeat comment (tests shorten it)."""
        self.telemetry_interval_s = telemetry_interval_s
        self.max_stream_s = max_stream_s
        self.queue_size = queue_size
        self.replay_chunk = replay_chunk
        self._clients: set[_Client] = set()
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    @property
    def clients(self) -> int:
        """How many streams are connected now."""
        return len(self._clients)

    # -- lifetime (on the event loop) ---------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop.clear()
        self._thread = threading.Thread(target=self._follow, name="live-stream", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """End every stream and the follower; new requests get an empty stream."""
        self._stop.set()
        self.store.wake_waiters()
        for client in list(self._clients):
            client.offer(_CLOSE)
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5)
            self._thread = None

    def close_soon(self) -> None:
        """``stop`` from any thread, without waiting (a server that is shutting down calls
        it before it waits for open responses to finish)."""
        self._stop.set()
        self.store.wake_waiters()
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._close_clients)

    def _close_clients(self) -> None:
        for client in list(self._clients):
            client.offer(_CLOSE)

    # -- the follower (its own thread) --------------------------------------------------

    def _follow(self) -> None:
        position: int | None = None
        last_seen: dict[str, int] = {}
        next_poll = time.monotonic()
        while not self._stop.is_set():
            try:
                if position is None:
                    # Clients catch up from the store themselves: only what commits from
                    # now on is handed out.
                    position = self.store.head()
                    last_seen = self._newest_positions()
                wait_s = max(0.0, next_poll - time.monotonic())
                head = self.store.wait_for(position, wait_s, self._stop)
                while head > position and not self._stop.is_set():
                    messages = self._fact_messages(position, self.replay_chunk)
                    if not messages:
                        break
                    self._publish(messages)
                    position = messages[-1].position
                if time.monotonic() >= next_poll:
                    next_poll = time.monotonic() + self.telemetry_interval_s
                    self._publish(self._telemetry_messages(last_seen))
            except StoreClosed:
                return
            except StoreError:
                # The store is unreachable: clients keep their cursors and will be handed
                # everything once it is back.
                log.warning("live stream: the store is unavailable, retrying", exc_info=True)
                self._stop.wait(1.0)
            except Exception:  # the stream must not die with one bad message; log and go on
                log.exception("live stream: building messages failed")
                self._stop.wait(1.0)

    def _publish(self, items: Iterable[_Item]) -> None:
        batch = list(items)
        loop = self._loop
        if batch and loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._hand_out, batch)

    def _hand_out(self, batch: list[_Item]) -> None:
        for client in list(self._clients):
            for item in batch:
                client.offer(item)

    def _fact_messages(self, after: int, limit: int) -> list[_FactMessage]:
        """``state`` messages of the facts after ``after`` (blocking: store and fold)."""
        entries = self.store.read_entries(after, limit)
        if not entries:
            return []
        self.projector.catch_up()  # the subjects' state must include these facts
        derived = self.projector.derived_of(entries)
        state, folded = self.projector.view()
        messages = []
        for entry in entries:
            produced = derived.get(entry.position, [])
            concerned = subjects(entry.fact, produced)
            data = {
                "position": entry.position,
                "fact": entry.fact.to_json(),
                "derived": [event.to_json() for event in produced],
                "cranes": {
                    crane: crane_json(state.crane(crane))
                    for crane in sorted(concerned.cranes)
                    if crane in state.cranes
                },
                "workpieces": _pieces(state, concerned.workpieces, self.site),
                "folded": folded,
            }
            text = f"event: state\nid: {entry.position}\ndata: {_dumps(data)}\n\n"
            messages.append(_FactMessage(entry.position, text))
        return messages

    def _newest_positions(self) -> dict[str, int]:
        found = {}
        for crane in self.site.crane_ids:
            newest = self.store.latest_position(crane)
            found[crane] = -1 if newest is None else _ms(newest)
        return found

    def _telemetry_messages(self, last_seen: dict[str, int]) -> list[_Item]:
        """A message per crane that moved since the last poll (updates ``last_seen``)."""
        newest: dict[str, CranePosition] = {}
        for crane in self.site.crane_ids:
            position = self.store.latest_position(crane)
            if position is not None and _ms(position) > last_seen.get(crane, -1):
                newest[crane] = position
        if not newest:
            return []
        state, _ = self.projector.folded()
        messages: list[_Item] = []
        for crane, position in newest.items():
            last_seen[crane] = _ms(position)
            held = state.crane(crane)
            region = position.region
            if region is None:
                found = self.site.region_at(position.x, position.y)
                region = None if found is None else found.name
            data = {
                "crane": crane,
                "time": format_time(position.time),
                "x": position.x,
                "y": position.y,
                "z": position.z,
                "quality": position.quality,
                "region": region,
                "state": held.status,
                "workpiece": held.workpiece if held.status == "Holding" else None,
            }
            messages.append(_TelemetryMessage(_dumps(data)))
        return messages

    # -- one client (an asyncio task) ---------------------------------------------------

    async def stream(self, after: int) -> AsyncIterator[str]:
        """The SSE text of one client's stream, from the facts after ``after`` on."""
        if self._stop.is_set():
            return
        client = _Client(self.queue_size)
        # Registered before the replay reads the store: whatever commits after that read is
        # queued here too, and positions already sent are skipped, so nothing is lost or sent
        # twice between the two.
        self._clients.add(client)
        ends = time.monotonic() + self.max_stream_s
        try:
            yield f"retry: {RETRY_MS}\n\n"
            cursor = after
            catch_up = True
            while not self._stop.is_set():
                if catch_up:
                    while not self._stop.is_set():
                        messages = await asyncio.to_thread(
                            self._fact_messages, cursor, self.replay_chunk
                        )
                        for message in messages:
                            yield message.text
                            cursor = message.position
                        if len(messages) < self.replay_chunk:
                            break
                    catch_up = False
                remaining = ends - time.monotonic()
                if remaining <= 0:
                    return
                try:
                    item = await asyncio.wait_for(
                        client.queue.get(), min(self.heartbeat_s, remaining)
                    )
                except TimeoutError:
                    if time.monotonic() < ends:
                        yield ": heartbeat\n\n"
                    continue
                if item is _CLOSE:
                    return
                if item is _RESYNC:
                    catch_up = True
                elif isinstance(item, _FactMessage):
                    if item.position <= cursor:
                        continue  # sent by the replay already
                    if item.position > cursor + 1:
                        catch_up = True  # a gap (cannot happen, but never show one): read it
                        continue
                    yield item.text
                    cursor = item.position
                elif isinstance(item, _TelemetryMessage):
                    yield item.text(cursor)
        finally:
            self._clients.discard(client)


def live_router(store: EventStore, stream: LiveStream) -> APIRouter:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await stream.start()
        try:
            yield
        finally:
            await stream.stop()

    router = APIRouter(tags=["live"], lifespan=lifespan)

    @router.get(
        "/api/live",
        response_class=StreamingResponse,
        dependencies=[Depends(require(Permission.READ))],
        responses={
            200: {
                "content": {"text/event-stream": {}},
                "description": "Server-Sent Events: `state`, `telemetry`, heartbeats.",
            },
            409: {
                "model": Problem,
                "description": "A cursor beyond the log's head: `detail` names it.",
            },
            422: {"description": "A bad cursor: `detail` names `after` or `Last-Event-ID`."},
        },
    )
    async def live(
        after: Annotated[
            int | None,
            Query(
                ge=0,
                le=LAST_POSITION,
                description="Start after this log position (GET /api/state's).",
            ),
        ] = None,
        last_event_id: Annotated[
            str,
            Header(
                alias="Last-Event-ID",
                pattern=r"^ *[0-9]{0,18} *$",
                description="The last `id:` seen; sent by the browser on a reconnect.",
            ),
        ] = "",
    ) -> StreamingResponse:
        """The live stream of state changes, derived events and crane telemetry."""
        head = await asyncio.to_thread(store.head)
        start = head if after is None else after
        where = "after"
        if last_event_id.strip():
            where = "Last-Event-ID"
            start = int(last_event_id)  # the header's pattern: digits between spaces
        if start > head:  # a position nobody has been sent yet: it conflicts with the log
            raise HTTPException(
                status_code=status.HTTP_409_CONFLICT,
                detail=f"{where}: position {start} is beyond the log's head ({head})",
            )
        return StreamingResponse(
            stream.stream(start),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    return router


def _pieces(state: ShopState, ids: frozenset[str], site: Site) -> dict[str, dict[str, Any]]:
    found = {}
    for piece_id in sorted(ids):
        piece = state.piece(piece_id)
        if piece is not None:
            found[piece_id] = workpiece_json(piece, site)
    return found


def _ms(position: CranePosition) -> int:
    return to_ms(position.time)


def _dumps(data: dict[str, Any]) -> str:
    # One line: a newline inside would end the SSE ``data:`` field.
    return json.dumps(data, separators=(",", ":"))
