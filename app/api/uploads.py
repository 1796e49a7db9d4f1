"""Streaming an upload to a staging file with a size limit (raw body or one multipart file field)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from fastapi import Request
from fastapi.concurrency import run_in_threadpool

from app.core.errors import InputError
from app.services.errors import TooLargeError, UnsupportedError

RAW_TYPES = ("application/zip", "application/x-zip-compressed", "application/octet-stream", "")


WRITE_BLOCK_BYTES = 1 << 20  # the body is written to disk in blocks this large, each in a worker thread


async def _stream_to(request: Request, target: Path, max_bytes: int) -> int:
    """Write the body to `target` as it arrives. The event loop only collects blocks; the file
    writes run in worker threads, and no database session or lock is held meanwhile, so other
    requests (a reviewer's save) go on while a large upload streams in."""
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > max_bytes:
        raise TooLargeError(
            f"the upload is {int(declared)} bytes, more than the limit of {max_bytes} bytes; "
            "split the survey or raise KNOTS_UPLOAD_MAX_BYTES"
        )
    written = 0
    block: list[bytes] = []
    pending = 0
    handle = await run_in_threadpool(target.open, "wb")
    try:
        async for chunk in request.stream():
            written += len(chunk)
            if written > max_bytes:
                raise TooLargeError(
                    f"the upload is larger than the limit of {max_bytes} bytes; split the survey "
                    "or raise KNOTS_UPLOAD_MAX_BYTES"
                )
            block.append(chunk)
            pending += len(chunk)
            if pending >= WRITE_BLOCK_BYTES:
                await run_in_threadpool(handle.write, b"".join(block))
                block, pending = [], 0
        if block:
            await run_in_threadpool(handle.write, b"".join(block))
    finally:
        await run_in_threadpool(handle.close)
    return written


async def receive_file(request: Request, target: Path, max_bytes: int, *, field: str = "file") -> Path:
    """Write the request's file to `target` without holding it in memory; removes it on failure."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    try:
        if content_type.startswith("multipart/form-data"):
            raw = target.with_suffix(".multipart")
            try:
                await _stream_to(request, raw, max_bytes + 64 * 1024)
                content_type_header = request.headers.get("content-type", "")
                await run_in_threadpool(_extract_multipart, raw, content_type_header, target, field)
            finally:
                raw.unlink(missing_ok=True)
        elif content_type in RAW_TYPES:
            size = await _stream_to(request, target, max_bytes)
            if size == 0:
                raise InputError(
                    f"the request body is empty; send the file as the body or a multipart field '{field}'",
                    field=field,
                )
        else:
            raise UnsupportedError(
                f"unsupported Content-Type {content_type!r}; send application/zip (or "
                f"application/octet-stream) or multipart/form-data with a field '{field}'"
            )
    except BaseException:
        target.unlink(missing_ok=True)
        raise
    return target


def _extract_multipart(raw: Path, content_type: str, target: Path, field: str) -> None:
    """Copy one file field of a multipart body (already on disk) to `target`, streaming."""
    from python_multipart.multipart import MultipartParser, parse_options_header

    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise InputError("multipart body without a boundary", field=field)
    state: dict[str, Any] = {"header_name": b"", "headers": {}, "found": False, "current": False}
    out = target.open("wb")

    def on_part_begin() -> None:
        state["headers"] = {}
        state["current"] = False

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["header_name"] = data[start:end].lower()

    def on_header_value(data: bytes, start: int, end: int) -> None:
        headers = state["headers"]
        headers[state["header_name"]] = headers.get(state["header_name"], b"") + data[start:end]

    def on_headers_finished() -> None:
        disposition = state["headers"].get(b"content-disposition", b"")
        _, params = parse_options_header(disposition)
        if params.get(b"name") == field.encode() and not state["found"]:
            state["current"] = True
            state["found"] = True

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if state["current"]:
            out.write(data[start:end])

    parser = MultipartParser(
        boundary,
        {
            "on_part_begin": on_part_begin,
            "on_header_field": on_header_field,
            "on_header_value": on_header_value,
            "on_headers_finished": on_headers_finished,
            "on_part_data": on_part_data,
        },
    )
    try:
        with raw.open("rb") as handle:
            while block := handle.read(1 << 20):
                parser.write(block)
        parser.finalize()
    finally:
        out.close()
    if not state["found"]:
        os.unlink(target)
        raise InputError(f"the multipart body has no file field '{field}'", field=field)
