"""YAML configuration documents (site, survey, scenario) read with errors a person can act on.

Every message names the source, the 1-based line and the field path (``cameras[1].homography``)
of what is wrong. A key repeated within one mapping is an error: YAML would silently keep the
last one, which is how a typo becomes a default.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import yaml
from pydantic import ValidationError
from pydantic_core import ErrorDetails

Loc = tuple[int | str, ...]


class DocumentError(ValueError):
    """A document that cannot be used; each line of the message is one located problem."""


def load_mapping(text: str, source: str, what: str) -> tuple[yaml.Node | None, dict[str, Any]]:
    """The YAML node tree (for locating fields) and the data of a mapping document.

    ``what`` names the kind of document in the top-level error, e.g. "a site file".
    """
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise DocumentError(f"{source}{where}: not valid YAML: {problem}") from exc
    if not isinstance(data, dict):
        raise DocumentError(f"{source}: {what} must be a YAML mapping at the top level")
    duplicate = duplicate_key(root)
    if duplicate is not None:
        key_line, key_path = duplicate
        raise DocumentError(
            f"{source}:{key_line}: {key_path}: duplicate key (only one can be meant)"
        )
    return root, data


Relocate = Callable[[ErrorDetails, Loc, str], tuple[Loc, str]]
"""Lets a model move an error to the field it is really about (a cross-field check)."""


def validation_messages(
    exc: ValidationError, root: yaml.Node | None, source: str, relocate: Relocate | None = None
) -> str:
    """One located line per problem pydantic found, in the form ``SOURCE:LINE: path: problem``."""
    messages = []
    for error in exc.errors():
        loc: Loc = tuple(error["loc"])
        message = error["msg"].removeprefix("Value error, ")
        if relocate is not None:
            loc, message = relocate(error, loc, message)
        if error["type"] == "extra_forbidden":
            message = "unknown field (check its spelling)"
        messages.append(f"{location(root, source, loc)}: {message}")
    return "\n".join(messages)


def location(root: yaml.Node | str | None, source: str, loc: Loc) -> str:
    """``SOURCE:LINE: field.path`` for a field (``root``: the document's text or node tree)."""
    if isinstance(root, str):
        try:
            root = yaml.compose(root, Loader=yaml.SafeLoader)
        except yaml.YAMLError:
            root = None
    line = line_of(root, loc)
    where = f"{source}:{line}" if line else source
    path = format_path(loc)
    return f"{where}: {path}" if path else where


def format_path(loc: Loc) -> str:
    """``cameras[1].homography`` from ``("cameras", 1, "homography")``."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def duplicate_key(node: yaml.Node | None, loc: Loc = ()) -> tuple[int, str] | None:
    """(line, field path) of the first key repeated within one mapping, or None."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode):
                if key.value in seen:
                    return key.start_mark.line + 1, format_path((*loc, key.value))
                seen.add(key.value)
                found = duplicate_key(value, (*loc, key.value))
                if found is not None:
                    return found
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            found = duplicate_key(item, (*loc, index))
            if found is not None:
                return found
    return None


def line_of(node: yaml.Node | None, loc: Loc) -> int | None:
    """The 1-based line of the YAML node at ``loc``, or of its deepest existing ancestor."""
    if node is None:
        return None
    line: int = node.start_mark.line + 1
    for part in loc:
        child: yaml.Node | None = None
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.value == part:
                    child = value
                    line = key.start_mark.line + 1
                    break
        elif (
            isinstance(node, yaml.SequenceNode)
            and isinstance(part, int)
            and 0 <= part < len(node.value)
        ):
            child = node.value[part]
            line = child.start_mark.line + 1
        if child is None:
            return line
        node = child
    return line
