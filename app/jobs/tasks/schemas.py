"""Typed parameters of every job kind: one pydantic model each, checked when a job is submitted.

A job's `params` arrive as free JSON (`POST /api/jobs`, `knots export`), so each kind declares its
fields here with their types, defaults and ranges; `parse_params` turns a pydantic error into an
InputError that names every bad field and what it needs, never a 500. Models are strict (a text
where a number belongs is refused, not guessed at) and bound every size a job runs over, so one
request cannot ask for unbounded work. The transfer parameters of an auto-label job (`params`) are
checked by `TransferParams` (app/core/params.py) and the pair filters again by `PairFilters`.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from app.core.errors import InputError, Problem
from app.models import CLS_ALIAS, ClsAlias

M = TypeVar("M", bound=BaseModel)
Boxes = Literal["auto", "manual", "reviewed_else_auto"]
View = Literal["polar", "fan"]
MAX_ID = 2**63 - 1
DEVICE_PATTERN = r"^(cpu|mps|cuda(:\d{1,2})?|\d{1,2}(,\d{1,2})*)$"  # cpu, mps, cuda:0, 0 or 0,1
MAX_SEED = 2**32 - 1  # numpy's seed range, which Ultralytics and the split use
Fraction = Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]
Confidence = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
ChunkPairs = Annotated[int, Field(ge=1, le=100_000)]
Seconds = Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)]
Id = Annotated[int, Field(ge=1, le=MAX_ID)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class FilterParams(Strict, ClsAlias):
    """The pair-list filters (GET /api/surveys/{id}/pairs) a job runs over."""

    status: Literal["unreviewed", "reviewed", "skipped"] | None = None
    label: str | None = Field(default=None, max_length=200)
    cls: str | None = Field(default=None, max_length=200, description=CLS_ALIAS)
    has_auto: bool | None = None
    has_manual: bool | None = None
    iou_below: float | None = Field(default=None, allow_inf_nan=False)
    disagree: bool | None = None
    t_from: float | None = Field(default=None, allow_inf_nan=False)
    t_to: float | None = Field(default=None, allow_inf_nan=False)


class AutolabelParams(Strict):
    preset: Literal["paper", "default"] = "default"
    params: dict[str, Any] | None = None
    filters: FilterParams | None = None
    pair_ids: list[Id] | None = Field(default=None, max_length=10_000_000)
    optical_source: Literal["auto", "imported", "optical_detection"] = "auto"
    chunk_pairs: ChunkPairs | None = None


class DetectParams(Strict):
    model_id: Id
    conf: Confidence = 0.25
    undistort: bool = False
    filters: FilterParams | None = None
    chunk_pairs: ChunkPairs | None = None


class EvaluateParams(Strict):
    model_id: Id
    against: Boxes = "manual"
    view: View = "polar"
    conf: Confidence = 0.001
    store_conf: Confidence = 0.25
    imgsz: int | None = Field(default=None, ge=32, le=4096)
    filters: FilterParams | None = None
    chunk_pairs: ChunkPairs | None = None


def _check_split(split: list[float], lengths: tuple[int, ...]) -> list[float]:
    if len(split) not in lengths:
        counts = " or ".join(str(n) for n in lengths)
        raise ValueError(f"give {counts} fractions ([train, val] or [train, val, test])")
    if sum(split) <= 0:
        raise ValueError("the fractions must not all be 0")
    return split


class ExportParams(Strict):
    format: Literal["yolo", "labelstudio", "coco"] = "yolo"
    boxes: Boxes = "reviewed_else_auto"
    view: View = "polar"
    split: list[Fraction] = Field(default_factory=lambda: [0.75, 0.25])
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    group_gap_s: Seconds = 2.0
    test_manual: bool = False
    filters: FilterParams | None = None
    link: bool = True
    model_version: str | None = Field(default=None, max_length=200)
    chunk_pairs: ChunkPairs = 500

    @field_validator("split")
    @classmethod
    def _split(cls, value: list[float]) -> list[float]:
        return _check_split(value, (2, 3))


class TrainParams(Strict):
    boxes: Boxes = "reviewed_else_auto"
    modality: Literal["sonar", "optical"] = "sonar"
    views: list[View] = Field(default_factory=lambda: list[View](["polar"]), min_length=1, max_length=2)
    model: str = Field(default="yolo11n.yaml", max_length=100)
    epochs: int = Field(default=100, ge=1, le=10_000)
    patience: int = Field(default=100, ge=1, le=10_000)
    imgsz: int = Field(default=640, ge=32, le=4096)
    batch: int = Field(default=16, ge=1, le=1024)
    device: str = Field(default="cpu", max_length=32, pattern=DEVICE_PATTERN)
    split: list[Fraction] = Field(default_factory=lambda: [0.75, 0.25])
    seed: int = Field(default=0, ge=0, le=MAX_SEED)
    group_gap_s: Seconds = 2.0
    test_manual: bool = False
    filters: FilterParams | None = None
    name: str | None = Field(default=None, max_length=200)

    @field_validator("model")
    @classmethod
    def _model(cls, value: str) -> str:
        # An architecture shipped with Ultralytics, by name: never a file on the server.
        if not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*\.ya?ml", value):
            raise ValueError("must be an architecture such as 'yolo11n.yaml' (a name, not a path)")
        return value

    @field_validator("views")
    @classmethod
    def _views(cls, value: list[str]) -> list[str]:
        if len(set(value)) < len(value):
            raise ValueError("list 'polar' and 'fan' at most once each")
        return value

    @field_validator("split")
    @classmethod
    def _split(cls, value: list[float]) -> list[float]:
        return _check_split(value, (2,))


def _field(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(part) for part in loc) or "params"


def parse_params(model: type[M], params: Any) -> M:
    """`params` checked against `model`; an InputError naming every bad field otherwise."""
    if not isinstance(params, dict):
        raise InputError("'params' must be a JSON object of parameter names to values", field="params")
    try:
        return model.model_validate(params)
    except ValidationError as exc:
        problems = []
        for error in exc.errors(include_url=False):
            field = _field(error["loc"])
            message = str(error["msg"]).removeprefix("Value error, ")
            if error["type"] == "extra_forbidden":
                known = ", ".join(_known_at(model, error["loc"][:-1]))
                message = f"unknown parameter; use {known}"
            elif "input" in error and error["type"] != "missing":
                message = f"{message} (got {_short(error['input'])})"
            problems.append(Problem(message, field=field))
        raise InputError(problems) from None


def _known_at(model: type[BaseModel], path: tuple[int | str, ...]) -> list[str]:
    """The field names of the (nested) model at `path`, e.g. ("filters",) -> FilterParams' fields."""
    current: type[BaseModel] = model
    for part in path:
        field = current.model_fields.get(str(part))
        if field is None:
            return []
        annotation = field.annotation
        options = get_args(annotation) or (annotation,)
        nested = [a for a in options if isinstance(a, type) and issubclass(a, BaseModel)]
        if not nested:
            return []
        current = nested[0]
    return list(current.model_fields)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def filters_dict(filters: FilterParams | None) -> dict[str, Any] | None:
    """The filters as the job row stores them (only those given), for PairFilters.from_dict."""
    return filters.model_dump(exclude_none=True, exclude={"cls"}) if filters is not None else None
