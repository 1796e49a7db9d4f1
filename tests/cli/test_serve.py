"""`knots serve --web-workers 2`: several web processes answer, the one job dispatcher runs in the
parent process, and SIGTERM stops every process it started."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from sqlmodel import Session

from app.config import Settings
from app.db import engine_for
from app.migrate import upgrade_head
from app.services.ingest import ingest_bundle
from tests.robustness import live
from tests.support.bundles import make_bundle


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state) of every process, from /proc."""
    table = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue  # gone meanwhile
        # "pid (name) state ppid ...": the name may hold spaces, so split after its last ')'.
        state, ppid = stat[stat.rindex(")") + 2 :].split()[:2]
        table[int(entry.name)] = (int(ppid), state)
    return table


def _descendants(pid: int) -> dict[int, int]:
    """Every live process below `pid`: pid -> its parent's pid."""
    table = _processes()
    found: dict[int, int] = {}
    frontier = [pid]
    while frontier:
        parent = frontier.pop()
        for child, (ppid, state) in table.items():
            if ppid == parent and state != "Z" and child not in found:
                found[child] = ppid
                frontier.append(child)
    return found


def _alive(pid: int) -> bool:
    entry = _processes().get(pid)
    return entry is not None and entry[1] != "Z"


def _still_alive(pids: set[int], timeout_s: float) -> list[int]:
    """The processes of `pids` still running after waiting up to `timeout_s` for them to end."""
    deadline = time.monotonic() + timeout_s
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [pid for pid in pids if _alive(pid)]


def _kill_all(server: subprocess.Popen[bytes], pids: set[int]) -> None:
    """Clean-up after a failed test: the server's group, then any process of it left elsewhere."""
    if server.poll() is None:
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _wait_job(base: str, job_id: int, timeout_s: float = 60) -> dict:  # type: ignore[type-arg]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = httpx.get(f"{base}/api/jobs/{job_id}", timeout=5).json()
        if job["status"] in ("done", "failed", "cancelled"):
            return job  # type: ignore[no-any-return]
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def _serve_two_web_processes(
    data_dir: Path, tmp_path: Path
) -> tuple[subprocess.Popen[bytes], int, str, Path]:
    """`knots serve` with two web processes on a free port: (process, port, base URL, log file)."""
    port, log = live.free_port(), tmp_path / "server.log"
    server = live.start(data_dir, port, log, "--no-auth", "--web-workers", "2")
    return server, port, f"http://127.0.0.1:{port}", log


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")
def test_serve_with_two_web_workers_runs_jobs_in_the_parent_and_stops_cleanly(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    settings = Settings(data_dir=data_dir, workers=1)
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    with Session(engine_for(settings.db_url, immediate=True)) as session:
        survey_id = ingest_bundle(
            session=session, settings=settings, path=make_bundle(tmp_path / "bundle", 12, unpaired=0)
        ).id
    server, port, base, log = _serve_two_web_processes(data_dir, tmp_path)
    seen: set[int] = set()
    try:
        live.wait_up(base, server, log, timeout_s=60)
        web = _descendants(server.pid)
        seen |= set(web)
        assert len(web) >= 2, web  # the two web processes (and multiprocessing's resource tracker)
        for _ in range(20):  # many connections: both web processes take some
            assert httpx.get(f"{base}/api/surveys", timeout=5).status_code == 200

        body = {"kind": "autolabel", "survey_id": survey_id, "params": {"chunk_pairs": 4}}
        submitted = httpx.post(f"{base}/api/jobs", json=body, timeout=10, headers=live.LOCAL_WRITE)
        assert submitted.status_code == 202, submitted.text
        job = _wait_job(base, submitted.json()["id"])
        assert job["status"] == "done" and job["done"] == job["total"] == 12, (job, log.read_text()[-3000:])
        tree = _descendants(server.pid)
        seen |= set(tree)
        # The job workers are the parent's children: the dispatcher runs there, not in a web process.
        assert set(tree) - set(web), tree
        assert set(tree.values()) == {server.pid}, tree

        # A web process without a dispatcher still queues and cancels jobs.
        again = httpx.post(f"{base}/api/jobs", json=body, timeout=10, headers=live.LOCAL_WRITE).json()
        cancelled = httpx.post(f"{base}/api/jobs/{again['id']}/cancel", timeout=10, headers=live.LOCAL_WRITE)
        assert cancelled.status_code == 200, cancelled.text
        assert _wait_job(base, again["id"])["status"] == "cancelled"

        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0, log.read_text()[-3000:]
        assert not _still_alive(seen, timeout_s=10), "processes left behind after SIGTERM"
        assert "Traceback" not in log.read_text(), log.read_text()[-3000:]
    finally:
        _kill_all(server, seen)


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_web_processes_end_when_the_serve_process_is_killed(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    Settings(data_dir=data_dir).ensure_dirs()
    server, port, base, log = _serve_two_web_processes(data_dir, tmp_path)
    seen: set[int] = set()
    try:
        live.wait_up(base, server, log, timeout_s=60)
        seen = set(_descendants(server.pid))
        assert len(seen) >= 2, seen
        # An out-of-memory kill of the supervisor alone, not of its process group.
        os.kill(server.pid, signal.SIGKILL)
        server.wait()
        assert not _still_alive(seen, timeout_s=20), "web processes outlived their supervisor"
        with socket.socket() as sock:  # the port is free again for a restart
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(("127.0.0.1", port))
    finally:
        _kill_all(server, seen)


def test_web_workers_below_one_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from app.cli import cli
    from app.config import get_settings

    monkeypatch.setenv("KNOTS_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("KNOTS_AUTH", "1")  # restored afterwards: --no-auth switches it off in os.environ
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["serve", "--no-auth", "--web-workers", "0"])
    finally:
        get_settings.cache_clear()
    assert result.exit_code == 2, result.output
    assert "--web-workers must be 1 or more, not 0" in result.output and "Traceback" not in result.output
