"""Machine learning (Ultralytics YOLO, torch). Import submodules lazily: they are heavy."""
