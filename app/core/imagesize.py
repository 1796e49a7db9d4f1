"""Image size from the PNG or JPEG header alone, so a frame claiming a huge size is refused undecoded."""

from __future__ import annotations

import struct

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# Start-of-frame markers that carry the size (not DHT 0xC4, JPG 0xC8, DAC 0xCC).
JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
MAX_IMAGE_PIXELS = 64 * 1024 * 1024


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) read from a PNG IHDR or a JPEG SOF segment; None for other or damaged headers."""
    if data[:8] == PNG_MAGIC and data[12:16] == b"IHDR" and len(data) >= 24:
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    if data[:2] == b"\xff\xd8":
        pos = 2
        while pos + 4 <= len(data):
            if data[pos] != 0xFF:
                return None
            marker = data[pos + 1]
            if marker == 0xFF:  # fill byte
                pos += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                pos += 2
                continue
            (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
            if marker in JPEG_SOF and pos + 9 <= len(data):
                height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
                return int(width), int(height)
            if length < 2:
                return None
            pos += 2 + length
    return None


def header_problem(data: bytes, shape: tuple[int, int], max_pixels: int = MAX_IMAGE_PIXELS) -> str | None:
    """Why the header alone rules the image out (too many pixels, or not `shape` = (rows, cols)), or None."""
    size = header_size(data)
    if size is None:
        return None
    width, height = size
    if width * height > max_pixels:
        return (
            f"the header claims {width}x{height} pixels, more than the limit of {max_pixels}; "
            "this is not a frame of this survey"
        )
    if (height, width) != tuple(shape):
        return f"the header says {width}x{height}, but the survey's frames are {shape[1]}x{shape[0]}"
    return None
