"""``forgetrace demo [--port 8000]``: the main job on the embedded defaults.

A fresh SQLite store under ``var/demo/``, the paper's shop as site, the scripted WP11 shift fed
at real pace (``--speed`` to hurry it), and the API on 127.0.0.1. Later issues replace the
script with the twin's cameras through the real perception pipeline.
"""

from __future__ import annotations

import argparse
import shutil
import threading
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("demo", help="run the demo on the embedded defaults")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--speed", type=float, default=1.0, help="play the shift N times faster")
    parser.add_argument("--data", type=Path, default=Path("var/demo"), help="demo data folder")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from backend.api.app import create_app
    from backend.demo.feeder import DemoFeeder
    from backend.sites import default_site
    from backend.store import open_store
    from backend.store.migrate import upgrade

    shutil.rmtree(args.data, ignore_errors=True)
    args.data.mkdir(parents=True)
    url = f"sqlite:///{args.data / 'forgetrace.db'}"
    upgrade(url)
    store = open_store(url)
    app = create_app(store, default_site())
    stop = threading.Event()
    feeder = DemoFeeder(store, speed=args.speed)
    feed = threading.Thread(target=feeder.run, args=(stop,), name="demo-feed", daemon=True)
    feed.start()
    print(f"forgetrace demo: http://127.0.0.1:{args.port}/api/state (Ctrl-C to stop)", flush=True)
    try:
        uvicorn.run(app, host="127.0.0.1", port=args.port, log_level="warning")
    finally:
        stop.set()
        feed.join(timeout=5)
        store.close()
    return 0
