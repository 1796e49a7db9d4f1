"""Model files are never unpickled: a `.pt` whose pickle would run code is refused before anything in it
runs, by the upload and by the loader the jobs use; a checkpoint trained here still uploads and detects."""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import pytest
import torch
from fastapi.testclient import TestClient
from yolo_helpers import CLASSES

from app.core.errors import InputError
from tests.api.conftest import bundle_zip, session, settings, survey  # noqa: F401
from tests.jobs.conftest import client  # noqa: F401
from tests.jobs.test_autolabel import wait_for
from tests.support.accounts import bearer, make_user


class WritesAFile:
    """Unpickling this calls `open(marker, "w")`: the file appears if the pickle ever runs."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (open, (str(self.marker), "w"))


class RunsAShell:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, (f"touch {self.marker}",))


def hostile_checkpoints(folder: Path) -> list[tuple[Path, Path]]:
    """(file, marker) pairs: a torch zip archive and a plain pickle, each creating its marker if run."""
    out = []
    archive, shell_marker = folder / "archive.pt", folder / "ran-from-archive"
    torch.save({"model": RunsAShell(shell_marker), "epoch": 1}, archive)
    out.append((archive, shell_marker))
    plain, open_marker = folder / "plain.pt", folder / "ran-from-plain-pickle"
    plain.write_bytes(pickle.dumps({"model": WritesAFile(open_marker)}))
    out.append((plain, open_marker))
    return out


def test_the_loader_refuses_a_pickle_that_would_run_code(tmp_path: Path) -> None:
    from app.ml.yolo import load_detector, read_checkpoint

    for path, marker in hostile_checkpoints(tmp_path):
        with pytest.raises(InputError) as caught:
            load_detector(path, CLASSES)
        assert not marker.exists(), f"{path.name} ran code"
        assert re.search("refused: its pickle names .*(system|open)", str(caught.value)), caught.value
        assert "nothing in it ran" in str(caught.value)
        with pytest.raises(InputError, match="refused"):
            read_checkpoint(path)
        assert not marker.exists(), f"{path.name} ran code"


def test_model_upload_refuses_a_hostile_pt_and_never_runs_it(
    client: TestClient,  # noqa: F811
    survey: dict,  # type: ignore[type-arg]  # noqa: F811
    tmp_path: Path,
) -> None:
    for path, marker in hostile_checkpoints(tmp_path):
        response = client.post(
            "/api/models",
            params={"survey_id": survey["id"]},
            content=path.read_bytes(),
            headers={"Content-Type": "application/octet-stream"},
        )
        assert not marker.exists(), f"uploading {path.name} ran code on the server"
        assert response.status_code == 422, response.text
        assert "refused" in response.text and "nothing in it ran" in response.text, response.text
    assert client.get("/api/models").json()["count"] == 0


@pytest.mark.slow
def test_a_checkpoint_trained_here_uploads_and_detects(
    client: TestClient,  # noqa: F811
    survey: dict,  # type: ignore[type-arg]  # noqa: F811
    settings,  # type: ignore[no-untyped-def]  # noqa: F811
    tiny_model,  # type: ignore[no-untyped-def]
) -> None:
    result, _ = tiny_model
    weights = result.best_weights.read_bytes()
    reviewer = bearer(make_user(settings.db_url, "a-reviewer", "reviewer"))
    refused = client.post(
        "/api/models",
        params={"survey_id": survey["id"]},
        content=weights,
        headers={"Content-Type": "application/octet-stream", **reviewer},
    )
    assert refused.status_code == 403 and "admin" in refused.json()["detail"]  # an admin's right
    uploaded = client.post(
        "/api/models",
        params={"survey_id": survey["id"], "name": "tiny"},
        content=weights,
        headers={"Content-Type": "application/octet-stream"},
    )
    assert uploaded.status_code == 201, uploaded.text
    assert uploaded.json()["names"] == CLASSES
    job = client.post(
        "/api/jobs",
        json={
            "kind": "detect",
            "survey_id": survey["id"],
            "params": {"model_id": uploaded.json()["id"], "conf": 0.0},
        },
    )
    assert job.status_code == 202, job.text
    done = wait_for(client, job.json()["id"], timeout_s=180)
    assert done["status"] == "done" and done["done"] == done["total"] > 0, done
