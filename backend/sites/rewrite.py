"""Writing a calibration into a site file without disturbing anything else in it.

``forgetrace calibrate`` must hand back the site a person wrote: the same comments, order, flow
or block style, and the camera sources byte for byte (they may hold credentials). So instead of
dumping the parsed model, this edits the YAML text: for each calibrated camera it replaces the
values of ``homography`` and ``vertical_displacement``, and replaces, inserts (after them) or
removes ``projection``. Everything outside those spans is copied unchanged, and the result is
checked by parsing it again: every field other than those three must be equal to the input's.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import yaml
from numpy.typing import NDArray

from backend.domain.site import Site, parse_site

CALIBRATION_FIELDS = ("homography", "vertical_displacement", "projection")


@dataclass(frozen=True)
class CameraCalibrationValues:
    """What goes into one camera's entry; ``projection`` None removes an old one."""

    homography: NDArray[np.float64]
    vertical_displacement: NDArray[np.float64]
    projection: NDArray[np.float64] | None


class SiteRewriteError(ValueError):
    """The site text cannot be edited safely (the message says where)."""


@dataclass(frozen=True)
class _Edit:
    start: int
    end: int
    text: str


def rewrite_calibration(
    text: str, calibrations: Mapping[str, CameraCalibrationValues], source: str = "<site>"
) -> str:
    """``text`` with the calibration of each camera in ``calibrations`` replaced."""
    original = parse_site(text, source)
    root = yaml.compose(text, Loader=yaml.SafeLoader)
    cameras = _child(root, "cameras")
    if not isinstance(cameras, yaml.SequenceNode):
        raise SiteRewriteError(f"{source}: cameras is not a list")
    edits: list[_Edit] = []
    done: set[str] = set()
    for camera in cameras.value:
        if not isinstance(camera, yaml.MappingNode):
            continue
        id_node = _child(camera, "id")
        camera_id = str(id_node.value) if isinstance(id_node, yaml.ScalarNode) else None
        if camera_id is None or camera_id not in calibrations:
            continue
        edits.extend(_camera_edits(text, camera, calibrations[camera_id]))
        done.add(camera_id)
    missing = sorted(set(calibrations) - done)
    if missing:
        raise SiteRewriteError(f"{source}: no camera entry for {', '.join(missing)}")
    for edit in sorted(edits, key=lambda e: e.start, reverse=True):
        text = text[: edit.start] + edit.text + text[edit.end :]
    _check_unchanged_elsewhere(original, parse_site(text, source), calibrations, source)
    return text


def _camera_edits(
    text: str, camera: yaml.MappingNode, values: CameraCalibrationValues
) -> list[_Edit]:
    flow = bool(camera.flow_style)
    entries = {
        key.value: (key, value)
        for key, value in camera.value
        if isinstance(key, yaml.ScalarNode) and key.value in CALIBRATION_FIELDS
    }
    indent = " " * camera.value[0][0].start_mark.column
    new: dict[str, NDArray[np.float64] | None] = {
        "homography": values.homography,
        "vertical_displacement": values.vertical_displacement,
        "projection": values.projection,
    }
    edits: list[_Edit] = []
    for name, matrix in new.items():
        if name not in entries:
            continue
        key, value = entries[name]
        start, end = key.start_mark.index, _value_end(value)
        if matrix is not None:
            edits.append(_Edit(start, end, _entry(name, matrix, flow, indent)))
        elif flow:
            edits.append(_Edit(start, end, f"{name}: null"))
        else:
            line_start = text.rfind("\n", 0, start) + 1
            line_end = text.find("\n", end)
            edits.append(_Edit(line_start, len(text) if line_end < 0 else line_end + 1, ""))
    if "projection" not in entries and values.projection is not None:
        after = max(_value_end(entries[name][1]) for name in entries)
        if flow:
            edits.append(
                _Edit(after, after, ", " + _entry("projection", values.projection, True, ""))
            )
        else:
            line_end = text.find("\n", after)
            block = indent + _entry("projection", values.projection, False, indent) + "\n"
            if line_end < 0:
                edits.append(_Edit(len(text), len(text), "\n" + block))
            else:
                edits.append(_Edit(line_end + 1, line_end + 1, block))
    return edits


def _entry(name: str, matrix: NDArray[np.float64], flow: bool, indent: str) -> str:
    array = np.asarray(matrix, dtype=float)
    if array.ndim == 1:
        return f"{name}: {_row(array)}"
    if flow:
        return f"{name}: [{', '.join(_row(row) for row in array)}]"
    rows = "".join(f"\n{indent}  - {_row(row)}" for row in array)
    return f"{name}:{rows}"


def _row(values: NDArray[np.float64]) -> str:
    return "[" + ", ".join(format_number(float(v)) for v in values) + "]"


def format_number(value: float) -> str:
    """A float YAML 1.1 reads back as a float: 10 significant digits, always a '.' (1.5e-05)."""
    if value == 0:
        return "0.0"
    text = f"{value:.10g}"
    mantissa, _, exponent = text.partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    return f"{mantissa}e{exponent}" if exponent else mantissa


def _value_end(node: yaml.Node) -> int:
    """Where a value's own text ends (a block collection's end mark runs on to the next key)."""
    if isinstance(node, yaml.SequenceNode | yaml.MappingNode) and not node.flow_style:
        items = node.value
        if items:
            last = items[-1][1] if isinstance(node, yaml.MappingNode) else items[-1]
            return _value_end(last)
    end: int = node.end_mark.index
    return end


def _child(node: yaml.Node | None, key: str) -> yaml.Node | None:
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            if isinstance(k, yaml.ScalarNode) and k.value == key:
                found: yaml.Node = v
                return found
    return None


def _check_unchanged_elsewhere(
    before: Site, after: Site, calibrations: Mapping[str, CameraCalibrationValues], source: str
) -> None:
    fields = set(CALIBRATION_FIELDS)
    old = before.model_dump(exclude={"cameras"})
    new = after.model_dump(exclude={"cameras"})
    same = old == new and len(before.cameras) == len(after.cameras)
    for a, b in zip(before.cameras, after.cameras, strict=False):
        if a.id in calibrations:
            same = same and a.model_dump(exclude=fields) == b.model_dump(exclude=fields)
        else:
            same = same and a == b
    if not same:
        raise SiteRewriteError(
            f"{source}: editing the calibration would change other fields; "
            "the site file was not written"
        )
