"""A job chunk writes its pairs in batches: each pair ends as a one-pair retransfer would leave it."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from tests.jobs.test_autolabel import wait_for


def _written(detail: dict[str, Any]) -> dict[str, Any]:
    """What the transfer wrote for a pair, without row ids (a rewrite makes new ones)."""
    auto = [b for b in detail["boxes"] if b["source"] == "auto"]
    coords = {
        b["id"]: (b["label"], b["x0"], b["y0"], b["x1"], b["y1"], round(b["score"] or 0, 6)) for b in auto
    }
    return {
        "auto": sorted(coords.values()),
        "bands": sorted(
            (a["class"], a["col0"], a["col1"], coords.get(a["sonar_box_id"], ()))
            for a in detail["azimuth_bands"]
        ),
        "misses": sorted((m["label"], m["reason"]) for m in detail["misses"]),
        "stats": (detail["n_auto"], detail["n_manual"], detail["min_iou"], detail["classes"]),
    }


def test_chunk_results_match_single_pair_retransfer(client: TestClient, survey: dict) -> None:
    sid = survey["id"]
    body = {"kind": "autolabel", "survey_id": sid, "params": {"preset": "default", "chunk_pairs": 4}}
    job = wait_for(client, client.post("/api/jobs", json=body).json()["id"])
    assert job["status"] == "done", job["error"]
    pairs = client.get(f"/api/surveys/{sid}/pairs").json()["data"]
    assert sum(p["n_auto"] for p in pairs) == job["result"]["auto_boxes"] > 0
    for pair in pairs:
        from_job = _written(client.get(f"/api/pairs/{pair['id']}").json())
        answer = client.post(f"/api/pairs/{pair['id']}/retransfer", json={"preset": "default"})
        assert answer.status_code == 200, answer.text
        assert _written(client.get(f"/api/pairs/{pair['id']}").json()) == from_job
