"""Exchange formats: Ultralytics YOLO, Label Studio and COCO exports and imports (pure functions)."""

from app.core.exchange.coco import export_coco, import_coco
from app.core.exchange.items import ExportItem, ExportReport, ImportReport
from app.core.exchange.labelstudio import export_labelstudio, import_labelstudio, labeling_config
from app.core.exchange.split import split_by_time, time_groups
from app.core.exchange.yolo import export_yolo, import_yolo

__all__ = [
    "ExportItem",
    "ExportReport",
    "ImportReport",
    "export_coco",
    "export_labelstudio",
    "export_yolo",
    "import_coco",
    "import_labelstudio",
    "import_yolo",
    "labeling_config",
    "split_by_time",
    "time_groups",
]
