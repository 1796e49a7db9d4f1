"""`knots serve` and `knots demo` print their URL only once the server answers there; a port in use is
refused."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.robustness import live


def _start(data_dir: Path, port: int, *args: str, command: str = "serve") -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("KNOTS_AUTH", "KNOTS_RUN_JOBS")}
    return subprocess.Popen(
        [sys.executable, "-m", "app.cli", command, "--port", str(port), "--no-auth", *args],
        env=env | {"KNOTS_DATA_DIR": str(data_dir), "KNOTS_WORKERS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        cwd=live.ROOT,
    )


def _lines(process: subprocess.Popen[str]) -> queue.Queue[str]:
    """The process's output lines as they come (a thread reads them)."""
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            lines.put(line)

    threading.Thread(target=read, daemon=True).start()
    return lines


def _stop(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)


def _wait_for_url(process: subprocess.Popen[str], timeout_s: float) -> tuple[str, list[str]]:
    """The URL the process prints, and every line up to it and printed with it."""
    lines = _lines(process)
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while not any("KnOTS Studio at" in line for line in seen):
        assert time.monotonic() < deadline and process.poll() is None, "".join(seen)
        with contextlib.suppress(queue.Empty):
            seen.append(lines.get(timeout=1))
    with contextlib.suppress(queue.Empty):  # the lines printed with the URL (demo's note)
        for _ in range(20):
            seen.append(lines.get(timeout=1))
    line = next(line for line in seen if "KnOTS Studio at" in line)
    return line.split("KnOTS Studio at ", 1)[1].split()[0], seen


@pytest.mark.slow
def test_the_url_is_printed_once_the_server_answers_there(tmp_path: Path) -> None:
    port = live.free_port()
    server = _start(tmp_path / "data", port, "--web-workers", "2")
    try:
        url, _ = _wait_for_url(server, 90)
        assert url == f"http://127.0.0.1:{port}/"
        # The moment it is printed, the URL opens (before, it came 3-8 s before the port answered).
        response = httpx.get(f"{url}api/surveys", timeout=5)
        assert response.status_code == 200, response.text
        assert httpx.get(url, timeout=5).status_code == 200  # the surveys page itself
    finally:
        _stop(server)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["serve", "demo"])
def test_a_port_in_use_is_refused_before_any_url_is_printed(tmp_path: Path, command: str) -> None:
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        result = subprocess.run(
            [sys.executable, "-m", "app.cli", command, "--port", str(port), "--no-auth"],
            env=os.environ | {"KNOTS_DATA_DIR": str(tmp_path / "data"), "KNOTS_WORKERS": "1"},
            capture_output=True,
            text=True,
            timeout=120,
            cwd=live.ROOT,
        )
    assert result.returncode == 2, result.stdout + result.stderr
    assert f"http://127.0.0.1:{port} is in use (another server?); choose another --port" in result.stderr
    assert "KnOTS Studio at" not in result.stdout and "Traceback" not in result.stderr
    if command == "demo":
        assert "simulating" not in result.stdout  # refused before minutes of work, not after


def _wait_for_jobs(url: str, survey_id: int, timeout_s: float) -> list[dict]:
    """The survey's jobs once none of them is queued or running any more."""
    deadline = time.monotonic() + timeout_s
    while True:
        jobs = httpx.get(f"{url}api/jobs", params={"survey_id": survey_id}, timeout=5).json()["data"]
        if all(job["status"] in ("done", "failed", "cancelled") for job in jobs):
            return jobs
        assert time.monotonic() < deadline, jobs
        time.sleep(0.5)


@pytest.mark.slow
def test_demo_serves_before_auto_labelling_and_the_server_finishes_the_job(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    # The first run as `make demo` runs it on two cores (two web processes, the job runner beside
    # them); the second in one process.
    for run, web_workers in (("first", "2"), ("second", "1")):
        port = live.free_port()
        demo = _start(data_dir, port, "--pairs", "4", "--web-workers", web_workers, command="demo")
        try:
            url, seen = _wait_for_url(demo, 300)
            surveys = httpx.get(f"{url}api/surveys", timeout=5).json()["data"]  # answers at once
            assert [s["name"] for s in surveys] == ["demo survey"]
            survey = surveys[0]
            assert survey["counts"]["pairs"] == 4
            output = "".join(seen)
            note = "auto-labelling 'demo survey' in the background"
            if run == "first":
                # Served first: the terminal says the job is running and where to watch it.
                assert note in output and f"watch it at {url}surveys/{survey['id']}" in output, output
                assert httpx.get(f"{url}surveys/{survey['id']}", timeout=5).status_code == 200
                jobs = _wait_for_jobs(url, survey["id"], 240)
                assert [(j["kind"], j["status"], j["done"]) for j in jobs] == [("autolabel", "done", 4)]
                counts = httpx.get(f"{url}api/surveys/{survey['id']}", timeout=5).json()["counts"]
                assert counts["auto_boxes"] == jobs[0]["result"]["auto_boxes"] > 0
            else:
                assert f"reusing the data in {data_dir.resolve()}" in output, output
                assert note not in output and survey["counts"]["auto_boxes"] > 0, output
        finally:
            _stop(demo)
