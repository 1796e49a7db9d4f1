"""`knots users reset-password`: a new password that signs in, the old one refused, old sessions ended."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from typer.testing import CliRunner

from app.cli import cli
from app.config import Settings, get_settings
from app.web.main import create_app
from tests.api.conftest import settings  # noqa: F401
from tests.support.accounts import make_user

runner = CliRunner()
OLD_PASSWORD = "correct horse battery"


@pytest.fixture
def server(settings: Settings) -> Iterator[TestClient]:  # noqa: F811
    """The app with login on, over the same data directory the command writes to; alice exists."""
    make_user(settings.db_url, "alice", "reviewer", password=OLD_PASSWORD)
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    with TestClient(app) as client:
        yield client


def _login(client: TestClient, password: str, name: str = "alice") -> int:
    client.cookies.clear()
    return client.post("/api/auth/login", json={"name": name, "password": password}).status_code


def test_reset_password_prints_a_new_one_and_signs_out_the_old_sessions(server: TestClient) -> None:
    assert _login(server, OLD_PASSWORD) == 200
    signed_in = dict(server.cookies)
    assert server.get("/api/auth/me").status_code == 200

    result = runner.invoke(cli, ["users", "reset-password", "alice"])
    assert result.exit_code == 0, result.output
    line = result.stdout.splitlines()[0]
    assert line.startswith("new password for 'alice': ")
    new_password = line.rsplit(" ", 1)[1]
    assert len(new_password) >= 12 and new_password != OLD_PASSWORD

    server.cookies.clear()
    server.cookies.update(signed_in)
    assert server.get("/api/auth/me").status_code == 401  # the open session ended
    assert _login(server, OLD_PASSWORD) == 401
    assert _login(server, new_password) == 200
    # a second reset gives another password
    again = runner.invoke(cli, ["users", "reset-password", "ALICE"])
    assert again.exit_code == 0 and again.stdout.splitlines()[0].rsplit(" ", 1)[1] != new_password


def test_reset_password_from_stdin_is_never_printed(server: TestClient) -> None:
    chosen = "a passphrase of my own"
    result = runner.invoke(cli, ["users", "reset-password", "alice", "--stdin"], input=f"{chosen}\n")
    assert result.exit_code == 0, result.output
    assert chosen not in result.output and "signed out" in result.stdout
    assert _login(server, chosen) == 200
    assert _login(server, OLD_PASSWORD) == 401


@pytest.mark.parametrize(
    ("args", "stdin", "message"),
    [
        (["nobody"], None, "no user named 'nobody'; see knots users list"),
        (["alice", "--stdin"], "short\n", "needs at least 8 characters"),
        (["alice", "--stdin"], "", "needs at least 8 characters"),
    ],
)
def test_reset_password_refuses_bad_input_and_changes_nothing(
    server: TestClient, args: list[str], stdin: str | None, message: str
) -> None:
    result = runner.invoke(cli, ["users", "reset-password", *args], input=stdin)
    assert result.exit_code == 2 and message in result.stderr, result.output
    assert "Traceback" not in result.output
    assert _login(server, OLD_PASSWORD) == 200
