"""How a perception worker hands its output to the backend: batched, spooled, resent.

DESIGN.md principle 7: a worker that cannot reach the backend spools to disk and resends, and
nothing is lost or logged twice. ``Emitter`` does that for the ingest endpoints::

    emitter = Emitter("http://backend:8000", token, "/var/spool/forgetrace/site-1")
    emitter.emit_fact(observed)        # ActivityObserved, ...    -> POST /api/ingest/facts
    emitter.emit_position(position)    # CranePosition telemetry  -> POST /api/ingest/telemetry
    emitter.emit_evidence(keyframe)    # a primitive's keyframe   -> POST /api/ingest/evidence
    emitter.close()                    # sends (or spools) whatever is still buffered

Facts, positions and keyframes are buffered apart (keyframes at most ``MAX_EVIDENCE_ITEMS`` to a
batch: they are large). A flush is due when ``batch_size`` of a kind are
waiting, when the oldest has waited ``flush_interval_s``, or when spooled batches may be
resent; it seals everything buffered into batches of at most ``batch_size``. A sealed batch is
written to the spool folder first (one file per batch: written to a hidden temporary name,
fsynced, renamed, the folder fsynced), then the spool is sent oldest first. A file is deleted
only after a 2xx; so a crash, a timeout or a backend that is down loses nothing, and a batch
whose answer was lost is simply sent again: the backend's appends are idempotent by event id
(positions by crane and millisecond), so the resend appends nothing twice.

What each answer does to the batch at the head of the spool:

- 2xx: delivered, deleted; the next file is sent.
- no answer (refused, timed out, dropped), 5xx, 408 or 429: kept; sending stops and resumes on
  a later flush after a back-off that doubles from ``backoff_initial_s`` to ``backoff_max_s``.
- 401 or 403: kept and backed off the same way, and logged as an error: the token is wrong or
  revoked, the data is fine, and it goes out once the worker has a valid token.
- 409 (an event id already logged with other content): the backend appended nothing from the
  batch, so the facts with that id are moved to ``rejected/`` and the rest is sent again.
- any other 4xx (or an unreadable file): a bug in the sender; the file moves to ``rejected/``
  with a ``.reason.json`` beside it, is reported, and is never sent again.

``keyed_event_id`` (from ``backend.domain.events``) and ``with_keyed_id`` give a primitive an
id derived from (site, crane, type, time), so running perception again over the same input
names the same primitives the same way. This module imports only the shared domain, never the
API or the store (principle 4). It uses no thread of its own: ``emit_*`` send inline when a
batch is due, or ``run(stop)`` does the sending from a thread of the caller's.
"""

from __future__ import annotations

import contextlib
import fcntl
import http.client
import json
import logging
import os
import re
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, TypeAlias

from backend.domain.events import BadEvent, CranePosition, Fact, keyed_event_id, parse_fact

__all__ = [
    "MAX_BATCH_ITEMS",
    "BackendUnreachable",
    "Emitter",
    "FlushReport",
    "HttpAnswer",
    "Rejection",
    "Spool",
    "SpoolBusy",
    "Transport",
    "keyed_event_id",
    "urllib_transport",
    "with_keyed_id",
]

log = logging.getLogger(__name__)

MAX_BATCH_ITEMS = 5_000
"""The backend's limit on items per request (``backend.api.ingest.MAX_BATCH_ITEMS``)."""

Kind: TypeAlias = Literal["facts", "telemetry", "evidence"]
KINDS: tuple[Kind, ...] = ("facts", "telemetry", "evidence")
_BODY_KEY: dict[Kind, str] = {"facts": "facts", "telemetry": "positions", "evidence": "evidence"}
MAX_EVIDENCE_ITEMS = 16
"""Keyframes per batch: each is a JPEG of up to a few hundred KiB, and the backend reads at most
16 MiB of a body (``backend.api.ingest.MAX_BODY_BYTES``) and 32 items
(``backend.api.evidence.MAX_EVIDENCE_ITEMS``)."""
_RETRYABLE_4XX = frozenset({408, 429})
_SEQUENCE = re.compile(r"\d{12}")
_TOKEN_REFUSED = frozenset({401, 403})


def with_keyed_id(fact: Fact, site: str) -> Fact:
    """``fact`` with ``id`` set by ``keyed_event_id`` from its crane or workpiece, type and time.

    A fact that already has an id is returned unchanged.
    """
    if fact.id is not None:
        return fact
    subject = getattr(fact, "crane", None) or getattr(fact, "workpiece", None)
    if not isinstance(subject, str):
        raise ValueError(f"a {fact.type} names no crane or workpiece to key its id by")
    return fact.model_copy(update={"id": keyed_event_id(site, subject, fact.type, fact.time)})


# -- the wire ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HttpAnswer:
    status: int
    body: bytes = b""


class BackendUnreachable(Exception):
    """No HTTP answer came back: refused, timed out, or dropped before the answer was read."""


Transport: TypeAlias = Callable[[str, bytes, Mapping[str, str], float], HttpAnswer]
"""POST ``body`` to a URL with headers and a timeout (s): the answer, or BackendUnreachable."""


def urllib_transport(
    url: str, body: bytes, headers: Mapping[str, str], timeout_s: float
) -> HttpAnswer:
    """The standard library's HTTP client; every answer, 2xx or not, becomes an ``HttpAnswer``."""
    request = urllib.request.Request(url, data=body, headers=dict(headers), method="POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            return HttpAnswer(response.status, response.read())
    except urllib.error.HTTPError as exc:  # a non-2xx answer: still an answer
        body = b""
        with contextlib.suppress(OSError, http.client.HTTPException):
            body = exc.read()
        exc.close()
        return HttpAnswer(exc.code, body)
    except (urllib.error.URLError, OSError, http.client.HTTPException) as exc:
        reason = exc.reason if isinstance(exc, urllib.error.URLError) else exc
        raise BackendUnreachable(f"POST {url}: {reason or type(exc).__name__}") from exc


# -- the spool --------------------------------------------------------------------------------


class SpoolBusy(Exception):
    """Another emitter holds this spool folder: each worker needs a folder of its own."""


@dataclass(frozen=True, slots=True)
class Rejection:
    """A batch (or the facts of one) set aside in ``rejected/``, never to be sent again."""

    path: Path
    status: int | None
    detail: str


class Spool:
    """A folder of batches waiting to be delivered, oldest first, written crash-safely.

    Batch files are ``<sequence>.<kind>.json`` holding the exact request body; the sequence
    continues from the highest one in the folder, so batches keep their order across restarts.
    ``rejected/`` keeps what must not be sent again. An exclusive lock on ``.lock`` keeps a
    second emitter out (``SpoolBusy``); temporary files left by a crash are removed on opening.
    """

    def __init__(self, directory: Path | str) -> None:
        self.directory = Path(directory)
        self.rejected_dir = self.directory / "rejected"
        self.rejected_dir.mkdir(parents=True, exist_ok=True)
        self._lock_file = (self.directory / ".lock").open("a")
        try:
            fcntl.flock(self._lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self._lock_file.close()
            raise SpoolBusy(f"{self.directory} is in use by another emitter") from exc
        for stale in self.directory.glob(".*.tmp"):
            stale.unlink()
        highest = max((self._sequence(path) for path in self.pending()), default=0)
        rejected = (self._sequence(path) for path in self.rejected_dir.glob("*.json"))
        self._next = max(highest, max(rejected, default=0)) + 1

    def pending(self) -> list[Path]:
        """Batch files waiting to be sent, oldest first."""
        return sorted(
            path for path in self.directory.glob("*.json") if self._kind_of(path) is not None
        )

    def write(self, kind: Kind, body: bytes) -> Path:
        """Store a batch durably under the next sequence number; its path."""
        path = self.directory / f"{self._next:012d}.{kind}.json"
        self._next += 1
        self._write_atomically(path, body)
        return path

    def rewrite(self, path: Path, body: bytes) -> None:
        """Replace a batch's content (what is left after a 409), atomically."""
        self._write_atomically(path, body)

    def delete(self, path: Path) -> None:
        path.unlink()
        self._sync_folder(self.directory)

    def reject(self, path: Path, status: int | None, detail: str) -> Rejection:
        """Move a batch file to ``rejected/``, with why beside it."""
        target = self.rejected_dir / path.name
        self._write_reason(target, status, detail)
        os.replace(path, target)
        self._sync_folder(self.rejected_dir)
        self._sync_folder(self.directory)
        return Rejection(target, status, detail)

    def reject_part(self, path: Path, body: bytes, status: int | None, detail: str) -> Rejection:
        """Keep part of a batch (the facts a 409 named) in ``rejected/``, with why beside it."""
        target = self.rejected_dir / f"{path.stem}.conflict-{self._next:012d}.json"
        self._next += 1
        self._write_reason(target, status, detail)
        self._write_atomically(target, body)
        return Rejection(target, status, detail)

    @staticmethod
    def kind_of(path: Path) -> Kind | None:
        return Spool._kind_of(path)

    def close(self) -> None:
        if not self._lock_file.closed:
            fcntl.flock(self._lock_file, fcntl.LOCK_UN)
            self._lock_file.close()

    @staticmethod
    def _kind_of(path: Path) -> Kind | None:
        parts = path.name.split(".")
        if len(parts) != 3 or not parts[0].isdigit() or parts[2] != "json":
            return None
        for kind in KINDS:
            if parts[1] == kind:
                return kind
        return None

    @staticmethod
    def _sequence(path: Path) -> int:
        """The highest sequence number in a spool file's name (a conflict part has two)."""
        return max((int(number) for number in _SEQUENCE.findall(path.name)), default=0)

    def _write_reason(self, target: Path, status: int | None, detail: str) -> None:
        reason = {"status": status, "detail": detail, "rejected_at": time.time()}
        self._write_atomically(target.with_suffix(".reason.json"), json.dumps(reason).encode())

    @classmethod
    def _write_atomically(cls, path: Path, body: bytes) -> None:
        temporary = path.with_name(f".{path.name}.tmp")
        with temporary.open("wb") as handle:
            handle.write(body)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
        cls._sync_folder(path.parent)

    @staticmethod
    def _sync_folder(folder: Path) -> None:
        descriptor = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


# -- the emitter ------------------------------------------------------------------------------


@dataclass
class FlushReport:
    """What one flush did."""

    delivered: int = 0
    """Batches the backend accepted (2xx) and that were deleted from the spool."""
    appended: int = 0
    """Facts and positions the backend stored now."""
    duplicates: int = 0
    """Facts and positions the backend had already (resends)."""
    pending: int = 0
    """Batches still in the spool after the flush, waiting for a resend."""
    rejected: list[Rejection] = field(default_factory=list)
    """Batches or facts set aside in ``rejected/`` during this flush."""
    stopped_by: str | None = None
    """Why sending stopped before the spool was empty (unreachable, 5xx, token refused)."""


class _Outcome(Enum):
    DELIVERED = "delivered"
    REJECTED = "rejected"  # set aside in rejected/, wholly or in part: the next file goes
    RETRY_LATER = "retry later"


class Emitter:
    """Batches facts and telemetry for the ingest API; spools and resends (see the module)."""

    def __init__(
        self,
        base_url: str,
        token: str,
        spool_dir: Path | str,
        batch_size: int = 500,
        flush_interval_s: float = 5.0,
        *,
        timeout_s: float = 10.0,
        backoff_initial_s: float = 1.0,
        backoff_max_s: float = 60.0,
        transport: Transport = urllib_transport,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 1 <= batch_size <= MAX_BATCH_ITEMS:
            raise ValueError(f"batch_size must be 1 to {MAX_BATCH_ITEMS}, not {batch_size}")
        if flush_interval_s <= 0 or timeout_s <= 0:
            raise ValueError("flush_interval_s and timeout_s must be positive")
        if not 0 < backoff_initial_s <= backoff_max_s:
            raise ValueError("back-off needs 0 < backoff_initial_s <= backoff_max_s")
        self.base_url = base_url.rstrip("/")
        self.batch_size = batch_size
        self.flush_interval_s = flush_interval_s
        self.timeout_s = timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self._headers = {
            "Authorization": f"Bearer {token}",
            "Content-Type": "application/json",
            "Accept": "application/json",
        }
        self._transport = transport
        self._clock = clock
        self._spool = Spool(spool_dir)
        self._buffers: dict[Kind, list[dict[str, Any]]] = {kind: [] for kind in KINDS}
        self._oldest_at: float | None = None
        self._buffer_lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._failures = 0
        self._next_attempt_at = float("-inf")
        self._background = False
        self._closed = False  # no more emit_*
        self._released = False  # the spool folder is let go: no more sending either
        self.rejected: list[Rejection] = []
        """Every batch or fact this emitter set aside in ``rejected/``."""

    def __repr__(self) -> str:  # never the token
        return f"Emitter({self.base_url!r}, spool={str(self._spool.directory)!r})"

    # -- feeding ------------------------------------------------------------------------

    def emit_fact(self, fact: Fact) -> None:
        """Queue a recorded fact for ``POST /api/ingest/facts``."""
        self._queue("facts", fact)

    def emit_position(self, position: CranePosition) -> None:
        """Queue a crane position for ``POST /api/ingest/telemetry``."""
        if not isinstance(position, CranePosition):
            raise TypeError(f"telemetry takes CranePosition, not {type(position).__name__}")
        self._queue("telemetry", position)

    def emit_evidence(self, item: Mapping[str, Any]) -> None:
        """Queue a keyframe (``event_id``, ``camera``, ``kind``, ``time``, ``jpeg`` in base64)
        for ``POST /api/ingest/evidence``: spooled and resent like facts."""
        self._buffer("evidence", dict(item))

    def _queue(self, kind: Kind, fact: Fact) -> None:
        item = fact.to_json()
        item.pop("recorded", None)
        self._buffer(kind, item)

    def _buffer(self, kind: Kind, item: dict[str, Any]) -> None:
        with self._buffer_lock:
            if self._closed:
                raise RuntimeError("the emitter is closed")
            self._buffers[kind].append(item)
            if self._oldest_at is None:
                self._oldest_at = self._clock()
        if not self._background:
            self.flush_if_due()

    # -- sending ------------------------------------------------------------------------

    @property
    def pending(self) -> int:
        """Batches in the spool, waiting to be delivered."""
        return len(self._spool.pending())

    def is_due(self) -> bool:
        """Whether a flush would send something now: a full or old batch, or a resend."""
        now = self._clock()
        with self._buffer_lock:
            if any(len(items) >= self.batch_size for items in self._buffers.values()):
                return True
            if self._oldest_at is not None and now - self._oldest_at >= self.flush_interval_s:
                return True
        return now >= self._next_attempt_at and bool(self._spool.pending())

    def flush_if_due(self) -> FlushReport | None:
        return self.flush() if self.is_due() else None

    def flush(self, *, ignore_backoff: bool = False) -> FlushReport:
        """Seal what is buffered into batches and send the spool, oldest first.

        While backing off after a failure the batches are only spooled; ``ignore_backoff``
        tries at once (``close`` does, for a last chance).
        """
        with self._send_lock:
            if self._released:
                raise RuntimeError("the emitter is closed: its spool folder is released")
            self._seal()
            report = FlushReport()
            if ignore_backoff or self._clock() >= self._next_attempt_at:
                self._send_spool(report)
            else:
                report.stopped_by = "backing off after a failure"
            report.pending = len(self._spool.pending())
            self.rejected.extend(report.rejected)
            return report

    def run(self, stop: threading.Event, poll_s: float = 0.2) -> None:
        """Send from the calling thread until ``stop`` is set, so that ``emit_*`` never wait on
        the network (``close`` sends what is left)."""
        self._background = True
        try:
            while not stop.wait(poll_s):
                self.flush_if_due()
        finally:
            self._background = False

    def close(self) -> FlushReport:
        """Seal and send what is left (once, despite any back-off); spooled batches stay for the
        next start. Releases the spool folder."""
        with self._buffer_lock:
            self._closed = True
        if self._released:  # closed before
            return FlushReport(pending=len(self._spool.pending()))
        try:
            return self.flush(ignore_backoff=True)
        finally:
            with self._send_lock:
                self._released = True
                self._spool.close()

    def __enter__(self) -> Emitter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _seal(self) -> None:
        """Move buffered items into spool files, ``batch_size`` at most per file."""
        with self._buffer_lock:
            buffers = self._buffers
            self._buffers = {kind: [] for kind in KINDS}
            self._oldest_at = None
        for kind, items in buffers.items():
            size = (
                min(self.batch_size, MAX_EVIDENCE_ITEMS) if kind == "evidence" else self.batch_size
            )
            for start in range(0, len(items), size):
                self._spool.write(kind, _body(kind, items[start : start + size]))

    def _send_spool(self, report: FlushReport) -> None:
        for path in self._spool.pending():
            outcome = self._send_file(path, report)
            if outcome is _Outcome.RETRY_LATER:
                self._back_off()
                return
        self._failures = 0
        self._next_attempt_at = float("-inf")

    def _send_file(self, path: Path, report: FlushReport) -> _Outcome:
        kind = Spool.kind_of(path)
        assert kind is not None
        url = f"{self.base_url}/api/ingest/{kind}"
        while True:  # a 409 shrinks the batch by at least one fact per round
            body = path.read_bytes()
            try:
                answer = self._transport(url, body, self._headers, self.timeout_s)
            except BackendUnreachable as exc:
                report.stopped_by = str(exc)
                log.warning("backend unreachable, %s kept for a resend: %s", path.name, exc)
                return _Outcome.RETRY_LATER
            detail = _detail(answer)
            if 200 <= answer.status < 300:
                counts = _json_object(answer.body)
                report.appended += _count(counts, "appended")
                report.duplicates += _count(counts, "duplicates")
                report.delivered += 1
                self._spool.delete(path)
                return _Outcome.DELIVERED
            if answer.status >= 500 or answer.status in _RETRYABLE_4XX:
                report.stopped_by = f"POST {url}: {answer.status} {detail}"
                log.warning("backend answered %d, %s kept: %s", answer.status, path.name, detail)
                return _Outcome.RETRY_LATER
            if answer.status in _TOKEN_REFUSED:
                report.stopped_by = f"POST {url}: {answer.status} {detail}"
                log.error(
                    "the backend refuses this worker's API token (%d: %s); %s and later batches "
                    "stay spooled until the token is fixed",
                    answer.status,
                    detail,
                    path.name,
                )
                return _Outcome.RETRY_LATER
            if answer.status == 409 and kind == "facts":
                left = self._set_conflict_aside(path, body, answer, detail, report)
                if left is None:  # no fact of the batch has the id the answer names
                    return self._reject(path, 409, f"POST {url}: {detail}", report)
                if left == 0:
                    return _Outcome.REJECTED
                continue  # the backend appended nothing: the rest of the batch goes again
            return self._reject(path, answer.status, f"POST {url}: {detail}", report)

    def _set_conflict_aside(
        self, path: Path, body: bytes, answer: HttpAnswer, detail: str, report: FlushReport
    ) -> int | None:
        """Move the facts whose id a 409 names to ``rejected/``; how many facts are left in the
        batch, or None if the answer names no id of the batch."""
        event_id = _json_object(answer.body).get("event_id")
        try:
            items = json.loads(body)["facts"]
            ids = [parse_fact(item).event_id for item in items]
        except (ValueError, KeyError, TypeError, BadEvent):
            return None
        if not isinstance(event_id, str) or event_id not in ids:
            return None
        conflicting = [item for item, id_ in zip(items, ids, strict=True) if id_ == event_id]
        rest = [item for item, id_ in zip(items, ids, strict=True) if id_ != event_id]
        rejection = self._spool.reject_part(path, _body("facts", conflicting), 409, detail)
        log.error("event id %s conflicts with the log; kept in %s", event_id, rejection.path)
        report.rejected.append(rejection)
        if rest:
            self._spool.rewrite(path, _body("facts", rest))
        else:
            self._spool.delete(path)
        return len(rest)

    def _reject(self, path: Path, status: int, detail: str, report: FlushReport) -> _Outcome:
        rejection = self._spool.reject(path, status, detail)
        log.error("batch rejected (%d), kept in %s: %s", status, rejection.path, detail)
        report.rejected.append(rejection)
        return _Outcome.REJECTED

    def _back_off(self) -> None:
        self._failures += 1
        delay_s = min(self.backoff_initial_s * 2 ** (self._failures - 1), self.backoff_max_s)
        self._next_attempt_at = self._clock() + delay_s


def _body(kind: Kind, items: list[dict[str, Any]]) -> bytes:
    return json.dumps({_BODY_KEY[kind]: items}, separators=(",", ":")).encode("utf-8")


def _json_object(body: bytes) -> dict[str, Any]:
    with contextlib.suppress(ValueError, UnicodeDecodeError):
        value = json.loads(body)
        if isinstance(value, dict):
            return value
    return {}


def _count(counts: Mapping[str, Any], key: str) -> int:
    value = counts.get(key)
    return value if isinstance(value, int) else 0


def _detail(answer: HttpAnswer) -> str:
    detail = _json_object(answer.body).get("detail")
    if detail is None:
        return answer.body[:500].decode("utf-8", errors="replace")
    return detail if isinstance(detail, str) else json.dumps(detail)[:2000]
