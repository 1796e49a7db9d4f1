"""Tables and API schemas, per entity: XBase, X(table=True), XCreate, XUpdate, XPublic, XsPublic."""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

import pydantic
from pydantic import BaseModel, ValidationInfo, field_validator, model_validator
from sqlalchemy import JSON, Column, Index, UniqueConstraint, text
from sqlmodel import Field, SQLModel

# Set before the first table so every constraint gets a stable name (Alembic batch mode needs it).
SQLModel.metadata.naming_convention = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


def json_field(default_factory: Any = dict, nullable: bool = False) -> Any:
    return Field(default_factory=default_factory, sa_column=Column(JSON, nullable=nullable))


class Role(StrEnum):
    admin = "admin"
    reviewer = "reviewer"
    viewer = "viewer"


class Modality(StrEnum):
    optical = "optical"
    sonar = "sonar"


class BoxSource(StrEnum):
    optical_detection = "optical_detection"
    imported = "imported"
    auto = "auto"
    manual = "manual"
    prediction = "prediction"


class ReviewStatus(StrEnum):
    unreviewed = "unreviewed"
    reviewed = "reviewed"
    skipped = "skipped"


class JobStatus(StrEnum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    cancelled = "cancelled"
    interrupted = "interrupted"


class JobKind(StrEnum):
    autolabel = "autolabel"
    detect = "detect"
    export = "export"
    train = "train"
    evaluate = "evaluate"


# ---- users -------------------------------------------------------------------------------------


class UserBase(SQLModel):
    name: str = Field(index=True, unique=True, max_length=200)
    role: Role = Field(default=Role.reviewer)


class User(UserBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    password_hash: str | None = None
    created_at: datetime = Field(default_factory=utcnow)
    # A disabled account keeps its name on the audit trail but can no longer sign in.
    active: bool = True
    version: int = 1


class UserCreate(SQLModel):
    name: str = Field(min_length=1, max_length=200)
    role: Role = Role.reviewer
    password: str | None = Field(default=None, min_length=8, max_length=1000,
                                 description="omitted: a password is generated and answered once")


class UserUpdate(SQLModel):
    version: int
    role: Role | None = None
    active: bool | None = None
    password: str | None = Field(default=None, min_length=8, max_length=1000)


class ApiToken(SQLModel, table=True):
    """A per-user token for scripts (`Authorization: Bearer`); only its SHA-256 is stored."""

    __tablename__ = "api_token"
    id: int | None = Field(default=None, primary_key=True)
    user_id: int = Field(foreign_key="user.id", ondelete="CASCADE", index=True)
    name: str = Field(max_length=200)
    prefix: str = Field(max_length=16)
    token_hash: str = Field(index=True, unique=True, max_length=64)
    created_at: datetime = Field(default_factory=utcnow)
    last_used_at: datetime | None = None


class ApiTokenPublic(SQLModel):
    id: int
    name: str
    prefix: str
    created_at: datetime
    last_used_at: datetime | None


class AuthSession(SQLModel, table=True):
    """A browser login: the cookie holds a random token whose SHA-256 is the key here."""

    __tablename__ = "auth_session"
    id: int | None = Field(default=None, primary_key=True)
    token_hash: str = Field(index=True, unique=True, max_length=64)
    user_id: int = Field(foreign_key="user.id", ondelete="CASCADE", index=True)
    csrf_token: str = Field(max_length=64)
    created_at: datetime = Field(default_factory=utcnow)
    expires_at: datetime


class LoginFailure(SQLModel, table=True):
    """One failed login, per key (`user:<name>` and `ip:<address>`), shared by every server process."""

    __tablename__ = "login_failure"
    id: int | None = Field(default=None, primary_key=True)
    key: str = Field(index=True, max_length=300)
    # Wall-clock seconds (time.time()): comparable across processes, unlike a monotonic clock.
    at_s: float


# ---- surveys -----------------------------------------------------------------------------------


class SurveyBase(SQLModel):
    name: str = Field(max_length=300)
    max_gap_s: float = 0.05


class Survey(SurveyBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    created_at: datetime = Field(default_factory=utcnow)
    sonar: dict[str, Any] = json_field()
    camera: dict[str, Any] = json_field()
    calibration: dict[str, Any] | None = json_field(default_factory=lambda: None, nullable=True)
    sensor: dict[str, Any] = json_field()
    # survey.json "class_sizes_m" (metres per class name) as imported; None when it gave none.
    class_sizes_m: dict[str, float] | None = json_field(default_factory=lambda: None, nullable=True)
    sonar_width: int = 0
    sonar_height: int = 0
    optical_width: int = 0
    optical_height: int = 0
    mean_gap_s: float | None = None
    n_unpaired_sonar: int = 0
    source_name: str | None = None


class LabelClass(SQLModel, table=True):
    """A survey's classes in their fixed order (YOLO class ids are the positions)."""

    __tablename__ = "label_class"
    __table_args__ = (UniqueConstraint("survey_id", "position", name="uq_label_class_survey_position"),)
    id: int | None = Field(default=None, primary_key=True)
    survey_id: int = Field(foreign_key="survey.id", ondelete="CASCADE", index=True)
    position: int
    name: str


class SurveyCounts(SQLModel):
    pairs: int = 0
    optical_frames: int = 0
    sonar_frames: int = 0
    unpaired_sonar: int = 0
    reviewed: int = 0
    skipped: int = 0
    auto_boxes: int = 0
    manual_boxes: int = 0
    optical_boxes: int = 0


class SurveyPublic(SurveyBase):
    id: int
    created_at: datetime
    classes: list[str]
    counts: SurveyCounts
    mean_gap_s: float | None
    sonar: dict[str, Any]
    camera: dict[str, Any]
    calibration: dict[str, Any] | None
    sensor: dict[str, Any]


class SurveysPublic(SQLModel):
    data: list[SurveyPublic]
    count: int


# ---- frames ------------------------------------------------------------------------------------


class FrameBase(SQLModel):
    survey_id: int = Field(foreign_key="survey.id", ondelete="CASCADE")
    position: int
    file: str
    sha256: str = Field(index=True, max_length=64)
    ext: str = ".png"
    timestamp_s: float
    width: int
    height: int
    size_bytes: int


class OpticalFrame(FrameBase, table=True):
    __tablename__ = "optical_frame"
    __table_args__ = (Index("ix_optical_frame_survey_position", "survey_id", "position", unique=True),)
    id: int | None = Field(default=None, primary_key=True)


class SonarFrame(FrameBase, table=True):
    __tablename__ = "sonar_frame"
    __table_args__ = (Index("ix_sonar_frame_survey_position", "survey_id", "position", unique=True),)
    id: int | None = Field(default=None, primary_key=True)


# ---- pairs -------------------------------------------------------------------------------------


PAIR_STATUS_INDEX = ("survey_id", "status", "index", "id", "n_auto", "n_manual", "n_agree", "min_iou",
                     "sonar_classes", "confidence")
PAIR_MANUAL_INDEX = ("survey_id", "index", "id", "status", "n_auto", "n_manual", "n_agree", "min_iou",
                     "sonar_classes", "confidence")
PAIR_MANUAL_WHERE = "n_manual > 0"


class Pair(SQLModel, table=True):
    """A sonar frame with its nearest optical frame; `index` is its place in time order."""

    __table_args__ = (
        Index("ix_pair_survey_index", "survey_id", "index", unique=True),
        Index("ix_pair_survey_timestamp", "survey_id", "timestamp_s", "index"),
        # Every list filter's column in keyset order: a filtered count or page reads this index only.
        Index("ix_pair_filters", "survey_id", "index", "id", "status", "n_auto", "n_manual", "n_agree",
              "min_iou", "sonar_classes"),
        # The same columns in confidence order (order=confidence): least certain pairs first.
        Index("ix_pair_confidence", "survey_id", "confidence", "id", "index", "status", "n_auto",
              "n_manual", "n_agree", "min_iou", "sonar_classes"),
        # A status filter (and the dashboard's reviewed pairs) is one range of this index, in time order,
        # however few pairs of a large survey have that status.
        Index("ix_pair_status", *PAIR_STATUS_INDEX),
        # The pairs with manual boxes only (has_manual, disagree, iou_below, the dashboard's reference
        # pairs): a few thousand entries where ix_pair_filters would read the whole survey. A query uses
        # it only with the literal term `n_manual > 0` (SQLite matches the predicate as written).
        Index("ix_pair_manual", *PAIR_MANUAL_INDEX, sqlite_where=text(PAIR_MANUAL_WHERE),
              postgresql_where=text(PAIR_MANUAL_WHERE)),
    )
    id: int | None = Field(default=None, primary_key=True)
    survey_id: int = Field(foreign_key="survey.id", ondelete="CASCADE")
    index: int
    sonar_frame_id: int = Field(foreign_key="sonar_frame.id", ondelete="CASCADE")
    optical_frame_id: int = Field(foreign_key="optical_frame.id", ondelete="CASCADE")
    timestamp_s: float
    gap_s: float
    status: ReviewStatus = Field(default=ReviewStatus.unreviewed)
    no_object: bool = False
    reviewer_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    reviewed_at: datetime | None = None
    version: int = 1
    # Kept up to date with the boxes, so list filters need no join.
    n_auto: int = 0
    n_manual: int = 0
    n_agree: int = 0
    min_iou: float | None = None
    # The product of the transfer confidences of the pair's automatic boxes (None without automatic boxes).
    confidence: float | None = None
    # Classes of the automatic and manual sonar boxes as ",pot,pan," (sorted), for the class filter.
    sonar_classes: str = Field(default=",", sa_column_kwargs={"server_default": ","})


class ReviewUpdate(SQLModel):
    status: ReviewStatus
    no_object: bool = False
    version: int


class ReviewPublic(SQLModel):
    status: ReviewStatus
    reviewer: str | None
    reviewed_at: datetime | None
    version: int
    no_object: bool


class PairSummary(SQLModel):
    id: int
    index: int
    sonar_frame_id: int
    optical_frame_id: int
    timestamp_s: float
    gap_s: float
    status: ReviewStatus
    n_auto: int
    n_manual: int
    min_iou: float | None
    confidence: float | None
    classes: list[str]
    prev_id: int | None
    next_id: int | None


class PairsPublic(SQLModel):
    data: list[PairSummary]
    next_cursor: str | None
    count: int  # matches counted up to 10 000
    count_capped: bool = False  # true: more than `count` pairs match


# ---- boxes -------------------------------------------------------------------------------------


class ParamSet(SQLModel, table=True):
    """The transfer parameters that produced a set of automatic boxes (deduplicated by hash)."""

    __tablename__ = "param_set"
    id: int | None = Field(default=None, primary_key=True)
    digest: str = Field(index=True, unique=True, max_length=64)
    preset: str
    params: dict[str, Any] = json_field()
    created_at: datetime = Field(default_factory=utcnow)


BOX_PAIR_INDEX = ("pair_id", "modality", "source", "id", "x0", "y0", "x1", "y1", "label")


class BoxBase(SQLModel):
    modality: Modality
    x0: float
    y0: float
    x1: float
    y1: float


class Box(BoxBase, table=True):
    __table_args__ = (
        # With the coordinates and label: the dashboard reads the sonar boxes of 20 000 reference pairs from
        # the index alone (fetching each box's row instead took PostgreSQL a scan of every box).
        Index("ix_box_pair_source_coords", *BOX_PAIR_INDEX),
        Index("ix_box_survey_source", "survey_id", "modality", "source"),
        Index("ix_box_pair_label", "pair_id", "label"),
    )
    id: int | None = Field(default=None, primary_key=True)
    pair_id: int = Field(foreign_key="pair.id", ondelete="CASCADE")
    survey_id: int = Field(foreign_key="survey.id", ondelete="CASCADE")
    # The class name (requests may still send it as the deprecated `cls`).
    label: str
    source: BoxSource
    score: float | None = None
    # An automatic box's transfer confidence in [0, 1] (how clearly its echo stood out); else None.
    confidence: float | None = None
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL", index=True)
    user_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    param_set_id: int | None = Field(default=None, foreign_key="param_set.id", ondelete="SET NULL")
    # The optical box whose azimuth produced this automatic box.
    optical_box_id: int | None = None
    # The automatic (or predicted) box a reviewer accepted as this manual one.
    parent_box_id: int | None = Field(default=None, foreign_key="box.id", ondelete="SET NULL")
    version: int = 1
    created_at: datetime = Field(default_factory=utcnow)
    updated_at: datetime = Field(default_factory=utcnow)
    range_m_lo: float | None = None
    range_m_hi: float | None = None
    bearing_deg_lo: float | None = None
    bearing_deg_hi: float | None = None


CLS_ALIAS = "Deprecated alias of `label`, still accepted; send `label`."


def label_of(label: str | None, cls: str | None) -> str | None:
    """The class a request names as `label` or as the deprecated `cls`; given both, they must agree."""
    if label is not None and cls is not None and label != cls:
        raise ValueError(
            f"cls {cls!r} differs from label {label!r}; send label alone (cls is its deprecated alias)"
        )
    return label if label is not None else cls


def cls_field() -> Any:
    """The optional `cls` of a request, marked deprecated in the OpenAPI schema."""
    return pydantic.Field(default=None, description=CLS_ALIAS, json_schema_extra={"deprecated": True})


class ClsAlias(BaseModel):
    """Reads the deprecated `cls` of a request as `label`; a subclass declares `label`, then `cls`."""

    @model_validator(mode="before")
    @classmethod
    def _cls_as_label(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("label") is None and isinstance(data.get("cls"), str):
            return {**data, "label": data["cls"]}
        return data

    @field_validator("cls", check_fields=False)
    @classmethod
    def _cls_agrees(cls, value: str | None, info: ValidationInfo) -> str | None:
        label_of(info.data.get("label"), value)
        return value


class BoxCreate(ClsAlias):
    modality: Modality
    label: str
    cls: str | None = cls_field()
    x0: float
    y0: float
    x1: float
    y1: float
    source: BoxSource = BoxSource.manual
    score: float | None = None


class BoxUpdate(ClsAlias):
    version: int
    label: str | None = None
    cls: str | None = cls_field()
    x0: float | None = None
    y0: float | None = None
    x1: float | None = None
    y1: float | None = None


class BoxPublic(BaseModel):
    modality: Modality
    # `label` is the class's name; `cls` repeats it, deprecated, for clients written before.
    cls: str
    label: str
    x0: float
    y0: float
    x1: float
    y1: float
    id: int
    pair_id: int
    source: BoxSource
    score: float | None
    confidence: float | None = None
    job_id: int | None
    user: str | None
    version: int
    created_at: datetime
    updated_at: datetime
    range_m: list[float] | None
    bearing_deg: list[float] | None
    param_set_id: int | None = None
    optical_box_id: int | None = None
    parent_box_id: int | None = None


class BoxRevision(SQLModel, table=True):
    """Audit trail: every create, update, delete and accept of a box, with before and after."""

    __tablename__ = "box_revision"
    id: int | None = Field(default=None, primary_key=True)
    box_id: int | None = Field(default=None, index=True)
    pair_id: int = Field(foreign_key="pair.id", ondelete="CASCADE", index=True)
    action: str
    user_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    at: datetime = Field(default_factory=utcnow)
    before: dict[str, Any] | None = json_field(default_factory=lambda: None, nullable=True)
    after: dict[str, Any] | None = json_field(default_factory=lambda: None, nullable=True)


class TransferOutcome(SQLModel, table=True):
    """What the last transfer did with one optical box of a pair: its azimuth band, a box or a miss."""

    __tablename__ = "transfer_outcome"
    id: int | None = Field(default=None, primary_key=True)
    pair_id: int = Field(foreign_key="pair.id", ondelete="CASCADE", index=True)
    optical_box_id: int | None = None
    label: str
    col0: float
    col1: float
    bearing_deg0: float
    bearing_deg1: float
    sonar_box_id: int | None = None
    reason: str | None = None
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    param_set_id: int | None = Field(default=None, foreign_key="param_set.id", ondelete="SET NULL")


# ---- jobs --------------------------------------------------------------------------------------


class JobBase(SQLModel):
    kind: JobKind
    survey_id: int | None = None
    params: dict[str, Any] = Field(default_factory=dict, sa_column=Column(JSON, nullable=False))


class Job(JobBase, table=True):
    __table_args__ = (Index("ix_job_status", "status"),)
    id: int | None = Field(default=None, primary_key=True)
    survey_id: int | None = Field(default=None, foreign_key="survey.id", ondelete="CASCADE", index=True)
    status: JobStatus = Field(default=JobStatus.queued)
    cancel_requested: bool = False
    done: int = 0
    total: int = 0
    rate_per_s: float | None = None
    eta_s: float | None = None
    # The pair ids to work on, fixed when the job first starts, so a resume sees the same chunks.
    plan: list[int] | None = json_field(default_factory=lambda: None, nullable=True)
    cursor: int = 0
    error: str | None = None
    result: dict[str, Any] | None = json_field(default_factory=lambda: None, nullable=True)
    user_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None
    run_started_at: datetime | None = None
    run_start_done: int = 0


class JobChunk(SQLModel, table=True):
    """One committed chunk of a job; written in the same transaction as the chunk's results."""

    __tablename__ = "job_chunk"
    job_id: int = Field(foreign_key="job.id", ondelete="CASCADE", primary_key=True)
    chunk: int = Field(primary_key=True)
    n_items: int
    committed_at: datetime = Field(default_factory=utcnow)


class JobCreate(SQLModel):
    kind: JobKind
    survey_id: int | None = None
    params: dict[str, Any] = Field(default_factory=dict)


class JobPublic(JobBase):
    id: int
    status: JobStatus
    done: int
    total: int
    rate_per_s: float | None
    eta_s: float | None
    error: str | None
    result: dict[str, Any] | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class JobsPublic(SQLModel):
    data: list[JobPublic]
    count: int


# ---- models (registered YOLO weights) ---------------------------------------------------------


class ModelBase(SQLModel):
    name: str
    task: str = "detect"
    modality: Modality = Modality.optical


class DetectionModel(ModelBase, table=True):
    __tablename__ = "detection_model"
    id: int | None = Field(default=None, primary_key=True)
    survey_id: int | None = Field(default=None, foreign_key="survey.id", ondelete="CASCADE", index=True)
    path: str
    sha256: str = Field(max_length=64)
    names: list[str] = json_field(default_factory=list)
    mapping: dict[str, str] = json_field()
    created_at: datetime = Field(default_factory=utcnow)


class ModelPublic(ModelBase):
    id: int
    survey_id: int | None
    names: list[str]
    mapping: dict[str, str]
    created_at: datetime


class ModelsPublic(SQLModel):
    data: list[ModelPublic]
    count: int
