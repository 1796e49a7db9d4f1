"""Native sonar logs (Gemini .glf, ARIS .aris, Oculus .oculus, ROS bags) and optical video."""

from app.core.formats import aris, ecd, glf, oculus, rosbag  # noqa: F401  (each module registers its reader)
from app.core.formats.base import (
    SonarFrame,
    SonarReader,
    detect_format,
    is_native_sonar_log,
    open_sonar_log,
    to_uint8,
)

__all__ = ["SonarFrame", "SonarReader", "detect_format", "is_native_sonar_log", "open_sonar_log", "to_uint8"]
