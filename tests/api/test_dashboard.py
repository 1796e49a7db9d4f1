"""The IOU dashboard endpoint: Table I of stored automatic boxes against manual ones, and runs compared."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlalchemy import update
from sqlmodel import Session, col

from app.core.boxes import Box
from app.core.metrics import iou_table
from app.models import Pair


def _auto_label(client: TestClient, survey_id: int) -> list[dict]:  # type: ignore[type-arg]
    pairs = client.get(f"/api/surveys/{survey_id}/pairs", params={"limit": 1000}).json()["data"]
    return [client.post(f"/api/pairs/{p['id']}/retransfer", json={"preset": "default"}).json() for p in pairs]


def _boxes(detail: dict, source: str) -> list[Box]:  # type: ignore[type-arg]
    return [
        Box(b["x0"], b["y0"], b["x1"], b["y1"], b["label"], b["score"])
        for b in detail["boxes"]
        if b["modality"] == "sonar" and b["source"] == source
    ]


def test_table_matches_the_metrics_over_reference_pairs(client: TestClient, survey: dict) -> None:
    details = _auto_label(client, survey["id"])
    reference = [d for d in details if _boxes(d, "manual")]
    assert reference and len(reference) < len(details)
    dash = client.get(f"/api/surveys/{survey['id']}/dashboard").json()
    want = iou_table([(_boxes(d, "auto"), _boxes(d, "manual")) for d in reference], survey["classes"])
    assert dash["n_reference_pairs"] == len(reference)
    assert dash["table"] == want
    assert sum(dash["histogram"]["counts"]["all"]) == want["all"]["n"]
    assert len(dash["iou_vs_range"]) == want["all"]["n"]
    assert all(0 <= p["iou"] <= 1 and p["range_m"] >= 0 for p in dash["iou_vs_range"])
    assert dash["progress"]["pairs"] == len(details)


def test_reviewed_pair_without_manual_boxes_counts_false_positives(client: TestClient, survey: dict) -> None:
    details = _auto_label(client, survey["id"])
    bare = next(d for d in details if not _boxes(d, "manual") and _boxes(d, "auto"))
    before = client.get(f"/api/surveys/{survey['id']}/dashboard").json()["table"]["all"]["false_positives"]
    client.put(
        f"/api/pairs/{bare['id']}/review",
        json={"status": "reviewed", "no_object": True, "version": bare["review"]["version"]},
    )
    after = client.get(f"/api/surveys/{survey['id']}/dashboard").json()
    assert after["table"]["all"]["false_positives"] == before + len(_boxes(bare, "auto"))
    assert after["progress"]["reviewed"] == 1


def test_compare_reruns_presets_without_storing(client: TestClient, survey: dict) -> None:
    details = _auto_label(client, survey["id"])
    dash = client.get(f"/api/surveys/{survey['id']}/dashboard", params={"compare": "paper,default"}).json()
    assert set(dash["runs"]) == {"paper", "default"}
    # The stored boxes came from `default`, so re-running `default` gives the same table.
    assert dash["runs"]["default"]["table"] == dash["table"]
    assert dash["runs"]["paper"]["table"]["all"]["n"] == dash["table"]["all"]["n"]
    stored = [b["id"] for d in details for b in d["boxes"] if b["source"] == "auto"]
    again = [
        b["id"] for d in _pair_details(client, survey["id"]) for b in d["boxes"] if b["source"] == "auto"
    ]
    assert again == stored
    every = client.get("/api/dashboard", params={"compare": "paper"}).json()
    assert every["all"]["table"] == dash["table"]
    assert every["all"]["runs"]["paper"]["table"] == dash["runs"]["paper"]["table"]


def _pair_details(client: TestClient, survey_id: int) -> list[dict]:  # type: ignore[type-arg]
    pairs = client.get(f"/api/surveys/{survey_id}/pairs", params={"limit": 1000}).json()["data"]
    return [client.get(f"/api/pairs/{p['id']}").json() for p in pairs]


def test_bad_requests_say_what_to_fix(client: TestClient, survey: dict) -> None:
    bad = client.get(f"/api/surveys/{survey['id']}/dashboard", params={"compare": "fastest"})
    assert bad.status_code == 422 and "compare" in str(bad.json()["detail"])
    assert client.get("/api/surveys/9999/dashboard").status_code == 404


def test_confidence_curve_meets_the_bad_box_first_when_it_is_least_confident(
    client: TestClient, survey: dict, session: Session
) -> None:
    details = _auto_label(client, survey["id"])
    reference = [d for d in details if _boxes(d, "manual")]
    assert len(reference) == 3 and all(_boxes(d, "auto") for d in reference)
    good, bad = reference[:2], reference[2]
    for d in good:  # the reviewer accepts the automatic box: IOU 1 with it
        auto = next(b for b in d["boxes"] if b["source"] == "auto")
        assert client.post(f"/api/boxes/{auto['id']}/accept").status_code == 201
    manual = next(b for b in bad["boxes"] if b["source"] == "manual")  # moved off the automatic box
    moved = client.patch(f"/api/boxes/{manual['id']}", json={"version": manual["version"], "x0": 0, "x1": 5})
    assert moved.status_code == 200, moved.text

    def curve_with(confidences: dict[int, float]) -> dict:  # type: ignore[type-arg]
        for pid, value in confidences.items():
            session.execute(update(Pair).where(col(Pair.id) == pid).values(confidence=value))
        session.commit()
        return client.get(f"/api/surveys/{survey['id']}/dashboard").json()["confidence_curve"]

    last = curve_with({good[0]["id"]: 0.2, good[1]["id"]: 0.5, bad["id"]: 0.9})
    assert (last["n_pairs"], last["n_auto_boxes"], last["n_bad_boxes"]) == (3, 3, 1)
    assert [share for _, share in last["points"]] == [0.0, 0.0, 0.0, 1.0]
    first = curve_with({bad["id"]: 0.1})
    assert first["points"] == [[0.0, 0.0], [0.3333, 1.0], [0.6667, 1.0], [1.0, 1.0]]
    assert [a["random_share"] for a in first["at"] if a["pairs_share"] == 0.5] == [0.6667]  # 2 of 3 pairs
    assert client.get("/api/dashboard").json()["all"]["confidence_curve"]["points"] == first["points"]


def test_progress_and_reference_pairs_follow_reviews_and_manual_boxes(
    client: TestClient, survey: dict
) -> None:
    details = _auto_label(client, survey["id"])
    before = client.get(f"/api/surveys/{survey['id']}/dashboard").json()
    assert before["progress"] == {
        "pairs": len(details),
        "reviewed": 0,
        "skipped": 0,
        "unreviewed": len(details),
    }
    bare = [d for d in details if not _boxes(d, "manual")]
    skipped, drawn = bare[0], bare[1]
    put = client.put(
        f"/api/pairs/{skipped['id']}/review",
        json={"status": "skipped", "no_object": False, "version": skipped["review"]["version"]},
    )
    assert put.status_code == 200, put.text
    # A manual sonar box makes its pair a reference pair, reviewed or not.
    box = {"modality": "sonar", "cls": survey["classes"][0], "x0": 10, "y0": 10, "x1": 30, "y1": 40}
    assert client.post(f"/api/pairs/{drawn['id']}/boxes", json=box).status_code == 201
    after = client.get(f"/api/surveys/{survey['id']}/dashboard").json()
    assert after["progress"] == {
        "pairs": len(details),
        "reviewed": 0,
        "skipped": 1,
        "unreviewed": len(details) - 1,
    }
    assert after["n_reference_pairs"] == before["n_reference_pairs"] + 1
    assert after["table"]["all"]["n"] == before["table"]["all"]["n"] + 1


def test_the_dashboard_of_no_survey_is_empty_not_an_error(client: TestClient) -> None:
    answer = client.get("/api/dashboard")
    assert answer.status_code == 200, answer.text
    together = answer.json()["all"]
    assert together["n_reference_pairs"] == 0 and together["iou_vs_range"] == []
    assert together["confidence_curve"]["points"] == [] and answer.json()["surveys"] == []
