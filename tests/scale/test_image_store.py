"""The image store behind its interface: what one process adds, another one on the same (shared) directory
reads; the same bytes added from two processes at once end as one whole file."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from app.image_store import BlobStore, ImageStore, sha256_file


def _put(root: str, source: str) -> tuple[str, bool]:
    return ImageStore(Path(root)).put(Path(source))


def test_a_second_process_on_the_shared_directory_sees_every_blob_whole(tmp_path: Path) -> None:
    root = tmp_path / "shared" / "store"
    source = tmp_path / "frame.PNG"
    payload = bytes(range(256)) * 4096  # 1 MiB: a torn copy would show
    source.write_bytes(payload)
    store = ImageStore(root)
    assert isinstance(store, BlobStore)
    digest = sha256_file(source)
    assert not store.exists(digest, ".png")
    with ProcessPoolExecutor(4, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(_put, [str(root)] * 4, [str(source)] * 4))
    assert {h for h, _ in results} == {digest}
    assert store.exists(digest, ".png")
    with store.open(digest, ".png") as handle:
        assert handle.read() == payload
    assert [p.name for p in root.rglob("*")] == [digest[:2], f"{digest}.png"]  # no partial files left
    store.remove(digest, ".png")
    assert not store.exists(digest, ".png")
    with pytest.raises(FileNotFoundError):
        store.open(digest, ".png")
