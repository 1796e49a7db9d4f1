"""The survey page's Train button without the `ml` extra: refused at once with what to install."""

from __future__ import annotations

import sys

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.models import Job


def test_train_job_without_torch_is_refused_with_the_command_to_run(
    client: TestClient, survey: dict, session: Session, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[type-arg]
    for name in ("torch", "ultralytics"):
        monkeypatch.setitem(sys.modules, name, None)
    # What the Train button sends.
    body = {"kind": "train", "survey_id": survey["id"], "params": {"views": ["polar"], "epochs": 3}}
    response = client.post("/api/jobs", json=body)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert "`make ml`" in detail and "pip install -e '.[ml]'" in detail, detail
    assert session.exec(select(func.count()).select_from(Job)).one() == 0  # nothing queued
