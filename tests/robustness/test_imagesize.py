"""Image size from headers alone: real PNG and JPEG files, claims past the pixel cap, damaged headers."""

from __future__ import annotations

import cv2
import numpy as np

from app.core.imagesize import header_problem, header_size


def test_png_and_jpeg_headers_give_the_size() -> None:
    image = np.zeros((37, 91, 3), np.uint8)
    for ext in (".png", ".jpg"):
        ok, data = cv2.imencode(ext, image)
        assert ok and header_size(data.tobytes()) == (91, 37), ext
        assert header_problem(data.tobytes(), (37, 91)) is None


def test_claim_past_the_pixel_cap_or_wrong_shape_is_a_problem() -> None:
    ok, data = cv2.imencode(".jpg", np.zeros((40, 60), np.uint8))
    assert ok
    assert "60x40" in str(header_problem(data.tobytes(), (40, 61)))
    assert "limit" in str(header_problem(data.tobytes(), (40, 60), max_pixels=1000))


def test_damaged_or_unknown_headers_are_left_to_the_decoder() -> None:
    assert header_size(b"") is None and header_size(b"GIF89a....") is None
    assert header_size(b"\xff\xd8\xff\xe0\x00\x01") is None  # a segment length below 2
