"""Without login (`--no-auth`): every loopback request acts as the local admin, so a web page on another
site must not be able to act through the visitor's browser: changes need the run's token and, from a
browser, this server's Origin; a Host header that is not this server's name (DNS rebinding) is refused."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.config import Settings, get_settings
from app.web.main import create_app
from tests.support.accounts import bearer, make_user

SERVED = "http://127.0.0.1:8000"
EVIL = "https://evil.example"


def _app(monkeypatch: pytest.MonkeyPatch, **env: str) -> FastAPI:
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    get_settings.cache_clear()
    settings = get_settings()
    app = create_app(settings, run_jobs=False)
    app.dependency_overrides[get_settings] = lambda: settings
    return app


@pytest.fixture
def local(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[FastAPI, TestClient]]:
    app = _app(monkeypatch, KNOTS_AUTH="0")
    with TestClient(app, base_url=SERVED, client=("127.0.0.1", 50123)) as client:
        yield app, client
    get_settings.cache_clear()


def test_pages_get_the_run_token_and_changes_need_it(local: tuple[FastAPI, TestClient]) -> None:
    app, client = local
    me = client.get("/api/auth/me")
    assert me.status_code == 200 and me.json()["name"] == "local"
    refused = client.post("/api/auth/tokens", json={})
    assert refused.status_code == 403 and "X-CSRF-Token" in refused.json()["detail"]
    forged = client.post("/api/auth/tokens", json={}, headers={"X-CSRF-Token": "guess"})
    assert forged.status_code == 403
    token = app.state.local_token
    assert len(token) >= 32 and client.cookies.get("knots_csrf") == token  # what api.js echoes
    cookie = next(c for c in me.headers.get_list("set-cookie") if c.startswith("knots_csrf="))
    assert "SameSite=Strict" in cookie and "HttpOnly" not in cookie
    # A script on this machine: the token and no Origin.
    assert client.post("/api/auth/tokens", json={}, headers={"X-CSRF-Token": token}).status_code == 201
    # This server's own page: its Origin and the token.
    same = client.post("/api/auth/tokens", json={}, headers={"X-CSRF-Token": token, "Origin": SERVED})
    assert same.status_code == 201


def test_a_cross_site_origin_is_refused_even_with_the_token(local: tuple[FastAPI, TestClient]) -> None:
    app, client = local
    token = getattr(app.state, "local_token", "no token")
    for origin in (EVIL, "null", "http://127.0.0.1:9999", "http://localhost:8000"):
        response = client.post("/api/auth/tokens", json={}, headers={"X-CSRF-Token": token, "Origin": origin})
        assert response.status_code == 403, (origin, response.text)
        assert "another site" in response.json()["detail"]
    assert client.get("/api/auth/tokens").json() == []  # nothing was made


def test_cross_site_simple_uploads_are_refused_before_the_body_is_read(
    local: tuple[FastAPI, TestClient], settings: Settings, bundle_zip  # type: ignore[no-untyped-def]
) -> None:
    """What a page on another site can send without CORS: a multipart form or text/plain POST."""
    app, client = local
    form = {"file": ("x.zip", bundle_zip.read_bytes(), "application/zip")}
    for url in ("/api/surveys", "/api/models?survey_id=1", "/api/surveys/1/import"):
        multipart = client.post(url, files=form, headers={"Origin": EVIL})
        assert multipart.status_code == 403, (url, multipart.text)
        plain = client.post(url, content=b"[]", headers={"Origin": EVIL, "Content-Type": "text/plain"})
        assert plain.status_code == 403, (url, plain.text)
        no_origin = client.post(url, files=form)  # an old browser without Origin: still no token
        assert no_origin.status_code == 403, (url, no_origin.text)
    made = client.post(
        "/api/surveys",
        content=bundle_zip.read_bytes(),
        headers={"Content-Type": "application/zip", "X-CSRF-Token": app.state.local_token},
    )
    assert made.status_code == 201, made.text  # the same upload from a local script
    assert client.get("/api/surveys").json()["count"] == 1
    assert client.get("/api/models").json()["count"] == 0
    staged = list(settings.staging_dir.iterdir()) if settings.staging_dir.exists() else []
    assert staged == []


def test_host_headers_other_than_the_served_name_are_refused(local: tuple[FastAPI, TestClient]) -> None:
    _, client = local
    for host in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "attacker"):
        response = client.get("/api/surveys", headers={"Host": host})
        assert response.status_code == 400 and "host" in response.text.lower(), host
    for host in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "LOCALHOST"):
        assert client.get("/api/surveys", headers={"Host": host}).status_code == 200, host


def test_knots_allowed_hosts_adds_names(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    app = _app(monkeypatch, KNOTS_AUTH="0", KNOTS_ALLOWED_HOSTS="knots.lab, studio.local")
    with TestClient(app, base_url="http://knots.lab", client=("127.0.0.1", 50123)) as client:
        assert client.get("/api/surveys").status_code == 200
        assert client.get("/api/surveys", headers={"Host": "studio.local:8000"}).status_code == 200
        assert client.get("/api/surveys", headers={"Host": "evil.example"}).status_code == 400
    get_settings.cache_clear()


def test_with_login_the_host_check_follows_the_setting(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    token = make_user(settings.db_url, "viewer-user", "viewer")
    anywhere = _app(monkeypatch)  # a server behind a proxy may be reached by any name
    with TestClient(anywhere, base_url="http://knots.example.org") as client:
        assert client.get("/api/surveys", headers=bearer(token)).status_code == 200
    pinned = _app(monkeypatch, KNOTS_ALLOWED_HOSTS="knots.example.org")
    with TestClient(pinned, base_url="http://knots.example.org") as client:
        assert client.get("/api/surveys", headers=bearer(token)).status_code == 200
        rebound = client.get("/api/surveys", headers={"Host": "evil.example", **bearer(token)})
        assert rebound.status_code == 400
    get_settings.cache_clear()


def test_no_auth_answers_loopback_clients_only(local: tuple[FastAPI, TestClient]) -> None:
    app, _ = local
    with TestClient(app, base_url=SERVED, client=("192.168.1.20", 5000)) as client:
        assert client.get("/api/surveys").status_code == 403
