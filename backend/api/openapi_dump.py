"""``python -m backend.api.openapi_dump [OUT]``: the API's OpenAPI schema as JSON (stdout or OUT).

The web app's TypeScript client types are generated from it (``npm run gen:api`` in
``frontend/``, see ``frontend/README.md``). The schema depends only on the code, never on a
database's content: the app is built over a throw-away empty store that is closed at once.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any


def openapi_schema() -> dict[str, Any]:
    """The schema ``GET /openapi.json`` serves, built without serving anything."""
    from backend.api.app import create_app
    from backend.sites import default_site
    from backend.store import open_store

    with tempfile.TemporaryDirectory(prefix="forgetrace-openapi-") as folder:
        store = open_store(f"sqlite:///{Path(folder) / 'schema.db'}", migrate=True)
        try:
            schema: dict[str, Any] = create_app(store, default_site(), web_app=None).openapi()
        finally:
            store.close()
    return schema


def schema_text() -> str:
    return json.dumps(openapi_schema(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str]) -> int:
    text = schema_text()
    if argv:
        Path(argv[0]).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
