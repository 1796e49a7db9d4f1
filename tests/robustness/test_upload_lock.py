"""A large upload holds no database lock while it streams in: another reviewer's save is answered at
once (a functional check that the write lock is not held, not a speed benchmark)."""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import AsyncIterator

import httpx
import pytest
from fastapi.testclient import TestClient

from app.config import Settings, get_settings
from app.web.main import create_app
from tests.support.accounts import bearer, make_user

CHUNK = b"\0" * (64 * 1024)
N_CHUNKS = 120  # 7.5 MiB,
CHUNK_PAUSE_S = 0.02  # over about 2.5 s: a slow link
SAVE_LIMIT_S = 0.100
BOX = {"modality": "sonar", "cls": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40}


async def slow_body() -> AsyncIterator[bytes]:
    for _ in range(N_CHUNKS):
        await asyncio.sleep(CHUNK_PAUSE_S)
        yield CHUNK


@pytest.mark.parametrize("endpoint", ["model", "import"])
def test_a_save_is_answered_while_a_large_upload_streams_in(
    settings: Settings, bundle_zip, endpoint: str  # type: ignore[no-untyped-def]
) -> None:
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    admin = bearer(make_user(settings.db_url, "uploader", "admin"))
    reviewer = bearer(make_user(settings.db_url, "second-reviewer", "reviewer"))
    with TestClient(app) as client:
        zip_type = {"Content-Type": "application/zip", **admin}
        made = client.post("/api/surveys", content=bundle_zip.read_bytes(), headers=zip_type)
        assert made.status_code == 201, made.text
        survey_id = made.json()["id"]
        pair_id = client.get(f"/api/surveys/{survey_id}/pairs", headers=admin).json()["data"][0]["id"]
    url = (
        f"/api/models?survey_id={survey_id}"
        if endpoint == "model"
        else f"/api/surveys/{survey_id}/import?format=coco"
    )

    async def scenario() -> tuple[list[float], int, float]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://testserver", timeout=60) as http:
            warm = await http.post(f"/api/pairs/{pair_id}/boxes", json=BOX, headers=reviewer)
            assert warm.status_code == 201, warm.text  # the first save of a process opens connections
            start_s = time.perf_counter()
            upload = asyncio.create_task(
                http.post(
                    url, content=slow_body(), headers={"Content-Type": "application/octet-stream", **admin}
                )
            )
            await asyncio.sleep(0.3)  # the upload is under way
            latencies, during = [], []
            for _ in range(5):
                t0 = time.perf_counter()
                saved = await http.post(f"/api/pairs/{pair_id}/boxes", json=BOX, headers=reviewer)
                latencies.append(time.perf_counter() - t0)
                during.append(not upload.done())
                assert saved.status_code == 201, saved.text
                await asyncio.sleep(0.2)
            answer = await upload
            return latencies, during, answer.status_code, time.perf_counter() - start_s

    latencies, during, upload_status, upload_s = asyncio.run(scenario())
    shown = ", ".join(f"{s * 1000:.0f} ms" for s in latencies) + f" (the upload took {upload_s:.1f} s)"
    print(f"saves during the {endpoint} upload: {shown}")
    # Each save waits for no upload: well under the upload's own duration, typically a few ms.
    assert statistics.median(latencies) < SAVE_LIMIT_S, shown
    assert max(latencies) < 5 * SAVE_LIMIT_S, shown
    assert all(during), f"the upload ended before the saves: make it longer; {shown}"
    assert upload_status == 422  # junk bytes: refused once they are all in
