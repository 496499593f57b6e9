"""docker-compose.yml and the Dockerfile, checked without Docker (none runs here).

The compose file must parse, run the five services, give each a healthcheck, keep data in
volumes and take every secret from the environment: a literal password in the file would end
up in the plant's version control.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SERVICES = ("postgres", "redis", "api", "ingest", "worker")
SECRET_NAME = re.compile(r"PASSWORD|SECRET|TOKEN|AUTH", re.IGNORECASE)
REFERENCE = re.compile(r"^\$\{[A-Z_]+(:\?[^}]*)?\}$")
"""A whole value that is only a reference to a variable that must be set."""
URL_PASSWORD = re.compile(r"://[^:/@\s]*:(?P<password>\$\{[^}]*\}|[^@\s]+)@")


def literal_passwords(text: str) -> list[str]:
    """The passwords written into URLs in ``text`` that are not references to a variable."""
    return [
        found["password"]
        for found in URL_PASSWORD.finditer(text)
        if not REFERENCE.match(found["password"])
    ]


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    loaded: dict[str, Any] = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    return loaded


def environment(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {str(key): str(value) for key, value in env.items()}


def test_it_runs_the_five_services_each_with_a_healthcheck(compose: dict[str, Any]) -> None:
    services = compose["services"]

    assert set(SERVICES) <= set(services)
    for name in SERVICES:
        check = services[name].get("healthcheck")
        assert check, f"{name} has no healthcheck"
        assert check["test"], f"{name}'s healthcheck runs nothing"


def test_the_api_migrates_serves_and_is_checked_for_readiness(compose: dict[str, Any]) -> None:
    api = compose["services"]["api"]
    command = " ".join(api["command"])

    assert command.index("forgetrace db upgrade") < command.index("forgetrace serve")
    assert "/api/ready" in " ".join(api["healthcheck"]["test"])
    assert all(port.startswith("127.0.0.1:") for port in api["ports"])
    assert "ingest" in compose["services"]["ingest"]["command"]
    assert compose["services"]["worker"]["command"][:2] == ["forgetrace", "worker"]


def test_data_lives_in_volumes(compose: dict[str, Any]) -> None:
    services = compose["services"]

    assert any("/var/lib/postgresql/data" in v for v in services["postgres"]["volumes"])
    assert any(v.startswith("redis-data:") for v in services["redis"]["volumes"])
    assert any(v.startswith("ingest-spool:") for v in services["ingest"]["volumes"])
    assert {"postgres-data", "redis-data", "ingest-spool"} <= set(compose["volumes"])


def test_no_secret_is_written_in_the_file(compose: dict[str, Any]) -> None:
    text = (ROOT / "docker-compose.yml").read_text()

    for name, service in compose["services"].items():
        for key, value in environment(service).items():
            if SECRET_NAME.search(key):
                assert REFERENCE.match(value), f"{name}: {key} is not taken from the environment"
    assert len(URL_PASSWORD.findall(text)) >= 2  # the database's and the broker's URLs
    assert literal_passwords(text) == []
    redis = compose["services"]["redis"]["command"]
    assert REFERENCE.match(redis[redis.index("--requirepass") + 1])


def test_the_check_would_catch_a_literal_password() -> None:
    written = "url: postgresql+psycopg://forgetrace:hunter2@postgres/forgetrace"
    referenced = "url: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD}@redis:6379/0"

    assert literal_passwords(written) == ["hunter2"]
    assert literal_passwords(referenced) == []


def test_settings_named_in_the_file_exist() -> None:
    from backend.settings import Settings

    text = (ROOT / "docker-compose.yml").read_text() + (ROOT / "Dockerfile").read_text()
    named = set(re.findall(r"\bFORGETRACE_([A-Z_]+):", text)) | set(
        re.findall(r"\bFORGETRACE_([A-Z_]+)=", text)
    )
    # Compose's own variables (interpolated into the file), not the application's settings.
    compose_only = {"VERSION", "SITE_FILE", "API_PORT", "SECRETS_DIR"}

    unknown = {name for name in named - compose_only if name.lower() not in Settings.model_fields}
    assert not unknown, f"not settings of backend/settings.py: {sorted(unknown)}"


def test_the_image_is_python_311_slim_with_the_models_and_the_built_web_app() -> None:
    text = (ROOT / "Dockerfile").read_text()

    stages = re.findall(r"^FROM (\S+)", text, re.MULTILINE)
    assert stages[-1] == "python:3.11-slim"
    assert any(stage.startswith("node:") for stage in stages[:-1])
    # the image runs the releases the project was measured with (requirements.lock)
    assert re.search(r"^COPY .*requirements\.lock", text, re.MULTILINE)
    assert re.search(r"^RUN pip install -c requirements\.lock \.", text, re.MULTILINE)
    assert re.search(r"^COPY models/ ", text, re.MULTILINE)
    assert re.search(r"^COPY --from=web \S*frontend/dist", text, re.MULTILINE)
    assert re.search(r"^USER (?!root)", text, re.MULTILINE)
