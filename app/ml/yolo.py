"""Ultralytics YOLO training, model validation and prediction, offline.

Ultralytics is imported lazily (it pulls in torch). Before the first import this module makes
it work without a network: ``YOLO_OFFLINE`` is set, hub sync and the experiment-tracker
integrations are switched off in its settings, and the fonts its data-set check and plots
would download (Arial.ttf, Arial.Unicode.ttf) are provided from matplotlib's bundled DejaVu
Sans. Its log goes to stderr, so commands that print JSON keep stdout clean. Training never
starts from downloaded weights: a model is a ``.yaml`` architecture shipped with Ultralytics
(``yolo11n.yaml``) or a ``.pt`` file that exists.
"""

from __future__ import annotations

import importlib
import io
import logging
import math
import os
import re
import shutil
import sys
import threading
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.core.boxes import Box
from app.core.errors import InputError, KnotsError
from app.ml import require_ml

EpochCallback = Callable[[dict[str, Any]], bool | None]
_FONTS = ("Arial.ttf", "Arial.Unicode.ttf")
_INTEGRATIONS = ("sync", "clearml", "comet", "dvc", "mlflow", "raytune", "tensorboard", "wandb")
_ready = False


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """A stream handler that writes to whatever ``sys.stderr`` is at the time of each record."""

    @property  # type: ignore[override]
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


# Exactly the classes the pickle of an Ultralytics detection checkpoint (YOLOv8, YOLO11, YOLO26,
# including the ones trained here) names, beside what torch's weights-only loader allows anyway
# (tensors, dicts, lists, numbers, strings). Nothing else is ever unpickled from a model file.
CHECKPOINT_CLASSES = (
    "torch.nn.modules.activation.SiLU",
    "torch.nn.modules.batchnorm.BatchNorm2d",
    "torch.nn.modules.container.ModuleList",
    "torch.nn.modules.container.Sequential",
    "torch.nn.modules.conv.Conv2d",
    "torch.nn.modules.linear.Identity",
    "torch.nn.modules.pooling.MaxPool2d",
    "torch.nn.modules.upsampling.Upsample",
    "ultralytics.nn.modules.block.Attention",
    "ultralytics.nn.modules.block.Bottleneck",
    "ultralytics.nn.modules.block.C2f",
    "ultralytics.nn.modules.block.C2PSA",
    "ultralytics.nn.modules.block.C3k",
    "ultralytics.nn.modules.block.C3k2",
    "ultralytics.nn.modules.block.DFL",
    "ultralytics.nn.modules.block.PSABlock",
    "ultralytics.nn.modules.block.SPPF",
    "ultralytics.nn.modules.conv.Concat",
    "ultralytics.nn.modules.conv.Conv",
    "ultralytics.nn.modules.conv.DWConv",
    "ultralytics.nn.modules.head.Detect",
    "ultralytics.nn.tasks.DetectionModel",
)
_registered = False
_register_lock = threading.Lock()


def _register_checkpoint_classes() -> None:
    """Allow the checkpoint classes in torch's weights-only loader, once per process.

    Registered for the process rather than per load (`torch.serialization.safe_globals`): that
    context manager edits one process-wide set, so one thread leaving it would strip the list from
    another thread's load in flight.
    """
    global _registered
    with _register_lock:
        if _registered:
            return
        import torch

        classes = []
        for name in CHECKPOINT_CLASSES:
            module, _, attr = name.rpartition(".")
            classes.append(getattr(importlib.import_module(module), attr))
        torch.serialization.add_safe_globals(classes)
        _registered = True


def _unsupported(names: Sequence[str]) -> str:
    shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
    return (
        f"refused: its pickle names {shown}, which no YOLO detection checkpoint holds, so it was not "
        "loaded (nothing in it ran); upload the .pt that Ultralytics saved for a detection model "
        "(YOLOv8, YOLO11 or YOLO26), or train one here"
    )


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A `.pt` checkpoint loaded without running anything in it: `torch.load(weights_only=True)`,
    which rebuilds only tensors, plain containers and the `CHECKPOINT_CLASSES`.

    The one way this app opens a model file: uploads, detect and evaluate workers, and (through
    `ensure_offline`) every load Ultralytics itself makes in our processes.
    """
    import pickle

    import torch

    path = Path(path)
    _register_checkpoint_classes()
    if not zipfile.is_zipfile(path):
        # torch.save writes a zip archive (since torch 1.6, as Ultralytics does); other files are refused
        # unread, naming what their pickle would have called if it is one.
        named = _pickle_globals(path)
        refused = sorted(set(named) - set(CHECKPOINT_CLASSES))
        if refused:
            raise InputError(_unsupported(refused), file=path.name)
        raise InputError("does not load as an Ultralytics model: not a PyTorch checkpoint archive",
                         file=path.name)
    try:
        # The archive lists the globals its pickle names: refuse before reading any of it.
        named = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
    except Exception as exc:
        message = f"does not load as an Ultralytics model: {_first_line(exc)}"
        raise InputError(message, file=path.name) from None
    refused = sorted(set(named) - set(CHECKPOINT_CLASSES))
    if refused:
        raise InputError(_unsupported(refused), file=path.name)
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.findall(r"(?:Unsupported global|GLOBAL) ([\w.]+)", str(exc))
        if found:
            raise InputError(_unsupported(sorted(set(found))), file=path.name) from None
        message = f"does not load as an Ultralytics model: {_first_line(exc)}"
        raise InputError(message, file=path.name) from None
    except Exception as exc:  # a damaged file fails in many ways; all mean "not a model"
        raise InputError(
            f"does not load as an Ultralytics model: {type(exc).__name__}: {_first_line(exc)}", file=path.name
        ) from None
    model = (ckpt.get("ema") or ckpt.get("model")) if isinstance(ckpt, dict) else None
    if not isinstance(model, torch.nn.Module):
        raise InputError("does not load as an Ultralytics model: it holds no model", file=path.name)
    return ckpt


def _pickle_globals(path: Path, max_bytes: int = 64 * 2**20) -> list[str]:
    """The globals a plain pickle names (read as opcodes, never run); [] when it is not a pickle."""
    import pickletools

    names: list[str] = []
    strings: list[str] = []
    try:
        with path.open("rb") as handle:
            for opcode, arg, _ in pickletools.genops(io.BytesIO(handle.read(max_bytes))):
                if opcode.name in ("GLOBAL", "INST"):
                    names.append(str(arg).replace(" ", "."))
                elif opcode.name == "STACK_GLOBAL" and len(strings) >= 2:
                    names.append(f"{strings[-2]}.{strings[-1]}")
                elif isinstance(arg, str):
                    strings.append(arg)
    except Exception:  # not a pickle, or a broken one: nothing it names can be trusted either way
        pass
    return names


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [""])[0][:300]


def _ultralytics_checkpoint(weight: Any, safe_only: Any = None) -> tuple[dict[str, Any], str]:
    """Ultralytics' `torch_safe_load` (its full unpickler by default), replaced by `read_checkpoint`."""
    return read_checkpoint(Path(weight)), str(weight)


def ensure_offline() -> None:
    """Prepare Ultralytics to run without network access and to load checkpoints only through
    `read_checkpoint` (idempotent; call before importing it)."""
    global _ready
    if _ready:
        return
    require_ml()
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_VERBOSE", "False")
    import matplotlib
    from ultralytics import settings
    from ultralytics.nn import tasks
    from ultralytics.utils import LOGGER, USER_CONFIG_DIR

    # Every .pt Ultralytics opens (YOLO(path), a trainer's final validation) goes through
    # tasks.load_checkpoint -> tasks.torch_safe_load: one loading path, weights only.
    tasks.torch_safe_load = _ultralytics_checkpoint

    for handler in list(LOGGER.handlers):
        if type(handler) is logging.StreamHandler:  # Ultralytics' own handler, bound to stdout
            replacement = _StderrHandler()
            replacement.setLevel(handler.level)
            replacement.setFormatter(handler.formatter)
            LOGGER.removeHandler(handler)
            LOGGER.addHandler(replacement)

    updates = {k: False for k in _INTEGRATIONS if settings.get(k)}
    if updates:
        settings.update(updates)
    source = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in _FONTS:
        target = Path(USER_CONFIG_DIR) / name
        if not target.exists() and source.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_suffix(".partial")
            shutil.copyfile(source, tmp)
            tmp.replace(target)
    _ready = True


def _check_model_source(model: str | Path) -> str:
    """A model that can be built or loaded without downloading anything."""
    text = str(model)
    path = Path(text)
    if path.suffix in (".yaml", ".yml"):
        if path.exists():
            return str(path)
        ensure_offline()
        from ultralytics.nn.tasks import yaml_model_load

        try:
            yaml_model_load(text)  # resolves the architectures shipped inside the package (yolo11n -> yolo11)
        except Exception:
            raise InputError(f"unknown model architecture {text!r}; use e.g. 'yolo11n.yaml' or a .yaml file",
                             field="model") from None
        return text
    if path.suffix == ".pt":
        if not path.is_file():
            raise InputError(f"weights file not found: {text} (nothing is downloaded; give a local .pt)",
                             field="model")
        return str(path)
    raise InputError(f"model must be a .yaml architecture or a .pt file, got {text!r}", field="model")


@dataclass
class TrainResult:
    """Where the best weights are and what they scored on the validation split."""

    best_weights: Path
    last_weights: Path
    metrics: dict[str, float]
    epochs_run: int
    cancelled: bool
    history: list[dict[str, Any]] = field(default_factory=list)
    elapsed_s: float = 0.0


def _final_metrics(raw: Mapping[str, Any]) -> dict[str, float]:
    names = {"metrics/precision(B)": "precision", "metrics/recall(B)": "recall",
             "metrics/mAP50(B)": "map50", "metrics/mAP50-95(B)": "map50_95"}
    out = {short: float(raw[long]) for long, short in names.items() if long in raw}
    for key, value in raw.items():
        if key.startswith("val/"):
            out[key.replace("/", "_")] = float(value)
    return out


def train(data_yaml: Path, out_dir: Path, *, model: str | Path = "yolo11n.yaml", epochs: int = 100,
          patience: int = 100, imgsz: int = 640, batch: int = 16, device: str = "cpu", workers: int = 0,
          seed: int = 0, on_epoch: EpochCallback | None = None, **overrides: Any) -> TrainResult:
    """Train a YOLO detector on an exported data set; ``on_epoch`` returning False cancels.

    ``on_epoch`` receives ``{"epoch", "epochs", "losses", "metrics", "elapsed_s"}`` after each
    epoch's validation. Runs are written to ``out_dir/train`` (weights in ``weights/``).
    """
    require_ml()  # before anything else: the one thing to fix first
    data_yaml = Path(data_yaml)
    if not data_yaml.is_file():
        raise InputError("data set description not found", file=str(data_yaml))
    for name, value, low in (("epochs", epochs, 1), ("patience", patience, 1), ("imgsz", imgsz, 32),
                             ("batch", batch, 1)):
        if not isinstance(value, int) or value < low:
            raise InputError(f"{name} must be an integer >= {low}, got {value!r}", field=name)
    source = _check_model_source(model)
    ensure_offline()
    from ultralytics import YOLO

    history: list[dict[str, Any]] = []
    state = {"in_loop": False, "cancelled": False}
    t_start = time.perf_counter()

    def epoch_start(trainer: Any) -> None:
        state["in_loop"] = True

    def fit_epoch_end(trainer: Any) -> None:
        if not state["in_loop"]:
            return  # the final validation of best.pt calls this hook once more
        state["in_loop"] = False
        losses = trainer.label_loss_items(trainer.tloss, prefix="train") if trainer.tloss is not None else {}
        info = {"epoch": int(trainer.epoch) + 1, "epochs": int(trainer.epochs),
                "losses": {k.replace("/", "_"): float(v) for k, v in losses.items()},
                "metrics": _final_metrics(trainer.metrics or {}),
                "elapsed_s": time.perf_counter() - t_start}
        history.append(info)
        if on_epoch is not None and on_epoch(info) is False:
            state["cancelled"] = True
            trainer.stop = True

    yolo = YOLO(source)
    yolo.add_callback("on_train_epoch_start", epoch_start)
    yolo.add_callback("on_fit_epoch_end", fit_epoch_end)
    out_dir = Path(out_dir).resolve()
    args = {"data": str(data_yaml.resolve()), "epochs": epochs, "patience": patience, "imgsz": imgsz,
            "batch": batch, "device": device, "workers": workers, "seed": seed, "project": str(out_dir),
            "name": "train", "exist_ok": True, "plots": False, "amp": False, "verbose": False,
            "pretrained": False}
    args.update(overrides)
    try:
        yolo.train(**args)
    except (FileNotFoundError, RuntimeError, ValueError, SyntaxError, KeyError) as exc:
        raise KnotsError(f"training failed: {exc}") from exc
    trainer: Any = yolo.trainer
    best = Path(trainer.best)
    if not best.exists():
        raise KnotsError(f"training produced no weights in {best.parent}")
    return TrainResult(best_weights=best, last_weights=Path(trainer.last),
                       metrics=_final_metrics(trainer.metrics or {}), epochs_run=len(history),
                       cancelled=state["cancelled"], history=history, elapsed_s=time.perf_counter() - t_start)


class Detector:
    """A validated YOLO detection model whose class ids map onto a survey's classes."""

    def __init__(self, model: Any, class_map: dict[int, str], path: Path, device: str = "cpu") -> None:
        self.model = model
        self.class_map = class_map
        self.path = path
        self.device = device

    @property
    def model_names(self) -> dict[int, str]:
        return dict(self.model.names)

    def predict(self, images: Sequence[np.ndarray], conf: float = 0.25, imgsz: int | None = None,
                batch: int = 16) -> list[list[Box]]:
        """Detections per image as survey-class boxes (pixel edges of the input image), with scores."""
        if not 0 <= conf <= 1 or not math.isfinite(conf):
            raise InputError(f"conf must be between 0 and 1, got {conf}", field="conf")
        prepared = []
        for k, image in enumerate(images):
            arr = np.asarray(image)
            channels = arr.shape[2] if arr.ndim == 3 else 1
            if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or channels not in (1, 3):
                raise InputError(f"image {k} must be 8-bit greyscale or 3-channel BGR, got {arr.dtype} "
                                 f"{arr.shape}", field="images")
            if arr.ndim == 2 or arr.shape[2] == 1:
                arr = np.repeat(arr.reshape(arr.shape[0], arr.shape[1], 1), 3, axis=2)
            prepared.append(np.ascontiguousarray(arr))
        out: list[list[Box]] = []
        kwargs: dict[str, Any] = {"conf": conf, "verbose": False, "device": self.device}
        if imgsz is not None:
            kwargs["imgsz"] = imgsz
        for start in range(0, len(prepared), batch):
            for result in self.model.predict(prepared[start:start + batch], **kwargs):
                boxes = []
                det = result.boxes
                xyxy = det.xyxy.cpu().numpy() if len(det) else np.zeros((0, 4))
                scores = det.conf.cpu().numpy() if len(det) else np.zeros(0)
                classes = det.cls.cpu().numpy().astype(int) if len(det) else np.zeros(0, dtype=int)
                for (x0, y0, x1, y1), score, cls in zip(xyxy, scores, classes, strict=True):
                    label = self.class_map.get(int(cls))
                    if label is not None:
                        boxes.append(Box(float(x0), float(y0), float(x1), float(y1), label, float(score)))
                out.append(boxes)
        return out


def load_detector(pt_path: Path, survey_classes: Sequence[str],
                  mapping: Mapping[str, str | None] | None = None, *, device: str = "cpu") -> Detector:
    """Load and validate a ``.pt``: it loads, it is a detection model, its classes map onto the survey's.

    ``mapping`` renames model classes to survey classes (a value of None ignores that class);
    model classes neither mapped nor named like a survey class are an error.
    """
    path = Path(pt_path)
    if not path.is_file():
        raise InputError("model file not found", file=str(path))
    if path.suffix != ".pt":
        raise InputError("expected an Ultralytics .pt weights file", file=path.name)
    ensure_offline()
    from ultralytics import YOLO

    read_checkpoint(path)  # refuses anything but a detection checkpoint, running nothing in it
    try:
        model = YOLO(str(path))  # loads through read_checkpoint again (see ensure_offline)
    except InputError:
        raise
    except Exception as exc:  # classes that load but do not make a working model
        raise InputError(f"does not load as an Ultralytics model: {type(exc).__name__}: {_first_line(exc)}",
                         file=path.name) from None
    if model.task != "detect":
        raise InputError(f"is a {model.task!r} model; a detection model is needed", file=path.name)
    names = dict(model.names)
    mapping = dict(mapping or {})
    survey = list(survey_classes)
    bad_targets = [v for v in mapping.values() if v is not None and v not in survey]
    if bad_targets:
        raise InputError(f"mapping targets {bad_targets} are not survey classes ({survey})", field="mapping")
    class_map: dict[int, str] = {}
    unknown = []
    for idx, name in names.items():
        if name in mapping:
            if mapping[name] is not None:
                class_map[int(idx)] = mapping[name]  # type: ignore[assignment]
        elif name in survey:
            class_map[int(idx)] = name
        else:
            unknown.append(name)
    if unknown:
        raise InputError(f"model classes {unknown} are not survey classes ({survey}); give a mapping such as "
                         f"'{unknown[0]}={survey[0]}' (or '{unknown[0]}=' to ignore it)", file=path.name,
                         field="mapping")
    if not class_map:
        raise InputError("no model class maps onto a survey class", file=path.name, field="mapping")
    return Detector(model, class_map, path, device)


__all__ = [
    "CHECKPOINT_CLASSES",
    "Detector",
    "TrainResult",
    "ensure_offline",
    "load_detector",
    "read_checkpoint",
    "train",
]
