"""8 concurrent reviewers saving box edits for a minute against a real server on loopback.

Run: `.venv/bin/python benchmarks/bench_load.py [--reviewers 8] [--seconds 60] [--json]`. It starts
`knots serve` (login on, each reviewer with an API token) on a temporary data directory with a small
survey; each reviewer draws boxes on its own pairs, nudges each four times and deletes every other one,
each save acknowledged before the next. It prints errors, saves/s and p50/p99/max save latency in ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))] if ordered else float("nan")


def reviewer(
    base: str,
    token: str,
    pair_ids: list[int],
    stop: threading.Event,
    latencies_ms: list[float],
    errors: list[str],
) -> None:
    import httpx

    client = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30)
    step = 0
    while not stop.is_set():
        pair_id = pair_ids[step % len(pair_ids)]
        start = time.perf_counter()
        made = client.post(
            f"/api/pairs/{pair_id}/boxes",
            json={"modality": "sonar", "cls": "pot", "x0": 4, "y0": 10, "x1": 12, "y1": 40},
        )
        latencies_ms.append((time.perf_counter() - start) * 1000)
        if made.status_code != 201:
            errors.append(f"create {made.status_code}: {made.text[:200]}")
            continue
        box = made.json()
        for nudge in range(4):  # arrow-key nudges: each one a save
            if stop.is_set():
                break
            start = time.perf_counter()
            moved = client.patch(
                f"/api/boxes/{box['id']}", json={"version": box["version"], "x0": 5 + nudge, "x1": 13 + nudge}
            )
            latencies_ms.append((time.perf_counter() - start) * 1000)
            if moved.status_code != 200:
                errors.append(f"update {moved.status_code}: {moved.text[:200]}")
                break
            box = moved.json()
        if step % 2 and not stop.is_set():
            # Every other box is thrown away again, so pairs keep a reviewer's few boxes, not hundreds.
            start = time.perf_counter()
            gone = client.delete(f"/api/boxes/{box['id']}", params={"version": box["version"]})
            latencies_ms.append((time.perf_counter() - start) * 1000)
            if gone.status_code != 204:
                errors.append(f"delete {gone.status_code}: {gone.text[:200]}")
        step += 1
    client.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reviewers", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    import httpx
    from sqlmodel import Session

    from app.config import Settings
    from app.db import engine_for
    from app.services.ingest import ingest_bundle
    from tests.robustness import live
    from tests.support.accounts import make_user
    from tests.support.bundles import make_bundle

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        settings = Settings(data_dir=work / "data", workers=1)
        settings.ensure_dirs()
        tokens = [make_user(settings.db_url, f"reviewer-{i}", "reviewer") for i in range(args.reviewers)]
        with Session(engine_for(settings.db_url)) as session:
            survey = ingest_bundle(
                session=session,
                settings=settings,
                path=make_bundle(work / "bundle", args.pairs, manual_every=0),
            )
        port, log = live.free_port(), work / "server.log"
        base = f"http://127.0.0.1:{port}"
        server = live.start(settings.data_dir, port, log)
        try:
            live.wait_up(base, server, log)
            pairs = httpx.get(
                f"{base}/api/surveys/{survey.id}/pairs",
                params={"limit": 1000},
                headers={"Authorization": f"Bearer {tokens[0]}"},
            ).json()["data"]
            pair_ids = [p["id"] for p in pairs]
            stop = threading.Event()
            latencies: list[list[float]] = [[] for _ in tokens]
            errors: list[str] = []
            threads = [
                threading.Thread(
                    target=reviewer,
                    args=(base, token, pair_ids[i :: len(tokens)] or pair_ids, stop, latencies[i], errors),
                )
                for i, token in enumerate(tokens)
            ]
            start = time.perf_counter()
            for thread in threads:
                thread.start()
            time.sleep(args.seconds)
            stop.set()
            for thread in threads:
                thread.join(60)
            elapsed_s = time.perf_counter() - start
        finally:
            live.kill(server, 15)
    all_ms = [v for per in latencies for v in per]
    result = {
        "reviewers": args.reviewers,
        "seconds": round(elapsed_s, 1),
        "saves": len(all_ms),
        "errors": len(errors),
        "saves_per_s": round(len(all_ms) / elapsed_s, 1),
        "p50_ms": round(percentile(all_ms, 0.50), 1),
        "p99_ms": round(percentile(all_ms, 0.99), 1),
        "max_ms": round(max(all_ms), 1) if all_ms else None,
        "mean_ms": round(statistics.fmean(all_ms), 1) if all_ms else None,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{result['reviewers']} reviewers, {result['seconds']} s: {result['saves']} saves "
            f"({result['saves_per_s']}/s), {result['errors']} errors; "
            f"save latency p50 {result['p50_ms']} ms, "
            f"p99 {result['p99_ms']} ms, max {result['max_ms']} ms"
        )
        for line in errors[:5]:
            print("  error:", line)


if __name__ == "__main__":
    main()
