"""A real `knots serve` on a free loopback port (login on by default), for the tests that need a real process
and the load script."""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
# The per-run token a server started with --no-auth here expects on changes (X-CSRF-Token).
LOCAL_TOKEN = secrets.token_urlsafe(32)
LOCAL_WRITE = {"X-CSRF-Token": LOCAL_TOKEN}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start(data_dir: Path, port: int, log: Path, *args: str, **env: str) -> subprocess.Popen[bytes]:
    """Start `knots serve --port PORT ARGS...` in a session of its own, so a kill takes its job workers
    down too, like a crash. Login and the job dispatcher are on unless `args` or `env` say otherwise."""
    dropped = ("KNOTS_AUTH", "KNOTS_RUN_JOBS", "KNOTS_LOCAL_TOKEN")
    inherited = {k: v for k, v in os.environ.items() if k not in dropped}
    full_env = inherited | {
        "KNOTS_DATA_DIR": str(data_dir),
        "KNOTS_WORKERS": "1",
        "KNOTS_LOCAL_TOKEN": LOCAL_TOKEN,  # used by --no-auth only
    } | env
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), *args],
        env=full_env,
        stdout=log.open("ab"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=ROOT,
    )


def wait_up(base: str, server: subprocess.Popen[bytes], log: Path, timeout_s: float = 90) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise AssertionError(f"the server exited during start-up: {log.read_text()[-2000:]}")
        try:
            # 401 means it is up and checking logins.
            if httpx.get(f"{base}/api/surveys", timeout=1).status_code in (200, 401):
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"the server did not start: {log.read_text()[-2000:]}")


def kill(server: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
    """Send `sig` to the server's process group; SIGKILL it if it has not ended within 30 s."""
    if server.poll() is None:
        os.killpg(server.pid, sig)
    try:
        server.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)
