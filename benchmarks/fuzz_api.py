"""Schemathesis over the whole API in process, larger than the test suite's run; prints the numbers.

    .venv/bin/python benchmarks/fuzz_api.py --per-operation 200 [--seed 1]

Every operation of the app's OpenAPI schema gets `--per-operation` generated requests as an admin,
with a real (tiny) survey and a registered model row; the script prints the request count, the
answers by status and every server error (5xx), and exits 1 if there was any.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.robustness.fuzzing import fuzz_schema, fuzz_target  # noqa: E402


def main() -> int:
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=raw)
    parser.add_argument("--per-operation", type=int, default=200, help="generated requests per operation")
    parser.add_argument("--seed", type=int, default=None, help="fixed generation (default: random)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="knots-fuzz-") as tmp, fuzz_target(Path(tmp)) as (app, token):
        report = fuzz_schema(app, token, per_operation=args.per_operation, seed=args.seed)
    print(f"operations: {report.operations}")
    rate = report.requests / max(report.elapsed_s, 1e-9)
    print(f"requests: {report.requests} in {report.elapsed_s:.1f} s ({rate:.0f}/s)")
    print("answers by status: " + ", ".join(f"{s}: {n}" for s, n in sorted(report.statuses.items())))
    print(f"server errors (5xx): {report.n_server_errors}")
    for line in report.server_errors:
        print(f"  {line}")
    return 1 if report.n_server_errors else 0


if __name__ == "__main__":
    sys.exit(main())
