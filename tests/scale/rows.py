"""Surveys of many pairs made in the database itself (INSERT ... SELECT over a number series), for the query
plan tests and benchmarks/bench_scale_survey.py: every frame row names the stored images of a small real
survey, so the images are shared and only the rows grow."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Integer, case, cast, func, insert, literal, select
from sqlalchemy.engine import Connection

from app.models import Box, LabelClass, OpticalFrame, Pair, SonarFrame, Survey, utcnow

CLASSES = ("pot", "pan", "person")
STATUS_CYCLE = 8  # 1 in 8 pairs that are not reference pairs is skipped


def _series(connection: Connection, n: int) -> Any:
    """A FROM item with one column `x` = 0 .. n-1."""
    if connection.dialect.name == "postgresql":
        return func.generate_series(0, n - 1).table_valued("x").render_derived(name="g")
    seed = select(literal(0).label("x")).cte("g", recursive=True)
    return seed.union_all(select(seed.c.x + 1).where(seed.c.x < n - 1))


def _column(model: Any, name: str) -> Any:
    return model.__table__.c[name]


def _typed(value: Any, model: Any, name: str) -> Any:
    """A literal cast to the column's type (PostgreSQL's enums need it)."""
    return cast(literal(value), _column(model, name).type)


def generate_survey(
    connection: Connection, *, template_survey_id: int, n_pairs: int, reference_every: int, name: str
) -> int:
    """A survey of `n_pairs` pairs: an automatic sonar box on each, a manual one and the status
    `reviewed` on every `reference_every`-th (the dashboard's reference pairs), classes, skips and IOUs
    spread for the filters. Returns its id."""
    template = connection.execute(select(Survey).where(Survey.id == template_survey_id)).one()
    sonar = connection.execute(
        select(SonarFrame).where(SonarFrame.survey_id == template_survey_id).limit(1)
    ).one()
    optical = connection.execute(
        select(OpticalFrame).where(OpticalFrame.survey_id == template_survey_id).limit(1)
    ).one()
    columns = {
        c: getattr(template, c)
        for c in (
            "max_gap_s",
            "sonar",
            "camera",
            "sensor",
            "sonar_width",
            "sonar_height",
            "optical_width",
            "optical_height",
            "mean_gap_s",
        )
    }
    survey_id = connection.execute(
        insert(Survey)
        .values(name=name, created_at=utcnow(), n_unpaired_sonar=0, calibration=None, **columns)
        .returning(Survey.id)
    ).scalar_one()
    connection.execute(
        insert(LabelClass),
        [{"survey_id": survey_id, "position": i, "name": c} for i, c in enumerate(CLASSES)],
    )
    for model, frame, offset_s in ((SonarFrame, sonar, 0.0), (OpticalFrame, optical, 0.01)):
        g = _series(connection, n_pairs)
        names = [
            "survey_id",
            "position",
            "file",
            "sha256",
            "ext",
            "timestamp_s",
            "width",
            "height",
            "size_bytes",
        ]
        connection.execute(
            insert(model).from_select(
                names,
                select(
                    literal(survey_id),
                    g.c.x,
                    literal(frame.file),
                    literal(frame.sha256),
                    literal(frame.ext),
                    1000.0 + offset_s + g.c.x * 0.1,
                    literal(frame.width),
                    literal(frame.height),
                    literal(frame.size_bytes),
                ).select_from(g),
            )
        )
    s, o = SonarFrame.__table__.alias("s"), OpticalFrame.__table__.alias("o")
    position = s.c.position
    is_reference = position % reference_every == 0
    # The reviewed pairs are the reference pairs (a manual box each); of the others 1 in 8 is skipped.
    status = case(
        (is_reference, "reviewed"),
        (position % STATUS_CYCLE == STATUS_CYCLE - 1, "skipped"),
        else_="unreviewed",
    )
    label = case(*((position % len(CLASSES) == i, c) for i, c in enumerate(CLASSES)), else_=CLASSES[0])
    iou = cast(position % 97, Integer) / 97.0
    confidence = cast((position * 37) % 101, Integer) / 101.0  # spread over [0, 1), not in time order
    connection.execute(
        insert(Pair).from_select(
            [
                "survey_id",
                "index",
                "sonar_frame_id",
                "optical_frame_id",
                "timestamp_s",
                "gap_s",
                "status",
                "no_object",
                "version",
                "n_auto",
                "n_manual",
                "n_agree",
                "min_iou",
                "confidence",
                "sonar_classes",
            ],
            select(
                literal(survey_id),
                position,
                s.c.id,
                o.c.id,
                s.c.timestamp_s,
                literal(0.01),
                cast(status, _column(Pair, "status").type),
                literal(False),
                literal(1),
                literal(1),
                case((is_reference, 1), else_=0),
                case((is_reference & (position % 3 != 0), 1), else_=0),
                case((is_reference, iou), else_=None),
                confidence,
                "," + label + ",",
            )
            .select_from(s.join(o, (o.c.survey_id == s.c.survey_id) & (o.c.position == s.c.position)))
            .where(s.c.survey_id == survey_id),
        )
    )
    p = Pair.__table__.alias("p")
    now = utcnow()
    box_columns = [
        "pair_id",
        "survey_id",
        "modality",
        "source",
        "label",
        "x0",
        "y0",
        "x1",
        "y1",
        "score",
        "confidence",
        "version",
        "created_at",
        "updated_at",
        "range_m_lo",
        "range_m_hi",
        "bearing_deg_lo",
        "bearing_deg_hi",
    ]
    for source, shift, where in (("auto", 0.0, None), ("manual", 4.0, p.c.n_manual > 0)):
        query = select(
            p.c.id,
            literal(survey_id),
            _typed("sonar", Box, "modality"),
            _typed(source, Box, "source"),
            func.replace(p.c.sonar_classes, ",", ""),
            literal(40.0 + shift),
            literal(100.0),
            literal(80.0 + shift),
            literal(160.0),
            literal(0.9 if source == "auto" else None),
            p.c.confidence if source == "auto" else literal(None),
            literal(1),
            _typed(now, Box, "created_at"),
            _typed(now, Box, "updated_at"),
            literal(3.0),
            literal(4.0),
            literal(-5.0),
            literal(5.0),
        ).where(p.c.survey_id == survey_id)
        if where is not None:
            query = query.where(where)
        connection.execute(insert(Box).from_select(box_columns, query))
    return int(survey_id)
