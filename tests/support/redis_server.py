"""A real redis-server for the tests: its own process, on a free loopback port, in a tmp dir.

The distributed mode's broker and result store (NOTES.md, "Celery and Redis"): no persistence
(``--save '' --appendonly no``), ``noeviction`` so a full server refuses writes instead of
silently dropping queued tasks. A test that needs it fails, never skips, when ``redis-server`` is
missing: ``scripts/ensure-system-packages.sh`` installs it.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import redis

MISSING = (
    "redis-server is not installed: run scripts/ensure-system-packages.sh (as root), "
    "which installs Debian's redis-server"
)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


@contextmanager
def redis_server(directory: Path, deadline_s: float = 10.0) -> Iterator[str]:
    """A running redis-server; yields its URL (database 0)."""
    binary = shutil.which("redis-server")
    if binary is None:
        pytest.fail(MISSING, pytrace=False)
    port = free_port()
    directory.mkdir(parents=True, exist_ok=True)
    command = [binary, "--port", str(port), "--bind", "127.0.0.1", "--dir", str(directory)]
    command += ["--save", "", "--appendonly", "no", "--maxmemory-policy", "noeviction"]
    command += ["--logfile", str(directory / "redis.log")]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"
    try:
        client = redis.Redis.from_url(url)
        end = time.monotonic() + deadline_s
        while True:
            try:
                client.ping()
                break
            except redis.ConnectionError:
                if process.poll() is not None or time.monotonic() > end:
                    log = (directory / "redis.log").read_text(errors="replace")[-2000:]
                    raise AssertionError(f"redis-server did not start on {port}: {log}") from None
                time.sleep(0.02)
        client.close()
        yield url
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
