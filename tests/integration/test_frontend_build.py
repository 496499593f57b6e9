"""The web app's build checks (issue 7): generated API types in step with the backend, the
TypeScript type check and lint clean, and the backend serving the built app under its CSP.

They need ``frontend/node_modules`` (``make frontend/dist`` installs it with ``npm ci``) and
fail, never skip, without it: a green run must mean the frontend was checked.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.api.app import WEB_APP, create_app
from backend.api.headers import CONTENT_SECURITY_POLICY
from backend.api.openapi_dump import schema_text
from backend.sites import default_site
from backend.store import open_store

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"
BIN = FRONTEND / "node_modules" / ".bin"
REGENERATE = "run `npm run gen:api` in frontend/ and commit openapi.json and src/api/schema.d.ts"


def tool(name: str) -> str:
    path = BIN / name
    if not path.exists():
        pytest.fail(f"{path} is missing: run `make frontend/dist` (npm ci)", pytrace=False)
    return str(path)


def run(*command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command, cwd=FRONTEND, capture_output=True, text=True, timeout=300, check=False
    )


def test_the_committed_openapi_schema_is_the_backends() -> None:
    committed = (FRONTEND / "openapi.json").read_text(encoding="utf-8")

    assert committed == schema_text(), f"frontend/openapi.json is stale: {REGENERATE}"


def test_the_generated_api_types_are_current(tmp_path: Path) -> None:
    schema = tmp_path / "openapi.json"
    schema.write_text(schema_text(), encoding="utf-8")
    types = tmp_path / "schema.d.ts"

    done = run(tool("openapi-typescript"), str(schema), "--output", str(types))

    assert done.returncode == 0, done.stderr
    committed = (FRONTEND / "src" / "api" / "schema.d.ts").read_text(encoding="utf-8")
    assert types.read_text(encoding="utf-8") == committed, (
        f"frontend/src/api/schema.d.ts is stale: {REGENERATE}"
    )


@pytest.mark.parametrize("script", ["typecheck", "lint"])
def test_the_frontend_passes(script: str) -> None:
    tool("tsc")
    npm = shutil.which("npm")
    assert npm is not None, "npm is missing: run scripts/ensure-system-packages.sh"

    done = run(npm, "run", "--silent", script)

    assert done.returncode == 0, f"npm run {script} failed:\n{done.stdout}\n{done.stderr}"


def test_the_backend_serves_the_web_app_behind_its_api(tmp_path: Path) -> None:
    web = tmp_path / "dist"
    (web / "assets").mkdir(parents=True)
    (web / "index.html").write_text('<script type="module" src="/assets/app.js"></script>')
    (web / "assets" / "app.js").write_text("export {};")
    with open_store(f"sqlite:///{tmp_path / 'web.db'}", migrate=True) as store:
        app = create_app(store, default_site(), web_app=web)
        with TestClient(app) as client:
            index = client.get("/")
            page = client.get("/some/page", headers={"Accept": "text/html"})
            script = client.get("/assets/app.js")
            health = client.get("/api/health")
            state = client.get("/api/state")

    assert index.status_code == 200
    assert "app.js" in index.text
    assert index.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    assert page.status_code == 200
    assert page.text == index.text  # a reload on any page of the app
    assert script.status_code == 200
    assert health.json()["status"] == "ok"
    assert state.status_code == 401  # the API routes come first, with their rules


def test_the_built_app_has_no_inline_script_or_style() -> None:
    index = WEB_APP / "index.html"
    if not index.is_file():
        pytest.fail(f"{index} is missing: run `make frontend/dist`", pytrace=False)
    html = index.read_text(encoding="utf-8")

    scripts = re.findall(r"<script\b[^>]*>(.*?)</script>", html, flags=re.S)
    assert scripts, "the build has no script"
    assert all(not body.strip() for body in scripts), "an inline script: the CSP blocks it"
    assert "<style" not in html
    assert " style=" not in html
    assert "http://" not in html, "no CDN or outside links"
    assert "https://" not in html, "no CDN or outside links"
