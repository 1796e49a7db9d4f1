"""Reading speed of the native sonar readers: prints frames/s (one process, one core).

Target (issue 7): >= 300 frames/s for a 512-beam x 1500-range Gemini .glf log. Frames per CPU
second is also printed: on a busy machine it shows what one core does when it is not shared.
Run: .venv/bin/python benchmarks/bench_formats.py [--frames N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.formats import open_sonar_log  # noqa: E402
from tests.core.formats.writers import (  # noqa: E402
    GlfPing,
    OculusPing,
    sine_bearings_deg,
    sonar_like_image,
    write_glf,
    write_oculus_v1,
)


def _time_reads(log: Path, n_frames: int, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best CPU seconds to read every frame (CPU time is fair on a busy machine)."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        count = sum(1 for _ in open_sonar_log(log))
        best = min(best, time.perf_counter() - start)
        best_cpu = min(best_cpu, time.process_time() - start_cpu)
        assert count == n_frames
    return best, best_cpu


def bench_glf(n_frames: int, n_beams: int = 512, n_ranges: int = 1500, repeats: int = 3) -> dict[str, float]:
    """Write a Gemini log of speckled frames, then time reading every frame (best of ``repeats``)."""
    bearings = sine_bearings_deg(n_beams, 120.0)
    images = [sonar_like_image(n_ranges, n_beams, seed=i) for i in range(8)]
    pings = [GlfPing(images[i % len(images)], bearings, 1.4e9 + i / 10) for i in range(n_frames)]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.glf"
        write_glf(log, pings, status_every=10)
        size_mb = log.stat().st_size / 1e6
        best, best_cpu = _time_reads(log, n_frames, repeats)
    return {
        "frames": n_frames,
        "beams": n_beams,
        "ranges": n_ranges,
        "file_mb": round(size_mb, 1),
        "seconds": round(best, 3),
        "frames_per_s": round(n_frames / best, 1),
        "frames_per_cpu_s": round(n_frames / best_cpu, 1),
    }


def bench_oculus(
    n_frames: int, n_beams: int = 512, n_ranges: int = 1500, repeats: int = 3
) -> dict[str, float]:
    """A v1 .oculus log of 8-bit pings with gain words, half of them Qt-compressed."""
    bearings = sine_bearings_deg(n_beams, 130.0).round(2)
    images = [sonar_like_image(n_ranges, n_beams, seed=i) for i in range(4)]
    gains = [int(g) for g in range(1, n_ranges + 1)]
    pings = [
        OculusPing(images[i % 4], bearings, 1.7e9 + i / 10, ping_id=i, gains=gains) for i in range(n_frames)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.oculus"
        write_oculus_v1(log, pings, compress=[i % 2 == 0 for i in range(n_frames)])
        best, best_cpu = _time_reads(log, n_frames, repeats)
    return {
        "frames": n_frames,
        "seconds": round(best, 3),
        "frames_per_s": round(n_frames / best, 1),
        "frames_per_cpu_s": round(n_frames / best_cpu, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = {"glf_512x1500": bench_glf(args.frames), "oculus_v1_512x1500": bench_oculus(args.frames // 2)}
    if args.json:
        print(json.dumps(result))
    else:
        r = result["glf_512x1500"]
        print(
            f"glf 512 beams x 1500 ranges: {r['frames_per_s']} frames/s wall, "
            f"{r['frames_per_cpu_s']} frames per CPU second "
            f"({r['frames']} frames, {r['file_mb']} MB, {r['seconds']} s)"
        )
        o = result["oculus_v1_512x1500"]
        print(
            f"oculus v1 512 beams x 1500 ranges (gain words, half zlib): {o['frames_per_s']} frames/s wall, "
            f"{o['frames_per_cpu_s']} per CPU s"
        )


if __name__ == "__main__":
    main()
