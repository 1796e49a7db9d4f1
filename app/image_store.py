"""Content-addressed image store: files named by the SHA-256 of their bytes, never re-encoded.

`BlobStore` is what the rest of the app needs from a store; `ImageStore` keeps the blobs in a directory,
which several machines share by mounting it (NFS, CIFS, a Docker volume: docs/deploy.md). Because a blob's
name is its content's hash, a blob never changes once written: any copy or cache of it stays valid, which
is what lets an object-store backend (S3 and compatibles) follow behind the same interface
(docs/server.md, "Images across machines").
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import BinaryIO, Protocol, runtime_checkable

_CHUNK_BYTES = 1 << 20


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(_CHUNK_BYTES):
            digest.update(block)
    return digest.hexdigest()


@runtime_checkable
class BlobStore(Protocol):
    """A content-addressed store of image files, keyed by (SHA-256 of the bytes, extension)."""

    def put(self, source: Path, *, sha256: str | None = None) -> tuple[str, bool]:
        """Add a local file; returns (hash, whether it was new). Adding the same bytes twice is a no-op."""
        ...

    def exists(self, sha256: str, ext: str) -> bool: ...

    def open(self, sha256: str, ext: str) -> BinaryIO:
        """The blob's bytes for reading (FileNotFoundError if absent)."""
        ...

    def path(self, sha256: str, ext: str) -> Path:
        """A local file holding the blob, for readers that need a path (OpenCV, zip writers); a remote
        backend returns its local cached copy."""
        ...

    def remove(self, sha256: str, ext: str) -> None:
        """Forget a blob no survey uses any more (absent is fine)."""
        ...


class ImageStore:
    """`root/ab/abcdef….png`: the same bytes are stored once, whichever survey brings them. Safe for
    several processes and machines on one shared directory: a blob appears by an atomic rename."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def path(self, sha256: str, ext: str) -> Path:
        return self.root / sha256[:2] / f"{sha256}{ext}"

    def exists(self, sha256: str, ext: str) -> bool:
        return self.path(sha256, ext).is_file()

    def open(self, sha256: str, ext: str) -> BinaryIO:
        return self.path(sha256, ext).open("rb")

    def put(self, source: Path, *, sha256: str | None = None) -> tuple[str, bool]:
        """Add a file (hard link where possible, else copy); returns (hash, newly_added)."""
        digest = sha256 or sha256_file(source)
        target = self.path(digest, source.suffix.lower())
        if target.exists():
            return digest, False
        target.parent.mkdir(parents=True, exist_ok=True)
        # The host name too: processes of two machines on one shared directory may have the same pid.
        partial = target.with_name(f".{target.name}.{os.uname().nodename}.{os.getpid()}.part")
        try:
            os.link(source, partial)
        except OSError:
            shutil.copyfile(source, partial)
        # A rename is atomic: a reader sees the whole file or none.
        os.replace(partial, target)
        # rename(2) does nothing when both names already link one file (another process linked the
        # same source into place first), and the partial name would stay behind.
        partial.unlink(missing_ok=True)
        return digest, True

    def remove(self, sha256: str, ext: str) -> None:
        self.path(sha256, ext).unlink(missing_ok=True)
