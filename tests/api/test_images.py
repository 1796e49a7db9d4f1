"""Images: frames and derived views with ETag revalidation, stages, thumbnails that follow the boxes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.support.bundles import OBJECT_COLS, OBJECT_ROWS


def _decode(content: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return image


@pytest.fixture
def pair_id(client: TestClient, survey: dict) -> int:  # type: ignore[type-arg]
    return int(client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]["id"])


@pytest.mark.parametrize(
    ("url", "shape"),
    [
        ("image/sonar?view=polar", (200, 64)),
        ("image/optical?undistort=0", (120, 160, 3)),
        ("image/optical?undistort=1", (120, 160, 3)),
    ],
)
def test_frames_have_their_stored_size(
    client: TestClient, pair_id: int, url: str, shape: tuple[int, ...]
) -> None:
    response = client.get(f"/api/pairs/{pair_id}/{url}")
    assert response.status_code == 200
    assert _decode(response.content).shape == shape


def test_etag_revalidation_answers_304(client: TestClient, pair_id: int) -> None:
    for url in ("image/sonar?view=fan", "image/stage/closed?view=polar", "thumb"):
        first = client.get(f"/api/pairs/{pair_id}/{url}")
        assert first.status_code == 200 and first.headers["etag"] and first.headers["cache-control"]
        again = client.get(f"/api/pairs/{pair_id}/{url}", headers={"If-None-Match": first.headers["etag"]})
        assert again.status_code == 304 and again.content == b""


def test_fan_view_matches_the_detail_layout(client: TestClient, pair_id: int) -> None:
    fan = client.get(f"/api/pairs/{pair_id}").json()["sonar"]["fan"]
    image = _decode(client.get(f"/api/pairs/{pair_id}/image/sonar?view=fan").content)
    assert image.shape == (fan["height_px"], fan["width_px"])


def test_closed_stage_shows_the_object(client: TestClient, pair_id: int) -> None:
    closed = _decode(client.get(f"/api/pairs/{pair_id}/image/stage/closed").content)
    assert set(np.unique(closed)) <= {0, 255}
    (c0, c1), (r0, r1) = OBJECT_COLS, OBJECT_ROWS
    assert closed[r0:r1, c0:c1].mean() > 200 and closed[150:, :].mean() < 10
    assert client.get(f"/api/pairs/{pair_id}/image/stage/sharpened").status_code == 422


def test_thumbnail_changes_when_boxes_change(client: TestClient, pair_id: int) -> None:
    before = client.get(f"/api/pairs/{pair_id}/thumb")
    assert _decode(before.content).shape[1] == 256
    client.post(
        f"/api/pairs/{pair_id}/boxes",
        json={"modality": "sonar", "cls": "pan", "x0": 2, "y0": 150, "x1": 20, "y1": 190},
    )
    after = client.get(f"/api/pairs/{pair_id}/thumb", headers={"If-None-Match": before.headers["etag"]})
    assert after.status_code == 200 and after.headers["etag"] != before.headers["etag"]
