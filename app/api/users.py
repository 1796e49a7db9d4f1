"""Users (admins only): list, add with a role, change role, password or active flag."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status

from app.models import UserCreate, UserUpdate
from app.services import accounts
from app.services.accounts import public_user
from app.web.deps import PrincipalDep, SessionDep, WriteSessionDep

router = APIRouter(prefix="/api/users", tags=["users"])


@router.get("")
def list_users(session: SessionDep) -> dict[str, Any]:
    users = accounts.list_users(session=session)
    return {"data": [public_user(u) for u in users], "count": len(users)}


@router.post("", status_code=status.HTTP_201_CREATED)
def add_user(body: UserCreate, session: WriteSessionDep) -> dict[str, Any]:
    """Add a user; the answer holds the password (generated when none is sent), shown only here."""
    user, password = accounts.create_user(
        session=session, name=body.name, role=body.role, password=body.password
    )
    return {"user": public_user(user), "password": password}


@router.patch("/{user_id}")
def edit_user(
    user_id: int, body: UserUpdate, session: WriteSessionDep, _principal: PrincipalDep
) -> dict[str, Any]:
    return public_user(accounts.update_user(session=session, user_id=user_id, data=body))
