"""The JSON log format and the redaction of credentials in every line (backend/logs.py)."""

from __future__ import annotations

import io
import json
import logging
import sys
from collections.abc import Iterator

import pytest

from backend.logs import JsonFormatter, LogFormat, configure_logging, redact


@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("rtsp://user:secret@10.0.0.1/c1", "rtsp://*:*@10.0.0.1/c1"),
        ("rtsp://admin:p@ss@cam:554/x?a=b", "rtsp://*:*@cam:554/x?a=b"),
        ("postgresql+psycopg://forge:pw@db/forgetrace", "postgresql+psycopg://*:*@db/forgetrace"),
        (
            "redis://:pw@redis:6379/0 and http://plain.host/",
            "redis://*:*@redis:6379/0 and http://plain.host/",
        ),
        ("mail admin@plant.example", "mail admin@plant.example"),
    ],
)
def test_redact_hides_every_urls_credentials(text: str, shown: str) -> None:
    assert redact(text) == shown


def record(message: str, *args: object, **extra: object) -> logging.LogRecord:
    made = logging.LogRecord("forgetrace.test", logging.WARNING, __file__, 1, message, args, None)
    for key, value in extra.items():
        setattr(made, key, value)
    return made


def test_a_line_is_one_json_object_with_the_extra_fields() -> None:
    line = JsonFormatter().format(record("crane %s stopped", "crane-1", route="/x", status=200))

    parsed = json.loads(line)

    assert "\n" not in line
    assert parsed["level"] == "WARNING"
    assert parsed["logger"] == "forgetrace.test"
    assert parsed["message"] == "crane crane-1 stopped"
    assert parsed["route"] == "/x"
    assert parsed["status"] == 200
    assert parsed["time"].endswith("+00:00")


def test_credentials_are_redacted_in_the_message_extras_and_tracebacks() -> None:
    url = "rtsp://user:secret@cam/1"
    try:
        raise OSError(f"cannot open {url}")
    except OSError:
        failing = record("opening %s", url, sources={"cam-1": url}, urls=[url])
        failing.exc_info = sys.exc_info()

    line = JsonFormatter().format(failing)

    assert "secret" not in line
    assert json.loads(line)["sources"] == {"cam-1": "rtsp://*:*@cam/1"}


@pytest.fixture
def restored_root() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        yield
    finally:
        for handler in list(root.handlers):
            root.removeHandler(handler)
        for handler in handlers:
            root.addHandler(handler)
        root.setLevel(level)


@pytest.mark.usefixtures("restored_root")
@pytest.mark.parametrize("log_format", ["json", "text"])
def test_configure_logging_routes_uvicorn_through_the_format(log_format: LogFormat) -> None:
    stream = io.StringIO()
    configure_logging(log_format, stream=stream)

    logging.getLogger("uvicorn.error").info("Started server on rtsp://u:secret@h/")

    text = stream.getvalue()
    assert "Started server" in text
    assert "secret" not in text
    if log_format == "json":
        assert json.loads(text)["logger"] == "uvicorn.error"
