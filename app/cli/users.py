"""`knots users add|list|token|reset-password`, `knots backup`, `knots restore`, and login set-up for
`knots serve`."""

from __future__ import annotations

import os
import secrets
import sys
from pathlib import Path

import typer

from app.cli.base import cli, friendly_errors
from app.core.errors import InputError

users_cli = typer.Typer(
    help="User accounts: add, list, make API tokens, reset a password.", no_args_is_help=True
)
cli.add_typer(users_cli, name="users")
LOOPBACK = {"127.0.0.1", "::1", "localhost"}


def _settings():  # type: ignore[no-untyped-def]
    from app.config import get_settings
    from app.migrate import upgrade_head

    settings = get_settings()
    settings.ensure_dirs()
    upgrade_head(settings.db_url)
    return settings


def check_no_auth(host: str, no_auth: bool) -> None:
    """`--no-auth` is for a local run only: refuse it on any address but loopback."""
    if no_auth and host not in LOOPBACK:
        raise InputError(
            f"--no-auth serves without login, so it binds loopback only (127.0.0.1 or ::1), "
            f"not {host}; drop --no-auth and sign in",
            field="host",
        )


def prepare_auth(host: str, no_auth: bool) -> None:
    """Before serving: switch login off (loopback only), or create the first admin and print it once."""
    from sqlmodel import Session

    from app.config import get_settings
    from app.db import get_engine
    from app.services.accounts import ensure_first_admin

    check_no_auth(host, no_auth)
    if no_auth or not get_settings().auth:
        check_no_auth(host, True)
        os.environ["KNOTS_AUTH"] = "0"
        # One token for the run, the same in every web process (they inherit the environment).
        token = os.environ.setdefault("KNOTS_LOCAL_TOKEN", secrets.token_urlsafe(32))
        get_settings.cache_clear()
        typer.echo("serving without login (--no-auth): loopback clients only")
        typer.echo(f"  scripts send 'X-CSRF-Token: {token}' with every change (the pages do it themselves)")
        return
    with Session(get_engine(write=True)) as session:
        created = ensure_first_admin(session=session)
    if created:
        name, password = created
        typer.echo(f"created the first admin: user {name!r}, password {password}")
        typer.echo(
            "  (shown only now; sign in and add users on the admin page, /admin; "
            f"lost it? knots users reset-password {name})"
        )


@users_cli.command("add")
@friendly_errors
def add(
    name: str = typer.Argument(..., help="the user's login name"),
    role: str = typer.Option("reviewer", help="admin, reviewer or viewer"),
    password: str | None = typer.Option(None, help="default: a generated one, printed once"),
) -> None:
    """Add a user; prints the password when it was generated."""
    from sqlmodel import Session

    from app.db import get_engine
    from app.services.accounts import create_user

    _settings()
    with Session(get_engine(write=True)) as session:
        user, plain = create_user(session=session, name=name, role=role, password=password)
    typer.echo(f"added {user.name!r} ({user.role.value})" + ("" if password else f", password {plain}"))


@users_cli.command("list")
@friendly_errors
def list_users() -> None:
    """List the users with their roles."""
    from sqlmodel import Session

    from app.db import get_engine
    from app.services import accounts

    _settings()
    with Session(get_engine()) as session:
        users = accounts.list_users(session=session)
    for user in users:
        state = "" if user.active else "  (disabled)"
        login = "" if user.password_hash else "  (no password)"
        typer.echo(f"{user.id:>4}  {user.name:<24} {user.role.value:<9}{state}{login}")


@users_cli.command("token")
@friendly_errors
def token(
    name: str = typer.Argument(..., help="the user"),
    label: str = typer.Option("script", help="what the token is for"),
) -> None:
    """Make an API token for a user (send it as `Authorization: Bearer <token>`); printed once."""
    from sqlmodel import Session

    from app.db import get_engine
    from app.services.accounts import create_api_token, user_named

    _settings()
    with Session(get_engine(write=True)) as session:
        user = user_named(session=session, name=name)
        plain, _ = create_api_token(session=session, user_id=user.id, name=label)  # type: ignore[arg-type]
    typer.echo(plain)


@users_cli.command("reset-password")
@friendly_errors
def reset_password(
    name: str = typer.Argument(..., help="the user's login name"),
    stdin: bool = typer.Option(
        False, "--stdin", help="read the new password from the first line of standard input"
    ),
) -> None:
    """Give a user a new password (generated and printed once, or read with --stdin); ends their sessions."""
    from sqlmodel import Session

    from app.db import get_engine
    from app.models import UserUpdate
    from app.services.accounts import generate_password, update_user, user_named

    if stdin:
        password = sys.stdin.readline().rstrip("\r\n")
        if len(password) < 8:
            raise InputError(
                "the password read from standard input needs at least 8 characters", field="stdin"
            )
    else:
        password = generate_password()
    _settings()
    with Session(get_engine(write=True)) as session:
        user = user_named(session=session, name=name)
        # The rules of the admin page's password change: a new version, and the browser sessions end.
        user = update_user(
            session=session,
            user_id=user.id,  # type: ignore[arg-type]
            data=UserUpdate(version=user.version, password=password),
        )
        shown, active = user.name, user.active
    if stdin:
        typer.echo(f"set a new password for {shown!r}; their browser sessions were signed out")
    else:
        typer.echo(f"new password for {shown!r}: {password}")
        typer.echo("  (shown only now; their browser sessions were signed out)")
    if not active:
        typer.echo(f"note: {shown!r} is disabled; enable the account on the admin page to sign in", err=True)


@cli.command("backup")
@friendly_errors
def backup_command(out: Path = typer.Argument(..., help="a new folder for the backup")) -> None:
    """Copy the database (SQLite online backup) and the image store, consistently, even while serving."""
    from app.services.backup import backup

    report = backup(settings=_settings(), out=out)
    typer.echo(
        f"backed up to {report.path}: database {report.db_bytes / 1e6:.1f} MB, {report.files} files "
        f"({report.file_bytes / 1e6:.1f} MB)"
    )


@cli.command("restore")
@friendly_errors
def restore_command(
    source: Path = typer.Argument(..., help="a folder written by knots backup"),
    force: bool = typer.Option(False, help="replace an existing database"),
) -> None:
    """Bring a backup back into KNOTS_DATA_DIR (stop the server first)."""
    from app.config import get_settings
    from app.migrate import upgrade_head
    from app.services.backup import restore

    settings = get_settings()
    report = restore(settings=settings, source=source, force=force)
    upgrade_head(settings.db_url)
    typer.echo(f"restored {report.path} and {report.files} files from {source}")
