"""``forgetrace demo [--port 8000] [--speed N] [--script]``: the main job on the embedded defaults.

A fresh SQLite store under ``var/demo/`` and the API on 127.0.0.1, fed by the twin's ``demo``
day (generated once into ``var/cache/``, ``backend.demo.twin``): its three camera videos read at
real pace (``--speed`` to hurry it) through the real perception pipeline, with the shipped models
of ``models/``, the workpieces registered as an MES feed would. ``--script`` plays the scripted
WP11 shift instead (no videos, no models), as the demo did before perception existed.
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
    parser.add_argument(
        "--cache", type=Path, default=Path("var/cache"), help="where the twin's demo day is kept"
    )
    parser.add_argument("--model", type=Path, default=Path("models/pose.onnx"), metavar="FILE")
    parser.add_argument(
        "--activity-model", type=Path, default=Path("models/activity.onnx"), metavar="FILE"
    )
    parser.add_argument(
        "--carry-model",
        type=Path,
        metavar="FILE",
        help="run the carry witness with this ONNX model (models/carry.onnx); off unless given",
    )
    parser.add_argument(
        "--script", action="store_true", help="play the scripted shift, without perception"
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from backend.api.app import create_app
    from backend.api.serving import serve
    from backend.cli.common import fail
    from backend.demo.accounts import demo_accounts
    from backend.demo.feeder import DemoFeeder
    from backend.sites import default_site, load_site
    from backend.store import open_store
    from backend.store.migrate import upgrade
    from backend.store.users import open_user_registry

    if args.speed <= 0:
        return fail(f"--speed {args.speed}: must be positive")
    site = default_site()
    if not args.script:
        from backend.demo.twin import demo_run
        from workers.activity import ActivityModelError, OnnxActivityClassifier
        from workers.carrying import CarryModelError, OnnxCarryClassifier
        from workers.perception import pipeline_estimator
        from workers.pose import PoseModelError

        try:
            estimator = pipeline_estimator(args.model)
            classifier = OnnxActivityClassifier(args.activity_model)
            carry = None if args.carry_model is None else OnnxCarryClassifier(args.carry_model)
        except (PoseModelError, ActivityModelError, CarryModelError) as exc:
            return fail(f"{exc} (or run `forgetrace demo --script` without perception)")
        run_dir = demo_run(args.cache)
        site = load_site(run_dir / "site.yaml")

    shutil.rmtree(args.data, ignore_errors=True)
    args.data.mkdir(parents=True)
    url = f"sqlite:///{args.data / 'forgetrace.db'}"
    upgrade(url)
    store = open_store(url)
    users = open_user_registry(url)
    passwords = demo_accounts(users)
    app = create_app(store, site, users=users)
    stop = threading.Event()
    if args.script:
        target = DemoFeeder(store, speed=args.speed).run
    else:
        from backend.demo.twin import TwinFeeder

        target = TwinFeeder(
            run_dir,
            store,
            site,
            estimator,
            classifier,
            speed=args.speed,
            cameras=app.state.cameras,
            projector=app.state.projector,
            carry=carry,
        ).run
    feed = threading.Thread(target=target, args=(stop,), name="demo-feed", daemon=True)
    feed.start()
    print(f"forgetrace demo: http://127.0.0.1:{args.port}/ (Ctrl-C to stop)", flush=True)
    print("sign in (POST /api/session) as one of, user / password:", flush=True)
    for name, password in passwords.items():
        print(f"  {name:<9} {password}", flush=True)
    try:
        serve(app, host="127.0.0.1", port=args.port, log_level="warning")
    finally:
        stop.set()
        feed.join(timeout=5)
        store.close()
        users.close()
    return 0
