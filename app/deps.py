"""`Annotated` dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from sqlmodel import Session

from app.config import Settings, get_settings
from app.db import get_session, get_write_session
from app.jobs.runner import Executor

SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
WriteSessionDep = Annotated[Session, Depends(get_write_session)]


def current_user_id(request: Request) -> int | None:
    """The acting user's id; None until accounts exist (they replace this dependency)."""
    return getattr(request.state, "user_id", None)


UserIdDep = Annotated[int | None, Depends(current_user_id)]


def get_executor(request: Request) -> Executor | None:
    return getattr(request.app.state, "executor", None)


ExecutorDep = Annotated[Executor | None, Depends(get_executor)]
