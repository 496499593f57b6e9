"""The cameras' health and latest frame: reported by ingest, shown on the camera page.

    POST /api/ingest/cameras                      {"cameras": [REPORT, ...]}  -> {accepted}
    POST /api/ingest/cameras/{camera}/frame?time=  image/jpeg body            -> 204
    GET  /api/cameras                                                         -> CameraBoardView
    GET  /api/cameras/{camera}/frame                                          -> image/jpeg

The two POSTs take an ``ingest`` token, as the other ingest routes do; the GETs are for anyone
signed in. What is kept and for how long is ``backend.camera_board``'s business: the newest
report and frame per camera, in memory.

A report's ``last_error`` is redacted once more here, whatever the worker did: a worker built
from another version, or a plant's own, must not be able to put a camera password on every
supervisor's screen. A frame is checked to be a JPEG (``backend.api.ingest.is_jpeg``).
"""

# No ``from __future__ import annotations``: FastAPI reads the endpoints' annotations at run
# time, and the token dependency is a local of ``cameras_router``.

from dataclasses import asdict, fields
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from backend.api.auth import token_with_scope
from backend.api.ingest import batch_body, is_jpeg, parse_body, read_body
from backend.api.query_types import Instant, JsonInteger
from backend.api.roles import Permission, require
from backend.api.schemas import Problem
from backend.camera_board import (
    STALE_AFTER_S,
    CameraBoard,
    CameraFrame,
    CameraReport,
    CameraStateName,
    CameraStatus,
    UnknownCamera,
)
from backend.domain.timestamps import normalize
from backend.logs import redact
from backend.store.tokens import ApiToken, TokenRegistry

MAX_FRAME_BYTES = 2 * 1024 * 1024
"""A 1920 x 1080 JPEG at quality 80 is about 300 KiB; ten times that is no camera frame."""
MAX_REPORT_BYTES = 256 * 1024
MAX_REPORTED_CAMERAS = 64


class CameraReportIn(BaseModel):
    """One camera's health, as ``workers.sources.CameraHealth`` measures it."""

    model_config = ConfigDict(extra="forbid")

    camera: str = Field(min_length=1, max_length=64)
    state: CameraStateName
    fps: float = Field(ge=0, le=1000, allow_inf_nan=False, strict=True)
    frames_received: JsonInteger = Field(ge=0, le=2**53)
    last_frame_time: Instant | None = None
    reconnects: JsonInteger = Field(ge=0, le=2**53)
    last_error: str | None = Field(default=None, max_length=1000)


class CameraReportsIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    cameras: list[CameraReportIn] = Field(max_length=MAX_REPORTED_CAMERAS)


class CameraReportsAccepted(BaseModel):
    accepted: int


class CameraHealthView(BaseModel):
    camera: str
    state: str = Field(description="connecting, live, stale, down, or unknown (no fresh report).")
    fps: float | None = Field(description="Frames a second over the latest frames.")
    frames_received: int | None
    last_frame_time: datetime | None
    reconnects: int | None
    last_error: str | None = Field(description="The source's last error, credentials redacted.")
    reported_at: datetime | None = Field(description="When ingest last reported this camera.")
    frame_time: datetime | None = Field(
        description="The time of the latest frame at `GET /api/cameras/{camera}/frame`."
    )


class CameraBoardView(BaseModel):
    cameras: list[CameraHealthView]
    stale_after_s: float = Field(description="A report older than this counts as unknown.")


_NO_SUCH_CAMERA: dict[int | str, dict[str, Any]] = {
    404: {"model": Problem, "description": "The site has no such camera, or it has no frame."}
}
_INGEST_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "No token, an unknown one, or a revoked one."},
    403: {"model": Problem, "description": "The token does not grant the `ingest` scope."},
    413: {"model": Problem, "description": "A larger body than a report or frame may be."},
    422: {"description": "A malformed report or frame: `detail` says what is wrong."},
}


def cameras_router(board: CameraBoard, tokens: TokenRegistry | None) -> APIRouter:
    router = APIRouter(tags=["cameras"])
    ingest_scope = Depends(token_with_scope(tokens, "ingest"))
    readers = [Depends(require(Permission.READ))]

    @router.post(
        "/api/ingest/cameras",
        response_model=CameraReportsAccepted,
        tags=["ingest"],
        responses=_INGEST_ERRORS,
        openapi_extra=batch_body(
            "cameras",
            "Camera health reports; of two for one camera, the later is kept.",
            CameraReportIn.model_json_schema(),
            MAX_REPORTED_CAMERAS,
        ),
    )
    async def report_cameras(
        request: Request, token: Annotated[ApiToken, ingest_scope]
    ) -> CameraReportsAccepted:
        """The latest health of some or all of the site's cameras (all or none is kept)."""
        body = await read_body(request, MAX_REPORT_BYTES)
        reports = parse_body(CameraReportsIn, body)
        try:
            board.report([_report(item) for item in reports.cameras])
        except UnknownCamera as exc:
            raise _unknown(str(exc.args[0]), status.HTTP_422_UNPROCESSABLE_CONTENT) from exc
        return CameraReportsAccepted(accepted=len(reports.cameras))

    @router.post(
        "/api/ingest/cameras/{camera}/frame",
        status_code=status.HTTP_204_NO_CONTENT,
        tags=["ingest"],
        responses={**_INGEST_ERRORS, **_NO_SUCH_CAMERA, 415: {"model": Problem}},
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
            }
        },
    )
    async def show_frame(
        request: Request,
        token: Annotated[ApiToken, ingest_scope],
        camera: Annotated[str, Path(max_length=64)],
        time: Annotated[Instant, Query(description="The frame's own time (ISO 8601).")],
    ) -> Response:
        """The camera's latest frame with the detections drawn, as a JPEG."""
        media = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if media != "image/jpeg":
            raise HTTPException(
                status_code=status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                detail=f"a frame is sent as image/jpeg, not {media or 'no content type'!r}",
            )
        jpeg = await read_body(request, MAX_FRAME_BYTES)
        if not is_jpeg(jpeg):
            raise HTTPException(
                status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
                detail="the body is not a JPEG (it lacks the start or end marker)",
            )
        try:
            board.show_frame(camera, CameraFrame(normalize(time), jpeg))
        except UnknownCamera as exc:
            raise _unknown(camera, status.HTTP_404_NOT_FOUND) from exc
        return Response(status_code=status.HTTP_204_NO_CONTENT)

    @router.get("/api/cameras", response_model=CameraBoardView, dependencies=readers)
    def cameras() -> CameraBoardView:
        """Each of the site's cameras: its health as ingest last reported it."""
        return CameraBoardView(
            cameras=[_view(status) for status in board.statuses()], stale_after_s=STALE_AFTER_S
        )

    @router.get(
        "/api/cameras/{camera}/frame",
        dependencies=readers,
        response_class=Response,
        responses={
            200: {"content": {"image/jpeg": {}}, "description": "The latest frame."},
            **_NO_SUCH_CAMERA,
        },
    )
    def latest_frame(camera: Annotated[str, Path(max_length=64)]) -> Response:
        """The camera's latest frame with the pose model's detections drawn on it."""
        try:
            frame = board.frame(camera)
        except UnknownCamera as exc:
            raise _unknown(camera, status.HTTP_404_NOT_FOUND) from exc
        if frame is None:
            raise HTTPException(
                status_code=status.HTTP_404_NOT_FOUND,
                detail=f"camera {camera!r} has sent no frame yet",
            )
        return Response(
            frame.jpeg,
            media_type="image/jpeg",
            headers={"Cache-Control": "no-store", "X-Frame-Time": frame.time.isoformat()},
        )

    return router


def _report(item: CameraReportIn) -> CameraReport:
    return CameraReport(
        camera=item.camera,
        state=item.state,
        fps=item.fps,
        frames_received=item.frames_received,
        last_frame_time=None if item.last_frame_time is None else normalize(item.last_frame_time),
        reconnects=item.reconnects,
        last_error=None if item.last_error is None else redact(item.last_error),
    )


def _view(status_: CameraStatus) -> CameraHealthView:
    """The last report's fields (none without one), with the state as judged by its age."""
    report = status_.report
    reported = asdict(report) if report is not None else dict.fromkeys(_REPORTED, None)
    return CameraHealthView(
        **{**reported, "state": status_.state, "camera": status_.camera},
        reported_at=status_.reported_at,
        frame_time=status_.frame_time,
    )


_REPORTED = tuple(f.name for f in fields(CameraReport))


def _unknown(camera: str, code: int) -> HTTPException:
    return HTTPException(status_code=code, detail=f"the site has no camera {camera!r}")
