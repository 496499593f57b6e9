"""Evidence: the keyframes behind each recognised primitive (``backend.store.evidence``).

    POST /api/ingest/evidence                              {"evidence": [ITEM, ...]} -> Stored
    GET  /api/events/{event_id}/evidence                                             -> list
    GET  /api/events/{event_id}/evidence/{camera}/{kind}                             -> JPEG

An item is ``{event_id, camera, kind, time, jpeg}`` with the JPEG in base64: one JSON batch,
like the other ingest routes, so the worker's spool keeps evidence as it keeps facts and sends
it again after an outage. Resending stores nothing twice; other bytes under a key already taken
answer 409 naming it, and nothing of the batch is stored. The POST takes an ``ingest`` token,
the GETs anyone signed in.
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoints' annotations at run
# time, and the token dependency is a local of ``evidence_router``.

import base64
import binascii
from datetime import datetime
from typing import Annotated
from urllib.parse import quote

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field, field_validator
from starlette.concurrency import run_in_threadpool

from backend.api.auth import token_with_scope
from backend.api.ingest import MAX_BODY_BYTES, batch_body, is_jpeg, parse_body, read_body
from backend.api.query_types import Instant
from backend.api.roles import Permission, require
from backend.api.schemas import Problem
from backend.domain.site import Site
from backend.domain.timestamps import normalize
from backend.store.errors import EvidenceConflict
from backend.store.evidence import EvidenceKind, EvidenceStore, Keyframe
from backend.store.tokens import ApiToken, TokenRegistry

MAX_EVIDENCE_ITEMS = 32
"""Per batch: a primitive seen by three cameras has six images."""
EventIdPath = Annotated[str, Path(min_length=1, max_length=64, description="The fact's id.")]


class EvidenceItem(BaseModel):
    model_config = ConfigDict(extra="forbid")

    event_id: str = Field(min_length=1, max_length=64)
    camera: str = Field(min_length=1, max_length=64)
    kind: EvidenceKind = Field(description="`crop`: what the classifier saw; `frame`: all of it.")
    time: Instant = Field(description="The instant the image shows.")
    jpeg: str = Field(
        min_length=8,
        max_length=4 * 1024 * 1024,
        description="The image, JPEG in base64.",
        json_schema_extra={"contentEncoding": "base64", "contentMediaType": "image/jpeg"},
    )

    @field_validator("jpeg")
    @classmethod
    def _a_jpeg(cls, text: str) -> str:
        try:
            data = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise ValueError("is not base64") from exc
        if not is_jpeg(data):
            raise ValueError("is not a JPEG (it lacks the start or end marker)")
        return text


class EvidenceBatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    evidence: list[EvidenceItem] = Field(max_length=MAX_EVIDENCE_ITEMS)


class EvidenceStored(BaseModel):
    stored: int
    duplicates: int


class KeyframeView(BaseModel):
    camera: str
    kind: str
    time: datetime
    size: int = Field(description="Bytes of JPEG.")
    url: str = Field(description="Where the image is (GET, image/jpeg).")


class EvidenceView(BaseModel):
    event_id: str
    keyframes: list[KeyframeView]


class EvidenceConflictView(BaseModel):
    detail: str
    event_id: str
    camera: str
    kind: str


def evidence_router(evidence: EvidenceStore, site: Site, tokens: TokenRegistry | None) -> APIRouter:
    router = APIRouter()
    ingest_scope = Depends(token_with_scope(tokens, "ingest"))
    readers = [Depends(require(Permission.READ))]
    cameras = frozenset(camera.id for camera in site.cameras)

    @router.post(
        "/api/ingest/evidence",
        response_model=EvidenceStored,
        tags=["ingest"],
        responses={
            401: {"model": Problem, "description": "No token, an unknown one, or a revoked one."},
            403: {"model": Problem, "description": "The token does not grant `ingest`."},
            409: {"model": EvidenceConflictView, "description": "A key taken by other bytes."},
            413: {"model": Problem, "description": "A larger body than a batch may be."},
            422: {"description": "A malformed item: `loc` names its index and field."},
        },
        openapi_extra=batch_body(
            "evidence",
            "Keyframes of recognised primitives.",
            EvidenceItem.model_json_schema(),
            MAX_EVIDENCE_ITEMS,
        ),
    )
    async def ingest_evidence(
        request: Request, token: Annotated[ApiToken, ingest_scope]
    ) -> EvidenceStored | Response:
        """Store keyframes, all or nothing, idempotently."""
        body = await read_body(request, MAX_BODY_BYTES)
        batch = parse_body(EvidenceBatch, body)
        for index, item in enumerate(batch.evidence):
            if item.camera not in cameras:
                raise RequestValidationError(
                    [
                        {
                            "loc": ("body", "evidence", index, "camera"),
                            "msg": f"the site has no camera {item.camera!r}",
                            "type": "value_error",
                        }
                    ]
                )
        keyframes = [
            Keyframe(
                item.event_id,
                item.camera,
                item.kind,
                normalize(item.time),
                base64.b64decode(item.jpeg),
            )
            for item in batch.evidence
        ]
        try:
            result = await run_in_threadpool(evidence.put, keyframes)
        except EvidenceConflict as exc:
            conflict = EvidenceConflictView(
                detail=f"{exc}; nothing from this batch was stored",
                event_id=exc.event_id,
                camera=exc.camera,
                kind=exc.kind,
            )
            return Response(
                conflict.model_dump_json(),
                status_code=status.HTTP_409_CONFLICT,
                media_type="application/json",
            )
        return EvidenceStored(stored=result.stored, duplicates=result.duplicates)

    @router.get(
        "/api/events/{event_id}/evidence",
        response_model=EvidenceView,
        tags=["events"],
        dependencies=readers,
    )
    def keyframes(event_id: EventIdPath) -> EvidenceView:
        """The keyframes perception kept for this fact (none for a fact it did not make)."""
        return EvidenceView(
            event_id=event_id,
            keyframes=[
                KeyframeView(
                    camera=entry.camera,
                    kind=entry.kind,
                    time=entry.time,
                    size=entry.size,
                    url=f"/api/events/{quote(event_id, safe='')}/evidence/"
                    f"{quote(entry.camera, safe='')}/{entry.kind}",
                )
                for entry in evidence.entries(event_id)
            ],
        )

    @router.get(
        "/api/events/{event_id}/evidence/{camera}/{kind}",
        tags=["events"],
        dependencies=readers,
        response_class=Response,
        responses={
            200: {"content": {"image/jpeg": {}}, "description": "The keyframe."},
            404: {"model": Problem, "description": "No such keyframe."},
        },
    )
    def keyframe(
        event_id: EventIdPath,
        camera: Annotated[str, Path(max_length=64)],
        kind: EvidenceKind,
    ) -> Response:
        """One keyframe, as a JPEG."""
        found = evidence.get(event_id, camera, kind)
        if found is None:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"event {event_id} has no {kind} from camera {camera!r}",
            )
        return Response(
            found.jpeg,
            media_type="image/jpeg",
            # written once, never changed: a browser may keep it
            headers={"Cache-Control": "private, max-age=86400, immutable"},
        )

    return router
