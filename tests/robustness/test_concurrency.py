"""Optimistic concurrency: two reviewers race on one box; one wins, the other gets 409 with both versions."""

from __future__ import annotations

import threading

from fastapi.testclient import TestClient

from app.config import Settings
from tests.support.accounts import bearer, make_user


def _pair_id(client: TestClient, survey: dict) -> int:  # type: ignore[type-arg]
    return int(client.get(f"/api/surveys/{survey['id']}/pairs").json()["data"][0]["id"])


def _race(clients: list[TestClient], send) -> list:  # type: ignore[no-untyped-def,type-arg]
    """Run `send(client, i)` on every client at the same moment; returns the responses in order."""
    barrier = threading.Barrier(len(clients))
    out: list = [None] * len(clients)  # type: ignore[type-arg]

    def run(i: int) -> None:
        barrier.wait()
        out[i] = send(clients[i], i)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(clients))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def test_two_clients_racing_on_one_box(client: TestClient, survey: dict, settings: Settings) -> None:  # type: ignore[type-arg]
    pair_id = _pair_id(client, survey)
    other = TestClient(client.app, headers=bearer(make_user(settings.db_url, "second reviewer", "reviewer")))
    for attempt in range(5):
        box = client.post(
            f"/api/pairs/{pair_id}/boxes",
            json={"modality": "sonar", "cls": "pot", "x0": 10, "y0": 20, "x1": 20, "y1": 40},
        ).json()
        responses = _race(
            [client, other],
            lambda c, i, box_id=box["id"]: c.patch(f"/api/boxes/{box_id}", json={"version": 1, "x0": 30 + i,
                                                                                 "x1": 50 + i}),
        )
        codes = sorted(r.status_code for r in responses)
        assert codes == [200, 409], (attempt, [r.text for r in responses])
        winner = next(r for r in responses if r.status_code == 200).json()
        loser = next(r for r in responses if r.status_code == 409).json()
        assert loser["current"]["x0"] == winner["x0"] and loser["current"]["version"] == 2
        assert loser["yours"]["x0"] != winner["x0"] and loser["yours"]["version"] == 1
        stored = client.get(f"/api/boxes/{box['id']}").json()
        assert stored["x0"] == winner["x0"] and stored["version"] == 2
    other.close()


def test_racing_review_updates_one_wins(client: TestClient, survey: dict, settings: Settings) -> None:  # type: ignore[type-arg]
    pair_id = _pair_id(client, survey)
    other = TestClient(client.app, headers=bearer(make_user(settings.db_url, "third reviewer", "reviewer")))
    version = client.get(f"/api/pairs/{pair_id}").json()["review"]["version"]
    statuses = ["reviewed", "skipped"]
    responses = _race(
        [client, other],
        lambda c, i: c.put(f"/api/pairs/{pair_id}/review", json={"status": statuses[i], "version": version}),
    )
    assert sorted(r.status_code for r in responses) == [200, 409]
    won = statuses[[r.status_code for r in responses].index(200)]
    assert client.get(f"/api/pairs/{pair_id}").json()["review"]["status"] == won
    other.close()


def test_stale_delete_keeps_the_box(client: TestClient, survey: dict) -> None:  # type: ignore[type-arg]
    pair_id = _pair_id(client, survey)
    box = client.post(
        f"/api/pairs/{pair_id}/boxes",
        json={"modality": "sonar", "cls": "pan", "x0": 5, "y0": 5, "x1": 15, "y1": 30},
    ).json()
    assert client.patch(f"/api/boxes/{box['id']}", json={"version": 1, "cls": "pot"}).status_code == 200
    stale = client.delete(f"/api/boxes/{box['id']}", params={"version": 1})
    assert stale.status_code == 409 and stale.json()["current"]["cls"] == "pot"
    assert client.get(f"/api/boxes/{box['id']}").status_code == 200
