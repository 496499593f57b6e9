"""The ingest API: where perception workers post recorded facts and crane telemetry.

    POST /api/ingest/facts       {"facts": [FACT, ...]}            -> {appended, duplicates, head}
    POST /api/ingest/telemetry   {"positions": [POSITION, ...]}    -> {appended, duplicates}
    GET  /api/ingest/cranes                                        -> {cranes: [...], position}

The last is the one way back: what each crane holds in the live state, so that the pipeline's
reach-in rule follows an operator's correction (``workers.loads.BackendLoads``). It tells a
worker no more than that, and nothing of cameras.

Items are DESIGN.md's recorded-fact JSON forms (``CranePosition`` for telemetry). Both need a
bearer token with the ``ingest`` scope (``backend.api.auth``).

Workers spool and resend (principle 7), so both endpoints are idempotent: a fact is keyed by its
event id (``id``, or one derived from its content), a position by crane and millisecond. A
resent batch answers 200 and appends nothing. A batch that reuses an event id for other content
answers 409 naming the id, and the store appends nothing from it (one transaction).

Errors name what is wrong: 422 with FastAPI's ``detail`` list, each ``loc`` naming the item's
index and field (``["body", "facts", 3, "x"]``); 413 for a batch over ``MAX_BATCH_ITEMS`` items
or ``MAX_BODY_BYTES`` bytes, read no further than the limit; 503 when the store is unreachable,
which tells a worker to spool and retry. Authentication runs before the body is read.
"""

# No ``from __future__ import annotations`` here: FastAPI reads the endpoints' annotations at
# run time, and the token dependency is a local of ``ingest_router``, which a string annotation
# could not name.

import json
import logging
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, TypeAdapter, ValidationError
from starlette.concurrency import run_in_threadpool

from backend.api.auth import token_with_scope
from backend.api.schemas import (
    CraneLoad,
    CraneLoads,
    EventIdConflict,
    FactsIngested,
    Problem,
    TelemetryIngested,
)
from backend.domain.events import DERIVED_TYPES, FACT_TYPES, CranePosition, Fact
from backend.metrics import Metrics, appended_facts
from backend.projector import LiveProjector
from backend.store.base import EventStore
from backend.store.errors import EventIdReused
from backend.store.tokens import ApiToken, TokenRegistry

log = logging.getLogger(__name__)

MAX_BATCH_ITEMS = 5_000
"""The most facts or positions one request may carry (a worker batches far fewer)."""
MAX_BODY_BYTES = 16 * 1024 * 1024
"""The largest request body read; 5 000 positions with every field take about 1.5 MiB."""

ItemT = TypeVar("ItemT")
Loc = tuple[str | int, ...]

_fact_adapter: TypeAdapter[Fact] = TypeAdapter(Fact)
_position_adapter: TypeAdapter[CranePosition] = TypeAdapter(CranePosition)


def ingest_item_schemas() -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The JSON schemas of a fact and of a crane position, and the components they refer to
    (``backend.api.contract`` adds those to the OpenAPI description)."""
    template = "#/components/schemas/{model}"
    fact = _fact_adapter.json_schema(ref_template=template)
    components = fact.pop("$defs", {})
    position = _position_adapter.json_schema(ref_template=template)
    components.update(position.pop("$defs", {}))
    return fact, position, components


def batch_body(
    key: str, description: str, item: dict[str, Any], max_items: int = MAX_BATCH_ITEMS
) -> dict[str, Any]:
    """The request body's OpenAPI description (the body is parsed by hand, see the module)."""
    schema = {
        "type": "object",
        "required": [key],
        "additionalProperties": False,
        "properties": {
            key: {
                "type": "array",
                "maxItems": max_items,
                "items": item,
                "description": description,
            }
        },
    }
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": schema}}}}


_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "No token, an unknown one, or a revoked one."},
    403: {"model": Problem, "description": "The token does not grant the `ingest` scope."},
    413: {"model": Problem, "description": "More items or bytes than one batch may hold."},
    422: {"description": "A malformed batch: each `detail` entry's `loc` names item and field."},
    503: {"model": Problem, "description": "The store is unreachable: spool and retry."},
}

_READ_ERRORS: dict[int | str, dict[str, Any]] = {
    k: v for k, v in _ERRORS.items() if k in (401, 403)
}


def ingest_router(
    store: EventStore,
    tokens: TokenRegistry | None,
    *,
    projector: LiveProjector | None = None,
    max_items: int = MAX_BATCH_ITEMS,
    max_body_bytes: int = MAX_BODY_BYTES,
    metrics: Metrics | None = None,
) -> APIRouter:
    router = APIRouter(prefix="/api/ingest", tags=["ingest"])
    fact_item, position_item, _ = ingest_item_schemas()
    fact_item.update(type="object", required=["type"])  # a fact names its type; a position may not
    position_item["required"] = [k for k in position_item.get("required", []) if k != "type"]
    ingest_scope = Depends(token_with_scope(tokens, "ingest"))

    @router.post(
        "/facts",
        response_model=FactsIngested,
        responses={**_ERRORS, 409: {"model": EventIdConflict}},
        openapi_extra=batch_body(
            "facts",
            "Recorded facts in DESIGN.md's JSON forms, each with `type`; `id` optional.",
            fact_item,
        ),
    )
    async def ingest_facts(
        request: Request, token: Annotated[ApiToken, ingest_scope]
    ) -> FactsIngested | JSONResponse:
        """Append a batch of recorded facts to the log, all or nothing, idempotently."""
        body = await read_body(request, max_body_bytes)
        try:
            return await run_in_threadpool(append_facts, body, token.name)
        except EventIdReused as exc:
            if metrics is not None:
                metrics.ingest_batches.labels(outcome="conflict").inc()
            conflict = EventIdConflict(
                detail=f"{exc}; nothing from this batch was appended", event_id=exc.event_id
            )
            return JSONResponse(status_code=status.HTTP_409_CONFLICT, content=conflict.model_dump())

    def append_facts(body: bytes, sender: str) -> FactsIngested:
        facts = _parse_batch(body, "facts", max_items, _validate_fact)
        result = store.append(facts)
        if metrics is not None:
            metrics.ingest_batches.labels(outcome="appended").inc()
            written = appended_facts(facts, result.positions, result.head, result.appended)
            metrics.appended(written, ingested_at=datetime.now(UTC))
        log.info(
            "ingest from %s: %d facts, %d appended, %d duplicates, head %d",
            sender,
            len(facts),
            result.appended,
            result.duplicates,
            result.head,
        )
        return FactsIngested(
            appended=result.appended, duplicates=result.duplicates, head=result.head
        )

    if projector is not None:
        live = projector

        @router.get("/cranes", response_model=CraneLoads, responses=_READ_ERRORS)
        def crane_loads(token: Annotated[ApiToken, ingest_scope]) -> CraneLoads:
            """What each crane holds in the live state (the pipeline's reach-in rule)."""
            state, position = live.folded()  # no telemetry overlay: only the states count
            cranes = [
                CraneLoad(crane=crane, state=c.status, workpiece=c.workpiece, since=c.since)
                for crane, c in state.cranes.items()
            ]
            return CraneLoads(cranes=cranes, position=position)

    @router.post(
        "/telemetry",
        response_model=TelemetryIngested,
        responses=_ERRORS,
        openapi_extra=batch_body(
            "positions",
            "CranePosition objects (`type` may be left out): crane, time, x, y, z.",
            position_item,
        ),
    )
    async def ingest_telemetry(
        request: Request, token: Annotated[ApiToken, ingest_scope]
    ) -> TelemetryIngested:
        """Store a batch of crane positions; a position already stored is skipped."""
        body = await read_body(request, max_body_bytes)
        return await run_in_threadpool(append_telemetry, body, token.name)

    def append_telemetry(body: bytes, sender: str) -> TelemetryIngested:
        positions = _parse_batch(body, "positions", max_items, _validate_position)
        appended = store.append_positions(positions)
        log.debug("ingest from %s: %d positions, %d new", sender, len(positions), appended)
        return TelemetryIngested(appended=appended, duplicates=len(positions) - appended)

    return router


ModelT = TypeVar("ModelT", bound=BaseModel)
JPEG_START, JPEG_END = b"\xff\xd8\xff", b"\xff\xd9"


def is_jpeg(data: bytes) -> bool:
    """Whether ``data`` has a JPEG's start and end markers (it is not decoded: the browser
    decodes it, and the API has no use for its pixels)."""
    return data.startswith(JPEG_START) and data.endswith(JPEG_END)


def parse_body(model: type[ModelT], body: bytes) -> ModelT:
    """``body`` as ``model``, or FastAPI's 422 with each error's ``loc`` under ``body``."""
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        # Only what names the problem: ``input`` may be raw bytes that are not even UTF-8,
        # which the JSON answer could not carry.
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise RequestValidationError(
            [{**error, "loc": ("body", *error["loc"])} for error in errors]
        ) from exc


async def read_body(request: Request, max_bytes: int) -> bytes:
    """The request body, refused with 413 as soon as it is known to exceed ``max_bytes``."""
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > max_bytes:
        raise _too_large(f"the body has {int(declared)} bytes", max_bytes)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > max_bytes:
            raise _too_large(f"the body has more than {max_bytes} bytes", max_bytes)
        chunks.append(chunk)
    return b"".join(chunks)


def _too_large(what: str, max_bytes: int) -> HTTPException:
    return HTTPException(
        status_code=status.HTTP_413_CONTENT_TOO_LARGE,
        detail=f"{what}; at most {max_bytes} bytes are read here: send less at a time",
    )


def _parse_batch(
    body: bytes, key: str, max_items: int, validate: Callable[[object, Loc], ItemT]
) -> list[ItemT]:
    """The validated items of ``{key: [...]}``; 413 for too many, 422 naming every bad field."""
    try:
        document = json.loads(body)
    except (UnicodeDecodeError, ValueError) as exc:
        raise _invalid([_error(("body",), f"the body is not JSON: {exc}", "json_invalid")]) from exc
    if not isinstance(document, dict):
        expected = f'expected a JSON object {{"{key}": [...]}}'
        raise _invalid([_error(("body",), expected, "dict_type")])
    errors = [
        _error(("body", extra), "Extra inputs are not permitted", "extra_forbidden")
        for extra in document
        if extra != key
    ]
    if key not in document:
        raise _invalid([_error(("body", key), "Field required", "missing"), *errors])
    items = document[key]
    if not isinstance(items, list):
        not_list = _error(("body", key), "Input should be a valid list", "list_type")
        raise _invalid([not_list, *errors])
    if len(items) > max_items:
        raise HTTPException(
            status_code=status.HTTP_413_CONTENT_TOO_LARGE,
            detail=(
                f"the batch has {len(items)} {key}, at most {max_items} are taken at once: "
                "split it into smaller batches"
            ),
        )
    parsed: list[ItemT] = []
    for index, item in enumerate(items):
        try:
            parsed.append(validate(item, ("body", key, index)))
        except _ItemInvalid as exc:
            errors.extend(exc.errors)
    if errors:
        raise _invalid(errors)
    return parsed


class _ItemInvalid(Exception):
    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__(f"{len(errors)} errors")
        self.errors = errors


def _booleans_in(value: object, loc: Loc) -> list[dict[str, Any]]:
    """An error per ``true`` or ``false`` in an item: no fact has a boolean field, and lax
    parsing would read one as the number 1 or 0."""
    if isinstance(value, bool):
        return [_error(loc, f"{str(value).lower()} is not a number or a string", "bool_refused")]
    if isinstance(value, dict):
        return [e for key, inner in value.items() for e in _booleans_in(inner, (*loc, str(key)))]
    if isinstance(value, list):
        return [e for k, inner in enumerate(value) for e in _booleans_in(inner, (*loc, k))]
    return []


def _validate_fact(item: object, loc: Loc) -> Fact:
    if not isinstance(item, dict):
        raise _ItemInvalid([_error(loc, "expected a JSON object", "dict_type")])
    if booleans := _booleans_in(item, loc):
        raise _ItemInvalid(booleans)
    kind = item.get("type")
    if kind not in FACT_TYPES:
        if kind in DERIVED_TYPES:
            message = f"{kind!r} is a derived event, not a recorded fact"
        else:
            message = f"unknown event type {kind!r}; expected one of {', '.join(FACT_TYPES)}"
        raise _ItemInvalid([_error((*loc, "type"), message, "union_tag_invalid")])
    try:
        return _fact_adapter.validate_python(item)
    except ValidationError as exc:
        # The discriminated union puts the type name first in each location: drop it.
        raise _ItemInvalid(_errors_of(exc, loc, skip=kind)) from exc


def _validate_position(item: object, loc: Loc) -> CranePosition:
    if not isinstance(item, dict):
        raise _ItemInvalid([_error(loc, "expected a JSON object", "dict_type")])
    if booleans := _booleans_in(item, loc):
        raise _ItemInvalid(booleans)
    try:
        return _position_adapter.validate_python(item)
    except ValidationError as exc:
        raise _ItemInvalid(_errors_of(exc, loc, skip=None)) from exc


def _errors_of(exc: ValidationError, loc: Loc, skip: object) -> list[dict[str, Any]]:
    found = []
    for error in exc.errors():
        where: Sequence[str | int] = error["loc"]
        if skip is not None and where[:1] == (skip,):
            where = where[1:]
        message = error["msg"].removeprefix("Value error, ")
        found.append(_error((*loc, *where), message, error["type"]))
    return found


def _error(loc: Loc, message: str, kind: str) -> dict[str, Any]:
    return {"loc": list(loc), "msg": message, "type": kind}


def _invalid(errors: list[dict[str, Any]]) -> RequestValidationError:
    return RequestValidationError(errors)
