"""The migrations build the schema the models describe: `upgrade head`, then `alembic check` finds nothing."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import create_engine, inspect, text

from app.migrate import check, upgrade_head


def test_upgrade_head_then_check_is_clean(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'knots.db'}"
    upgrade_head(url)
    check(url)  # raises if a model changed without a migration
    tables = set(inspect(create_engine(url)).get_table_names())
    assert {"survey", "pair", "box", "box_revision", "job", "job_chunk", "user", "detection_model"} <= tables


def test_upgrade_is_idempotent_and_database_uses_wal(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'knots.db'}"
    upgrade_head(url)
    upgrade_head(url)
    from app.db import engine_for

    with engine_for(url).connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1


def test_login_failure_migration_downgrades_and_upgrades_again(tmp_path: Path) -> None:
    from alembic import command

    from app.migrate import alembic_config

    url = f"sqlite:///{tmp_path / 'knots.db'}"
    upgrade_head(url)
    assert "login_failure" in inspect(create_engine(url)).get_table_names()
    command.downgrade(alembic_config(url), "0003")
    assert "login_failure" not in inspect(create_engine(url)).get_table_names()
    upgrade_head(url)
    check(url)
    indexes = {ix["name"] for ix in inspect(create_engine(url)).get_indexes("login_failure")}
    assert "ix_login_failure_key" in indexes


def test_upgrade_head_then_check_is_clean_on_postgres(server_run: object) -> None:
    """The same migrations build the same schema on PostgreSQL (a database of this test's own)."""
    from alembic import command

    from app.migrate import alembic_config
    from tests.support.servers import create_database, drop_database

    name = f"{server_run.name}_migrations"  # type: ignore[attr-defined]
    url = create_database(name)
    try:
        upgrade_head(url)
        check(url)
        engine = create_engine(url)
        try:
            indexes = {ix["name"] for ix in inspect(engine).get_indexes("pair")}
            assert {"ix_pair_filters", "ix_pair_survey_index", "ix_pair_survey_timestamp"} <= indexes
            command.downgrade(alembic_config(url), "0003")
            assert "login_failure" not in inspect(engine).get_table_names()
            upgrade_head(url)
            check(url)
        finally:
            engine.dispose()
    finally:
        drop_database(name)
