"""`knots worker` without a queue, or with one that does not answer, says what to set and exits 2."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _worker(**env: str) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if not k.startswith("KNOTS_")}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "worker", "--burst"],
        env=base | env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_worker_needs_a_queue_url() -> None:
    result = _worker()
    assert result.returncode == 2
    assert "set KNOTS_QUEUE_URL=redis://" in result.stderr and "docs/deploy.md" in result.stderr


def test_worker_names_the_queue_that_does_not_answer() -> None:
    result = _worker(KNOTS_QUEUE_URL="redis://127.0.0.1:1/0")
    assert result.returncode == 2
    assert "the job queue at redis://127.0.0.1:1/0 does not answer" in result.stderr
    assert "Traceback" not in result.stderr
