"""Content-addressed image store: files named by the SHA-256 of their bytes, never re-encoded."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

_CHUNK_BYTES = 1 << 20


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(_CHUNK_BYTES):
            digest.update(block)
    return digest.hexdigest()


class ImageStore:
    """`root/ab/abcdef….png`: the same bytes are stored once, whichever survey brings them."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def path(self, sha256: str, ext: str) -> Path:
        return self.root / sha256[:2] / f"{sha256}{ext}"

    def put(self, source: Path, *, sha256: str | None = None) -> tuple[str, bool]:
        """Add a file (hard link where possible, else copy); returns (hash, newly_added)."""
        digest = sha256 or sha256_file(source)
        target = self.path(digest, source.suffix.lower())
        if target.exists():
            return digest, False
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(f".{target.name}.{os.getpid()}.part")
        try:
            os.link(source, partial)
        except OSError:
            shutil.copyfile(source, partial)
        # A rename is atomic: a reader sees the whole file or none.
        os.replace(partial, target)
        return digest, True

    def remove(self, sha256: str, ext: str) -> None:
        self.path(sha256, ext).unlink(missing_ok=True)
