"""Optical-to-sonar box transfer of paper III.C, by stage.

- ``band``: optical box -> sonar column band; what the camera shows; the size prior's range
- ``find``: one band -> echo candidates (the paper's clusters, or the default's band profile)
- ``assign``: one echo per object where bands overlap
- ``run``: one pair -> typed results (a found box with its confidence, or a miss with its reason)
- ``label_bundle``: every pair of a bundle, over processes, with the survey's class sizes
"""

from app.core.preprocess import preprocess
from app.core.transfer.band import Request, bearing_band, expected_range_m, in_camera_view, optical_band
from app.core.transfer.find import band_profile
from app.core.transfer.label_bundle import PairResult, classes_without_size, label_bundle
from app.core.transfer.results import Candidate, Miss, Search, SonarDetection, TransferResult
from app.core.transfer.run import transfer, transfer_azimuths

__all__ = [
    "Candidate",
    "Miss",
    "PairResult",
    "Request",
    "Search",
    "SonarDetection",
    "TransferResult",
    "band_profile",
    "bearing_band",
    "classes_without_size",
    "expected_range_m",
    "in_camera_view",
    "label_bundle",
    "optical_band",
    "preprocess",
    "transfer",
    "transfer_azimuths",
]
