"""The engine on real recordings: both presets run over every frame of the ARIS and Oculus
fixtures, from a band across the middle of the fan, without raising; every box it returns lies in
the frame, and every miss gives a reason."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from app.core.formats.aris import read_aris
from app.core.formats.base import SonarFrame
from app.core.formats.oculus import iter_raw_messages, parse_simple_ping
from app.core.params import preset
from app.core.transfer import preprocess, transfer_azimuths


def _oculus_pings(path: Path) -> Iterator[SonarFrame]:
    """The fixture is bare ping messages (no log header), as its README says."""
    with path.open("rb") as fh:
        for offset, message in iter_raw_messages(fh, file=path.name):
            yield parse_simple_ping(message, 0.0, offset=offset)


RECORDINGS = [("aris/sample.aris", read_aris), ("oculus/three_pings_8bit.raw", _oculus_pings)]


@pytest.mark.fixtures
@pytest.mark.parametrize(("relative", "reader"), RECORDINGS, ids=["aris", "oculus"])
@pytest.mark.parametrize("preset_name", ["paper", "default"])
def test_both_presets_run_on_every_real_frame(real_fixture, relative: str, reader, preset_name: str) -> None:  # type: ignore[no-untyped-def]
    params = preset(preset_name)
    frames = 0
    for frame in reader(Path(real_fixture(relative))):
        geometry = frame.geometry()
        lo, hi = float(frame.bearings_deg[0]), float(frame.bearings_deg[-1])
        band = (lo + 0.4 * (hi - lo), lo + 0.6 * (hi - lo))
        stages = preprocess(frame.image, geometry, params)
        result = transfer_azimuths(frame.image, geometry, [("person", *band)], params, stages=stages)
        for found in result.boxes:
            box = found.box
            assert 0 <= box.x0 < box.x1 <= frame.n_beams and 0 <= box.y0 < box.y1 <= frame.n_ranges, box
        assert all(miss.reason for miss in result.misses)
        assert len(result.boxes) + len(result.misses) >= 1
        frames += 1
    assert frames >= 1
