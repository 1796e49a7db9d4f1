"""The pair list's queries read pairs through indexes on both engines: keyset pages in time and confidence
order, every filter, the count and the neighbours. Checked with each engine's EXPLAIN on a database of
20 000 pairs in 4 surveys, after ANALYZE, where a missing index would show as a sequential scan of `pair`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import event, select
from sqlalchemy.engine import Engine
from sqlmodel import Session, col

from app.config import Settings
from app.db import engine_for, write_session
from app.image_store import ImageStore
from app.migrate import upgrade_head
from app.models import Pair
from app.services.dashboard import survey_dashboard
from app.services.ingest import ingest_bundle
from app.services.pairs import PairFilters, PairOrder, list_pairs
from app.services.surveys import surveys_public
from tests.scale.rows import generate_survey
from tests.support.bundles import make_bundle

N_SURVEYS, PAIRS_PER_SURVEY = 4, 5_000
FILTERS: list[dict[str, Any]] = [
    {},
    {"status": "unreviewed"},
    {"status": "reviewed", "has_manual": True},
    {"status": "skipped"},
    {"label": "pot"},
    {"has_auto": True},
    {"iou_below": 0.5},
    {"disagree": True},
    {"t_from": 1100.0, "t_to": 1200.0},
]


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def database(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, int]:
    """(url, id of one generated survey) on each engine; the PostgreSQL case runs with --db postgres."""
    tmp_path = tmp_path_factory.mktemp(f"plans-{request.param}")
    if request.param == "postgres":
        run = request.getfixturevalue("server_run")
        url = run.database_url
        run.hold_rows(request)  # for this module's tests
    else:
        url = f"sqlite:///{tmp_path / 'plans.db'}"
    settings = Settings(data_dir=tmp_path / "data", database_url=url)
    assert settings.db_url.startswith(request.param)
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    with write_session(settings.db_url) as session:
        template = ingest_bundle(session=session, settings=settings, path=make_bundle(tmp_path / "bundle", 3))
        template_id = template.id
    engine = engine_for(settings.db_url, immediate=True)
    with engine.begin() as connection:
        ids = [
            generate_survey(
                connection,
                template_survey_id=template_id,  # type: ignore[arg-type]
                n_pairs=PAIRS_PER_SURVEY,
                reference_every=25,
                name=f"generated {i}",
            )
            for i in range(N_SURVEYS)
        ]
    with engine_for(settings.db_url).connect() as connection:
        if request.param == "postgres":
            connection.execution_options(isolation_level="AUTOCOMMIT").exec_driver_sql("VACUUM ANALYZE")
        else:
            connection.exec_driver_sql("ANALYZE")
    return settings.db_url, ids[1]


def _pair_statements(engine: Engine, run: Any, tables: tuple[str, ...] = ("pair",)) -> list[tuple[str, Any]]:
    """The statements `run()` sends that read the pair table (or any of `tables`)."""
    seen: list[tuple[str, Any]] = []

    def capture(_conn: Any, _cursor: Any, statement: str, parameters: Any, _ctx: Any, _many: bool) -> None:
        reads = any(f" {table}" in statement for table in tables)
        if reads and statement.lstrip().upper().startswith("SELECT"):
            seen.append((statement, parameters))

    event.listen(engine, "before_cursor_execute", capture)
    try:
        run()
    finally:
        event.remove(engine, "before_cursor_execute", capture)
    return seen


def _plan_text(engine: Engine, statement: str, parameters: Any) -> str:
    with engine.connect() as connection:
        prefix = "EXPLAIN" if engine.dialect.name == "postgresql" else "EXPLAIN QUERY PLAN"
        rows = connection.exec_driver_sql(f"{prefix} {statement}", parameters).all()
    return "\n".join(str(row[-1]) for row in rows)


def _sequential_scans_of_pair(
    engine: Engine, statement: str, parameters: Any, tables: tuple[str, ...] = ("pair",), sorts: bool = True
) -> list[str]:
    """Sequential scans of `pair` (or of `tables`) in the plan; on SQLite also a sort of the page (the
    index gives its order; PostgreSQL rightly sorts the few rows of a selective filter read through a
    bitmap scan)."""
    if engine.dialect.name == "postgresql":
        return [
            n["Node Type"]
            for n in _plan_nodes(engine, statement, parameters)
            if n["Node Type"] == "Seq Scan" and n["Relation Name"] in tables
        ]
    with engine.connect() as connection:
        rows = connection.exec_driver_sql(f"EXPLAIN QUERY PLAN {statement}", parameters).all()
        return [
            r[3]
            for r in rows
            if (r[3].split(" ")[:2] in [["SCAN", t] for t in tables] and "INDEX" not in r[3])
            or (sorts and "TEMP B-TREE FOR ORDER BY" in r[3])
        ]


def _plan_nodes(
    engine: Engine, statement: str, parameters: Any, *, analyse: bool = False
) -> list[dict[str, Any]]:
    """Every node of a PostgreSQL plan (EXPLAIN ... FORMAT JSON; with `analyse`, as run)."""
    options = "ANALYZE, FORMAT JSON" if analyse else "FORMAT JSON"
    with engine.connect() as connection:
        plan = connection.exec_driver_sql(f"EXPLAIN ({options}) {statement}", parameters).scalar_one()
    nodes: list[dict[str, Any]] = []
    stack = [(plan if isinstance(plan, list) else json.loads(plan))[0]["Plan"]]
    while stack:
        node = stack.pop()
        nodes.append(node)
        stack.extend(node.get("Plans", []))
    return nodes


@pytest.mark.parametrize("order", ["time", "confidence"])
@pytest.mark.parametrize("filters", FILTERS, ids=lambda f: ",".join(f) or "none")
def test_pair_list_pages_read_pairs_through_indexes(
    database: tuple[str, int], filters: dict[str, Any], order: PairOrder
) -> None:
    url, survey_id = database
    engine = engine_for(url)
    with Session(engine) as session:
        pair_filters = PairFilters.from_dict(filters)
        first: dict[str, Any] = {}

        def first_page() -> None:
            first["page"] = list_pairs(
                session=session, survey_id=survey_id, filters=pair_filters, limit=50, order=order
            )

        statements = _pair_statements(engine, first_page)
        rows, cursor, total = first["page"]
        assert rows and total > len(rows) and cursor  # a real first page of a longer list
        statements += _pair_statements(
            engine,
            lambda: list_pairs(
                session=session, survey_id=survey_id, filters=pair_filters, limit=50, cursor=cursor,
                order=order,
            ),
        )
    assert len(statements) >= 4  # count, page ids, page rows, neighbours (and the next page's)
    if "t_from" in filters:
        # The ends of a time range come from the timestamp index, whatever the range.
        ends = [(st, params) for st, params in statements if "timestamp_s >=" in st or "timestamp_s <=" in st]
        assert ends and all(
            "ix_pair_survey_timestamp" in _plan_text(engine, st, params) for st, params in ends
        )
    scans = {
        statement: _sequential_scans_of_pair(engine, statement, parameters)
        for statement, parameters in statements
    }
    assert {s: found for s, found in scans.items() if found} == {}


@pytest.mark.parametrize(
    ("filters", "index"),
    [
        ({"status": "reviewed"}, "ix_pair_status"),
        ({"status": "skipped"}, "ix_pair_status"),
        ({"has_manual": True}, "ix_pair_manual"),
        ({"disagree": True}, "ix_pair_manual"),
        ({"iou_below": 0.5}, "ix_pair_manual"),
    ],
    ids=lambda v: ",".join(v) if isinstance(v, dict) else v,
)
def test_rare_filters_count_and_page_through_their_own_index(
    database: tuple[str, int], filters: dict[str, Any], index: str
) -> None:
    """A filter that few pairs of the survey match reads only those pairs' entries (a status range, or the
    partial index of the pairs with manual boxes), not every entry of the survey in ix_pair_filters."""
    url, survey_id = database
    engine = engine_for(url)
    with Session(engine) as session:
        statements = _pair_statements(
            engine,
            lambda: list_pairs(
                session=session, survey_id=survey_id, filters=PairFilters.from_dict(filters), limit=50
            ),
        )
    count = [(st, params) for st, params in statements if "count(" in st]
    page = [
        (st, params) for st, params in statements if "LIMIT" in st and "ORDER BY" in st and "count(" not in st
    ]
    assert count and page
    for statement, parameters in count + page:
        assert index in _plan_text(engine, statement, parameters), statement


def test_dashboard_reads_reference_pairs_boxes_and_progress_through_indexes(
    database: tuple[str, int], tmp_path: Path
) -> None:
    """The dashboard reads its reference pairs (two index ranges), their boxes (ix_box_pair_source_coords)
    and the review counts without a pass over every pair or every box of the database."""
    url, survey_id = database
    engine = engine_for(url)
    with Session(engine) as session:
        dashboard: dict[str, Any] = {}

        def build() -> None:
            dashboard["json"] = survey_dashboard(
                session=session, survey_id=survey_id, compare=[], store=ImageStore(tmp_path)
            ).as_json()

        statements = _pair_statements(engine, build)
    assert dashboard["json"]["n_reference_pairs"] == PAIRS_PER_SURVEY // 25
    assert dashboard["json"]["progress"]["pairs"] == PAIRS_PER_SURVEY
    box_reads = [(st, params) for st, params in statements if "FROM box" in st or "JOIN box" in st]
    assert box_reads and all("ix_box_pair_source_coords" in _plan_text(engine, *read) for read in box_reads)
    scans = {
        statement: _sequential_scans_of_pair(engine, statement, parameters, ("pair", "box"), sorts=False)
        for statement, parameters in statements
    }
    assert {s: found for s, found in scans.items() if found} == {}


def test_survey_list_counts_pairs_and_frames_without_a_pass_over_them(database: tuple[str, int]) -> None:
    """The survey list's counts read pairs and frames through their indexes (the last number + 1,
    the reviewed and skipped ranges): no sequential scan of the pair or frame tables."""
    url, survey_id = database
    engine = engine_for(url)
    tables = ("pair", "optical_frame", "sonar_frame")
    with Session(engine) as session:
        listed: dict[str, Any] = {}
        statements = _pair_statements(
            engine, lambda: listed.update(surveys=surveys_public(session=session)), tables
        )
    (survey,) = [s for s in listed["surveys"].data if s.id == survey_id]
    assert survey.counts.pairs == PAIRS_PER_SURVEY and survey.counts.sonar_frames == PAIRS_PER_SURVEY
    scans = {
        statement: _sequential_scans_of_pair(engine, statement, parameters, tables, sorts=False)
        for statement, parameters in statements
    }
    assert {s: found for s, found in scans.items() if found} == {}
    if engine.dialect.name == "postgresql":  # SQLite's plans do not say how many rows a step reads
        read = {
            statement: sum(
                int(n["Actual Rows"]) * int(n.get("Actual Loops", 1))
                for n in _plan_nodes(engine, statement, parameters, analyse=True)
                if "Scan" in n["Node Type"] and n.get("Relation Name") in tables
            )
            for statement, parameters in statements
        }
        # Counting by status or frames row by row reads the survey's 5 000 pairs and frames.
        assert {s: n for s, n in read.items() if n >= PAIRS_PER_SURVEY // 2} == {}


def test_a_spread_out_page_names_each_pairs_neighbours_in_time(database: tuple[str, int]) -> None:
    """A page of a rare filter spans thousands of pairs; its rows' previous and next pairs are still the
    pairs just before and after them in time, whichever filter they match."""
    url, survey_id = database
    with Session(engine_for(url)) as session:
        rows, _, _ = list_pairs(
            session=session, survey_id=survey_id, filters=PairFilters(has_manual=True), limit=50
        )
        index_to_id = dict(
            session.execute(
                select(col(Pair.index), col(Pair.id)).where(col(Pair.survey_id) == survey_id)
            ).all()
        )
    assert rows[-1]["index"] - rows[0]["index"] > 1000
    assert [(r["prev_id"], r["next_id"]) for r in rows] == [
        (index_to_id.get(r["index"] - 1), index_to_id.get(r["index"] + 1)) for r in rows
    ]
