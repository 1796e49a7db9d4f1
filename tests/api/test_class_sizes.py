"""The survey's class sizes (survey.json "class_sizes_m") reach the server's transfer."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import Box, ParamSet, Survey
from tests.api.conftest import upload
from tests.support.bundles import make_bundle, zip_folder


def test_a_surveys_class_sizes_are_stored_and_used_by_the_retransfer(
    client: TestClient, session: Session, tmp_path: Path
) -> None:
    root = make_bundle(tmp_path / "bundle")
    survey_json = json.loads((root / "survey.json").read_text())
    (root / "survey.json").write_text(json.dumps({**survey_json, "class_sizes_m": {"pot": 0.4}}))
    created = upload(client, zip_folder(root, tmp_path / "bundle.zip"))
    assert created.status_code == 201, created.text
    survey = session.get(Survey, created.json()["id"])
    assert survey is not None and survey.class_sizes_m == {"pot": 0.4}
    pair = client.get(f"/api/surveys/{survey.id}/pairs").json()["data"][0]
    # A reviewer's override of another class keeps the survey's size for "pot" beside it.
    done = client.post(
        f"/api/pairs/{pair['id']}/retransfer",
        json={"preset": "default", "params": {"class_sizes_m": {"pan": 0.3}}},
    )
    assert done.status_code == 200, done.text
    session.rollback()  # read what the request wrote
    auto = session.exec(select(Box).where(Box.pair_id == pair["id"], Box.source == "auto")).all()
    assert auto and auto[0].param_set_id is not None
    used = session.get(ParamSet, auto[0].param_set_id)
    assert used is not None and used.params["class_sizes_m"] == {"pot": 0.4, "pan": 0.3}
