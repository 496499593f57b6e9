"""A calibration survey: what a plant measures to calibrate its cameras (issue 3, item 4).

For each camera, a surveyor marks points in one image and reads their floorplan positions off
the shop drawing or a total station:

- **floor points** (z = 0): rail ends, furnace door corners, region corners, painted marks. Each
  has the pixel where it is seen and its floor position. At least four, not all on one line,
  give the homography H_c of the paper's equation 2.
- **height points**: a point of known height above a known floor point (a door top, a column
  top, the rail). Each has the pixel of the elevated point, the height, and the point directly
  below it on the floor, either as the pixel where that floor point is seen (``floor_image_px``)
  or as its floor position (``floor_mm``) when it cannot be seen, or both. They give the vertical
  displacement vector z_c of equation 2 and, with the floor points, the full 3x4 projection
  matrix.

A survey file is YAML; unknown keys are errors. ``parse_survey`` raises ``SurveyError`` whose
message names the source, the line, the field path and what is wrong, like ``parse_site``.
``survey_to_yaml`` writes one point per line so a person can check a survey by eye.
"""

from __future__ import annotations

from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from backend.domain.site import Identifier
from backend.domain.yaml_document import DocumentError, load_mapping, location, validation_messages

Pixel = tuple[float, float]
FloorXY = tuple[float, float]


class _SurveyModel(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FloorPoint(_SurveyModel):
    """A point on the floor (z = 0), seen in the image and located on the floorplan."""

    name: str = Field(
        min_length=1, max_length=100, description="What the point is, e.g. 'door-1-left'."
    )
    image_px: Pixel = Field(description="Where it is seen in the image: (u, v) in pixels.")
    floor_mm: FloorXY = Field(description="Where it is on the floorplan: (x, y) in mm.")


class HeightPoint(_SurveyModel):
    """A point of known height directly above a known floor point (a door top, a column top)."""

    name: str = Field(
        min_length=1, max_length=100, description="What the point is, e.g. 'door-1-left-top'."
    )
    image_px: Pixel = Field(description="Where the elevated point is seen: (u, v) in pixels.")
    floor_image_px: Pixel | None = Field(
        default=None,
        description="Where the floor point directly below it is seen: (u, v) in pixels.",
    )
    floor_mm: FloorXY | None = Field(
        default=None,
        description="The floorplan position (x, y) in mm of the floor point directly below it.",
    )
    height_mm: float = Field(description="Height of the point above the floor, mm (not 0).")

    @field_validator("height_mm")
    @classmethod
    def _elevated(cls, height_mm: float) -> float:
        if height_mm == 0:
            raise ValueError("a height point needs a height other than 0 (use floor_points)")
        return height_mm

    @model_validator(mode="after")
    def _has_floor(self) -> HeightPoint:
        if self.floor_image_px is None and self.floor_mm is None:
            raise ValueError(
                "give the point below it on the floor: floor_image_px, floor_mm, or both"
            )
        return self


class CameraSurvey(_SurveyModel):
    """Everything measured in one camera's image."""

    floor_points: tuple[FloorPoint, ...] = Field(
        default=(), description="Points on the floor; at least 4, not all on one line."
    )
    height_points: tuple[HeightPoint, ...] = Field(
        default=(), description="Points of known height above known floor points; at least 1."
    )

    @model_validator(mode="after")
    def _unique_names(self) -> CameraSurvey:
        seen: set[str] = set()
        for name in [p.name for p in self.floor_points] + [p.name for p in self.height_points]:
            if name in seen:
                raise ValueError(f"point name {name!r} is used twice")
            seen.add(name)
        return self


class Survey(_SurveyModel):
    """A calibration survey of a site's cameras."""

    note: str | None = Field(
        default=None, max_length=2000, description="Who measured what, when, and how."
    )
    cameras: dict[Identifier, CameraSurvey] = Field(
        min_length=1, description="Per camera id (as in the site file), what was measured."
    )


class SurveyError(ValueError):
    """A survey file that cannot be used; the message names source, line, field and problem."""


def parse_survey(text: str, source: str = "<survey>") -> Survey:
    """Parse and validate a survey from YAML text. ``source`` names it in error messages."""
    try:
        root, data = load_mapping(text, source, "a survey file")
    except DocumentError as exc:
        raise SurveyError(str(exc)) from exc
    try:
        return Survey.model_validate(data)
    except ValidationError as exc:
        raise SurveyError(validation_messages(exc, root, source)) from exc


survey_location = location
"""``"SOURCE:LINE: field.path"`` for a field of a survey (``root``: its text or YAML node)."""


def survey_to_yaml(survey: Survey, header: str | None = None) -> str:
    """The survey as YAML, one point per line; ``header`` becomes a leading comment."""
    lines: list[str] = []
    if header:
        lines.extend(f"# {line}".rstrip() for line in header.splitlines())
    if survey.note is not None:
        lines.append(_flow({"note": survey.note}).removeprefix("{").removesuffix("}"))
    lines.append("cameras:")
    for camera_id, camera in survey.cameras.items():
        lines.append(f"  {_flow(camera_id)}:")
        for field in ("floor_points", "height_points"):
            points = getattr(camera, field)
            if not points:
                lines.append(f"    {field}: []")
                continue
            lines.append(f"    {field}:")
            lines.extend(
                f"      - {_flow(point.model_dump(mode='json', exclude_none=True))}"
                for point in points
            )
    return "\n".join(lines) + "\n"


def _flow(value: Any) -> str:
    text: str = yaml.safe_dump(
        value, default_flow_style=True, sort_keys=False, width=10**9, allow_unicode=True
    )
    return text.removesuffix("\n...\n").strip()
