"""API figures: read latency under concurrent clients while ingest runs, live stream delivery.

    .venv/bin/python bench/api.py [--clients 50] [--streams 200] [--seconds 15] [--runs 3]

Each run starts ``forgetrace serve`` (one uvicorn process, as a plant runs it) on a fresh
SQLite store in a temporary folder, with one viewer (production argon2 parameters) and one
ingest token, seeds 40 workpieces, and then, while a worker posts two crane positions every
half second and a fact every two seconds:

1. ``--clients`` readers share the viewer's session and each, for ``--seconds``, calls
   ``GET /api/state`` and ``GET /api/events?limit=100`` in turn, ``--pause`` seconds apart
   (default 1: a screen polling every second, each reader starting at a random moment within
   the first pause; ``--pause 0`` sends back to back, which measures the server saturated: the
   p99 is then the queue of all readers' requests): per endpoint, p50 and p99 of the wall time
   of a whole request as the client sees it;
2. ``--streams`` clients hold ``GET /api/live`` open while 20 facts are ingested half a second
   apart: the delivery delay is from just before the ingest request is sent to the moment a
   client has read the ``state`` event of that fact's log position, per client and fact.

Figures are medians over ``--runs`` runs, printed beside issue 6's targets (p99 under 100 ms;
live delivery p99 under 1 s). The clients run in this process on the same machine as the
server, so on a 2-core machine they compete with it for the CPU: the figures include that.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import random
import secrets
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from backend.domain.timestamps import format_time  # noqa: E402
from backend.store.migrate import upgrade  # noqa: E402
from backend.store.tokens import open_token_registry  # noqa: E402
from backend.store.users import open_user_registry  # noqa: E402

T0 = datetime(2024, 10, 1, 6, 0, tzinfo=UTC)
TARGET_P99_MS = 100.0
TARGET_LIVE_P99_S = 1.0
LIVE_FACTS = 20


@dataclass
class RunFigures:
    latencies_ms: dict[str, list[float]] = field(default_factory=dict)
    delivery_s: list[float] = field(default_factory=list)
    requests: int = 0
    missed: int = 0
    """(client, fact) pairs a stream never delivered within its wait."""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


@contextlib.contextmanager
def served(folder: Path) -> Iterator[tuple[str, str, str]]:
    """``forgetrace serve`` on a fresh store: (base URL, viewer password, ingest secret)."""
    url = f"sqlite:///{folder / 'events.db'}"
    upgrade(url)
    password = secrets.token_urlsafe(16)
    with open_user_registry(url) as users, open_token_registry(url) as tokens:
        users.add("wall", "viewer", password)
        ingest = tokens.create("bench-worker", ["ingest"]).secret
    port = free_port()
    env = dict(os.environ, FORGETRACE_DATABASE_URL=url)
    server = subprocess.Popen(
        [sys.executable, "-m", "backend.cli.main", "serve", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=(folder / "serve.log").open("w"),
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if server.poll() is not None:
                raise SystemExit(f"forgetrace serve exited:\n{(folder / 'serve.log').read_text()}")
            try:
                if httpx2.get(f"{base}/api/ready", timeout=1).status_code == 200:
                    break
            except httpx2.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit("forgetrace serve did not become ready within 60 s")
            time.sleep(0.2)
        yield base, password, ingest
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()


def registration(k: int) -> dict[str, object]:
    return {
        "type": "WorkpieceRegistered",
        "time": format_time(T0 + timedelta(seconds=k)),
        "workpiece": f"WP{k}",
        "x": 2_000.0 + 500.0 * (k % 40),
        "y": 3_000.0 + 400.0 * (k // 40 % 10),
        "by": "bench",
    }


class Ingest:
    """The worker: two crane positions every 0.5 s, a fact every 2 s, until stopped."""

    def __init__(self, client: httpx2.AsyncClient, secret: str) -> None:
        self.client, self.headers = client, {"Authorization": f"Bearer {secret}"}
        self.k = 1_000
        self.stopped = asyncio.Event()

    async def fact(self, k: int) -> int:
        answer = await self.client.post(
            "/api/ingest/facts", headers=self.headers, json={"facts": [registration(k)]}
        )
        answer.raise_for_status()
        head: int = answer.json()["head"]
        return head

    async def run(self) -> None:
        tick = 0
        while not self.stopped.is_set():
            stamp = format_time(T0 + timedelta(seconds=self.k + tick))
            positions = [
                {"crane": crane, "time": stamp, "x": 10_000.0 + tick, "y": 8_000.0, "z": 1_800.0}
                for crane in ("crane-1", "crane-2")
            ]
            answer = await self.client.post(
                "/api/ingest/telemetry", headers=self.headers, json={"positions": positions}
            )
            answer.raise_for_status()
            if tick % 4 == 0:
                await self.fact(100_000 + tick)
            tick += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.stopped.wait(), 0.5)


async def readers(
    base: str, cookies: dict[str, str], clients: int, seconds: float, pause: float
) -> RunFigures:
    figures = RunFigures(latencies_ms={"GET /api/state": [], "GET /api/events": []})
    limits = httpx2.Limits(max_connections=clients + 10)
    async with httpx2.AsyncClient(base_url=base, cookies=cookies, limits=limits) as http:
        end = time.monotonic() + seconds

        async def reader(phase: float) -> None:
            # Screens are not switched on in the same millisecond: each starts at its own
            # moment within the first pause, or the server sees them all at once, every time.
            await asyncio.sleep(phase)
            while time.monotonic() < end:
                for name, path in (
                    ("GET /api/state", "/api/state"),
                    ("GET /api/events", "/api/events?limit=100"),
                ):
                    began = time.perf_counter()
                    answer = await http.get(path, timeout=30)
                    figures.latencies_ms[name].append((time.perf_counter() - began) * 1e3)
                    answer.raise_for_status()
                    figures.requests += 1
                    if pause:
                        await asyncio.sleep(pause)

        phases = random.Random(clients).uniform
        await asyncio.gather(*(reader(phases(0.0, pause)) for _ in range(clients)))
    return figures


async def streams(
    base: str, cookies: dict[str, str], count: int, ingest: Ingest, figures: RunFigures
) -> None:
    limits = httpx2.Limits(max_connections=count + 10)
    timeout = httpx2.Timeout(30.0, read=None)
    sent: dict[int, float] = {}
    received: list[dict[int, float]] = [{} for _ in range(count)]
    connected = 0
    all_connected = asyncio.Event()
    done = asyncio.Event()

    async with httpx2.AsyncClient(
        base_url=base, cookies=cookies, limits=limits, timeout=timeout
    ) as http:

        async def listen(k: int) -> None:
            nonlocal connected
            async with http.stream("GET", "/api/live") as answer:
                answer.raise_for_status()
                connected += 1
                if connected == count:
                    all_connected.set()
                event, ident = None, None
                async for line in answer.aiter_lines():
                    if line.startswith("event: "):
                        event = line[7:]
                    elif line.startswith("id: "):
                        ident = int(line[4:])
                    elif line == "" and event == "state" and ident is not None:
                        received[k].setdefault(ident, time.perf_counter())
                        event = ident = None
                    if done.is_set():
                        return

        listeners = [asyncio.create_task(listen(k)) for k in range(count)]
        await asyncio.wait_for(all_connected.wait(), 120)
        for j in range(LIVE_FACTS):
            began = time.perf_counter()
            position = await ingest.fact(200_000 + j)
            sent[position] = began
            await asyncio.sleep(0.5)
        await asyncio.sleep(2.0)  # the last facts' delivery
        done.set()
        for task in listeners:
            task.cancel()
        await asyncio.gather(*listeners, return_exceptions=True)
    for got in received:
        for position, began in sent.items():
            if position in got:
                figures.delivery_s.append(got[position] - began)
            else:
                figures.missed += 1


async def one_run(base: str, password: str, secret: str, args: argparse.Namespace) -> RunFigures:
    async with httpx2.AsyncClient(base_url=base, timeout=30) as http:
        signed = await http.post("/api/session", json={"username": "wall", "password": password})
        signed.raise_for_status()
        cookies = dict(http.cookies)
        ingest = Ingest(http, secret)
        for k in range(40):
            await ingest.fact(k)
        worker = asyncio.create_task(ingest.run())
        try:
            figures = await readers(base, cookies, args.clients, args.seconds, args.pause)
            await streams(base, cookies, args.streams, ingest, figures)
        finally:
            ingest.stopped.set()
            await worker
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--streams", type=int, default=200)
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument(
        "--pause",
        type=float,
        default=1.0,
        help="seconds each reader waits between requests (default 1; 0: back to back, saturation)",
    )
    args = parser.parse_args()
    runs: list[RunFigures] = []
    for run in range(args.runs):
        with (
            tempfile.TemporaryDirectory(prefix="forgetrace-bench-api-") as folder,
            served(Path(folder)) as (base, password, secret),
        ):
            figures = asyncio.run(one_run(base, password, secret, args))
        runs.append(figures)
        rates = ", ".join(
            f"{name} p50 {percentile(v, 50):.1f} p99 {percentile(v, 99):.1f} ms"
            for name, v in figures.latencies_ms.items()
        )
        print(
            f"run {run + 1}: {figures.requests} reads ({figures.requests / args.seconds:.0f}/s): "
            f"{rates}; live p50 {percentile(figures.delivery_s, 50) * 1e3:.0f} ms, "
            f"p99 {percentile(figures.delivery_s, 99) * 1e3:.0f} ms, missed {figures.missed}",
            flush=True,
        )
    print(
        f"\nmedians of {args.runs} runs; {args.clients} readers pausing {args.pause:g} s, "
        f"{args.streams} live streams:"
    )
    for name in runs[0].latencies_ms:
        p50 = statistics.median(percentile(r.latencies_ms[name], 50) for r in runs)
        p99 = statistics.median(percentile(r.latencies_ms[name], 99) for r in runs)
        share = p99 / TARGET_P99_MS
        print(
            f"  {name:<16} p50 {p50:7.1f} ms  p99 {p99:7.1f} ms  "
            f"(target p99 < {TARGET_P99_MS:.0f} ms: {share:.2f} of it)"
        )
    live50 = statistics.median(percentile(r.delivery_s, 50) for r in runs)
    live99 = statistics.median(percentile(r.delivery_s, 99) for r in runs)
    missed = sum(r.missed for r in runs)
    print(
        f"  live delivery    p50 {live50 * 1e3:7.0f} ms  p99 {live99 * 1e3:7.0f} ms  "
        f"(target p99 < {TARGET_LIVE_P99_S:.0f} s: {live99 / TARGET_LIVE_P99_S:.2f} of it); "
        f"missed {missed}"
    )


if __name__ == "__main__":
    main()
