"""Accounts for tests: a user with a role and an API token, made straight in the database."""

from __future__ import annotations

from sqlmodel import Session

from app.db import engine_for
from app.migrate import upgrade_head
from app.models import Role
from app.services.accounts import create_api_token, create_user


def make_user(db_url: str, name: str, role: Role | str, password: str = "correct horse battery") -> str:
    """Create `name` with `role` (migrating the database first) and return a fresh API token."""
    upgrade_head(db_url)
    with Session(engine_for(db_url)) as session:
        user, _ = create_user(session=session, name=name, role=role, password=password)
        token, _ = create_api_token(session=session, user_id=user.id, name="tests")  # type: ignore[arg-type]
    return token


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}
