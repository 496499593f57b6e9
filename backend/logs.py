"""Structured logs: one JSON object per line on stderr, for a plant's log collector.

``JsonFormatter`` writes ``time`` (UTC, ISO 8601 with milliseconds), ``level``, ``logger``,
``message``, every extra field a call passed (``log.info("...", extra={"route": ...})``) and
``exception`` with the traceback when there is one. ``configure_logging`` installs it (or a
plain text format for a person at a terminal) on the root logger, and routes uvicorn's loggers
through it.

Credentials never reach a log line: every string written (message, extra fields, traceback) goes
through ``redact``, which replaces the user and password of any URL (a camera's
``rtsp://user:secret@host/...``, a database URL) with ``*:*``. That is the last line of defence;
the request log (``backend.api.operations``) also never writes query strings or headers.
"""

from __future__ import annotations

import json
import logging
import re
import sys
from datetime import UTC, datetime
from typing import Any, Literal, TextIO

LogFormat = Literal["json", "text"]
LOG_FORMATS: tuple[LogFormat, ...] = ("json", "text")

# Greedy up to the authority's last "@": a password with an unescaped "@" in it is hidden whole.
_USERINFO = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]*://)(?P<userinfo>[^/\s\"'?#]+)@")
"""``scheme://userinfo@``: the userinfo part is what ``redact`` hides."""

# The attributes every LogRecord has; whatever else a record carries came from ``extra``.
_STANDARD = frozenset(
    vars(logging.LogRecord("", logging.INFO, "", 0, "", None, None)).keys()
    | {"message", "asctime", "taskName"}
    # uvicorn's copy of the message with terminal colour codes: noise in a JSON line.
    | {"color_message"}
)


def redact(text: str) -> str:
    """``text`` with the credentials of every URL in it replaced by ``*:*``, as the video
    sources write them (``rtsp://*:*@host/...``)."""
    return _USERINFO.sub(r"\g<scheme>*:*@", text)


def _clean(value: Any) -> Any:
    if isinstance(value, str):
        return redact(value)
    if isinstance(value, bool | int | float) or value is None:
        return value
    if isinstance(value, dict):
        return {str(key): _clean(item) for key, item in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_clean(item) for item in value]
    # Anything else (a path, a datetime, a model) is written as its text, redacted too.
    return redact(str(value))


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": redact(record.getMessage()),
        }
        for key, value in vars(record).items():
            if key not in _STANDARD and not key.startswith("_") and key not in line:
                line[key] = _clean(value)
        if record.exc_info:
            line["exception"] = redact(self.formatException(record.exc_info))
        if record.stack_info:
            line["stack"] = redact(self.formatStack(record.stack_info))
        return json.dumps(line, ensure_ascii=False, default=str)


class RedactingTextFormatter(logging.Formatter):
    """The text format, with the same redaction as the JSON one."""

    def format(self, record: logging.LogRecord) -> str:
        return redact(super().format(record))


def formatter_for(log_format: LogFormat) -> logging.Formatter:
    if log_format == "json":
        return JsonFormatter()
    return RedactingTextFormatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s")


def configure_logging(
    log_format: LogFormat = "json", level: int = logging.INFO, stream: TextIO | None = None
) -> logging.Handler:
    """Send every log record to ``stream`` (stderr) in ``log_format``; returns the handler.

    uvicorn's own loggers are emptied and made to propagate, so its start-up and error lines
    come out in the same format; its access log is not used (``backend.api.serving`` turns it
    off), because it writes query strings.
    """
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(formatter_for(log_format))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        logger.handlers.clear()
        logger.propagate = True
        # a uvicorn started earlier in the process (its log config) may have left a level or
        # disabled the logger; the root's level decides from now on
        logger.setLevel(logging.NOTSET)
        logger.disabled = False
    return handler
