"""The append-only event store and crane telemetry (DESIGN.md principles 1 and 3).

``open_store(url)`` returns an ``EventStore`` backed by SQLite or PostgreSQL; ``migrate.upgrade``
creates or updates the schema. Errors are the types of ``backend.store.errors``.
"""

from backend.store.base import AppendResult, EventStore, FactInput, StoredFact
from backend.store.errors import (
    AppendOnlyViolation,
    ConcurrencyConflict,
    EventIdReused,
    SchemaNotReady,
    StoreClosed,
    StoreError,
    StoreUnavailable,
    UnreadableEvent,
    UnsupportedURL,
)
from backend.store.factory import (
    DATABASE_URL_VARIABLE,
    DEFAULT_DATABASE_URL,
    database_url_from_env,
    open_store,
)
from backend.store.live import Subscription

__all__ = [
    "DATABASE_URL_VARIABLE",
    "DEFAULT_DATABASE_URL",
    "AppendOnlyViolation",
    "AppendResult",
    "ConcurrencyConflict",
    "EventIdReused",
    "EventStore",
    "FactInput",
    "SchemaNotReady",
    "StoreClosed",
    "StoreError",
    "StoreUnavailable",
    "StoredFact",
    "Subscription",
    "UnreadableEvent",
    "UnsupportedURL",
    "database_url_from_env",
    "open_store",
]
