"""A real KnOTS Studio server on a free loopback port with a simulated, auto-labelled survey."""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


USER = "reviewer-one"
PASSWORD = "correct horse battery"
# Folders of the simulated bundle left out of the upload (none: the survey page shows the calibration).
SKIP: tuple[str, ...] = ()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zip_folder(folder: Path, skip: tuple[str, ...] = ()) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and not path.relative_to(folder).as_posix().startswith(skip):
                zf.write(path, path.relative_to(folder).as_posix())
    return buf.getvalue()


@dataclass
class Server:
    url: str
    process: subprocess.Popen[bytes]
    survey_id: int
    client: httpx.Client
    db_url: str = ""

    def stop(self) -> None:
        self.client.close()
        self.process.terminate()
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()


def launch(
    workdir: Path, data_dir: Path, *, factory: str = "app.web.main:app_factory", timeout_s: float = 60
) -> tuple[subprocess.Popen[bytes], httpx.Client, str]:
    """The real server (uvicorn, one job worker) on a free loopback port over ``data_dir``, with an
    admin account; returns the process, an API client signed in with its token, and the URL."""
    from tests.support.accounts import make_user

    data_dir.mkdir(parents=True, exist_ok=True)
    # Login is on, as in production: the API client sends a token, the browser signs in (and so
    # every write from the pages must carry the CSRF header).
    token = make_user(f"sqlite:///{(data_dir / 'knots.db').resolve()}", USER, "admin", PASSWORD)
    port = free_port()
    env = {**os.environ, "KNOTS_DATA_DIR": str(data_dir), "KNOTS_WORKERS": "1"}
    log = open(workdir / "server.log", "wb")  # noqa: SIM115 (lives as long as the process)
    command = [sys.executable, "-m", "uvicorn", "--factory", factory, "--host", "127.0.0.1"]
    process = subprocess.Popen(
        [*command, "--port", str(port), "--log-level", "warning"],
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    client = httpx.Client(base_url=url, timeout=timeout_s, headers={"Authorization": f"Bearer {token}"})
    deadline = time.monotonic() + 60
    while True:
        try:
            if client.get("/api/surveys").status_code == 200:
                return process, client, url
        except httpx.TransportError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            raise RuntimeError(f"server did not start: {(workdir / 'server.log').read_text()[-2000:]}")
        time.sleep(0.2)


def start_server(
    workdir: Path,
    *,
    pairs: int = 6,
    seed: int = 3,
    n_beams: int = 256,
    n_ranges: int = 600,
    factory: str = "app.web.main:app_factory",
) -> Server:
    """Simulate a survey, start the server on it (``factory``), upload the bundle and auto-label it."""
    from app.core.sim.config import SimConfig
    from app.core.sim.survey import simulate_survey

    bundle = simulate_survey(
        workdir / "bundle",
        SimConfig(
            pairs=pairs,
            seed=seed,
            n_beams=n_beams,
            n_ranges=n_ranges,
            optical_width=480,
            optical_height=360,
            name="ui test survey",
        ),
    )
    data_dir = workdir / "data"
    process, client, url = launch(workdir, data_dir, factory=factory, timeout_s=60)
    server = Server(url, process, 0, client, f"sqlite:///{(data_dir / 'knots.db').resolve()}")
    try:
        resp = client.post(
            "/api/surveys", content=zip_folder(bundle, SKIP), headers={"Content-Type": "application/zip"}
        )
        resp.raise_for_status()
        server.survey_id = resp.json()["id"]
        job = client.post(
            "/api/jobs",
            json={"kind": "autolabel", "survey_id": server.survey_id, "params": {"preset": "default"}},
        ).json()
        deadline = time.monotonic() + 120
        while job["status"] not in ("done", "failed", "cancelled", "interrupted"):
            if time.monotonic() > deadline:
                raise RuntimeError(f"autolabel job did not finish: {job}")
            time.sleep(0.2)
            job = client.get(f"/api/jobs/{job['id']}").json()
        if job["status"] != "done":
            raise RuntimeError(f"autolabel job ended {job['status']}: {job.get('error')}")
    except BaseException:
        server.stop()
        raise
    return server


def sign_in(context: Any, url: str) -> None:
    """Sign a Playwright browser context in (session and CSRF cookies) through the API."""
    resp = context.request.post(f"{url}/api/auth/login", data={"name": USER, "password": PASSWORD})
    if not resp.ok:
        raise RuntimeError(f"sign-in failed: {resp.status} {resp.text()}")
